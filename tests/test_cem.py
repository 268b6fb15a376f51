"""Tests of the cross-entropy optimizer (eq. 3.14-3.16) and its proposals."""

import math

import numpy as np
import pytest

from iocgym.core.cem import (
    CrossEntropyMethod,
    DeterministicConditional,
    DirichletProposal,
    FactorizedProposal,
    GaussianProposal,
    importance_weights,
    truncate_eigenvalues,
)


def test_soft_importance_is_eq_3_15():
    costs = np.array([3.0, 1.0, 2.0, np.inf, 5.0])
    w = importance_weights(costs, eta=2.0, cost_scaling="none")
    finite = costs[np.isfinite(costs)]
    expected = np.exp(-2.0 * finite) / np.exp(-2.0 * finite).sum()
    np.testing.assert_allclose(w[np.isfinite(costs)], expected, rtol=1e-12)
    assert w[3] == 0.0
    w = importance_weights(costs, eta=2.0, cost_scaling="range")
    scaled = (finite - 1.0) / 4.0
    np.testing.assert_allclose(w[np.isfinite(costs)], np.exp(-2 * scaled) / np.exp(-2 * scaled).sum(), rtol=1e-12)
    elite = importance_weights(costs, importance="elite", elite_fraction=0.4)
    np.testing.assert_allclose(elite, [0, 0.5, 0.5, 0, 0])


def test_importance_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        importance_weights(np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="infinite"):
        importance_weights(np.array([np.inf, np.inf]))
    with pytest.raises(ValueError, match="importance"):
        importance_weights(np.array([1.0]), importance="best")


def test_weighted_refit_is_eq_3_16_and_truncation():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3)) @ np.diag([1.0, 0.1, 0.01])
    w = rng.random(40)
    w /= w.sum()
    q = GaussianProposal(np.zeros(3), 1.0)
    q.refit(X, w, floor=1e-12)
    np.testing.assert_allclose(q.mean, np.average(X, axis=0, weights=w))
    np.testing.assert_allclose(q.cov, np.cov(X.T, aweights=w, bias=True), atol=1e-14)
    q.refit(X, w, floor=1e-2, ceiling=0.5)
    vals = np.linalg.eigvalsh(q.cov)
    assert vals.min() >= 1e-2 - 1e-14 and vals.max() <= 0.5 + 1e-12
    A = np.diag([4.0, 1e-9]) + 0.1
    vals_A, vecs_A = np.linalg.eigh(A)
    np.testing.assert_allclose(truncate_eigenvalues(A, 1e-3), (vecs_A * np.maximum(vals_A, 1e-3)) @ vecs_A.T)


def test_shifted_quadratic_optimum():
    """5-D quadratic with an anisotropic Hessian, optimum at c: 15 samples x 150 iterations."""
    c = np.array([1.5, -2.0, 0.3, 4.0, -0.7])
    H = np.diag([1.0, 3.0, 10.0, 0.5, 2.0])
    fun = lambda X: 0.5 * np.einsum("ni,ij,nj->n", X - c, H, X - c)
    for seed in range(3):
        cem = CrossEntropyMethod(n_samples=15, n_iter=150, eig_floor=1e-2, eig_floor_decay=0.93, random_state=seed)
        res = cem.minimize(fun, x0=np.zeros(5), cov0=4.0)
        assert np.max(np.abs(res.x - c)) < 5e-3
        assert res.history["cost_samples"].shape == (150, 15)
        assert res.history["cost_at_mean"][-1] <= res.history["cost_at_mean"][0]


def test_rosenbrock():
    """2-D Rosenbrock from (-1, -1): elite CEM, 20 samples x 500 iterations, constant floor 1e-3."""
    rosen = lambda X: np.sum(100 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1 - X[:, :-1]) ** 2, axis=1)
    for seed in range(3):
        cem = CrossEntropyMethod(n_samples=20, n_iter=500, importance="elite", eig_floor=1e-3, random_state=seed)
        res = cem.minimize(rosen, x0=np.full(2, -1.0), cov0=1.0)
        assert np.max(np.abs(res.best_x - 1.0)) < 2e-2
        assert res.best_fun < 1e-3


def test_same_seed_same_result_and_tol_stop():
    fun = lambda X: np.sum(X**2, axis=1)
    a = CrossEntropyMethod(n_iter=30, random_state=7).minimize(fun, x0=np.ones(3), cov0=1.0)
    b = CrossEntropyMethod(n_iter=30, random_state=7).minimize(fun, x0=np.ones(3), cov0=1.0)
    np.testing.assert_array_equal(a.x, b.x)
    c = CrossEntropyMethod(n_iter=500, eig_floor=1e-2, eig_floor_decay=0.8, tol=1e-6, patience=3, random_state=0).minimize(fun, x0=np.ones(3), cov0=1.0)
    assert c.converged and c.n_iter < 500
    assert np.max(np.abs(c.x)) < 1e-3


