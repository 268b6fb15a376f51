"""Ensemble IOC (Alg. 3-4, eq. 4.4, 4.5, 4.9-4.11) and its Gaussian algebra against independent truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.stats import multivariate_normal

from iocgym.agents import PassiveDynamics
from iocgym.agents.ensemble_ioc import MEIOC, EnsembleIOC, random_subspace_partition
from iocgym.core.gaussian import (
    gaussian_entropy, gaussian_log_density, logsumexp, passive_log_likelihood, passive_mle,
    passive_posterior, quadratic_passive_integral, weighted_mean_cov,
)

S0 = np.array([[0.3, 0.1], [0.1, 0.2]])
MU = np.array([0.5, -0.4])
LAM = np.array([[2.0, -0.5], [-0.5, 1.5]])


def test_eq_4_5_against_numerical_integration():
    f = np.array([[0.2, 0.1], [-0.7, 0.9]])
    g = np.linspace(-6, 6, 1201)
    h = g[1] - g[0]
    XX, YY = np.meshgrid(g, g, indexing="ij")
    P = np.stack([XX.ravel(), YY.ravel()], axis=1)
    for fi, closed in zip(f, quadratic_passive_integral(f, S0, MU, LAM)):
        dens = np.exp(gaussian_log_density(P, fi, S0))
        cost = 0.5 * np.einsum("ni,ij,nj->n", P - MU, LAM, P - MU)
        numeric = np.sum(dens * np.exp(-cost)) * h * h
        assert closed == pytest.approx(numeric, rel=1e-6)


def test_eq_4_4_posterior_against_monte_carlo():
    rng = np.random.default_rng(0)
    f = np.array([0.3, -0.2])
    samples = rng.multivariate_normal(f, S0, size=400_000)
    w = np.exp(-0.5 * np.einsum("ni,ij,nj->n", samples - MU, LAM, samples - MU))
    w /= w.sum()
    mc_mean = w @ samples
    mc_cov = (samples - mc_mean).T @ ((samples - mc_mean) * w[:, None])
    mean, cov = passive_posterior(f[None], S0, MU, LAM)
    np.testing.assert_allclose(mean[0], mc_mean, atol=5e-3)
    np.testing.assert_allclose(cov, mc_cov, atol=5e-3)


def test_weighted_maxent_fit_is_eq_A3():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(50, 3))
    w = rng.random(50)
    mean, cov = weighted_mean_cov(X, w)
    np.testing.assert_allclose(mean, np.average(X, axis=0, weights=w))
    np.testing.assert_allclose(cov, np.cov(X.T, aweights=w, bias=True))
    assert gaussian_entropy(np.eye(2) * 4.0) == pytest.approx(1.0 + np.log(2 * np.pi) + np.log(4.0))
    a = np.array([[1000.0, 1001.0], [-5.0, -7.0]])
    np.testing.assert_allclose(logsumexp(a, axis=1), np.log(np.exp(a - a.max(1, keepdims=True)).sum(1)) + a.max(1))


def test_closed_form_passive_mle_maximizes_the_likelihood():
    rng = np.random.default_rng(2)
    n = 400
    X = rng.normal(size=(n, 2))
    F = X @ np.array([[0.9, 0.2], [-0.1, 0.8]]).T
    # successors drawn from eq. 4.4 with the true (MU, LAM)
    means, Sigma = passive_posterior(F, S0, MU, LAM)
    Y = means + rng.multivariate_normal(np.zeros(2), Sigma, size=n)
    w = rng.random(n)
    mu_hat, lam_hat = passive_mle(Y, F, S0, weights=w, min_precision=1e-9)

    def nll(theta):
        L = np.array([[np.exp(theta[2]), 0.0], [theta[3], np.exp(theta[4])]])
        return -np.sum(w * passive_log_likelihood(Y, F, S0, theta[:2], L @ L.T))

    L0 = np.linalg.cholesky(np.eye(2))
    res = minimize(nll, np.array([0.0, 0.0, np.log(L0[0, 0]), 0.0, np.log(L0[1, 1])]), method="BFGS",
                   options={"gtol": 1e-8, "maxiter": 2000})
    L = np.array([[np.exp(res.x[2]), 0.0], [res.x[3], np.exp(res.x[4])]])
    np.testing.assert_allclose(lam_hat, L @ L.T, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(mu_hat, res.x[:2], rtol=1e-3, atol=1e-3)
    assert nll(res.x) <= -np.sum(w * passive_log_likelihood(Y, F, S0, mu_hat, lam_hat)) + 1e-6
    # and recovers the generating parameters (consistency)
    np.testing.assert_allclose(lam_hat, LAM, atol=0.6)


def _toy_transitions(rng, n=600):
    """Two groups of transitions converging to two different goals (two local cost-to-go)."""
    A = np.array([[0.95, 0.05], [0.0, 0.95]])
    X = rng.normal(size=(n, 2)) * 2.0
    goal = np.where(X[:, :1] > 0, np.array([[2.0, 1.0]]), np.array([[-2.0, -1.0]]))
    Y = X @ A.T + 0.3 * (goal - X @ A.T) + 0.05 * rng.normal(size=(n, 2))
    passive = PassiveDynamics(f=lambda Z: Z @ A.T, B=np.eye(2), noise_cov=0.05 * np.eye(2))
    return X, Y, passive


def test_ensemble_gradient_control_and_map_against_finite_differences():
    rng = np.random.default_rng(3)
    X, Y, passive = _toy_transitions(rng)
    agent = EnsembleIOC(n_estimators=4, min_samples_leaf=40, random_state=0).fit((X, Y), passive=passive)
    Z = rng.normal(size=(20, 2))
    g = agent.cost_to_go_gradient(Z)
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (agent.cost_to_go(Z + e) - agent.cost_to_go(Z - e)) / (2 * h)
        np.testing.assert_allclose(g[:, j], fd, rtol=1e-5, atol=1e-6)
    # eq. 4.10 with R^-1 = Sigma_0 (in input space) and B = I
    np.testing.assert_allclose(agent.control(Z), -g @ passive.noise_cov.T)
    # eq. 4.3 MAP over the reachable successors f + B u: a minimizer of 1/2 u^T S0^-1 u + J(f + B u)
    x = Z[:5]
    xmap = agent.next_state(x)
    S0_inv = np.linalg.inv(passive.noise_cov)
    for xi, xm in zip(x, xmap):
        fx = passive.f(xi[None])[0]
        obj = lambda u: 0.5 * u @ S0_inv @ u + agent.cost_to_go((fx + passive.B @ u)[None])[0]  # noqa: E731
        u_map = np.linalg.lstsq(passive.B, xm - fx, rcond=None)[0]
        best = minimize(obj, u_map, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12})
        assert obj(u_map) <= best.fun + 1e-6
    # ... and over all successors with the regularized state noise (map_space="state")
    agent.map_space = "state"
    S_inv = np.linalg.inv(agent.noise_cov_)
    for xi, xm in zip(x, agent.next_state(x)):
        fx = passive.f(xi[None])[0]
        obj = lambda z: 0.5 * (z - fx) @ S_inv @ (z - fx) + agent.cost_to_go(z[None])[0]  # noqa: E731
        best = minimize(obj, xm, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12})
        assert obj(xm) <= best.fun + 1e-6
    agent.map_space = "control"
    traj = agent.predict_trajectory(x, 7)
    assert traj.shape == (5, 8, 2)
    np.testing.assert_allclose(traj[:, 1], xmap)


def test_single_leaf_maxent_is_the_quadratic_of_eq_A3():
    rng = np.random.default_rng(4)
    X, Y, _ = _toy_transitions(rng, n=200)
    agent = MEIOC(n_estimators=3, max_depth=0, n_em_iter=0, reg_covar=0.0).fit((X, Y))
    mean, cov = weighted_mean_cov(Y)
    Z = rng.normal(size=(10, 2))
    expected = 0.5 * np.einsum("ni,ij,nj->n", Z - mean, np.linalg.inv(cov), Z - mean)
    np.testing.assert_allclose(agent.cost_to_go(Z), expected, rtol=1e-8)  # -log sum_m (1/M) e^{-J} = J
    np.testing.assert_allclose(agent.weights_.sum(), 1.0)


def test_partitioning_is_seeded_and_respects_min_size():
    rng = np.random.default_rng(5)
    X, Y, passive = _toy_transitions(rng)
    lab1 = random_subspace_partition(X, Y, 4, 30, np.random.default_rng(7))
    lab2 = random_subspace_partition(X, Y, 4, 30, np.random.default_rng(7))
    lab3 = random_subspace_partition(X, Y, 4, 30, np.random.default_rng(8))
    np.testing.assert_array_equal(lab1, lab2)
    assert not np.array_equal(lab1, lab3)
    assert np.bincount(lab1).min() >= 30
    a1 = EnsembleIOC(n_estimators=3, random_state=11).fit((X, Y), passive=passive)
    a2 = EnsembleIOC(n_estimators=3, random_state=11).fit((X, Y), passive=passive)
    np.testing.assert_array_equal(a1.leaf_labels_, a2.leaf_labels_)
    np.testing.assert_array_equal(a1.means_, a2.means_)


def test_entropy_split_finds_the_modes():
    """Eq. 4.8: one split among many candidates separates two well-separated clusters."""
    rng = np.random.default_rng(6)
    Y = np.concatenate([rng.normal(-3, 0.3, (100, 2)), rng.normal(3, 0.3, (100, 2))])
    X = np.concatenate([np.c_[rng.uniform(0, 1, 100), rng.uniform(-1, 0, 100)],
                        np.c_[rng.uniform(0, 1, 100), rng.uniform(0, 1, 100)]])
    labels = random_subspace_partition(X, Y, 50, 20, np.random.default_rng(0), max_depth=1)
    truth = np.r_[np.zeros(100), np.ones(100)]
    agree = np.mean(labels == truth)
    assert max(agree, 1 - agree) > 0.97


def test_meioc_ignores_passive_and_responsibilities_normalize():
    rng = np.random.default_rng(7)
    X, Y, passive = _toy_transitions(rng)
    a = MEIOC(n_estimators=2, random_state=0).fit((X, Y), passive=passive)
    b = MEIOC(n_estimators=2, random_state=0).fit((X, Y))
    np.testing.assert_allclose(a.cost_to_go(X[:5]), b.cost_to_go(X[:5]))
    assert a.passive_ is None
    with pytest.raises(ValueError, match="passive"):
        a.predict_trajectory(X[:2], 3)
    r = a.model_responsibilities(X[:7])
    np.testing.assert_allclose(r.sum(axis=1), 1.0)


def test_bad_input():
    rng = np.random.default_rng(8)
    X, Y, passive = _toy_transitions(rng, n=100)
    with pytest.raises(ValueError):
        EnsembleIOC(split="gini").fit((X, Y))
    with pytest.raises(ValueError):
        EnsembleIOC(n_estimators=0).fit((X, Y))
    with pytest.raises(ValueError):
        EnsembleIOC().fit((X, Y[:, :1]))
    Xn = X.copy()
    Xn[0, 0] = np.nan
    with pytest.raises(ValueError):
        EnsembleIOC().fit((Xn, Y))
    with pytest.raises(ValueError, match="not fitted"):
        EnsembleIOC().cost_to_go(X)
    agent = EnsembleIOC(n_estimators=1).fit((X, Y), passive=passive)
    with pytest.raises(ValueError):
        agent.cost_to_go(np.zeros((3, 3)))
    with pytest.raises(ValueError):
        MEIOC(min_samples_leaf=1).fit((X, Y))


def test_integer_parameters_and_passive_dynamics_are_validated():
    rng = np.random.default_rng(9)
    X, Y, passive = _toy_transitions(rng, n=100)
    for bad in (2.0, "3", True):
        with pytest.raises(ValueError, match="n_estimators must be a positive integer"):
            EnsembleIOC(n_estimators=bad).fit((X, Y), passive=passive)
    with pytest.raises(ValueError, match="n_candidates must be a positive integer or None"):
        EnsembleIOC(n_estimators=1, n_candidates=2.0).fit((X, Y), passive=passive)
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match="map_iter must be a non-negative integer"):
            EnsembleIOC(n_estimators=1, map_iter=bad).fit((X, Y), passive=passive)
    assert EnsembleIOC(n_estimators=np.int64(1)).fit((X, Y), passive=passive).n_leaves_.shape == (1,)
    A = np.array([[0.95, 0.05], [0.0, 0.95]])
    wrong_cov = PassiveDynamics(f=lambda Z: Z @ A.T, B=np.eye(2), noise_cov=np.eye(3))
    with pytest.raises(ValueError, match=r"passive.noise_cov must be a finite \(2, 2\) matrix"):
        EnsembleIOC(n_estimators=1).fit((X, Y), passive=wrong_cov)
    nan_f = PassiveDynamics(f=lambda Z: Z * np.nan, B=np.eye(2), noise_cov=0.05 * np.eye(2))
    with pytest.raises(ValueError, match="passive.f must be finite"):
        EnsembleIOC(n_estimators=1).fit((X, Y), passive=nan_f)
    rank_one = PassiveDynamics(f=lambda Z: Z @ A.T, B=np.array([[0.0], [0.3]]), noise_cov=np.eye(1))
    with pytest.raises(ValueError, match="noise_reg must be > 0"):
        EnsembleIOC(n_estimators=1, noise_reg=0.0).fit((X, Y), passive=rank_one)
    agent = EnsembleIOC(n_estimators=1, n_em_iter=0, noise_reg=0.0, map_space="state").fit((X, Y), passive=rank_one)
    with pytest.raises(ValueError, match="noise_reg must be > 0"):
        agent.next_state(X[:2])


def test_counts_of_the_wrong_type_and_a_wrong_periods_fail_before_the_fit():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 2))
    Y = X + 0.1 * rng.normal(size=X.shape)
    for bad in ({"min_samples_leaf": None}, {"max_depth": "3"}, {"n_em_iter": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            EnsembleIOC(n_estimators=2, **bad).fit((X, Y))
    with pytest.raises(ValueError, match="periods must name one period"):
        EnsembleIOC(n_estimators=2, min_samples_leaf=10, periods=(1.0,)).fit((X, Y))


def test_map_iteration_stops_at_its_tolerance_and_reaches_the_global_minimizer():
    # a case where 10 fixed-point iterations stop short of eq. 4.3's MAP on one query state
    rng = np.random.default_rng(10)
    X = rng.normal(size=(300, 2))
    A, B, S0u = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [1.0]]), np.array([[0.2]])
    Y = X @ A.T + rng.normal(size=(300, 1)) @ (B * np.sqrt(0.2)).T + 0.05 * rng.normal(size=(300, 2))
    passive = PassiveDynamics(f=lambda x: x @ A.T, B=B, noise_cov=S0u)
    agent = EnsembleIOC(n_estimators=3, min_samples_leaf=15, random_state=0).fit((X, Y), passive=passive)
    Z = rng.normal(size=(12, 2))
    capped = agent.next_state(Z)
    agent.set_params(map_iter=400, map_tol=1e-12)
    converged = agent.next_state(Z)
    assert np.abs(capped - converged).max() > 1e-3  # the cap of 10 (the default) is short here
    for z, xm in zip(Z, converged):  # the global minimizer over u, by brute-force starts
        fx = passive.f(z[None])[0]
        obj = lambda u: 0.5 * u @ np.linalg.inv(S0u) @ u + agent.cost_to_go((fx + B @ u)[None])[0]  # noqa: E731
        runs = [minimize(obj, np.array([u0]), method="Nelder-Mead", options={"xatol": 1e-11, "fatol": 1e-14})
                for u0 in np.linspace(-3, 3, 13)]
        u_best = min(runs, key=lambda r: r.fun).x
        np.testing.assert_allclose(xm, fx + B @ u_best, atol=1e-6)
    # the tolerance ends the loop: a loose one agrees with the converged MAP to about that tolerance
    agent.set_params(map_tol=1e-6)
    np.testing.assert_allclose(agent.next_state(Z), converged, atol=1e-4)
    agent.set_params(map_iter=10, map_tol=0.0)
    np.testing.assert_array_equal(agent.next_state(Z), capped)  # 0: exactly map_iter iterations, as before
    with pytest.raises(ValueError, match="map_tol"):
        EnsembleIOC(map_tol=-1.0).fit((X, Y), passive=passive)


def test_eq_4_11_responsibilities_brute_force():
    rng = np.random.default_rng(1)
    n, d, K = 30, 2, 3
    X = rng.normal(size=(n, d))
    F = 0.9 * X
    Y = F + 0.3 * rng.normal(size=(n, d))
    S0 = np.array([[0.09, 0.02], [0.02, 0.05]])
    mu = rng.normal(size=(K, d))
    lam = np.stack([np.diag([1.0, 4.0]), np.diag([20.0, 0.5]), 3.0 * np.eye(2)])
    w = np.array([0.5, 0.3, 0.2])
    got = EnsembleIOC()._responsibilities(X, Y, F, mu, lam, w, S0)
    S0i = np.linalg.inv(S0)
    logp = np.empty((K, n))
    for k in range(K):
        Sig = np.linalg.inv(S0i + lam[k])
        for i in range(n):
            m = Sig @ (S0i @ F[i] + lam[k] @ mu[k])
            logp[k, i] = np.log(w[k]) + multivariate_normal(m, Sig).logpdf(Y[i])
    r = np.exp(logp - logp.max(0))
    r /= r.sum(0)
    np.testing.assert_allclose(got, r, atol=1e-10)


def test_cost_to_go_gradient_before_fit_is_a_not_fitted_error():
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError):
        EnsembleIOC().cost_to_go_gradient(np.zeros((1, 2)))


# ---------------------------------------------------------------- Alg. 3-4 against brute force


def _eq_4_4_transitions(n=300, seed=12):
    """Transitions drawn from eq. 4.4 with a known quadratic cost-to-go (MU, LAM) and B = I."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    X = rng.normal(size=(n, 2))
    F = X @ A.T
    means, Sigma = passive_posterior(F, S0, MU, LAM)
    Y = means + rng.multivariate_normal(np.zeros(2), Sigma, size=n)
    return X, Y, PassiveDynamics(f=lambda Z: Z @ A.T, B=np.eye(2), noise_cov=S0)


