"""Tests of iocgym.core.frames (eq. 2.23-2.26) against closed forms and Monte Carlo."""

import numpy as np
import pytest

from iocgym.core.frames import (
    frame_affine, from_frames, gaussian_product, pose_matrix, task_parameterized_state, to_frames,
    transform_gaussians, yaw_frames,
)


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def _spd(rng, d):
    A = rng.normal(size=(d, d))
    return A @ A.T + 0.5 * np.eye(d)


def test_to_frames_closed_form_yaw():
    # frame at (1, 1, 0) turned +90 deg about z: world (1, 0, 0) is 1 m along the frame's -x? work it out:
    # x - b = (0, -1, 0); R^T = Rz(-90): (x, y) -> (y, -x) -> (-1, 0)
    F = yaw_frames(np.array([[1.0, 1.0, 0.0]]), np.array([np.pi / 2]))
    local = to_frames(np.array([1.0, 0.0, 0.5]), F)
    np.testing.assert_allclose(local, [[-1.0, 0.0, 0.5]], atol=1e-12)


def test_roundtrip_and_batch():
    rng = np.random.default_rng(0)
    frames = np.stack([pose_matrix(rng.normal(size=3), _random_rotation(rng)) for _ in range(4)])
    x = rng.normal(size=(7, 3))
    local = to_frames(x, frames)
    assert local.shape == (7, 4, 3)
    back = from_frames(local, frames)
    np.testing.assert_allclose(back, np.broadcast_to(x[:, None], (7, 4, 3)), atol=1e-12)
    # batched configurations: (B, T, 3) with (B, M, 4, 4)
    fb = np.stack([frames, frames[::-1]])
    xb = rng.normal(size=(2, 5, 3))
    lb = to_frames(xb, fb)
    np.testing.assert_allclose(lb[1], to_frames(xb[1], frames[::-1]), atol=1e-12)
    # distances are preserved by a rigid frame change
    np.testing.assert_allclose(np.linalg.norm(local[0, 0] - local[1, 0]), np.linalg.norm(x[0] - x[1]))


def test_task_parameterized_state_layout():
    rng = np.random.default_rng(1)
    frames = np.stack([yaw_frames(rng.normal(size=(3, 3)), rng.normal(size=3)) for _ in range(2)])  # (2, 3, 4, 4)
    pos = rng.normal(size=(2, 6, 3))
    phase = np.linspace(0, 1, 6)
    X = task_parameterized_state(pos, frames, phase)
    assert X.shape == (2, 6, 10)
    np.testing.assert_allclose(X[..., -1], np.broadcast_to(phase, (2, 6)))
    R, b = frames[1, 2, :3, :3], frames[1, 2, :3, 3]
    np.testing.assert_allclose(X[1, 4, 6:9], R.T @ (pos[1, 4] - b), atol=1e-12)


def test_gaussian_product_1d_closed_form():
    mu, cov = gaussian_product(np.array([[1.0], [3.0]]), np.array([[[1.0]], [[3.0]]]))
    np.testing.assert_allclose(mu, [(1.0 * 3.0 + 3.0 * 1.0) / 4.0])
    np.testing.assert_allclose(cov, [[0.75]])


def test_gaussian_product_is_proportional_to_density_product():
    from scipy.stats import multivariate_normal as mvn

    rng = np.random.default_rng(2)
    means = rng.normal(size=(3, 4))
    covs = np.stack([_spd(rng, 4) for _ in range(3)])
    mu, cov = gaussian_product(means, covs)
    xs = rng.normal(size=(20, 4))
    log_prod = sum(mvn(means[m], covs[m]).logpdf(xs) for m in range(3))
    diff = log_prod - mvn(mu, cov).logpdf(xs)
    assert np.ptp(diff) < 1e-9  # equal up to the normalizing constant


def test_transform_gaussians_monte_carlo():
    rng = np.random.default_rng(3)
    F = pose_matrix(rng.normal(size=(1, 3)), _random_rotation(rng)[None])
    A, b = frame_affine(F, n_lead=1)
    mean = rng.normal(size=(1, 4))
    cov = _spd(rng, 4)[None]
    mu_w, cov_w = transform_gaussians(mean, cov, A, b)
    samples = rng.multivariate_normal(mean[0], cov[0], size=200_000)
    world = np.column_stack([samples[:, 0], samples[:, 1:] @ F[0, :3, :3].T + F[0, :3, 3]])
    np.testing.assert_allclose(mu_w[0], world.mean(0), atol=0.02)
    np.testing.assert_allclose(cov_w[0], np.cov(world.T), atol=0.05)
    assert mu_w[0, 0] == pytest.approx(mean[0, 0])  # the lead (phase) dimension is not moved


def test_bad_input():
    with pytest.raises(ValueError, match="orthonormal"):
        to_frames(np.zeros(3), 2 * np.eye(4)[None])
    with pytest.raises(ValueError, match="finite"):
        to_frames(np.array([np.nan, 0, 0]), np.eye(4)[None])
    with pytest.raises(ValueError, match="positive definite"):
        gaussian_product(np.zeros((2, 2)), np.zeros((2, 2, 2)))
    with pytest.raises(ValueError):
        task_parameterized_state(np.zeros((2, 5, 3)), np.broadcast_to(np.eye(4), (3, 2, 4, 4)))


def test_reflections_and_indefinite_covariances_are_refused():
    from iocgym.core.frames import gaussian_product, to_frames

    mirror = np.eye(4)
    mirror[0, 0] = -1.0  # orthonormal, det -1
    with pytest.raises(ValueError, match="proper"):
        to_frames(np.zeros((1, 3)), mirror[None])
    with pytest.raises(ValueError, match="positive definite"):
        gaussian_product(np.zeros((2, 2)), np.stack([np.eye(2), -np.eye(2)]))
    with pytest.raises(ValueError, match="symmetric"):
        gaussian_product(np.zeros((2, 2)), np.stack([np.eye(2), np.array([[1.0, 0.5], [0.0, 1.0]])]))
