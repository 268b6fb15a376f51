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
