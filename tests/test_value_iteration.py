"""Value iteration on interpolated grids (iocgym.core.value_iteration) against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from iocgym.core.pendulum import PendulumModel, pendulum_mdp
from iocgym.core.value_iteration import (
    Grid, GridAxis, GridMDP, cost_to_go_from_cost, discounted_lqr_value,
)


def test_multilinear_interpolation_is_exact_for_bilinear_functions():
    grid = Grid([GridAxis(-1.0, 2.0, 7), GridAxis(0.0, 1.0, 5)])
    f = lambda X: 2.0 * X[:, 0] - 3.0 * X[:, 1] + 0.5 * X[:, 0] * X[:, 1] + 1.0  # noqa: E731
    rng = np.random.default_rng(0)
    X = np.stack([rng.uniform(-1, 2, 200), rng.uniform(0, 1, 200)], axis=1)
    np.testing.assert_allclose(grid.interpolate(f(grid.points), X), f(X), atol=1e-12)
    # outside a bounded axis the value is clamped to the edge
    np.testing.assert_allclose(grid.interpolate(f(grid.points), np.array([[5.0, 0.5]])), f(np.array([[2.0, 0.5]])))


def test_periodic_axis_wraps():
    axis = GridAxis(0.0, 2 * np.pi, 8, periodic=True)
    grid = Grid([axis])
    vals = np.cos(axis.nodes)
    x = np.array([[0.1], [0.1 + 2 * np.pi], [0.1 - 4 * np.pi]])
    out = grid.interpolate(vals, x)
    np.testing.assert_allclose(out, out[0])
    # between the last node and 2 pi the interpolation runs towards node 0
    last = axis.nodes[-1]
    mid = np.array([[0.5 * (last + 2 * np.pi)]])
    np.testing.assert_allclose(grid.interpolate(vals, mid), 0.5 * (vals[-1] + vals[0]))


def _scalar_riccati(a, b, q, r, g):
    # P = q + g a^2 P - (g a b P)^2 / (r + g b^2 P)  <=>  g b^2 P^2 + (r - g a^2 r - q g b^2) P - q r = 0
    roots = np.roots([g * b**2, r - g * a**2 * r - q * g * b**2, -q * r])
    return float(max(roots.real))


def test_value_iteration_matches_discounted_lqr_in_1d():
    a, b, dt, q, r, g = 1.05, 0.1, 0.1, 1.0, 0.5, 0.98
    grid = Grid([GridAxis(-2.0, 2.0, 401)])
    actions = np.linspace(-6.0, 6.0, 601)[:, None]
    mdp = GridMDP(grid, lambda X, U: a * X + b * U, actions, 0.5 * r * actions[:, 0] ** 2, dt=dt, discount=g)
    sol = mdp.solve(lambda X: 0.5 * q * X[:, 0] ** 2, tol=1e-10)
    assert sol.converged
    P = _scalar_riccati(a, b, dt * q, dt * r, g)
    x = grid.points[:, 0]
    inner = np.abs(x) <= 1.0
    np.testing.assert_allclose(sol.values[inner], 0.5 * P * x[inner] ** 2, atol=2e-3 * P)


def test_value_iteration_matches_lqr_double_integrator():
    dt, g = 0.1, 0.95
    A = np.array([[1.0, dt], [0.0, 1.0]])
    Bm = np.array([[0.0], [dt]])
    Q, R = np.diag([1.0, 0.2]), np.array([[0.1]])
    grid = Grid([GridAxis(-3.0, 3.0, 61), GridAxis(-3.0, 3.0, 61)])
    actions = np.linspace(-15.0, 15.0, 61)[:, None]
    mdp = GridMDP(grid, lambda X, U: X @ A.T + U @ Bm.T, actions, 0.5 * R[0, 0] * actions[:, 0] ** 2, dt=dt, discount=g)
    sol = mdp.solve(lambda X: 0.5 * np.einsum("ni,ij,nj->n", X, Q, X), tol=1e-7)
    # discounted LQR == undiscounted DARE on (sqrt(g) A, sqrt(g) B)
    P = solve_discrete_are(np.sqrt(g) * A, np.sqrt(g) * Bm, dt * Q, dt * R)
    X = grid.points
    inner = np.all(np.abs(X) <= 1.0, axis=1)
    exact = 0.5 * np.einsum("ni,ij,nj->n", X[inner], P, X[inner])
    err = np.abs(sol.values[inner] - exact)
    assert err.max() < 0.05 * exact.max()
    np.testing.assert_allclose(discounted_lqr_value(A, Bm, dt * Q, dt * R, g), P, rtol=1e-8, atol=1e-10)


def test_cost_to_go_of_constant_cost_is_geometric_sum():
    model = PendulumModel()
    mdp = pendulum_mdp(model, n_angle=20, n_velocity=21, n_actions=5)  # u = 0 is an action
    sol = cost_to_go_from_cost(mdp, lambda X: np.full(len(X), 2.0), tol=1e-12, max_iter=100000)
    np.testing.assert_allclose(sol.values, model.dt * 2.0 / (1 - mdp.discount), rtol=1e-6)


def test_pendulum_expert_swings_up():
    model = PendulumModel()
    mdp = pendulum_mdp(model, n_angle=51, n_velocity=51)
    sol = mdp.solve(model.state_cost)
    assert sol.converged
    V = sol.values.reshape(mdp.grid.shape)
    i_up = np.argmin(np.abs(mdp.grid.axes[0].nodes - np.pi))
    assert V.min() >= 0 and V[i_up, 25] <= np.sort(V.ravel())[5]  # the upright state is (nearly) the cheapest
    states, actions = mdp.rollout(sol.values, np.array([[0.0, 0.0], [1.0, -2.0]]), 100)
    assert np.all(np.abs(states[:, -1, 0] - np.pi) < 0.2)
    assert np.all(np.abs(actions) <= model.max_torque)


def test_bad_inputs():
    with pytest.raises(ValueError):
        GridAxis(1.0, 0.0, 5)
    with pytest.raises(ValueError):
        GridAxis(0.0, 1.0, 1)
    grid = Grid([GridAxis(0.0, 1.0, 3)])
    with pytest.raises(ValueError):
        grid.interpolate(np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(ValueError):
        grid.interpolate(np.zeros(3), np.array([[np.nan]]))
    with pytest.raises(ValueError):
        GridMDP(grid, lambda X, U: X, np.zeros((2, 1)), np.zeros(3))
    mdp = GridMDP(grid, lambda X, U: X, np.zeros((1, 1)), np.zeros(1))
    with pytest.raises(ValueError):
        mdp.solve(np.zeros(4))
    with pytest.raises(ValueError):
        mdp.solve(np.array([0.0, np.inf, 0.0]))


def test_grid_axis_node_count_must_be_an_integer():
    with pytest.raises(ValueError, match="integer number of nodes"):
        GridAxis(0.0, 1.0, 2.5)
    with pytest.raises(ValueError, match="integer number of nodes"):
        GridAxis(0.0, 1.0, "5")
    with pytest.raises(ValueError, match="integer number of nodes"):
        GridAxis(0.0, 1.0, np.nan)
    with pytest.raises(ValueError, match="at least 2 nodes"):
        GridAxis(0.0, 1.0, 1)
    axis = GridAxis(0.0, 1.0, 5.0)  # a whole number is accepted, as an int
    assert axis.n == 5 and type(axis.n) is int
    np.testing.assert_array_equal(axis.nodes, GridAxis(0.0, 1.0, 5).nodes)
    assert GridAxis(0.0, 1.0, np.int64(4), periodic=True) == GridAxis(0.0, 1.0, 4, periodic=True)


@pytest.fixture(scope="module")
def tiny_pendulum_expert():
    from iocgym.datasets.pendulum import solve_pendulum

    return solve_pendulum(n_angle=12, n_velocity=11, n_actions=3, tol=1e-5)


def test_pendulum_demonstrations_accept_whole_number_floats(tiny_pendulum_expert):
    from iocgym.datasets.pendulum import pendulum_demonstrations

    ref = pendulum_demonstrations(6, 5, 4, expert=tiny_pendulum_expert, rng=0)
    got = pendulum_demonstrations(6.0, np.float64(5.0), 4.0, expert=tiny_pendulum_expert, rng=0)
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
    assert got[0].states.shape == (4, 6, 2) and got[1].states.shape == (2, 6, 2)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_demos=6.5), "n_demos must be an integer"),
        (dict(n_demos=np.nan), "n_demos must be an integer"),
        (dict(n_demos="6"), "n_demos must be an integer"),
        (dict(n_steps=2.5), "n_steps must be an integer"),
        (dict(n_train=None), "n_train must be an integer"),
        (dict(sensor_noise=None), "sensor_noise must be a non-negative number"),
        (dict(velocity_range=np.nan), "velocity_range must be a non-negative number"),
        (dict(velocity_range="1"), "velocity_range must be a non-negative number"),
    ],
)
def test_pendulum_demonstrations_validate_before_solving(monkeypatch, kwargs, message):
    from iocgym.datasets import pendulum as pd

    def no_solve(*a, **k):
        raise AssertionError("solve_pendulum must not run for invalid arguments")

    monkeypatch.setattr(pd, "solve_pendulum", no_solve)
    args = {"n_demos": 6, "n_steps": 5, "n_train": 4, **kwargs}
    with pytest.raises(ValueError, match=message):
        pd.pendulum_demonstrations(**args)


def test_discounted_riccati_stops_relative_to_the_scale_of_p_and_reports_divergence():
    A, B, R = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]), np.eye(1)
    Q = 1e6 * np.eye(2)
    np.testing.assert_allclose(discounted_lqr_value(A, B, Q, R, max_iter=200), solve_discrete_are(A, B, Q, R), rtol=1e-9)
    with pytest.raises(ValueError, match="diverged|did not converge"):
        discounted_lqr_value(2.0 * np.eye(2), np.zeros((2, 1)), np.eye(2), R)


def test_non_finite_action_costs_are_refused():
    grid = Grid([GridAxis(0.0, 1.0, 3)])
    for cost in (np.array([np.nan, 0.0]), np.array([0.0, np.inf])):
        with pytest.raises(ValueError, match="action_cost must be finite"):
            GridMDP(grid, lambda X, U: X, np.zeros((2, 1)), cost)
