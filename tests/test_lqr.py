"""Tests of finite-horizon LQR, iLQR and the impedance gains of eq. 3.5-3.6."""

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from iocgym.core.lqr import (
    ilqr,
    impedance_gains,
    impedance_stability,
    lqr,
    lqr_control_from_cost_to_go,
    point_mass_dynamics,
)


def test_long_horizon_riccati_equals_discrete_are():
    A, B = point_mass_dynamics(0.05, 2)
    Q = np.diag([10.0, 5.0, 1.0, 0.5])
    R = np.diag([0.1, 0.2])
    sol = lqr(A, B, Q, R, horizon=2000)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    np.testing.assert_allclose(sol.P[0], P, rtol=1e-8)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(sol.K[0], K, rtol=1e-8)


def test_tracking_lqr_equals_brute_force_qp():
    """Time-varying tracking with an affine term against the stacked least-squares QP."""
    rng = np.random.default_rng(0)
    n, m, T = 3, 2, 12
    A = np.eye(n) + 0.1 * rng.normal(size=(T, n, n))
    B = rng.normal(size=(n, m))
    c = 0.05 * rng.normal(size=(T, n))
    Q = np.stack([np.diag(rng.uniform(0.5, 2.0, n)) for _ in range(T)])
    QT = 5 * np.eye(n)
    R = 0.3 * np.eye(m)
    ref = rng.normal(size=(T + 1, n))
    x0 = rng.normal(size=n)
    sol = lqr(A, B, Q, R, horizon=T, QT=QT, reference=ref, c=c)
    X, U = sol.rollout(x0)

    def cost(u_flat, start=x0):
        u = u_flat.reshape(T, m)
        x, J = start, 0.0
        for t in range(T):
            J += 0.5 * (x - ref[t]) @ Q[t] @ (x - ref[t]) + 0.5 * u[t] @ R @ u[t]
            x = A[t] @ x + B @ u[t] + c[t]
        return J + 0.5 * (x - ref[T]) @ QT @ (x - ref[T])

    best = scipy.optimize.minimize(cost, np.zeros(T * m), method="BFGS", options={"gtol": 1e-10})
    np.testing.assert_allclose(U.reshape(-1), best.x, atol=1e-5)
    # the value function V_0(x0) = 1/2 x^T P x - p^T x + const is consistent with the optimum's cost
    x1 = x0 + rng.normal(size=n)
    _, U1 = sol.rollout(x1)
    v = lambda x: 0.5 * x @ sol.P[0] @ x - sol.p[0] @ x
    np.testing.assert_allclose(cost(U1.reshape(-1), x1) - cost(U.reshape(-1)), v(x1) - v(x0), rtol=1e-9)


def _one_step_lqr(x_hat, mu_hat, L_hat, dt, R):
    """Independent: argmin_u 1/2 u^T R u + 1/2 (A x + B u - A mu)^T L (A x + B u - A mu) by BFGS."""
    A, B = point_mass_dynamics(dt, 2)
    f = lambda u: 0.5 * u @ R @ u + 0.5 * (A @ (x_hat - mu_hat) + B @ u) @ L_hat @ (A @ (x_hat - mu_hat) + B @ u)
    return scipy.optimize.minimize(f, np.zeros(2), method="BFGS", options={"gtol": 1e-12}).x


