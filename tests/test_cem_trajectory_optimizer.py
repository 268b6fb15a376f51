"""Tests of CEMTrajectoryOptimizer (Alg. 2): decoding a task-space cost through kappa(y)."""

import numpy as np
import pytest

from iocgym.agents.cem_trajectory_optimizer import CEMTrajectoryOptimizer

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
