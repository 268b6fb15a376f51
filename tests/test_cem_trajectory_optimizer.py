"""Tests of CEMTrajectoryOptimizer (Alg. 2): decoding a task-space cost through kappa(y)."""

import numpy as np
import pytest

from iocgym.agents.cem_trajectory_optimizer import CEMTrajectoryOptimizer, rewhiten

L1, L2 = 1.0, 0.8
T = 40


def kappa(q):
    """Planar 2-link forward kinematics, batched over rows."""
    return np.stack([L1 * np.cos(q[:, 0]) + L2 * np.cos(q[:, 0] + q[:, 1]),
                     L1 * np.sin(q[:, 0]) + L2 * np.sin(q[:, 0] + q[:, 1])], axis=1)


def _target():
    t = np.linspace(0, 1, T)
    q = np.stack([0.3 + 0.8 * t - 0.3 * np.sin(2 * np.pi * t), 1.2 - 0.6 * t + 0.2 * t**2], axis=1)
    return q, kappa(q)


def test_decodes_reachable_task_trajectory_with_fixed_start():
    q_true, target = _target()
    cost = lambda X: np.sum((X - target) ** 2, axis=(1, 2))
    starts = []

    def check(it, proposal, samples, costs):
        starts.append(samples.shape[0])

    opt = CEMTrajectoryOptimizer(n_iter=150, eig_floor=0.1, random_state=0)
    opt.optimize(cost, start=q_true[0], end=q_true[-1], kappa=kappa, horizon=T, callback=check)
    assert len(starts) == 150
    np.testing.assert_allclose(opt.trajectory_[0], q_true[0], atol=1e-12)
    # every rollout of every iteration started at the fixed configuration (nullspace sampling)
    Z = opt.constraints_.nullspace.T @ opt.basis_.features(opt.phase_[:1]).T
    assert np.max(np.abs(Z)) < 1e-12
    rmse = np.sqrt(np.mean(np.sum((opt.task_trajectory_ - target) ** 2, axis=1)))
    assert rmse < 0.03  # from 0.37 for the straight-line initialization
    init = opt.history_["cost_at_mean"][0]
    assert opt.cost_ < 0.01 * init
    assert opt.history_["cost_samples"].shape == (150, 15)
    np.testing.assert_allclose(opt.task_trajectory_, kappa(opt.trajectory_))


def test_fixed_end_and_joint_cost_match_constrained_least_squares():
    start, end = np.array([0.0, 0.0, 1.0]), np.array([1.0, 2.0, -1.0])
    t = np.linspace(0, 1, 30)
    via = start + (end - start) * t[:, None] + np.sin(np.pi * t)[:, None] * np.array([0.5, -0.5, 0.0])
    cost = lambda Y: np.sum((Y - via) ** 2, axis=(1, 2))
    reg = 1e-2
    opt = CEMTrajectoryOptimizer(n_iter=200, fix_end=True, eig_floor=0.1, random_state=1)
    opt.optimize(cost, start=start, end=end, horizon=30, joint_cost=lambda Y: reg * np.sum(Y**2, axis=(1, 2)))
    np.testing.assert_allclose(opt.trajectory_[0], start, atol=1e-12)
    np.testing.assert_allclose(opt.trajectory_[-1], end, atol=1e-12)
    # independent optimum: W = W_p + U Z minimizing ||Phi W - via||^2 + reg ||Phi W||^2 (closed form)
    Phi = opt.basis_.features(t)
    U, Wp = opt.constraints_.nullspace, opt.constraints_.particular
    A = Phi @ U
    Z = np.linalg.solve((1 + reg) * A.T @ A, A.T @ (via - (1 + reg) * Phi @ Wp))
    best = Phi @ (Wp + U @ Z)
    assert np.sqrt(np.mean((opt.trajectory_ - best) ** 2)) < 0.02
    assert opt.cost_ < 1.02 * (cost(best[None])[0] + reg * np.sum(best**2)) + 1e-3


