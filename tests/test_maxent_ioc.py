"""MaxEnt IOC with the Laplace approximation (Levine & Koltun 2012) and the state features.

Independent truths: finite differences (features, dynamics Jacobians, every gradient of the
objective), the exact Gaussian density of the actions of a linear-quadratic problem (where the
Laplace approximation is exact), and recovery of the true quadratic cost from demonstrations
sampled from that exact MaxEnt distribution.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from iocgym.agents.baselines.features import QuadraticFeatures, RBFFeatures, make_features
from iocgym.agents.baselines.maxent_ioc import (
    MaxEntIOC,
    build_segments,
    laplace_loglik,
    recover_actions,
)
from iocgym.agents.protocols import CostLearner, PassiveDynamics

Q_TRUE = np.array([[2.0, 0.5], [0.5, 1.0]])
A_LIN = np.array([[1.0, 0.1], [0.0, 0.95]])
B_LIN = np.array([[0.0], [0.1]])


def linear_passive() -> PassiveDynamics:
    return PassiveDynamics(
        f=lambda X: X @ A_LIN.T, B=B_LIN, noise_cov=np.array([[1.0]]), dt=0.1,
        f_jacobian=lambda X: np.broadcast_to(A_LIN, (len(X), 2, 2)).copy(),
    )


def lq_precision(h: int, Q: np.ndarray, theta_u: float) -> tuple[np.ndarray, np.ndarray]:
    """Stacked Jacobian dx_{1..h}/du and the precision -H = J^T Qbar J + theta_u I (R = 1)."""
    d = 2
    J = np.zeros((h, d, h, 1))
    for t in range(h):
        for s in range(t + 1):
            J[t, :, s, :] = np.linalg.matrix_power(A_LIN, t - s) @ B_LIN
    J = J.reshape(h * d, h)
    return J, J.T @ np.kron(np.eye(h), Q) @ J + theta_u * np.eye(h)


def lq_demos(N: int, T: int, seed: int, Q: np.ndarray = Q_TRUE, theta_u: float = 1.0) -> np.ndarray:
    """Demonstrations sampled from the exact MaxEnt distribution p(u) ~ exp(r(u)) of the
    linear-quadratic problem (a Gaussian in the actions), rolled out from random x_0."""
    rng = np.random.default_rng(seed)
    h = T - 1
    J, Nmat = lq_precision(h, Q, theta_u)
    Lc = np.linalg.cholesky(np.linalg.inv(Nmat))
    X0 = rng.uniform(-2, 2, size=(N, 2))
    Xbar = np.stack([X0 @ np.linalg.matrix_power(A_LIN, t + 1).T for t in range(h)], axis=1).reshape(N, -1)
    ustar = -np.linalg.solve(Nmat, J.T @ np.kron(np.eye(h), Q) @ Xbar.T).T  # (N, h)
    U = ustar + rng.standard_normal((N, h)) @ Lc.T
    traj = np.zeros((N, T, 2))
    traj[:, 0] = X0
    for t in range(h):
        traj[:, t + 1] = traj[:, t] @ A_LIN.T + U[:, t : t + 1] @ B_LIN.T
    return traj


def pendulum_like_passive() -> PassiveDynamics:
    dt = 0.05

    def f(X):
        w = X[:, 1] + dt * (-9.81 / 0.5 * np.sin(X[:, 0]) - 0.4 * X[:, 1])
        return np.stack([X[:, 0] + dt * w, w], axis=1)

    return PassiveDynamics(f=f, B=np.array([[dt * dt * 4], [dt * 4]]), noise_cov=np.array([[2.0]]), dt=dt)


def fd_check(fun, x, grad, eps=1e-6, rtol=1e-4, atol=1e-7):
    num = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = eps
        num[i] = (fun(x + e) - fun(x - e)) / (2 * eps)
    np.testing.assert_allclose(grad, num, rtol=rtol, atol=atol)


# ----------------------------------------------------------------------------- features
@pytest.mark.parametrize("fm", [RBFFeatures(n_per_dim=(3, 4), width_scale=1.3), QuadraticFeatures(center=[np.pi, 0.0])])
def test_feature_gradients_and_hessians_match_finite_differences(fm):
    rng = np.random.default_rng(0)
    X = rng.uniform([0, -3], [2 * np.pi, 3], size=(30, 2))
    fm.fit(X)
    eps = 1e-5
    G, H = fm.gradient(X), fm.hessian(X)
    for a in range(2):
        e = np.zeros(2)
        e[a] = eps
        np.testing.assert_allclose(G[:, :, a], (fm.transform(X + e) - fm.transform(X - e)) / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(H[:, :, :, a], (fm.gradient(X + e) - fm.gradient(X - e)) / (2 * eps), atol=1e-6)


def test_rbf_grid_is_25_centres_over_the_state_box():
    X = np.array([[0.0, -8.0], [2 * np.pi, 8.0], [1.0, 0.0]])
    fm = RBFFeatures().fit(X)
    assert fm.n_features_ == 25
    np.testing.assert_allclose(fm.centers_.min(axis=0), [0.0, -8.0])
    np.testing.assert_allclose(fm.centers_.max(axis=0), [2 * np.pi, 8.0])
    np.testing.assert_allclose(fm.widths_, [2 * np.pi / 4, 4.0])
    np.testing.assert_allclose(fm.transform(fm.centers_[:1]).max(), 1.0)


def test_quadratic_features_contain_the_true_pendulum_cost_whatever_the_centre():
    rng = np.random.default_rng(1)
    X = rng.uniform([0, -8], [2 * np.pi, 8], size=(200, 2))
    true = 0.5 * (X[:, 0] - np.pi) ** 2
    fm = QuadraticFeatures(center="mean").fit(X)
    A = np.c_[fm.transform(X), np.ones(len(X))]
    coef = np.linalg.lstsq(A, true, rcond=None)[0]
    np.testing.assert_allclose(A @ coef, true, atol=1e-9)
    up = QuadraticFeatures(center=[np.pi, 0.0]).fit(X)
    theta = np.zeros(up.n_features_)
    theta[2] = 1.0  # z_0^2 / 2
    np.testing.assert_allclose(up.transform(X) @ theta, true, atol=1e-12)
    Q, b = up.quadratic_form(theta)
    np.testing.assert_allclose(Q, [[1.0, 0.0], [0.0, 0.0]])


def test_feature_errors():
    with pytest.raises(ValueError, match="unknown features"):
        make_features("splines")
    with pytest.raises(ValueError, match="center"):
        QuadraticFeatures(center="median").fit(np.zeros((3, 2)))
    fm = RBFFeatures().fit(np.random.default_rng(0).normal(size=(10, 2)))
    with pytest.raises(ValueError, match="dimension"):
        fm.transform(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="NaN"):
        fm.transform(np.array([[np.nan, 0.0]]))


# ----------------------------------------------------------------------------- Laplace core
def test_segment_jacobians_match_finite_differences_of_the_rollout():
    passive = pendulum_like_passive()
    rng = np.random.default_rng(2)
    h = 6
    x0 = np.array([1.0, 0.5])
    u = rng.normal(size=h)

    def rollout(uv):
        xs = [x0]
        for t in range(h):
            xs.append(passive.f(xs[-1][None])[0] + passive.B[:, 0] * uv[t])
        return np.array(xs)

    states = rollout(u)[None]
    seg = build_segments(states, passive)  # FD fallback for df/dx
    np.testing.assert_allclose(seg.U[0, :, 0], u, atol=1e-10)
    num = np.zeros((h * 2, h))
    for s in range(h):
        e = np.zeros(h)
        e[s] = 1e-6
        num[:, s] = ((rollout(u + e)[1:] - rollout(u - e)[1:]) / 2e-6).reshape(-1)
    np.testing.assert_allclose(seg.J[0], num, atol=1e-6)


def test_laplace_likelihood_is_exact_for_a_linear_quadratic_problem():
    """For linear dynamics and a quadratic cost r(u) is quadratic, so CIOC's eq. 4 equals the
    exact log-density of the actions under N(u*, (-H)^-1)."""
    T, h, theta_u = 6, 5, 0.7
    traj = lq_demos(3, T, seed=3, theta_u=theta_u)
    seg = build_segments(traj, linear_passive())
    X = seg.X.reshape(-1, 2)
    cx = (X @ Q_TRUE).reshape(3, h, 2)
    cxx = np.broadcast_to(Q_TRUE, (3, h, 2, 2)).copy()
    out = laplace_loglik(cx, cxx, seg, np.eye(1), theta_u)
    J, Nmat = lq_precision(h, Q_TRUE, theta_u)
    exact = 0.0
    for i in range(3):
        Xbar = np.concatenate([np.linalg.matrix_power(A_LIN, t + 1) @ traj[i, 0] for t in range(h)])
        ustar = -np.linalg.solve(Nmat, J.T @ np.kron(np.eye(h), Q_TRUE) @ Xbar)
        exact += multivariate_normal(ustar, np.linalg.inv(Nmat)).logpdf(seg.U[i, :, 0])
    assert out.loglik == pytest.approx(exact, rel=1e-9)


def test_laplace_adjoints_match_finite_differences():
    passive = pendulum_like_passive()
    rng = np.random.default_rng(4)
    traj = np.cumsum(rng.normal(scale=0.1, size=(3, 5, 2)), axis=1) + [1.0, 0.0]
    seg = build_segments(traj, passive)
    S, h, d, m = seg.shape
    cx = rng.normal(size=(S, h, d))
    M = rng.normal(size=(S, h, d, d))
    cxx = np.einsum("stab,stcb->stac", M, M) * 0.1
    R = np.array([[1.5]])

    def ll(cx_, cxx_, tu, tr):
        return laplace_loglik(cx_, cxx_, seg, R, tu, tr).loglik

    out = laplace_loglik(cx, cxx, seg, R, 0.8, 0.05)
    fd_check(lambda v: ll(v.reshape(cx.shape), cxx, 0.8, 0.05), cx.ravel(), out.d_cx.ravel())
    fd_check(lambda v: ll(cx, v.reshape(cxx.shape), 0.8, 0.05), cxx.ravel(), out.d_cxx.ravel())
    fd_check(lambda v: ll(cx, cxx, v[0], 0.05), np.array([0.8]), np.array([out.d_theta_u]))
    fd_check(lambda v: ll(cx, cxx, 0.8, v[0]), np.array([0.05]), np.array([out.d_theta_r]))
    # not positive definite -> None
    assert laplace_loglik(cx, -10 * np.broadcast_to(np.eye(2), cxx.shape), seg, R, 0.8) is None


@pytest.mark.parametrize("features", ["rbf", "quadratic"])
def test_maxent_objective_gradient_matches_finite_differences(features):
    rng = np.random.default_rng(5)
    traj = np.cumsum(rng.normal(scale=0.2, size=(4, 7, 2)), axis=1) + [1.0, 0.0]
    est = MaxEntIOC(features=features, feature_params={"n_per_dim": 3} if features == "rbf" else None, l2=1e-3)
    p = est._setup(None, pendulum_like_passive(), traj)
    z = p["z0"] + rng.normal(scale=1e-3, size=len(p["z0"]))
    z[-1] = p["z0"][-1]
    tr = 2.0
    f, g, gr = p["objective"](z, tr)
    fd_check(lambda v: p["objective"](v, tr)[0], z, g, rtol=1e-4, atol=1e-8)
    fd_check(lambda v: p["objective"](z, v[0])[0], np.array([tr]), np.array([gr]), rtol=1e-4, atol=1e-8)


# ----------------------------------------------------------------------------- recovery
def test_maxent_recovers_the_true_quadratic_cost():
    """Demonstrations drawn from the exact MaxEnt distribution of a linear-quadratic problem:
    the maximum-likelihood Q (and control weight) converge to the truth."""
    traj = lq_demos(1500, 6, seed=6)
    est = MaxEntIOC(features="quadratic", feature_params={"center": "zero"}, l2=0.0).fit(None, linear_passive(), traj)
    Q, b = est.features_.quadratic_form(est.theta_)
    np.testing.assert_allclose(Q, Q_TRUE, atol=0.25 * np.abs(Q_TRUE).max())
    assert np.abs(b).max() < 0.25
    assert est.control_weight_ == pytest.approx(1.0, rel=0.1)
    assert est.theta_r_ == 0.0
    X = traj.reshape(-1, 2)
    true = 0.5 * np.einsum("na,ab,nb->n", X, Q_TRUE, X)
    assert np.corrcoef(true, est.cost(X))[0, 1] > 0.99
    assert isinstance(est, CostLearner)


def test_dummy_regularizer_recovers_from_an_infeasible_start():
    """A start whose -H is indefinite goes through the augmented Lagrangian (theta_r -> 0) and
    reaches the same maximum as the feasible default start."""
    traj = lq_demos(300, 6, seed=7)
    kw = dict(features="quadratic", feature_params={"center": "zero"}, l2=0.0)
    ref = MaxEntIOC(**kw).fit(None, linear_passive(), traj)
    bad = np.array([0.0, 0.0, -400.0, 0.0, -400.0])
    p = MaxEntIOC(**kw, theta_init=bad)._setup(None, linear_passive(), traj)
    assert p["objective"](p["z0"], 0.0) is None
    est = MaxEntIOC(**kw, theta_init=bad).fit(None, linear_passive(), traj)
    assert est.optimizer_info_["n_outer"] >= 1
    assert est.theta_r_ == 0.0
    assert est.loglik_ == pytest.approx(ref.loglik_, abs=1e-2)  # the likelihood is flat near its maximum
    np.testing.assert_allclose(est.theta_, ref.theta_, rtol=0.1, atol=0.05)


def test_actions_are_recovered_across_the_angle_wrap():
    passive = pendulum_like_passive()
    x = np.array([[2 * np.pi - 0.01, 3.0]])
    u = 0.7
    nxt = passive.f(x) + passive.B[:, 0] * u
    wrapped = np.c_[np.mod(nxt[:, 0], 2 * np.pi), nxt[:, 1]]
    states = np.stack([x, wrapped], axis=1)
    assert recover_actions(states, passive, np.array([2 * np.pi, np.nan]))[0, 0, 0] == pytest.approx(u)
    assert abs(recover_actions(states, passive)[0, 0, 0] - u) > 1.0


def test_maxent_input_errors():
    traj = lq_demos(5, 4, seed=8)
    with pytest.raises(ValueError, match="passive dynamics"):
        MaxEntIOC().fit(None, None, traj)
    with pytest.raises(ValueError, match="trajectories"):
        MaxEntIOC().fit((traj[:, :-1].reshape(-1, 2), traj[:, 1:].reshape(-1, 2)), linear_passive())
    with pytest.raises(ValueError, match="NaN"):
        MaxEntIOC().fit(None, linear_passive(), np.full((2, 3, 2), np.nan))
    with pytest.raises(ValueError, match="segment_length"):
        MaxEntIOC(segment_length=10).fit(None, linear_passive(), traj)
    with pytest.raises(ValueError, match="control_weight"):
        MaxEntIOC(control_weight=-1.0).fit(None, linear_passive(), traj)
    with pytest.raises(ValueError, match="periods"):
        MaxEntIOC(periods=(1.0,)).fit(None, linear_passive(), traj)
    with pytest.raises(ValueError, match="not fitted"):
        MaxEntIOC().cost(np.zeros((1, 2)))


def test_seeded_subsampling_is_deterministic_and_cost_units_are_control_units():
    traj = lq_demos(40, 11, seed=9)
    kw = dict(features="quadratic", segment_length=5, max_segments=30, random_state=3)
    a = MaxEntIOC(**kw).fit(None, linear_passive(), traj)
    b = MaxEntIOC(**kw).fit(None, linear_passive(), traj)
    np.testing.assert_array_equal(a.theta_, b.theta_)
    assert a.n_segments_ == 30 and a.segment_length_ == 5
    X = traj.reshape(-1, 2)
    np.testing.assert_allclose(a.cost(X), a.raw_cost(X) / a.control_weight_)
    raw = MaxEntIOC(**kw, cost_units="raw").fit(None, linear_passive(), traj)
    np.testing.assert_allclose(raw.cost(X), a.raw_cost(X))


def test_registered_baselines_build_with_their_protocols():
    from iocgym.agents import CostToGoLearner, get_spec, make

    for name, proto in (("maxent-rbf", CostLearner), ("maxent-quad", CostLearner), ("gpirl", CostLearner), ("optv", CostToGoLearner)):
        for quick in (False, True):
            agent = make(name, quick=quick)
            assert isinstance(agent, proto), name
            assert proto.__name__ in get_spec(name).protocols
    assert make("maxent-quad").features == "quadratic" and make("maxent-rbf").features == "rbf"


@pytest.mark.parametrize("param, bad, message", [
    ("max_iter", 0, "max_iter must be a positive integer"),
    ("max_iter", 2.5, "max_iter must be a positive integer"),
    ("max_outer", -1, "max_outer must be a positive integer"),
    ("tol", -1.0, "tol must be a finite number >= 0"),
    ("reg_init", -0.1, "reg_init must be a finite number >= 0"),
    ("mu_init", 0.0, "mu_init must be a finite number > 0"),
    ("mu_init", np.nan, "mu_init must be a finite number > 0"),
])
def test_maxent_optimizer_settings_are_validated(param, bad, message):
    traj = lq_demos(3, 4, seed=10)
    with pytest.raises(ValueError, match=message):
        MaxEntIOC(features="quadratic", **{param: bad}).fit(None, linear_passive(), traj)


def test_maxent_needs_a_demonstration():
    with pytest.raises(ValueError, match="at least one demonstration"):
        MaxEntIOC().fit(None, linear_passive(), np.zeros((0, 4, 2)))