def test_one_leaf_passive_reestimate_is_the_bfgs_maximum_likelihood_of_eq_4_4():
    """max_depth=0, one EM round: each tree's (mu, Lambda) is the eq. 4.4 ML fit (BFGS over mu, chol(Lambda))."""
    X, Y, passive = _eq_4_4_transitions()
    agent = EnsembleIOC(n_estimators=2, max_depth=0, n_em_iter=1, reestimate="passive", random_state=0)
    agent.fit((X, Y), passive=passive)
    S = agent.noise_cov_
    F = passive.f(X)

    def nll(theta):
        L = np.array([[np.exp(theta[2]), 0.0], [theta[3], np.exp(theta[4])]])
        return -np.sum(passive_log_likelihood(Y, F, S, theta[:2], L @ L.T))

    res = minimize(nll, np.zeros(5), method="BFGS", options={"gtol": 1e-9, "maxiter": 2000})
    L = np.array([[np.exp(res.x[2]), 0.0], [res.x[3], np.exp(res.x[4])]])
    assert np.all(agent.n_leaves_ == 1)
    for k in range(2):
        np.testing.assert_allclose(agent.means_[k], res.x[:2], atol=1e-4)
        np.testing.assert_allclose(agent.precisions_[k], L @ L.T, atol=1e-4)