def test_deterministic_and_bad_input():
    cost = lambda X: np.sum(X**2, axis=(1, 2))
    a = CEMTrajectoryOptimizer(n_iter=10, random_state=3).optimize(cost, start=np.ones(2))
    b = CEMTrajectoryOptimizer(n_iter=10, random_state=3).optimize(cost, start=np.ones(2))
    np.testing.assert_array_equal(a.trajectory_, b.trajectory_)
    with pytest.raises(ValueError, match="kappa"):
        CEMTrajectoryOptimizer(n_iter=2).optimize(cost, start=np.ones(2), kappa=lambda Y: Y[:3])
    with pytest.raises(ValueError, match="init_var"):
        CEMTrajectoryOptimizer(init_var=[1.0, 2.0, 3.0]).optimize(cost, start=np.ones(2))
    with pytest.raises(ValueError, match="end"):
        CEMTrajectoryOptimizer(fix_end=True).optimize(cost, start=np.ones(2))
    with pytest.raises(ValueError, match="one value per"):
        CEMTrajectoryOptimizer(n_iter=2).optimize(lambda X: np.zeros(2), start=np.ones(2))
    with pytest.raises(ValueError, match="finite"):
        CEMTrajectoryOptimizer().optimize(cost, start=np.array([np.nan, 1.0]))
    with pytest.raises(ValueError, match="optimize first"):
        CEMTrajectoryOptimizer().rollout(np.zeros((10, 2)))


def test_diagonal_covariance_decodes_the_reachable_trajectory():
    # covariance_type="diag" (a bench option of allegro-decoding): the same decoding as the
    # full-covariance test, against the known joint trajectory whose image is the target
    q_true, target = _target()
    cost = lambda X: np.sum((X - target) ** 2, axis=(1, 2))
    opt = CEMTrajectoryOptimizer(n_iter=150, eig_floor=0.1, covariance_type="diag", random_state=0)
    opt.optimize(cost, start=q_true[0], end=q_true[-1], kappa=kappa, horizon=T)
    np.testing.assert_allclose(opt.trajectory_[0], q_true[0], atol=1e-12)
    cov = opt.result_.proposal.cov
    np.testing.assert_array_equal(cov, np.diag(np.diag(cov)))
    rmse = np.sqrt(np.mean(np.sum((opt.task_trajectory_ - target) ** 2, axis=1)))
    assert rmse < 0.05  # from 0.37 for the straight-line initialization


# --- the opt-in preconditioned (whitened) variant of Alg. 2 -------------------------------------

W_ILL = np.array([1e4, 1.0])  # per-DOF weights: a 1e4-conditioned quadratic


def _ill_quadratic():
    t = np.linspace(0, 1, 30)
    target = np.stack([0.5 * np.sin(np.pi * t) + 0.2 * t, -0.4 * t + 0.3 * t**2], axis=1)
    cost = lambda Y: np.einsum("d,ntd->n", W_ILL, (Y - target) ** 2)
    residuals = lambda X, Y: (np.sqrt(W_ILL) * (Y - target)).reshape(Y.shape[0], -1)
    return t, target, cost, residuals


def _closed_form_minimum(opt, t, target):
    """Independent optimum of sum_d w_d ||Phi (Wp + U Z)_d - target_d||^2 (per DOF least squares)."""
    Phi = opt.basis_.features(t)
    U, Wp = opt.constraints_.nullspace, opt.constraints_.particular
    A = Phi @ U
    Z = np.linalg.lstsq(A, target - Phi @ Wp, rcond=None)[0]
    best = Phi @ (Wp + U @ Z)
    return float(np.einsum("d,td->", W_ILL, (best - target) ** 2)), A


