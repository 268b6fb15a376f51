"""Behaviour cloning on SB3 policies (iocgym.agents.baselines.bc) against closed-form truth."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.agents.baselines.bc import BehaviorCloning
from iocgym.agents.protocols import Policy
from iocgym.datasets import Trajectories


def _linear_demos(n=40, t=26, sigma=0.2, seed=0):
    """Demonstrations of a linear-Gaussian expert a = K x + b + N(0, sigma^2)."""
    rng = np.random.default_rng(seed)
    K = np.array([[1.5, -0.7, 0.3], [-0.2, 0.4, 1.0]])
    b = np.array([0.3, -0.5])
    states = rng.uniform(-1, 1, size=(n, t, 3))
    actions = states[:, :-1] @ K.T + b + sigma * rng.normal(size=(n, t - 1, 2))
    return Trajectories(states=states, actions=actions), K, b


def test_cloned_mean_matches_the_least_squares_expert_and_std_matches_the_noise():
    demos, K, b = _linear_demos()
    bc = BehaviorCloning(net_arch=(32,), activation="tanh", n_epochs=60, batch_size=128,
                         learning_rate=3e-3, ent_weight=0.0, log_std_init=-1.0, seed=0).fit(demos)
    assert isinstance(bc, Policy)
    # held-out states, drawn independently of the training data
    X = np.random.default_rng(99).uniform(-0.9, 0.9, size=(500, 3))
    err = bc.act(X) - (X @ K.T + b)
    assert np.sqrt(np.mean(err**2)) < 0.08  # the noise is 0.2: the mean is learned well below it
    # maximum likelihood of a Gaussian: the std converges to the residual noise level (0.2)
    np.testing.assert_allclose(bc.action_std(), 0.2, rtol=0.25)
    assert bc.losses_[-1] < bc.losses_[0]
    one = bc.act(X[0])
    assert one.shape == (2,)
    np.testing.assert_allclose(one, bc.act(X[:1])[0])


def test_same_seed_same_policy_and_t_actions_use_all_rows():
    demos, _, _ = _linear_demos(n=8, t=6)
    a = BehaviorCloning(n_epochs=3, seed=5).fit(demos)
    b = BehaviorCloning(n_epochs=3, seed=5).fit(demos)
    X = np.zeros((3, 3))
    np.testing.assert_array_equal(a.act(X), b.act(X))
    full = Trajectories(states=demos.states, actions=np.concatenate([demos.actions, demos.actions[:, -1:]], axis=1))
    assert BehaviorCloning(n_epochs=1).fit(full).n_samples_ == 8 * 6
    assert a.n_samples_ == 8 * 5


def test_as_ppo_carries_the_cloned_weights():
    import gymnasium as gym

    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0)
    rng = np.random.default_rng(1)
    states = rng.uniform(-1, 1, size=(5, 11, 3))
    demos = Trajectories(states=states, actions=np.clip(-2 * states[:, :-1, 2:3], -2, 2))
    bc = BehaviorCloning(n_epochs=5, normalize=False).fit(demos, env.observation_space, env.action_space)
    model = bc.as_ppo(env, n_steps=64, batch_size=32)
    obs = rng.uniform(-1, 1, size=(4, 3)).astype(np.float32)
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], bc.act(obs), atol=1e-6)
    with pytest.raises(ValueError, match="normalize=False"):
        BehaviorCloning(n_epochs=1).fit(demos).as_ppo(env)
    assert isinstance(gym.spaces.Box(-1, 1), gym.spaces.Box)


def test_bad_input():
    with pytest.raises(ValueError, match="actions"):
        BehaviorCloning().fit(Trajectories(states=np.zeros((2, 3, 2))))
    with pytest.raises(ValueError, match="not fitted"):
        BehaviorCloning().act(np.zeros(2))
    with pytest.raises(ValueError, match="activation"):
        BehaviorCloning(activation="sigmoid").fit(_linear_demos(n=2, t=3)[0])
    demos = _linear_demos(n=2, t=3)[0]
    bc = BehaviorCloning(n_epochs=1).fit(demos)
    with pytest.raises(ValueError, match="shape"):
        bc.act(np.zeros(4))
    import gymnasium as gym

    with pytest.raises(ValueError, match="observation_space"):
        BehaviorCloning(n_epochs=1).fit(demos, gym.spaces.Box(-1, 1, (5,)))


def test_act_rejects_non_finite_observations():
    bc = BehaviorCloning(n_epochs=1).fit(_linear_demos(n=2, t=3)[0])
    with pytest.raises(ValueError, match="observations must be finite"):
        bc.act(np.array([np.nan, 0.0, 0.0]))


def test_empty_or_mismatched_demonstrations_are_rejected():
    one_state = Trajectories(states=np.zeros((2, 1, 3)), actions=np.zeros((2, 0, 2)))
    with pytest.raises(ValueError, match="no \\(state, action\\) pairs"):  # used to be a ZeroDivisionError
        BehaviorCloning(n_epochs=1).fit(one_state)
    with pytest.raises(ValueError, match="at least one dimension"):
        BehaviorCloning(n_epochs=1).fit(Trajectories(states=np.zeros((2, 3, 3)), actions=np.zeros((2, 2, 0))))
    # arrays replaced after the Trajectories was built: 5 action rows for 2 demonstrations used to
    # be paired silently with the wrong states
    demos = _linear_demos(n=2, t=3)[0]
    demos.actions = np.zeros((5, 2, 2))
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 3 or 2, m\)"):
        BehaviorCloning(n_epochs=1).fit(demos)
    demos.actions = np.zeros((2, 2))
    with pytest.raises(ValueError, match="states must be"):
        BehaviorCloning(n_epochs=1).fit(demos)
    demos.actions = np.full((2, 2, 2), np.nan)
    with pytest.raises(ValueError, match="finite"):
        BehaviorCloning(n_epochs=1).fit(demos)


def test_bad_settings_and_spaces_are_value_errors():
    import gymnasium as gym

    demos = _linear_demos(n=2, t=3)[0]
    bad = [({"net_arch": 64}, "net_arch"), ({"n_epochs": "a"}, "n_epochs must be an integer"),
           ({"n_epochs": 1.5}, "n_epochs must be an integer"), ({"learning_rate": "x"}, "learning_rate"),
           ({"ent_weight": None}, "ent_weight"), ({"seed": None}, "seed must be an integer"),
           ({"log_std_init": float("nan")}, "log_std_init")]
    for kwargs, message in bad:
        with pytest.raises(ValueError, match=message):
            BehaviorCloning(**{"n_epochs": 1, **kwargs}).fit(demos)
    with pytest.raises(ValueError, match="observation_space must be a gymnasium.spaces.Box"):
        BehaviorCloning(n_epochs=1).fit(demos, "box")
    with pytest.raises(ValueError, match="action_space must be a gymnasium.spaces.Box"):
        BehaviorCloning(n_epochs=1).fit(demos, None, gym.spaces.Discrete(3))
    bc = BehaviorCloning(n_epochs=1).fit(demos)
    with pytest.raises(ValueError, match="numeric array"):
        bc.act("ab")


def test_predict_draws_from_the_gaussian_unless_deterministic():
    import torch

    demos, _, _ = _linear_demos(n=8, t=6)
    bc = BehaviorCloning(n_epochs=3, seed=5).fit(demos)
    X = np.zeros((200, 3))
    np.testing.assert_array_equal(bc.predict(X)[0], bc.act(X))
    torch.manual_seed(0)
    drawn = bc.predict(X, deterministic=False)[0]
    spread = (drawn - bc.act(X)).std(axis=0)
    np.testing.assert_allclose(spread, bc.action_std(), rtol=0.25)  # the learned std, not zero


def test_linear_policy_reaches_the_minimizer_of_the_bc_objective():
    """net_arch=() makes the Gaussian policy linear, a = W o + c with state-independent log-std, so the
    documented objective -1/n sum log N(a_i; W o_i + c, diag s^2) - w_ent H + w_l2 ||theta||^2 (theta:
    W, c, log s, and the value head, which only the penalty sees and is therefore 0 at the optimum) is
    smooth in 10 unknowns: scipy's BFGS gives its minimizer independently. Full-batch Adam must end there."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(3)
    K, b = np.array([[1.5, -0.7, 0.3], [-0.2, 0.4, 1.0]]), np.array([0.3, -0.5])
    states = rng.uniform(-1, 1, size=(20, 11, 3))
    actions = states[:, :-1] @ K.T + b + np.array([0.2, 0.4]) * rng.normal(size=(20, 10, 2))
    obs, act = states[:, :-1].reshape(-1, 3), actions.reshape(-1, 2)
    ent, l2 = 0.3, 0.02

    def objective(th):
        W, c, log_s = th[:6].reshape(2, 3), th[6:8], th[8:10]
        r = act - obs @ W.T - c
        nll = np.mean(np.sum(log_s + 0.5 * np.log(2 * np.pi) + 0.5 * r**2 * np.exp(-2 * log_s), axis=1))
        entropy = np.sum(log_s + 0.5 * np.log(2 * np.pi * np.e))
        return nll - ent * entropy + l2 * np.sum(th**2)

    th = minimize(objective, np.zeros(10), method="BFGS", options={"gtol": 1e-10}).x
    bc = BehaviorCloning(net_arch=(), n_epochs=300, batch_size=len(obs), learning_rate=5e-2, ent_weight=ent,
                         l2_weight=l2, log_std_init=0.0, normalize=False, seed=0).fit(Trajectories(states=states, actions=actions))
    X = rng.uniform(-1, 1, (50, 3))
    np.testing.assert_allclose(bc.act(X), X @ th[:6].reshape(2, 3).T + th[6:8], atol=1e-4)
    np.testing.assert_allclose(bc.action_std(), np.exp(th[8:10]), rtol=1e-4)
    # with the entropy bonus the std sits above the residual spread (the w_ent = 0 stationarity point)
    r = act - obs @ th[:6].reshape(2, 3).T - th[6:8]
    assert np.all(bc.action_std() > np.sqrt(np.mean(r**2, axis=0)))


def test_observation_standardization_uses_the_training_statistics():
    demos, _, _ = _linear_demos(n=6, t=9, seed=4)
    obs = demos.states[:, :-1].reshape(-1, 3) * [1.0, 10.0, 0.1] + [0.0, 5.0, -2.0]
    scaled = Trajectories(states=np.concatenate([obs.reshape(6, 8, 3), np.zeros((6, 1, 3))], axis=1),
                          actions=demos.actions)
    bc = BehaviorCloning(n_epochs=1).fit(scaled)
    np.testing.assert_allclose(bc.obs_mean_, obs.mean(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(bc.obs_std_, obs.std(axis=0), rtol=1e-12)
    raw = BehaviorCloning(n_epochs=1, normalize=False).fit(scaled)
    np.testing.assert_array_equal(raw.obs_mean_, np.zeros(3))
    np.testing.assert_array_equal(raw.obs_std_, np.ones(3))