def test_eq_3_5_gains_reproduce_lqr_control_of_eq_3_4():
    rng = np.random.default_rng(1)
    T, dt = 6, 0.1
    M = rng.normal(size=(T, 2, 2))
    Lam = M @ np.swapaxes(M, 1, 2) * 50 + np.eye(2)
    Md = rng.normal(size=(T, 2, 2))
    Lam_dot = Md @ np.swapaxes(Md, 1, 2) + 0.1 * np.eye(2)
    R = np.array([[0.02, 0.005], [0.005, 0.03]])
    K, D = impedance_gains(Lam, dt, R=R, velocity_precisions=Lam_dot)
    for t in range(T):
        x, mu = rng.normal(size=4), rng.normal(size=4)
        L_hat = scipy.linalg.block_diag(Lam[t], Lam_dot[t])
        u_gain = -K[t] @ (x[:2] - mu[:2]) - D[t] @ (x[2:] - mu[2:])
        np.testing.assert_allclose(u_gain, lqr_control_from_cost_to_go(x, mu, L_hat, dt, R), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(u_gain, _one_step_lqr(x, mu, L_hat, dt, R), rtol=1e-5, atol=1e-7)
    # eq. 3.6: 1/2 dt^2 [(R + dt^2 Lambda_dot) Lambda^-1 + dt^4 / 4]^-1 = 1/2 dt^2 Lambda S^-1, the
    # transpose of eq. 3.5's S^-1 Lambda (equal when R, Lambda_dot commute with Lambda).
    K36 = 0.5 * dt**2 * np.linalg.inv((R + dt**2 * Lam_dot) @ np.linalg.inv(Lam) + 0.25 * dt**4 * np.eye(2))
    np.testing.assert_allclose(np.swapaxes(K, 1, 2), K36, rtol=1e-9)
    Ks, _ = impedance_gains(Lam, dt, R=0.02, velocity_precisions=0.3)
    np.testing.assert_allclose(Ks, np.swapaxes(Ks, 1, 2), atol=1e-12)  # scalar R, Lambda_dot: symmetric


def test_impedance_gains_are_stable_for_psd_weights():
    rng = np.random.default_rng(2)
    dt = 0.05
    M = rng.normal(size=(50, 2, 2))
    Lam = M @ np.swapaxes(M, 1, 2) * rng.uniform(1, 1e6, size=(50, 1, 1)) + 1e-3 * np.eye(2)
    K, D = impedance_gains(Lam, dt, R=1.0, velocity_precisions=0.5)
    st = impedance_stability(K, D, dt)
    assert np.all(st["spectral_radius"] < 1) and np.all(st["max_real_part"] < 0)
    assert np.all(st["min_stiffness_eig"] > 0) and np.all(st["min_damping_eig"] > 0)
    bad = impedance_stability(-K, D, dt)
    assert np.all(bad["max_real_part"] > 0)


def test_ilqr_matches_lqr_on_linear_quadratic_problem():
    A, B = point_mass_dynamics(0.1, 1)
    T = 30
    target = np.array([1.0, 0.0])
    q, r = 2.0, 0.1
    dyn = lambda X, U: X @ A.T + U @ B.T
    res_fn = lambda X, U: np.concatenate([np.sqrt(q) * (X - target), np.sqrt(r) * U], axis=1)
    term = lambda X: np.sqrt(10.0) * (X - target)
    x0 = np.zeros(2)
    out = ilqr(dyn, res_fn, x0, np.zeros((T, 1)), terminal_residual=term, tol=1e-12)
    sol = lqr(A, B, q * np.eye(2), r * np.eye(1), horizon=T, QT=10.0 * np.eye(2), reference=target)
    X, U = sol.rollout(x0)
    np.testing.assert_allclose(out.U, U, atol=1e-5)
    np.testing.assert_allclose(out.X, X, atol=1e-5)


def test_ilqr_nonlinear_pendulum_beats_or_matches_bfgs():
    dt, T = 0.05, 15

    def dyn(X, U):
        th, w = X[:, 0], X[:, 1]
        return np.stack([th + dt * w, w + dt * (-9.81 * np.sin(th) - 0.1 * w + U[:, 0])], axis=1)

    res_fn = lambda X, U: np.concatenate([0.3 * (X - np.array([1.0, 0.0])), 0.1 * U], axis=1)
    term = lambda X: 3.0 * (X - np.array([1.0, 0.0]))
    x0 = np.zeros(2)
    out = ilqr(dyn, res_fn, x0, np.zeros((T, 1)), terminal_residual=term, tol=1e-10)
    assert out.converged and np.all(np.diff(out.cost_history) <= 1e-12)

    def total(u):
        X = [x0]
        for t in range(T):
            X.append(dyn(X[-1][None], u[t:t + 1, None])[0])
        X = np.array(X)
        return 0.5 * np.sum(res_fn(X[:-1], u[:, None]) ** 2) + 0.5 * np.sum(term(X[-1:]) ** 2)

    ref = scipy.optimize.minimize(total, np.zeros(T), method="BFGS", options={"gtol": 1e-9})
    assert out.cost <= ref.fun + 1e-6
    np.testing.assert_allclose(out.cost, total(out.U[:, 0]), rtol=1e-10)


def test_bad_input():
    A, B = point_mass_dynamics(0.1, 1)
    with pytest.raises(ValueError, match="positive definite"):
        lqr(A, B, np.eye(2), np.zeros((1, 1)), horizon=5)
    with pytest.raises(ValueError, match="shape"):
        lqr(A, B, np.eye(3), np.eye(1), horizon=5)
    with pytest.raises(ValueError, match="NaN"):
        lqr(A, B, np.full((2, 2), np.nan), np.eye(1), horizon=5)
    with pytest.raises(ValueError, match="dt"):
        point_mass_dynamics(0.0)
    with pytest.raises(ValueError, match="symmetric"):
        impedance_gains(np.array([[[1.0, 2.0], [0.0, 1.0]]]), 0.1)
    with pytest.raises(ValueError, match="semi-definite"):
        impedance_gains(-np.eye(2)[None], 0.1)
    with pytest.raises(ValueError, match="shape"):
        impedance_gains(np.eye(2), 0.1)


@pytest.mark.parametrize("horizon", [2.7, None, "5", np.nan, True])
def test_lqr_horizon_must_be_an_integer(horizon):
    A, B = point_mass_dynamics(0.1, 1)
    with pytest.raises(ValueError, match="horizon must be an integer"):
        lqr(A, B, np.eye(2), np.eye(1), horizon)


def test_lqr_accepts_whole_number_horizons():
    A, B = point_mass_dynamics(0.1, 1)
    ref = lqr(A, B, np.eye(2), np.eye(1), 5)
    for horizon in (5.0, np.int64(5), np.float64(5.0)):
        np.testing.assert_array_equal(lqr(A, B, np.eye(2), np.eye(1), horizon).K, ref.K)
    with pytest.raises(ValueError, match=">= 1"):
        lqr(A, B, np.eye(2), np.eye(1), 0)


def test_lqr_refuses_a_non_symmetric_or_indefinite_state_weight():
    """The asymmetric part of Q changed the linear term but not the Riccati matrix: a wrong controller."""
    from iocgym.core.lqr import lqr

    A, B, R = np.eye(2), np.eye(2)[:, :1], np.eye(1)
    with pytest.raises(ValueError, match="Q must be symmetric"):
        lqr(A, B, np.array([[1.0, 2.0], [0.0, 1.0]]), R, 5, reference=np.ones(2))
    with pytest.raises(ValueError, match="Q must be positive semi-definite"):
        lqr(A, B, -np.eye(2), R, 5)
    with pytest.raises(ValueError, match="QT must be symmetric"):
        lqr(A, B, np.eye(2), R, 5, QT=np.array([[1.0, 1.0], [0.0, 1.0]]))
    # round-off asymmetry (an inverse, say) is accepted and symmetrized
    Q = np.linalg.inv(np.array([[2.0, 0.3], [0.3, 1.0]]))
    assert np.isfinite(lqr(A, B, Q, R, 5).K).all()


def test_impedance_gains_refuse_an_indefinite_velocity_weight():
    from iocgym.core.lqr import impedance_gains

    with pytest.raises(ValueError, match="velocity_precisions must be positive semi-definite"):
        impedance_gains(np.tile(np.eye(2), (3, 1, 1)), 0.01, velocity_precisions=-100.0)


@pytest.mark.parametrize("args, match", [
    ((np.zeros(3), np.zeros(3), np.eye(3), 0.1), "x_hat must be"),
    ((np.zeros(4), np.zeros(4), np.eye(4), 0.1, -1.0), "R must be a positive"),
    ((np.zeros(4), np.zeros(4), np.eye(3), 0.1), "precision_hat"),
    ((np.zeros(4), np.zeros(4), np.eye(4), 0.0), "dt must be"),
])
def test_one_step_control_names_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        lqr_control_from_cost_to_go(*args)


def test_lqr_names_a_scalar_dynamics_matrix():
    from iocgym.core.lqr import lqr

    with pytest.raises(ValueError, match="A must be"):
        lqr(1.0, np.eye(1), np.eye(1), np.eye(1), 3)


def test_one_ilqr_iteration_solves_a_linear_quadratic_problem():
    """Gauss-Newton is exact on linear dynamics with a quadratic cost: with reg=0 one backward pass
    (the V_x recursion included) and the full step alpha = 1 give the Riccati solution of lqr()."""
    A, B = point_mass_dynamics(0.1, 1)
    T = 30
    target = np.array([1.0, 0.0])
    q, r = 2.0, 0.1
    dyn = lambda X, U: X @ A.T + U @ B.T  # noqa: E731
    res_fn = lambda X, U: np.concatenate([np.sqrt(q) * (X - target), np.sqrt(r) * U], axis=1)  # noqa: E731
    term = lambda X: np.sqrt(10.0) * (X - target)  # noqa: E731
    x0 = np.array([0.3, -0.5])
    U0 = np.random.default_rng(0).normal(size=(T, 1))
    out = ilqr(dyn, res_fn, x0, U0, terminal_residual=term, max_iter=1, reg=0.0)
    sol = lqr(A, B, q * np.eye(2), r * np.eye(1), horizon=T, QT=10.0 * np.eye(2), reference=target)
    X, U = sol.rollout(x0)
    assert out.n_iter == 1
    np.testing.assert_allclose(out.U, U, atol=1e-8)
    np.testing.assert_allclose(out.X, X, atol=1e-8)


def test_cost_to_go_reference_is_the_minimizer_of_v_t():
    """mu_t = argmin 1/2 x^T P_t x - p_t^T x (BFGS); at t = T it is the terminal reference r_T."""
    rng = np.random.default_rng(1)
    A, B = point_mass_dynamics(0.1, 2)
    T = 6
    ref = rng.normal(size=(T + 1, 4))
    sol = lqr(A, B, np.diag([3.0, 2.0, 0.5, 0.4]), 0.2 * np.eye(2), horizon=T, QT=np.diag([10.0, 8.0, 1.0, 2.0]), reference=ref)
    mu = sol.cost_to_go_reference()
    assert mu.shape == (T + 1, 4)
    np.testing.assert_allclose(mu[T], ref[T], atol=1e-12)
    for t in (0, 3):
        v = lambda x: 0.5 * x @ sol.P[t] @ x - sol.p[t] @ x  # noqa: E731
        best = scipy.optimize.minimize(v, np.zeros(4), method="BFGS", options={"gtol": 1e-11})
        np.testing.assert_allclose(mu[t], best.x, atol=1e-6)


def test_impedance_stability_spectral_radius_of_decoupled_axes():
    """Diagonal K_t, D_t decouple the axes: each is p' = p + dt v + dt^2/2 u, v' = v + dt u with
    u = -k p - c v, whose 2x2 closed loop has eigenvalues np.roots([1, -trace, det])."""
    dt = 0.05
    k = np.array([[40.0, 900.0], [5.0, 2500.0], [300.0, 10.0]])
    c = np.array([[8.0, 20.0], [1.0, 90.0], [30.0, 0.5]])
    K = np.stack([np.diag(r) for r in k])
    D = np.stack([np.diag(r) for r in c])
    expected = []
    for kt, ct in zip(k, c):
        radii = []
        for ki, ci in zip(kt, ct):
            M = np.array([[1 - 0.5 * dt**2 * ki, dt - 0.5 * dt**2 * ci], [-dt * ki, 1 - dt * ci]])
            radii.append(np.abs(np.roots([1.0, -np.trace(M), np.linalg.det(M)])).max())
        expected.append(max(radii))
    np.testing.assert_allclose(impedance_stability(K, D, dt)["spectral_radius"], expected, rtol=1e-10)