def test_preconditioned_cem_reaches_the_closed_form_minimum_faster_than_plain():
    t, target, cost, residuals = _ill_quadratic()
    start = target[0]
    common = dict(n_iter=120, n_samples=15, init_var=0.05, eta=30.0, eig_floor=0.1, eig_floor_decay=0.9)
    # Single runs are chaotic under round-off (near-argmax weights): the gap ratio of one seed moved
    # from 0.03 to 0.16 between OpenBLAS kernels, and one seed in eight ends no better than plain.
    # Pooled over four seeds the gap was 0.07-0.12 of plain's on both kernels measured.
    gaps_plain, gaps_pre = [], []
    for seed in range(4):
        plain = CEMTrajectoryOptimizer(**common, random_state=seed).optimize(cost, start=start, horizon=30)
        pre = CEMTrajectoryOptimizer(**common, preconditioner="gauss-newton", preconditioner_damping=1e-3,
                                     random_state=seed).optimize(cost, start=start, horizon=30, residuals=residuals)
        j_star, A = _closed_form_minimum(pre, t, target)
        j_init = pre.history_["cost_at_mean"][0]
        assert pre.cost_ <= j_star + 1e-4 * (j_init - j_star)  # from 58763 to within ~6 of J* = 0.28 (0.03-2.3 seen)
        gaps_plain.append(plain.cost_ - j_star)
        gaps_pre.append(pre.cost_ - j_star)
    # same samples and iterations (the metric adds p + 2 = 20 rollouts, ~1 iteration of 16)
    assert sum(gaps_pre) < 0.3 * sum(gaps_plain)
    # the Gauss-Newton metric of linear residuals is exact: 2 A^T W A per DOF (+ damping / init_var)
    k, n = A.shape[1], 2
    G = np.zeros((k * n, k * n))
    for d in range(n):
        G[d::n, d::n] = 2 * W_ILL[d] * A.T @ A
    np.testing.assert_allclose(pre.metric_, G + 1e-3 * np.eye(k * n) / 0.05, rtol=1e-4, atol=1e-3)
    # the Jacobian (p + 1 rollouts) and the start's cost (1 rollout)
    assert pre.n_preconditioner_evals_ == k * n + 2 and plain.n_preconditioner_evals_ == 0


