"""iocgym/InvertedPendulum-v0 and the pendulum model (section 4.7.1)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import iocgym  # noqa: F401
from iocgym.core.pendulum import PendulumModel, angle_difference, wrap_angle
from iocgym.datasets import Trajectories
from iocgym.datasets.pendulum import pendulum_demonstrations, solve_pendulum, wrapped_transitions

ID = "iocgym/InvertedPendulum-v0"


def test_check_env_and_sb3_check():
    env = gym.make(ID, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    from stable_baselines3.common.env_checker import check_env as sb3_check

    sb3_check(env.unwrapped, warn=False)
    env.close()


def test_step_matches_hand_computed_semi_implicit_euler():
    env = gym.make(ID)
    env.reset(seed=0, options={"state": [1.0, 2.0]})
    _, reward, term, trunc, info = env.step(np.array([3.0]))
    m, l, b, g, dt = 1.0, 0.5, 0.1, 9.81, 0.05
    I = m * l * l
    omega = 2.0 + dt * (3.0 - b * 2.0 - m * g * l * np.sin(1.0)) / I
    theta = 1.0 + dt * omega
    np.testing.assert_allclose(env.unwrapped.state, [theta, omega])
    assert info["state_cost"] == pytest.approx(0.5 * (1.0 - np.pi) ** 2)
    assert info["control_cost"] == pytest.approx(0.5 * 0.1 * 9.0)
    assert reward == pytest.approx(-(info["state_cost"] + info["control_cost"]))
    assert not term and not trunc
    env.close()


def test_control_affine_passive_dynamics_and_jacobian():
    env = gym.make(ID).unwrapped
    rng = np.random.default_rng(1)
    X = np.stack([rng.uniform(0.5, 5.5, 50), rng.uniform(-3, 3, 50)], axis=1)
    U = rng.uniform(-5, 5, (50, 1))
    nxt = env.dynamics.step(X, U)
    aff = env.passive_f(X) + U @ env.B.T
    np.testing.assert_allclose(nxt, aff, atol=1e-12)
    # Jacobian of f against central finite differences
    h = 1e-6
    J = env.dynamics.passive_jacobian(X)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (env.dynamics.passive(X + e) - env.dynamics.passive(X - e)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], fd, atol=1e-6)
    assert env.noise_cov.shape == (1, 1) and env.noise_cov[0, 0] == pytest.approx(1 / 0.1)


def test_explicit_euler_option():
    model = PendulumModel(dt=0.01, integrator="euler")
    nxt = model.step(np.array([[1.0, 2.0]]), np.array([[0.0]]))
    assert nxt[0, 0] == pytest.approx(1.0 + 0.01 * 2.0)
    np.testing.assert_allclose(model.B, [[0.0], [0.01 / 0.25]])


def test_seeded_determinism_and_render():
    def run(seed):
        env = gym.make(ID, control_noise=1.0)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(20):
            out.append(env.step(env.action_space.sample())[0])
        env.close()
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))
    env = gym.make(ID, render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def test_truncation_and_angle_wrap():
    env = gym.make(ID)
    env.reset(seed=0, options={"state": [2 * np.pi - 0.01, 5.0]})
    obs, *_ = env.step(np.array([0.0]))
    assert 0.0 <= obs[0] < 2 * np.pi and obs[0] < 1.0
    n = 1
    while True:
        *_, trunc, _ = env.step(np.array([0.0]))
        n += 1
        if trunc:
            break
    assert n == 100
    env.close()


def test_bad_input():
    env = gym.make(ID)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError):
        env.reset(options={"bogus": 1})
    with pytest.raises(ValueError):
        env.reset(options={"state": [0.0, 50.0]})
    with pytest.raises(ValueError):
        gym.make(ID, mass=-1.0)
    with pytest.raises(ValueError):
        gym.make(ID, not_an_option=1)
    with pytest.raises(ValueError):
        PendulumModel(integrator="rk4")
    env.close()


def test_angle_helpers():
    np.testing.assert_allclose(wrap_angle(np.array([-0.1, 2 * np.pi + 0.1])), [2 * np.pi - 0.1, 0.1])
    np.testing.assert_allclose(angle_difference(0.1, 2 * np.pi - 0.1), 0.2)


def test_demonstrations():
    expert = solve_pendulum(n_angle=51, n_velocity=51)
    train, test = pendulum_demonstrations(n_demos=12, n_steps=30, n_train=8, expert=expert, rng=0)
    assert isinstance(train, Trajectories)
    assert train.states.shape == (8, 31, 2) and test.states.shape == (4, 31, 2)
    noise = train.states - train.extras["clean_states"]
    noise[..., 0] = angle_difference(train.states[..., 0], train.extras["clean_states"][..., 0])
    assert 0.015 < noise.std() < 0.025
    # held-out demonstrations are noise-free rollouts of the dynamics
    model = expert.model
    np.testing.assert_allclose(model.step(test.states[:, 0], test.actions[:, 0]), test.states[:, 1], atol=1e-12)
    X, Y = wrapped_transitions(test)
    assert np.all(np.abs(Y[:, 0] - X[:, 0]) <= np.pi)
    again, _ = pendulum_demonstrations(n_demos=12, n_steps=30, n_train=8, expert=expert, rng=0)
    np.testing.assert_array_equal(again.states, train.states)
    with pytest.raises(ValueError):
        pendulum_demonstrations(n_demos=5, n_train=5, expert=expert)


def test_render_and_model_arguments():
    env = gym.make(ID, render_mode="rgb_array", width=1024, height=64)
    env.reset(seed=0)
    assert env.render().shape == (64, 1024, 3)  # wider than MuJoCo's default 640-pixel framebuffer
    env.close()
    for kwargs in ({"width": 0}, {"height": -1}):
        with pytest.raises(ValueError, match="pixels >= 1"):
            gym.make(ID, render_mode="rgb_array", **kwargs)
    with pytest.raises(ValueError, match="pendulum option dt must be a number, got None"):
        gym.make(ID, dt=None)
    with pytest.raises(ValueError, match="pendulum option mass must be a number, got '1'"):
        gym.make(ID, mass="1")
    with pytest.raises(ValueError, match=r"unknown pendulum option\(s\) \['state_dim'\]; allowed: \['control_weight'"):
        gym.make(ID, state_dim=3)
    with pytest.raises(ValueError, match="init_speed must be a finite number >= 0, got None"):
        gym.make(ID, init_speed=None)
    env = gym.make(ID, max_speed=None, dt=np.float64(0.05))
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(options="abc")
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.unwrapped.render() is None
    env.close()


def test_render_fps_stays_positive_for_coarse_steps():
    env = gym.make("iocgym/InvertedPendulum-v0", dt=10.0)
    assert env.unwrapped.metadata["render_fps"] == 1
    assert gym.make("iocgym/InvertedPendulum-v0").unwrapped.metadata["render_fps"] == 20
    env.close()


def test_reset_states_lie_in_the_observation_space():
    with pytest.raises(ValueError, match=r"init_speed must be at most max_speed \(10 rad/s\), got 20"):
        gym.make(ID, init_speed=20)
    env = gym.make(ID, init_speed=10.0)
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        assert env.observation_space.contains(obs) and set(info) == {"state_cost"}
    assert gym.make(ID, init_speed=20, max_speed=None).unwrapped.init_speed == 20.0  # unbounded velocity


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: eq. 4.17 integrated by hand (semi-implicit Euler, m = 1, l = 0.5, b = 0.1,
# g = 9.81, dt = 0.05), the documented clips and the documented noise / reset distributions.
_M, _L, _B, _G, _DT = 1.0, 0.5, 0.1, 9.81, 0.05
_I = _M * _L * _L


def _hand_step(theta, omega, u, vmax=10.0):
    omega_next = omega + _DT * (u - _B * omega - _M * _G * _L * np.sin(theta)) / _I
    omega_next = min(max(omega_next, -vmax), vmax)
    return np.mod(theta + _DT * omega_next, 2 * np.pi), omega_next


@pytest.mark.parametrize("u, clipped", [(7.0, 5.0), (-9.0, -5.0)])
def test_out_of_range_torque_is_clipped_before_the_dynamics_and_the_cost(u, clipped):
    env = gym.make(ID)
    env.reset(seed=0, options={"state": [1.0, 2.0]})
    _, reward, _, _, info = env.step(np.array([u]))
    np.testing.assert_allclose(env.unwrapped.state, _hand_step(1.0, 2.0, clipped), atol=1e-12)
    assert info["torque"] == clipped
    assert info["control_cost"] == pytest.approx(0.5 * 0.1 * clipped**2)
    assert reward == pytest.approx(-(0.5 * (1.0 - np.pi) ** 2 + 0.5 * 0.1 * clipped**2))
    env.close()


@pytest.mark.parametrize("state, u", [((1.5 * np.pi, 9.9), 5.0), ((0.5 * np.pi, -9.9), -5.0)])
def test_velocity_is_clipped_to_max_speed_before_the_angle_update(state, u):
    # unclipped the velocity would reach +-11.7 rad/s; the documented clip is max_speed = 10
    env = gym.make(ID)
    env.reset(seed=0, options={"state": list(state)})
    obs, *_ = env.step(np.array([u]))
    theta, omega = _hand_step(*state, u)
    assert abs(omega) == 10.0
    np.testing.assert_allclose(obs, [theta, omega], atol=1e-12)
    env.close()


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_control_noise_is_gaussian_with_covariance_R_inverse(scale):
    """Torque noise ``control_noise * N(0, R^-1)``, R = 0.1 (eq. 2.12): recovered from the
    transitions out of the upright rest state (omega' = dt u / I there), std = scale * sqrt(10)."""
    env = gym.make(ID, control_noise=scale)
    env.reset(seed=7)
    applied = []
    for _ in range(3000):
        env.reset(options={"state": [np.pi, 0.0]})
        _, _, _, _, info = env.step(np.array([1.0]))
        omega = env.unwrapped.state[1]
        applied.append(omega * _I / _DT + _M * _G * _L * np.sin(np.pi))  # the torque that acted
        assert info["torque"] == 1.0  # info reports the commanded (clipped) torque, not the noisy one
    noise = np.array(applied) - 1.0
    assert abs(noise.mean()) < 0.1 * scale * np.sqrt(10.0)
    assert noise.std() == pytest.approx(scale * np.sqrt(10.0), rel=0.06)
    env.close()


def test_noise_is_added_to_the_clipped_torque():
    """With noise, a torque beyond the limit acts as the limit plus noise (not the raw command plus noise)."""
    a, b = gym.make(ID, control_noise=1.0), gym.make(ID, control_noise=1.0)
    for env in (a, b):
        env.reset(seed=3, options={"state": [np.pi, 0.0]})
    for _ in range(5):
        np.testing.assert_array_equal(a.step(np.array([50.0]))[0], b.step(np.array([5.0]))[0])
    a.close(), b.close()


def test_reset_state_is_uniform_over_the_documented_box():
    """Uniform over [0, 2 pi) x [-init_speed, init_speed] (init_speed = 1)."""
    env = gym.make(ID)
    S = np.array([env.reset(seed=s)[0] for s in range(400)])
    assert np.all((S[:, 0] >= 0) & (S[:, 0] < 2 * np.pi)) and np.all(np.abs(S[:, 1]) <= 1.0)
    # each half of each range holds about half of the draws (binomial sd 10 of 200)
    assert 160 < np.sum(S[:, 0] >= np.pi) < 240
    assert 160 < np.sum(S[:, 1] < 0.0) < 240
    assert S[:, 0].max() > 6.0 and S[:, 1].min() < -0.9 and S[:, 1].max() > 0.9
    env.close()
