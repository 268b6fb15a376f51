"""Tests of the RBF approximator and nullspace via-point sampling (eq. 3.9-3.11, Fig. 3.6)."""

import numpy as np
import pytest

from iocgym.core.rbf import RBFBasis, ViaPointConstraints, straight_line_coefficients


def test_features_are_normalized_rbfs_plus_linear():
    basis = RBFBasis(9)
    t = np.linspace(0, 1, 57)
    Phi = basis.features(t)
    assert Phi.shape == (57, 10)
    np.testing.assert_allclose(Phi[:, :9].sum(axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(Phi[:, 9], t)
    # independent evaluation of eq. 3.9 at one phase
    g = np.exp(-basis.gamma * (0.3 - basis.centers) ** 2)
    np.testing.assert_allclose(basis.features(np.array([0.3]))[0, :9], g / g.sum(), rtol=1e-12)


@pytest.mark.parametrize("gamma", [None, 5.0, 200.0])
def test_derivative_matches_finite_differences(gamma):
    basis = RBFBasis(7, gamma=gamma)
    t = np.linspace(0.01, 0.99, 41)
    h = 1e-6
    fd = (basis.features(t + h) - basis.features(t - h)) / (2 * h)
    np.testing.assert_allclose(basis.derivative(t), fd, atol=1e-6 * max(1.0, np.abs(fd).max()))
    coef = np.random.default_rng(0).normal(size=(8, 2))
    fd_traj = (basis.evaluate(coef, t + h) - basis.evaluate(coef, t - h)) / (2 * h)
    np.testing.assert_allclose(basis.evaluate_derivative(coef, t), fd_traj, atol=1e-5 * max(1.0, np.abs(fd_traj).max()))


def test_fit_recovers_coefficients_and_straight_line():
    basis = RBFBasis(9)
    rng = np.random.default_rng(1)
    coef = rng.normal(size=(3, 10, 2))  # batched
    traj = basis.evaluate(coef, 80)
    np.testing.assert_allclose(basis.fit(traj), coef, atol=1e-8)
    line = straight_line_coefficients(basis, np.array([1.0, -2.0]), np.array([3.0, 5.0]))
    t = np.linspace(0, 1, 33)
    np.testing.assert_allclose(basis.evaluate(line, t), np.array([1.0, -2.0]) + t[:, None] * np.array([2.0, 7.0]), atol=1e-12)


@pytest.mark.parametrize("phases", [[0.0], [0.0, 1.0], [0.0, 0.37, 1.0], [0.1, 0.5, 0.6, 0.9]])
def test_nullspace_samples_satisfy_constraints(phases):
    basis = RBFBasis(9)
    rng = np.random.default_rng(2)
    points = rng.normal(size=(len(phases), 3))
    cons = ViaPointConstraints.from_points(basis, np.array(phases), points)
    assert cons.dim == basis.n_features - len(phases)
    np.testing.assert_allclose(cons.nullspace.T @ cons.nullspace, np.eye(cons.dim), atol=1e-12)
    samples = cons.sample(500, mean=rng.normal(size=(10, 3)) * 5, var=4.0, rng=rng)
    at = basis.features(np.array(phases))
    err = np.einsum("cf,nfd->ncd", at, samples) - points
    assert np.max(np.abs(err)) < 1e-9
    # and so do trajectories evaluated on a grid containing the via points
    z = rng.normal(size=(7, cons.dim, 3)) * 10
    traj = basis.evaluate(cons.coefficients(z), np.array(phases))
    assert np.max(np.abs(traj - points)) < 1e-9


def test_projection_is_the_nearest_constrained_coefficient():
    basis = RBFBasis(6)
    rng = np.random.default_rng(3)
    cons = ViaPointConstraints.from_points(basis, np.array([0.0, 1.0]), rng.normal(size=(2, 2)))
    W0 = rng.normal(size=(7, 2))
    P = cons.project(W0)
    # brute force: KKT system of min ||W - W0||^2 s.t. C W = X
    C = basis.features(np.array([0.0, 1.0]))
    kkt = np.block([[np.eye(7), C.T], [C, np.zeros((2, 2))]])
    sol = np.linalg.solve(kkt, np.vstack([W0, cons.points]))
    np.testing.assert_allclose(P, sol[:7], atol=1e-10)
    np.testing.assert_allclose(cons.project(P), P, atol=1e-12)


def test_bad_input_raises():
    basis = RBFBasis(4)
    with pytest.raises(ValueError, match="n_basis"):
        RBFBasis(0)
    with pytest.raises(ValueError, match="gamma"):
        RBFBasis(3, gamma=-1.0)
    with pytest.raises(ValueError, match="NaN"):
        basis.features(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="coefficients"):
        basis.evaluate(np.zeros((3, 2)), 10)
    with pytest.raises(ValueError, match="no freedom"):
        ViaPointConstraints.from_points(basis, np.array([0.0, 0.2, 0.45, 0.7, 0.9, 1.0]), np.zeros((6, 2)))
    with pytest.raises(ValueError, match="inconsistent"):
        ViaPointConstraints.from_points(basis, np.array([0.0, 0.0]), np.array([[0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="points"):
        ViaPointConstraints.from_points(basis, np.array([0.0, 1.0]), np.zeros((3, 2)))


def test_coincident_centers_need_an_explicit_width():
    from iocgym.core.rbf import RBFBasis

    with pytest.raises(ValueError, match="centers coincide"):
        RBFBasis(3, centers=[0.5, 0.5, 0.5])
    assert RBFBasis(3, centers=[0.5, 0.5, 0.5], gamma=10.0).gamma == 10.0


@pytest.mark.parametrize("bad", [True, None, 2.5, 0])
def test_basis_size_must_be_a_positive_integer(bad):
    with pytest.raises(ValueError, match="n_basis must be an integer >= 1"):
        RBFBasis(bad)


def test_numpy_scalars_and_0d_arrays_are_integers():
    assert RBFBasis(np.array(5)).n_basis == 5 and RBFBasis(np.int64(4)).n_basis == 4 and RBFBasis(3.0).n_basis == 3


def test_ridge_fit_is_the_augmented_least_squares_solution():
    """fit(ridge=l) minimizes ||Phi w - x||^2 + l ||w||^2 (docstring): lstsq of [Phi; sqrt(l) I] w = [x; 0]."""
    basis = RBFBasis(9)
    rng = np.random.default_rng(4)
    t = np.linspace(0, 1, 40)
    x = rng.normal(size=(3, 40, 2))  # batched
    lam = 0.7
    Phi = basis.features(t)
    aug = np.vstack([Phi, np.sqrt(lam) * np.eye(basis.n_features)])
    for xi, wi in zip(x, basis.fit(x, t, ridge=lam)):
        ref = np.linalg.lstsq(aug, np.vstack([xi, np.zeros((basis.n_features, 2))]), rcond=None)[0]
        np.testing.assert_allclose(wi, ref, rtol=1e-10, atol=1e-12)


def test_via_point_samples_have_covariance_var_in_the_nullspace():
    """Fig. 3.6: samples are N(projected mean, var U U^T) per output dimension, U U^T = I - C^+ C;
    their nullspace coordinates are N(., var I)."""
    basis = RBFBasis(5)
    rng = np.random.default_rng(5)
    phases = np.array([0.0, 0.6, 1.0])
    cons = ViaPointConstraints.from_points(basis, phases, rng.normal(size=(3, 2)))
    var, n = 2.5, 40_000
    samples = cons.sample(n, mean=rng.normal(size=(6, 2)), var=var, rng=rng)
    C = basis.features(phases)
    proj = np.eye(basis.n_features) - np.linalg.pinv(C) @ C
    for d in range(2):
        np.testing.assert_allclose(np.cov(samples[:, :, d].T), var * proj, atol=0.06)
        z = cons.coordinates(samples)[:, :, d]
        np.testing.assert_allclose(np.cov(z.T), var * np.eye(cons.dim), atol=0.08)