def test_whitening_maps_the_sampling_covariance_back_exactly():
    t, target, cost, residuals = _ill_quadratic()
    opt = CEMTrajectoryOptimizer(n_iter=5, eig_floor=0.1, preconditioner="gauss-newton", random_state=1)
    opt.optimize(cost, start=target[0], horizon=30, residuals=residuals)
    L = np.linalg.cholesky(opt.metric_)
    Linv = np.linalg.inv(L)
    np.testing.assert_allclose(opt.whitening_, Linv.T, rtol=1e-10, atol=1e-12)
    # samples drawn in the whitened coordinates, mapped to theta = c + L^-T u
    prop = opt.result_.proposal
    u = prop.sample(200_000, np.random.default_rng(0))
    theta = opt.whitening_centre_ + u @ opt.whitening_.T
    expected = Linv.T @ prop.cov @ Linv
    emp = np.cov(theta, rowvar=False)
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    assert np.max(np.abs(emp - expected) / scale) < 0.03
    np.testing.assert_allclose(opt.sampling_covariance_, expected, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(theta.mean(axis=0), opt.whitening_centre_ + opt.whitening_ @ prop.mean,
                               atol=0.02 * np.sqrt(np.diag(expected)).max())


def test_refresh_carries_the_proposal_over_exactly():
    rng = np.random.default_rng(0)
    p = 4
    B = rng.standard_normal((p, p))
    cov_u = B @ B.T + 0.1 * np.eye(p)
    mean_u, centre, new_centre = rng.standard_normal((3, p))
    W = np.linalg.inv(np.linalg.cholesky(np.diag([1e4, 1.0, 10.0, 0.1]))).T
    C = rng.standard_normal((p, p))
    L_new = np.linalg.cholesky(C @ C.T + np.eye(p))
    m2, c2 = rewhiten(mean_u, cov_u, centre, W, new_centre, L_new)
    # draw in the old coordinates, map to theta, then into the new ones: the moments agree
    u = rng.multivariate_normal(mean_u, cov_u, size=200_000)
    theta = centre + u @ W.T
    u_new = (theta - new_centre) @ L_new
    np.testing.assert_allclose(u_new.mean(axis=0), m2, atol=0.02 * np.sqrt(np.diag(c2)).max())
    emp = np.cov(u_new, rowvar=False)
    assert np.max(np.abs(emp - c2) / np.sqrt(np.outer(np.diag(c2), np.diag(c2)))) < 0.02
    # and the new coordinates map back to the same theta distribution
    back = new_centre + np.linalg.solve(L_new.T, np.eye(p))
    np.testing.assert_allclose(new_centre + np.linalg.solve(L_new.T, m2), centre + W @ mean_u, atol=1e-10)
    np.testing.assert_allclose((back - new_centre) @ c2 @ (back - new_centre).T, W @ cov_u @ W.T, rtol=1e-8, atol=1e-12)
    # in the optimizer: a refresh schedule spends one Jacobian per refresh
    t, target, cost, residuals = _ill_quadratic()
    kw = dict(n_iter=6, eig_floor=0.1, preconditioner="gauss-newton", random_state=2)
    a = CEMTrajectoryOptimizer(**kw).optimize(cost, start=target[0], horizon=30, residuals=residuals)
    b = CEMTrajectoryOptimizer(**kw, preconditioner_refresh=2).optimize(cost, start=target[0], horizon=30,
                                                                        residuals=residuals)
    c = CEMTrajectoryOptimizer(**kw, preconditioner_refresh=[3]).optimize(cost, start=target[0], horizon=30,
                                                                          residuals=residuals)
    jac = a.n_preconditioner_evals_ - 1  # p + 1 rollouts per Jacobian, plus the start's cost once
    assert b.n_preconditioner_evals_ == 1 + 3 * jac and c.n_preconditioner_evals_ == 1 + 2 * jac
    assert a.preconditioner_refreshes_ == [] and b.preconditioner_refreshes_ == [2, 4] and c.preconditioner_refreshes_ == [3]
    assert np.isfinite(b.cost_) and b.cost_ < b.history_["cost_at_mean"][0]


def _linear_residual_map(opt, t, target):
    """r(theta) = B theta + b of the _ill_quadratic residuals over the stacked nullspace coordinates."""
    Phi = opt.basis_.features(t)
    U, Wp = opt.constraints_.nullspace, opt.constraints_.particular
    k, n = U.shape[1], target.shape[1]

    def r(theta):
        return (np.sqrt(W_ILL) * (Phi @ (Wp + U @ theta.reshape(k, n)) - target)).reshape(-1)

    b = r(np.zeros(k * n))
    B = np.stack([r(e) - b for e in np.eye(k * n)], axis=1)
    return B, b


@pytest.mark.parametrize("rank", [5, 9])
def test_subspace_search_stays_in_and_minimizes_over_the_top_eigendirections(rank):
    t, target, cost, residuals = _ill_quadratic()
    damping, init_var = 1e-3, 0.05
    opt = CEMTrajectoryOptimizer(n_iter=150, n_samples=15, init_var=init_var, eta=30.0, eig_floor=0.1,
                                 eig_floor_decay=0.93, preconditioner="gauss-newton", preconditioner_damping=damping,
                                 preconditioner_rank=rank, random_state=0)
    opt.optimize(cost, start=target[0], horizon=30, residuals=residuals)
    B, b = _linear_residual_map(opt, t, target)
    # the top-d eigendirections of M = 2 B^T B + damping / init_var, computed here independently
    lam, V = np.linalg.eigh(2 * B.T @ B + damping / init_var * np.eye(B.shape[1]))
    Vd = V[:, ::-1][:, :rank]
    theta0 = opt.whitening_centre_
    theta = opt.constraints_.coordinates(opt.coef_).reshape(-1)
    step = theta - theta0
    assert opt.preconditioner_rank_ == rank and opt.result_.proposal.dim == rank
    assert np.linalg.norm(step - Vd @ (Vd.T @ step)) < 1e-8 * np.linalg.norm(step)  # nothing outside the span
    # closed-form minimum over theta0 + span(V_d): linear least squares in d unknowns
    u_star = np.linalg.lstsq(B @ Vd, -(B @ theta0 + b), rcond=None)[0]
    j_sub = float(np.sum((B @ (theta0 + Vd @ u_star) + b) ** 2))
    j_full = float(np.sum((B @ np.linalg.lstsq(B, -b, rcond=None)[0] + b) ** 2))
    j_init = opt.history_["cost_at_mean"][0]
    assert j_sub - 1e-9 * j_init <= opt.cost_ <= j_sub + 1e-4 * (j_init - j_sub)
    assert j_sub > j_full  # the subspace minimum is above the full one: the rest was left alone


def test_subspace_rank_from_a_relative_eigenvalue_tolerance():
    rng = np.random.default_rng(3)
    p = 18
    Q = np.linalg.qr(rng.standard_normal((p, p)))[0]
    spectrum = np.array([1e6, 3e5, 8e4, 2e4, 5e3, 1e3] + [1.0] * (p - 6))
    G = (Q * spectrum) @ Q.T
    t, target, cost, _ = _ill_quadratic()
    for tol, expected in [(1e-4, 6), (2e-3, 5), (0.05, 3), (1e-7, p)]:  # count of eigenvalues > tol * 1e6
        opt = CEMTrajectoryOptimizer(n_iter=3, eig_floor=0.1, preconditioner=G, preconditioner_rank=tol,
                                     random_state=0).optimize(cost, start=target[0], horizon=30)
        assert opt.preconditioner_rank_ == expected and opt.whitening_.shape == (p, expected)
        if expected < p:  # the searched directions are G's top eigenvectors (damping adds a multiple of I here)
            top = Q[:, :expected]
            unit = opt.whitening_ / np.linalg.norm(opt.whitening_, axis=0)
            np.testing.assert_allclose(np.abs(top.T @ unit), np.eye(expected), atol=1e-6)
    plain = CEMTrajectoryOptimizer(n_iter=2).optimize(cost, start=target[0], horizon=30)
    assert plain.preconditioner_rank_ == p


def test_preconditioner_bad_options():
    t, target, cost, residuals = _ill_quadratic()
    s = target[0]
    with pytest.raises(ValueError, match="unknown preconditioner"):
        CEMTrajectoryOptimizer(preconditioner="newton").optimize(cost, start=s, horizon=30, residuals=residuals)
    with pytest.raises(ValueError, match="needs residuals"):
        CEMTrajectoryOptimizer(preconditioner="gauss-newton").optimize(cost, start=s, horizon=30)
    for kw, msg in [({"preconditioner_damping": 0.0}, "damping"), ({"preconditioner_refresh": 0}, "refresh"), ({"preconditioner_refresh": [2.5]}, "refresh"),
                    ({"preconditioner_damping_shrink": 1.5}, "shrink"), ({"preconditioner_step": -1.0}, "step"), ({"preconditioner_scale": 0.0}, "scale")]:
        with pytest.raises(ValueError, match=msg):
            CEMTrajectoryOptimizer(preconditioner="gauss-newton", **kw).optimize(cost, start=s, horizon=30,
                                                                                  residuals=residuals)
    with pytest.raises(ValueError, match=r"\(18, 18\)"):
        CEMTrajectoryOptimizer(n_iter=2, preconditioner=np.eye(3)).optimize(cost, start=s, horizon=30)
    with pytest.raises(ValueError, match="fixed"):
        CEMTrajectoryOptimizer(preconditioner=np.eye(18), preconditioner_refresh=5).optimize(cost, start=s, horizon=30)
    for rank in (0, -2, 1.0, 1.5, True, "24"):
        with pytest.raises(ValueError, match="preconditioner_rank"):
            CEMTrajectoryOptimizer(preconditioner="gauss-newton", preconditioner_rank=rank).optimize(
                cost, start=s, horizon=30, residuals=residuals)
    with pytest.raises(ValueError, match="at most the 18"):
        CEMTrajectoryOptimizer(preconditioner="gauss-newton", preconditioner_rank=19).optimize(
            cost, start=s, horizon=30, residuals=residuals)
    with pytest.raises(ValueError, match="needs a preconditioner"):
        CEMTrajectoryOptimizer(preconditioner_rank=4).optimize(cost, start=s, horizon=30)
    with pytest.raises(ValueError, match="residuals must return"):
        CEMTrajectoryOptimizer(n_iter=2, preconditioner="gauss-newton").optimize(
            cost, start=s, horizon=30, residuals=lambda X, Y: np.zeros(3))


def test_exported_from_the_agents_package_lazily():
    import subprocess
    import sys

    import iocgym.agents

    assert iocgym.agents.CEMTrajectoryOptimizer is CEMTrajectoryOptimizer
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        iocgym.agents.Nope  # noqa: B018
    # importing the package does not import the optimizer module
    code = "import sys, iocgym.agents; print('iocgym.agents.cem_trajectory_optimizer' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"


# --- the initial proposals, the floor and ceiling scales, and the refresh, against independent truth ----


def _start_coordinates(opt, start):
    """Nullspace coordinates z0 of the constant trajectory y_t = start: Phi (Wp + U z0) = start (lstsq)."""
    Phi = opt.basis_.features(opt.phase_)
    U, Wp = opt.constraints_.nullspace, opt.constraints_.particular
    z0 = np.linalg.lstsq(Phi @ U, np.broadcast_to(start, (len(Phi), start.size)) - Phi @ Wp, rcond=None)[0]
    np.testing.assert_allclose(Phi @ (Wp + U @ z0), np.broadcast_to(start, (len(Phi), start.size)), atol=1e-9)
    return z0.reshape(-1)  # row-major (k, n_dof)


def test_first_proposal_is_the_per_dof_prior_and_the_floor_is_relative_to_it():
    """Iteration 0 samples the nullspace coordinates from N(z0, diag(init_var per DOF)) stacked row-major
    (k, n_dof); with fewer samples than coordinates the refitted covariance is rank-deficient and its
    other eigenvalues sit exactly on the floor eig_floor * mean(init_var)."""
    start = np.array([0.3, -0.2])
    var = np.array([0.5, 0.02])
    cost = lambda Y: np.zeros(len(Y))
    opt = CEMTrajectoryOptimizer(n_iter=1, n_samples=4000, init_var=var, record_samples=True, random_state=0)
    opt.optimize(cost, start=start, horizon=25)
    z0 = _start_coordinates(opt, start)
    S = opt.result_.history["samples"][0]
    k = len(z0) // 2
    np.testing.assert_allclose(S.mean(axis=0), z0, atol=5 * np.sqrt(np.tile(var, k) / 4000).max())
    np.testing.assert_allclose(S.var(axis=0), np.tile(var, k), rtol=0.12)
    Y, _ = opt.rollout(opt.constraints_.coefficients(S[:50].reshape(50, k, 2)))
    np.testing.assert_allclose(Y[:, 0], np.broadcast_to(start, (50, 2)), atol=1e-12)  # every rollout starts at start
    few = CEMTrajectoryOptimizer(n_iter=1, n_samples=3, init_var=var, eig_floor=1e-2, eig_floor_decay=None,
                                 random_state=0).optimize(lambda Y: np.sum(Y**2, axis=(1, 2)), start=start, horizon=25)
    ev = np.linalg.eigvalsh(few.sampling_covariance_)
    np.testing.assert_allclose(ev[: len(ev) - 3], 1e-2 * var.mean(), rtol=1e-9)


def test_preconditioned_first_proposal_is_isotropic_at_the_starts_cost_scale():
    """Whitened: u ~ N(0, s0 I), s0 = preconditioner_scale * 2 J(theta_0) / d with J(theta_0) the cost of the
    constant start trajectory (computed here directly) and d the searched dimensions."""
    t, target, cost, _ = _ill_quadratic()
    G = np.diag(np.linspace(1.0, 50.0, 18))
    opt = CEMTrajectoryOptimizer(n_iter=1, n_samples=3000, record_samples=True, preconditioner=G,
                                 preconditioner_scale=0.5, random_state=0)
    opt.optimize(cost, start=target[0], horizon=30)
    j0 = float(np.einsum("d,td->", W_ILL, (target[0] - target) ** 2))
    s0 = 0.5 * 2 * j0 / 18
    U = opt.result_.history["samples"][0]
    assert U.shape == (3000, 18)
    np.testing.assert_allclose(U.var(axis=0).mean(), s0, rtol=0.03)
    np.testing.assert_allclose(np.abs(U.mean(axis=0)).max(), 0.0, atol=5 * np.sqrt(s0 / 3000))


def test_refresh_recentres_at_the_proposal_mean_with_the_shrunk_damping():
    """A refresh after iteration 3 re-estimates the metric at theta_c + W u_mean (u_mean the proposal mean
    then, W = L^-T of the first metric G + damping / init_var, both computed here from the linear residual
    map), with the damping shrunk but not below preconditioner_damping_min, and carries the proposal over:
    its mean sits at the new centre (u = 0)."""
    t, target, cost, residuals = _ill_quadratic()
    means = {}

    def grab(it, prop, samples, costs):
        means[it] = prop.mean.copy()

    opt = CEMTrajectoryOptimizer(n_iter=5, eig_floor=0.1, init_var=0.05, preconditioner="gauss-newton",
                                 preconditioner_damping=1e-2, preconditioner_damping_shrink=0.1,
                                 preconditioner_damping_min=5e-3, preconditioner_refresh=[3], random_state=4)
    opt.optimize(cost, start=target[0], horizon=30, residuals=residuals, callback=grab)
    assert opt.preconditioner_refreshes_ == [3]
    B, _ = _linear_residual_map(opt, t, target)
    G = 2 * B.T @ B
    W0 = np.linalg.inv(np.linalg.cholesky(G + 1e-2 / 0.05 * np.eye(len(G)))).T
    theta0 = _start_coordinates(opt, target[0])
    np.testing.assert_allclose(opt.metric_, G + 5e-3 / 0.05 * np.eye(len(G)), rtol=1e-4, atol=1e-3)
    centre = theta0 + W0 @ means[2]
    np.testing.assert_allclose(opt.whitening_centre_, centre, atol=1e-6 * max(1.0, np.abs(centre).max()))
    assert np.linalg.norm(means[2]) > 1e-3  # the centre moved
    np.testing.assert_allclose(opt.result_.history["mean"][3], 0.0, atol=1e-8)


def test_eig_ceiling_is_relative_to_init_var():
    """With equal costs the refit is the sample covariance, whose largest eigenvalues (40 samples in 18
    dimensions) exceed the prior's; eig_ceiling = 1 caps them at 1 x init_var."""
    opt = CEMTrajectoryOptimizer(n_iter=3, n_samples=40, init_var=1e-3, eig_floor=1e-3, eig_ceiling=1.0,
                                 random_state=0).optimize(lambda Y: np.zeros(len(Y)), start=np.zeros(2), horizon=25)
    ev = np.linalg.eigvalsh(opt.sampling_covariance_)
    assert ev.max() <= 1e-3 * (1 + 1e-9) and ev.max() > 0.99e-3