def test_factorized_proposal_with_conditionals():
    rng = np.random.default_rng(0)
    anchors = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    prop = FactorizedProposal([
        ("a", GaussianProposal(np.zeros(2), 1.0)),
        ("double", DeterministicConditional(lambda v: 2 * v["a"], ("a",))),
        ("mix", DirichletProposal(np.array([1.0, 2.0, 3.0])), lambda pi, v: pi @ anchors + v["a"], ("a",)),
    ])
    assert prop.dim == 5
    theta = prop.sample(1000, rng)
    vals = prop.unpack(theta)
    np.testing.assert_allclose(vals["double"], 2 * theta[:, :2])
    np.testing.assert_allclose(theta[:, 2:].sum(axis=1), 1.0)
    np.testing.assert_allclose(vals["mix"], theta[:, 2:] @ anchors + theta[:, :2])
    # Monte Carlo: the Dirichlet mean is alpha / sum(alpha)
    np.testing.assert_allclose(theta[:, 2:].mean(axis=0), [1 / 6, 2 / 6, 3 / 6], atol=0.03)
    w = np.zeros(1000)
    w[:10] = 0.1
    prop.refit(theta, w, floor=1e-6)
    d = prop.factors[2].dist
    np.testing.assert_allclose(d.concentration / d.concentration.sum(), theta[:10, 2:].mean(axis=0), rtol=1e-10)
    with pytest.raises(ValueError, match="earlier"):
        FactorizedProposal([("b", DeterministicConditional(lambda v: v["a"], ("a",)))])


def test_minimize_bad_input():
    with pytest.raises(ValueError, match="n_samples"):
        CrossEntropyMethod(n_samples=1).minimize(lambda X: X[:, 0], x0=np.zeros(1))
    with pytest.raises(ValueError, match="costs"):
        CrossEntropyMethod(n_iter=2).minimize(lambda X: np.zeros(3), x0=np.zeros(2))
    with pytest.raises(ValueError, match="symmetric"):
        GaussianProposal(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="either"):
        CrossEntropyMethod().minimize(lambda X: X[:, 0])


def test_minus_infinity_costs_are_refused_not_dropped():
    with pytest.raises(ValueError, match="-inf"):
        importance_weights(np.array([1.0, -np.inf, 2.0]))


def test_weights_of_costs_spanning_the_float_range_are_finite():
    for scaling in ("range", "none"):
        w = importance_weights(np.array([-1e308, 0.0, 1e308]), cost_scaling=scaling)
        assert np.all(np.isfinite(w)) and w.sum() == pytest.approx(1.0) and w.argmax() == 0
    w = importance_weights(np.array([-1e308, 1e308]), eta=0.0, cost_scaling="none")
    np.testing.assert_allclose(w, [0.5, 0.5])


@pytest.mark.parametrize("setting, match", [
    ({"eig_ceiling": float("nan")}, "eig_ceiling must be finite"),
    ({"tol": float("nan")}, "tol must be a non-negative finite"),
    ({"patience": 0}, "patience must be an integer >= 1"),
    ({"n_samples": float("nan")}, "n_samples must be an integer >= 2"),
    ({"eig_floor": 1e-3, "eig_floor_decay": 0.9, "eig_floor_min": 0.0}, "eig_floor_min must be positive"),
])
def test_impossible_cem_settings_are_named(setting, match):
    from iocgym.core.cem import CrossEntropyMethod

    with pytest.raises(ValueError, match=match):
        CrossEntropyMethod(**setting).minimize(lambda x: np.sum(x**2, axis=1), x0=np.zeros(2), cov0=1.0)


def test_a_decay_never_raises_the_floor_above_eig_floor():
    from iocgym.core.cem import CrossEntropyMethod

    cem = CrossEntropyMethod(eig_floor=1e-13, eig_floor_decay=0.9)  # below the default eig_floor_min 1e-12
    assert cem.floor_at(0) == 1e-13 and cem.floor_at(50) == 1e-13
    assert CrossEntropyMethod(eig_floor=1e-3, eig_floor_decay=0.5, eig_floor_min=1e-5).floor_at(100) == 1e-5