def test_leaf_weights_are_card_d_over_n_m():
    """w_k^m = card(D_k^m) / (card(D) M) (Alg. 4), counted from the partitions."""
    rng = np.random.default_rng(13)
    X, Y, passive = _toy_transitions(rng, n=400)
    M = 3
    agent = EnsembleIOC(n_estimators=M, min_samples_leaf=30, random_state=1).fit((X, Y), passive=passive)
    assert np.any(agent.n_leaves_ > 1)
    expected = np.concatenate([np.bincount(lab) for lab in agent.leaf_labels_]) / (len(X) * M)
    np.testing.assert_allclose(agent.weights_, expected, rtol=1e-14)
    np.testing.assert_array_equal(agent.estimator_, np.repeat(np.arange(M), agent.n_leaves_))


def test_reestimate_for_a_fixed_partition_is_passive_mle_with_brute_force_responsibilities():
    """Alg. 4, one round: MaxEnt start per leaf (np.cov), eq. 4.11 responsibilities (scipy), weighted eq. 4.4 MLE."""
    rng = np.random.default_rng(14)
    X, Y, passive = _toy_transitions(rng, n=300)
    reg = 1e-3
    agent = EnsembleIOC(n_estimators=2, min_samples_leaf=40, n_em_iter=1, reg_covar=reg, random_state=2)
    agent.fit((X, Y), passive=passive)
    F = passive.f(X)
    S = agent.noise_cov_
    Si = np.linalg.inv(S)
    for m, lab in enumerate(agent.leaf_labels_):
        K = lab.max() + 1
        assert K > 1
        w = np.bincount(lab) / len(X)
        logp = np.empty((K, len(X)))
        for k in range(K):
            mu0 = Y[lab == k].mean(axis=0)
            lam0 = np.linalg.inv(np.cov(Y[lab == k].T, bias=True) + reg * np.eye(2))
            Sig = np.linalg.inv(Si + lam0)
            for i in range(len(X)):
                logp[k, i] = np.log(w[k]) + multivariate_normal(Sig @ (Si @ F[i] + lam0 @ mu0), Sig).logpdf(Y[i])
        resp = np.exp(logp - logp.max(0))
        resp /= resp.sum(0)
        mu, lam = passive_mle(Y, F, S, weights=resp, min_precision=agent.min_precision)
        mine = agent.estimator_ == m
        np.testing.assert_allclose(agent.means_[mine], mu, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(agent.precisions_[mine], 0.5 * (lam + np.swapaxes(lam, 1, 2)), rtol=1e-7, atol=1e-9)


def test_entropy_split_is_the_size_weighted_argmin_of_eq_4_8():
    """With 2000 candidates on one feature the split is the brute-force argmin over all cut points of
    n_+/n H(D_+) + n_-/n H(D_-) (scipy Gaussian entropies); the unweighted sum would cut at min_samples."""
    rng = np.random.default_rng(0)
    n, ms = 200, 20
    X = np.sort(rng.random(n))[:, None]
    Y = np.where(X < 0.3, 0.05, 1.0) * rng.normal(size=(n, 2))
    H = lambda Z: multivariate_normal(cov=np.cov(Z.T, bias=True) + 1e-3 * np.eye(2)).entropy()  # noqa: E731
    cuts = np.arange(ms, n - ms + 1)
    weighted = [s / n * H(Y[:s]) + (1 - s / n) * H(Y[s:]) for s in cuts]
    unweighted = [H(Y[:s]) + H(Y[s:]) for s in cuts]
    best = cuts[int(np.argmin(weighted))]
    assert cuts[int(np.argmin(unweighted))] != best  # the two criteria disagree on this data
    labels = random_subspace_partition(X, Y, 2000, ms, np.random.default_rng(3), max_depth=1)
    np.testing.assert_array_equal(np.flatnonzero(np.diff(labels)) + 1, [best])


def test_maxent_responsibilities_without_passive_dynamics_brute_force():
    """MEIOC eq. 4.11: r_k(y) proportional to w_k N(y; mu_k, Lambda_k^-1) (scipy)."""
    rng = np.random.default_rng(15)
    n, K = 25, 3
    X = rng.normal(size=(n, 2))
    Y = rng.normal(size=(n, 2))
    mu = rng.normal(size=(K, 2))
    lam = np.stack([np.array([[2.0, 0.6], [0.6, 1.0]]), np.diag([0.3, 5.0]), 4.0 * np.eye(2)])
    w = np.array([0.2, 0.5, 0.3])
    got = EnsembleIOC()._responsibilities(X, Y, None, mu, lam, w)
    p = np.stack([w[k] * multivariate_normal(mu[k], np.linalg.inv(lam[k])).pdf(Y) for k in range(K)])
    np.testing.assert_allclose(got, p / p.sum(0), rtol=1e-10, atol=1e-14)
