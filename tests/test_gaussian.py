"""Input checks of iocgym.core.gaussian (the closed forms are tested in test_ensemble_ioc.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from iocgym.core.gaussian import gaussian_log_density


def test_log_density_matches_scipy_for_a_symmetric_covariance():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    cov = A @ A.T + np.eye(3)
    X = rng.normal(size=(5, 3))
    mean = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(gaussian_log_density(X, mean, cov), multivariate_normal(mean, cov).logpdf(X), rtol=1e-12)


def test_log_density_rejects_a_non_symmetric_covariance():
    with pytest.raises(ValueError, match="cov must be symmetric"):
        gaussian_log_density(np.zeros((1, 2)), np.zeros(2), np.array([[1.0, 5.0], [0.0, 1.0]]))
    # rounding-level asymmetry (a covariance computed in floating point) is accepted
    cov = np.array([[2.0, 0.3], [0.3 + 1e-15, 1.0]])
    assert np.isfinite(gaussian_log_density(np.zeros((1, 2)), np.zeros(2), cov)).all()


def test_log_density_shape_and_finite_checks():
    with pytest.raises(ValueError, match=r"cov must have shape \(2, 2\)"):
        gaussian_log_density(np.zeros((1, 2)), np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match="NaN or infinite"):
        gaussian_log_density(np.zeros((1, 2)), np.zeros(2), np.full((2, 2), np.nan))


def test_batched_mean_cov_equals_the_two_pass_estimate_per_row():
    from iocgym.core.gaussian import batched_weighted_mean_cov, weighted_mean_cov

    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 3))
    W = rng.random((7, 50)) * (rng.random((7, 50)) < 0.6)
    means, covs = batched_weighted_mean_cov(X, W, reg=1e-3)
    for w, m, c in zip(W, means, covs):
        m_ref, c_ref = weighted_mean_cov(X, w, reg=1e-3)
        np.testing.assert_allclose(m, m_ref, rtol=1e-12)
        np.testing.assert_allclose(c, c_ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("offset", [1e5, 1e6, 1e8])
def test_batched_mean_cov_keeps_the_spread_of_data_far_from_the_origin(offset):
    """The one-pass E[xx^T] - mean mean^T lost the spread here (negative variances at 1e6)."""
    from iocgym.core.gaussian import batched_weighted_mean_cov, passive_mle

    rng = np.random.default_rng(1)
    centred = 0.01 * rng.normal(size=(200, 2))
    W = np.ones((1, 200))
    _, cov_centred = batched_weighted_mean_cov(centred, W)
    _, cov_far = batched_weighted_mean_cov(centred + offset, W)
    # float64 keeps ~16 digits: the offset itself costs about offset * 1e-16 of each coordinate
    np.testing.assert_allclose(cov_far, cov_centred, rtol=1e-4 * max(1.0, offset / 1e5))
    mu, lam = passive_mle(centred + offset, centred + offset - 1e-3, 1e-4 * np.eye(2), weights=np.ones(200))
    assert np.all(np.isfinite(mu)) and np.all(np.isfinite(lam))


@pytest.mark.parametrize("W, match", [
    (np.ones(4), r"shape \(K, 4\)"),
    (np.ones((2, 3)), r"shape \(K, 4\)"),
    (np.array([[1.0, -0.5, 1.0, 1.0]]), "finite and non-negative"),
    (np.array([[1.0, np.nan, 1.0, 1.0]]), "finite and non-negative"),
    (np.zeros((1, 4)), "sums to zero"),
])
def test_batched_mean_cov_rejects_bad_weights(W, match):
    from iocgym.core.gaussian import batched_weighted_mean_cov

    with pytest.raises(ValueError, match=match):
        batched_weighted_mean_cov(np.zeros((4, 2)), W)


def test_passive_mle_with_a_binding_precision_floor_maximizes_over_mu_at_the_clipped_lambda():
    """Successors spread more than Sigma_0 allows along x: Lambda's eigenvalue is clipped at min_precision,
    and mu_hat is then the BFGS argmax of the eq. 4.4 likelihood over mu at Lambda = lam_hat."""
    from scipy.optimize import minimize

    from iocgym.core.gaussian import passive_log_likelihood, passive_mle

    rng = np.random.default_rng(0)
    n = 400
    X = rng.normal(size=(n, 2))
    F = 0.2 * X
    S0 = 0.05 * np.eye(2)
    Y = F + np.array([0.3, -0.2]) + rng.normal(size=(n, 2)) * np.array([0.6, 0.1])  # variance 0.36 > 0.05 along x
    w = rng.random(n)
    floor = 0.5
    mu, lam = passive_mle(Y, F, S0, weights=w, min_precision=floor)
    vals = np.linalg.eigvalsh(lam)
    assert vals[0] == pytest.approx(floor, rel=1e-10) and vals[1] > 2 * floor  # the floor binds on one axis only
    nll = lambda m: -np.sum(w * passive_log_likelihood(Y, F, S0, m, lam))  # noqa: E731
    res = minimize(nll, np.zeros(2), method="BFGS", options={"gtol": 1e-10})
    np.testing.assert_allclose(mu, res.x, rtol=1e-6, atol=1e-6)