def test_refit_smoothing_blends_old_with_weight_s():
    # docstring: new = (1 - s) fit + s old; fit = weighted mean / biased weighted cov (eq. 3.16)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 2))
    w = rng.random(50)
    w /= w.sum()
    old_mu, old_cov = np.array([5.0, -3.0]), np.diag([2.0, 0.5])
    p = GaussianProposal(old_mu, old_cov)
    p.refit(X, w, floor=1e-9, smoothing=0.3)
    mu_fit = w @ X
    cov_fit = ((X - mu_fit) * w[:, None]).T @ (X - mu_fit)
    np.testing.assert_allclose(p.mean, 0.7 * mu_fit + 0.3 * old_mu, atol=1e-12)
    np.testing.assert_allclose(p.cov, 0.7 * cov_fit + 0.3 * old_cov, atol=1e-12)


@pytest.mark.parametrize("frac,n,expected", [(0.2, 7, 2), (0.25, 10, 3), (0.5, 3, 2), (0.01, 50, 1)])
def test_elite_count_is_ceil(frac, n, expected):
    w = importance_weights(np.arange(n, dtype=float)[::-1], importance="elite", elite_fraction=frac)
    assert np.count_nonzero(w) == expected == math.ceil(frac * n)
    assert set(np.flatnonzero(w)) == set(range(n - expected, n))  # the cheapest


def test_eta_must_be_a_number():
    with pytest.raises(ValueError, match="eta must be a finite number >= 0"):
        importance_weights(np.array([1.0, 2.0]), eta=None)


def test_the_elite_weighting_needs_no_temperature():
    from iocgym.core.cem import CrossEntropyMethod

    cem = CrossEntropyMethod(importance="elite", eta=None, n_iter=2, n_samples=4, random_state=0)
    res = cem.minimize(lambda X: np.sum(X**2, axis=1), x0=np.ones(2), cov0=1.0)
    assert np.isfinite(res.fun)


COV3 = np.array([[2.0, 0.9, -0.4], [0.9, 1.0, 0.3], [-0.4, 0.3, 0.5]])


def test_gaussian_proposal_samples_have_the_proposal_covariance():
    """Samples of q(theta | mu, Sigma): empirical mean and covariance of 200k draws match mu and a
    non-diagonal Sigma (a wrong square root, R^T R instead of R R^T, gives another matrix)."""
    mean = np.array([1.0, -2.0, 0.5])
    x = GaussianProposal(mean, COV3).sample(200_000, np.random.default_rng(0))
    np.testing.assert_allclose(x.mean(axis=0), mean, atol=0.01)
    np.testing.assert_allclose(np.cov(x.T), COV3, atol=0.02)


def test_gaussian_proposal_logpdf_and_entropy_are_scipys():
    from scipy.stats import multivariate_normal

    mean = np.array([1.0, -2.0, 0.5])
    q = GaussianProposal(mean, COV3)
    x = np.random.default_rng(1).normal(size=(7, 3))
    np.testing.assert_allclose(q.logpdf(x), multivariate_normal(mean, COV3).logpdf(x), rtol=1e-12)
    assert q.entropy() == pytest.approx(multivariate_normal(mean, COV3).entropy(), rel=1e-12)


@pytest.mark.parametrize("alpha", [[1.0, 1.0], [0.5, 2.0, 7.0], [30.0, 0.2, 1.5, 4.0]])
def test_dirichlet_proposal_entropy_is_scipys(alpha):
    from scipy.stats import dirichlet

    assert DirichletProposal(np.array(alpha)).entropy() == pytest.approx(dirichlet(np.array(alpha)).entropy(), rel=1e-12, abs=1e-12)


def test_diagonal_refit_is_the_weighted_variance():
    """covariance_type="diag": eq. 3.16's weighted variances (np.cov with aweights) on the diagonal."""
    rng = np.random.default_rng(2)
    X = rng.normal(size=(50, 3)) * np.array([2.0, 0.5, 1.0])
    w = rng.random(50)
    w /= w.sum()
    q = GaussianProposal(np.zeros(3), 1.0, covariance_type="diag")
    q.refit(X, w, floor=1e-12)
    np.testing.assert_allclose(q.cov, np.diag(np.diag(np.cov(X.T, aweights=w, bias=True))), rtol=1e-12)


def test_dirichlet_refit_matches_the_weighted_mean_and_grows_the_precision():
    """The refit's mean alpha / sum(alpha) is the weighted sample mean; sum(alpha) is multiplied by precision_growth."""
    rng = np.random.default_rng(3)
    samples = rng.dirichlet([1.0, 2.0, 3.0], size=40)
    w = rng.random(40)
    w /= w.sum()
    q = DirichletProposal(np.array([2.0, 2.0, 2.0]), precision_growth=1.5)
    q.refit(samples, w, floor=0.0)
    np.testing.assert_allclose(q.concentration.sum(), 6.0 * 1.5, rtol=1e-12)
    np.testing.assert_allclose(q.mode(), w @ samples / (w @ samples).sum(), rtol=1e-12)
