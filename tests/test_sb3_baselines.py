"""SB3 baselines (iocgym.agents.baselines.sb3) and the quick ``iocgym bench sb3`` run."""

from __future__ import annotations

import inspect
import warnings

import gymnasium as gym
import numpy as np
import pytest

from iocgym.agents import make
from iocgym.agents.baselines import sb3 as sb3mod
from iocgym.agents.baselines.sb3 import SB3Agent, evaluate_callable_policy, load_hyperparams, load_hyperparams_file
from iocgym.agents.protocols import Policy

warnings.filterwarnings("ignore", category=UserWarning)


class Bandit(gym.Env):
    """One-step task with a closed-form optimum: reward -(a - 0.5)^2, success if |a - 0.5| < 0.15."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._obs = self.np_random.uniform(-1, 1, size=1).astype(np.float32)
        return self._obs, {}

    def step(self, action):
        err = float(action[0]) - 0.5
        return self._obs, -err**2, True, False, {"is_success": abs(err) < 0.15}


def _manual_returns(agent, env_fn, seeds):
    out = []
    for s in seeds:
        env = env_fn()
        obs, _ = env.reset(seed=int(s))
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(agent.act(obs))
            total += float(r)
            done = term or trunc
        out.append(total)
    return np.array(out)


def test_shipped_table_is_versioned_and_every_key_is_a_real_sb3_argument():
    import stable_baselines3 as sb3

    table = load_hyperparams_file()
    assert isinstance(table["version"], str)
    classes = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}
    for algo, cls in classes.items():
        allowed = set(inspect.signature(cls.__init__).parameters) | sb3mod.META_KEYS
        for env_id, params in table[algo].items():
            bad = set(params) - allowed
            assert not bad, f"[{algo}.{env_id!r}] has keys SB3 {cls.__name__} does not take: {bad}"
            assert params.get("n_timesteps", table[algo]["default"]["n_timesteps"]) > 0


def test_env_table_is_merged_over_the_default():
    table = load_hyperparams_file()
    params, version = load_hyperparams("ppo", "iocgym/InvertedPendulum-v0")
    assert version == table["version"]
    assert params["learning_rate"] == table["ppo"]["iocgym/InvertedPendulum-v0"]["learning_rate"]
    assert params["clip_range"] == table["ppo"]["default"]["clip_range"] or "clip_range" in table["ppo"]["iocgym/InvertedPendulum-v0"]
    fallback, _ = load_hyperparams("sac", "Some/Unknown-v9")
    assert fallback == table["sac"]["default"]
    with pytest.raises(ValueError, match="unknown algorithm"):
        load_hyperparams("dqn", "x")


def test_schedules_activation_and_noise_are_built():
    space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    kw = sb3mod._build_kwargs("td3", {"learning_rate": "lin_1e-3", "policy_kwargs": {"activation_fn": "relu"},
                                      "noise_type": "normal", "noise_std": 0.5}, space)
    assert kw["learning_rate"](0.5) == pytest.approx(5e-4) and kw["learning_rate"](1.0) == pytest.approx(1e-3)
    import torch

    assert kw["policy_kwargs"]["activation_fn"] is torch.nn.ReLU
    np.testing.assert_allclose(kw["action_noise"]._sigma, [1.0])  # 0.5 x half-range 2
    with pytest.raises(ValueError, match="activation_fn"):
        sb3mod._build_kwargs("ppo", {"policy_kwargs": {"activation_fn": "swish"}}, space)
    with pytest.raises(ValueError, match="off-policy"):
        sb3mod._build_kwargs("ppo", {"noise_type": "normal"}, space)


def test_ppo_with_vecnormalize_fixed_seed_evaluation_save_load_and_threads(tmp_path):
    import torch

    seen_threads = []
    from stable_baselines3.common.callbacks import BaseCallback

    class Threads(BaseCallback):
        def _on_step(self):
            seen_threads.append(torch.get_num_threads())
            return True

    before = torch.get_num_threads()
    agent = SB3Agent("ppo", env_id="Pendulum-v1", total_timesteps=512, n_threads=1, n_eval_episodes=3, eval_points=2,
                     hyperparams={"n_envs": 2, "n_steps": 128, "batch_size": 64, "normalize": True})
    agent.fit(callback=Threads())
    assert set(seen_threads) == {1} and torch.get_num_threads() == before
    assert agent.timesteps_ == 512 and agent.normalizer_ is not None
    assert isinstance(agent, Policy) and isinstance(agent.policy, Policy)
    assert len(agent.curve_.eval_means) == 2 and len(agent.curve_.train_returns) == 2  # 2 x 200-step episodes
    res = agent.evaluate()
    # episode i starts from reset(seed=10000 + i): a hand-written rollout with those seeds agrees
    manual = _manual_returns(agent, lambda: gym.make("Pendulum-v1"), res.seeds)
    np.testing.assert_allclose(res.returns, manual, rtol=1e-6)
    assert res.success_rate != res.success_rate  # NaN: Pendulum-v1 reports no success
    # frozen statistics: evaluating again (and after save/load) gives the same numbers
    np.testing.assert_array_equal(agent.evaluate().returns, res.returns)
    loaded = SB3Agent.load(agent.save(tmp_path / "ppo"))
    np.testing.assert_allclose(loaded.evaluate().returns, res.returns, rtol=1e-6)
    with pytest.raises(FileNotFoundError):
        SB3Agent.load(tmp_path / "nothing")


def test_same_seed_same_agent():
    kw = dict(env_id="Pendulum-v1", total_timesteps=200, n_eval_episodes=1,
              hyperparams={"learning_starts": 100, "batch_size": 32, "policy_kwargs": {"net_arch": [32, 32]}})
    a = SB3Agent("sac", seed=3, **kw).fit().evaluate()
    b = SB3Agent("sac", seed=3, **kw).fit().evaluate()
    np.testing.assert_array_equal(a.returns, b.returns)


def test_sac_learns_the_bandit_optimum_and_reports_success():
    agent = SB3Agent("sac", env_id="bandit", env_factory=Bandit, total_timesteps=1500, n_eval_episodes=20,
                     hyperparams={"learning_starts": 200, "batch_size": 64, "learning_rate": 3e-3})
    agent.fit()
    # closed form: the optimal action is 0.5 for every observation
    actions = agent.act(np.linspace(-1, 1, 11, dtype=np.float32)[:, None])
    np.testing.assert_allclose(actions[:, 0], 0.5, atol=0.15)
    res = agent.evaluate()
    assert res.success_rate >= 0.9 and res.mean > -0.0225


def test_callable_policy_evaluation_matches_manual_rollouts():
    act = lambda obs: np.clip(-2.0 * np.asarray(obs)[..., 2:3], -2, 2)  # noqa: E731  damping controller
    res = evaluate_callable_policy(act, lambda: gym.make("Pendulum-v1"), seeds=range(5, 8))

    class A:
        def act(self, obs):
            return act(obs)

    np.testing.assert_allclose(res.returns, _manual_returns(A(), lambda: gym.make("Pendulum-v1"), [5, 6, 7]), rtol=1e-6)
    with pytest.raises(ValueError, match="consecutive"):
        evaluate_callable_policy(act, lambda: gym.make("Pendulum-v1"), seeds=[1, 3])


def test_registry_and_bad_input():
    agent = make("sb3-td3", quick=True, env_id="Pendulum-v1")
    assert isinstance(agent, SB3Agent) and agent.algo == "td3" and agent.quick
    with pytest.raises(ValueError, match="not fitted"):
        SB3Agent().evaluate()
    with pytest.raises(ValueError, match="environment id"):
        SB3Agent().fit()
    with pytest.raises(ValueError, match="n_threads"):
        SB3Agent(env_id="Pendulum-v1", n_threads=0).fit()
    with pytest.raises(ValueError, match="normalize"):
        SB3Agent(env_id="Pendulum-v1", total_timesteps=10, hyperparams={"normalize": {"bogus": 1}}).fit()


def test_pendulum_reference_is_the_value_iteration_expert_return():
    from iocgym.benchmarks.sb3 import reference_return
    from iocgym.datasets.pendulum import solve_pendulum

    import iocgym  # noqa: F401

    name, value = reference_return("iocgym/InvertedPendulum-v0", n_episodes=3, seed=500)
    # independent: roll the expert out with the model itself from the env's initial states
    expert = solve_pendulum()
    model = expert.model
    X0 = np.stack([gym.make("iocgym/InvertedPendulum-v0").reset(seed=500 + i)[0] for i in range(3)])
    states, actions = expert.rollout(X0, 100)
    costs = model.state_cost(states[:, :-1].reshape(-1, 2)) + model.control_cost(actions.reshape(-1, 1))
    assert "value-iteration" in name
    assert value == pytest.approx(-costs.reshape(3, 100).sum(axis=1).mean(), rel=1e-6)


def test_floor_returns_roll_the_pendulum_model_with_zero_and_seeded_uniform_torques():
    """Independent truth: the pendulum's own dynamics and costs, with u = 0 and with the torques a
    Box seeded like the floor's draws (the seed of episode i, one sample per step)."""
    from gymnasium import spaces

    from iocgym.benchmarks.sb3 import floor_returns, zero_action
    from iocgym.core.pendulum import PendulumModel

    import iocgym  # noqa: F401

    floors = floor_returns("iocgym/InvertedPendulum-v0", n_episodes=3, seed=77)
    model = PendulumModel()
    box = spaces.Box(-model.max_torque, model.max_torque, (1,), np.float64)
    for name, draw in (("zero action", lambda _box: np.zeros(1)), ("random actions", lambda b: b.sample())):
        expected = []
        for i in range(3):
            x = gym.make("iocgym/InvertedPendulum-v0").unwrapped
            x.reset(seed=77 + i)
            state, total = np.asarray(x.state, dtype=float), 0.0
            box.seed(77 + i)
            for _ in range(100):  # the registered episode length
                u = np.clip(draw(box), -model.max_torque, model.max_torque)
                total -= float(model.state_cost(state[None])[0] + model.control_cost(u[None])[0])
                state = model.step(state[None], u[None], clip_action=False)[0]
            expected.append(total)
        np.testing.assert_allclose(floors[name].returns, expected, rtol=1e-9)
        assert list(floors[name].lengths) == [100] * 3 and floors[name].successes is None
    # zero clipped into a box that excludes it; only Box spaces have one
    box = spaces.Box(np.array([0.5, -2.0]), np.array([1.0, -1.0]), dtype=np.float64)
    np.testing.assert_array_equal(zero_action(box), [0.5, -1.0])
    with pytest.raises(ValueError, match="Box"):
        zero_action(spaces.Discrete(3))
    short = floor_returns("iocgym/InvertedPendulum-v0", n_episodes=2, seed=77, env_kwargs={"max_episode_steps": 7})
    assert [list(r.lengths) for r in short.values()] == [[7, 7], [7, 7]]
    np.testing.assert_array_less(floors["zero action"].returns[:2], short["zero action"].returns)  # costs >= 0
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="n_episodes must be an integer >= 1"):
            floor_returns("iocgym/InvertedPendulum-v0", n_episodes=bad)


def test_resume_reruns_cell_files_written_before_cells_kept_their_env_kwargs(tmp_path):
    """The floor rows run on the agents' env_kwargs: a stored cell without them is not reused."""
    from iocgym.benchmarks.sb3 import _read_cell, _write_cell

    task = {"agent": "sb3-ppo", "env_id": "iocgym/InvertedPendulum-v0", "quick": True, "seed": 0, "n_eval": 2}
    path = tmp_path / "cell.json"
    cell = {"algo": "PPO", "env": task["env_id"], "mean return": -1.0}
    _write_cell(path, task, cell)
    assert _read_cell(path, task) is None
    _write_cell(path, task, {**cell, "env_kwargs": {"max_episode_steps": 50}})
    assert _read_cell(path, task)["env_kwargs"] == {"max_episode_steps": 50}
    assert _read_cell(path, {**task, "seed": 1}) is None  # other settings


def test_quick_sb3_benchmark_on_the_pendulum(tmp_path):
    from iocgym.benchmarks.common import BenchmarkConfig
    from iocgym.benchmarks.sb3 import floor_returns, run

    import iocgym  # noqa: F401

    res = run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                              options={"envs": "iocgym/InvertedPendulum-v0", "n_eval": 3}))
    assert [r["algo"] for r in res.rows] == ["PPO", "SAC", "zero action", "random actions"]
    for r in res.rows:
        assert r["eval episodes"] == 3 and np.isfinite(r["mean return"])
        assert r["vs reference"] == pytest.approx((r["mean return"] - r["reference"]) / abs(r["reference"]))
    assert [r["timesteps"] > 0 for r in res.rows] == [True, True, False, False]
    floors = floor_returns("iocgym/InvertedPendulum-v0", 3)  # the agents' env_kwargs here are none
    assert [r["mean return"] for r in res.rows[2:]] == [floors["zero action"].mean, floors["random actions"].mean]
    no_floors = run(BenchmarkConfig(out=tmp_path / "nf", quick=True, progress=False, agents=["sb3-ppo"],
                                    options={"envs": "iocgym/InvertedPendulum-v0", "n_eval": 2, "floors": False}))
    assert [r["algo"] for r in no_floors.rows] == ["PPO"]
    assert (tmp_path / "table.md").is_file() and (tmp_path / "curve_InvertedPendulum-v0.png").is_file()
    with pytest.raises(ValueError, match="unknown environment"):
        run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"envs": "iocgym/Nope-v0"}))
    with pytest.raises(ValueError, match="not an SB3Agent"):
        run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, agents=["sb3-bc"]))
    # refused before any training starts
    for bad, match in (({"timesteps": -5}, "timesteps must be a positive integer"),
                       ({"scale_envs": {"iocgym/InvertedPendulum-v0": -1}}, "scale_envs needs a positive number"),
                       ({"scale_envs": {"iocgym/InvertedPendulum-v0": "x"}}, "scale_envs needs a positive number")):
        with pytest.raises(ValueError, match=match):
            run(BenchmarkConfig(out=tmp_path / "bad", quick=True, progress=False, options=bad))
        assert not (tmp_path / "bad").exists()


def test_periodic_features_wrapper_and_act_on_base_observations():
    import iocgym  # noqa: F401
    from iocgym.agents.baselines.sb3 import PeriodicFeatures

    env = PeriodicFeatures(gym.make("iocgym/InvertedPendulum-v0"), indices=[0])
    obs, _ = env.reset(seed=1)
    raw = env.unwrapped.state
    np.testing.assert_allclose(obs, [np.cos(raw[0]), np.sin(raw[0]), raw[1]])
    assert env.observation_space.shape == (3,)
    with pytest.raises(ValueError, match="indices"):
        PeriodicFeatures(gym.make("iocgym/InvertedPendulum-v0"), indices=[5])
    wrapper = {"class": "iocgym.agents.baselines.sb3:PeriodicFeatures", "kwargs": {"indices": [0]}}
    agent = SB3Agent("ppo", env_id="iocgym/InvertedPendulum-v0", quick=True, n_eval_episodes=2,
                     hyperparams={"env_wrapper": wrapper}).fit()
    res = agent.evaluate()
    # act() takes the base env's (angle, velocity) observation: hand rollouts on the bare env agree
    np.testing.assert_allclose(res.returns, _manual_returns(agent, lambda: gym.make("iocgym/InvertedPendulum-v0"),
                                                            res.seeds), rtol=1e-6)


def test_demo_renders_a_rollout_to_gif_and_mp4(tmp_path, capsys):
    import imageio.v3 as iio

    from iocgym.cli import main

    out = tmp_path / "roll.gif"
    assert main(["demo", "iocgym/InvertedPendulum-v0", "--steps", "6", "--out", str(out)]) == 0
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 7 and frames.shape[-1] == 3  # the reset frame + 6 steps
    mp4 = tmp_path / "roll.mp4"
    assert main(["demo", "iocgym/InvertedPendulum-v0", "--steps", "3", "--out", str(mp4)]) == 0
    assert mp4.stat().st_size > 0
    assert main(["demo", "iocgym/InvertedPendulum-v0", "--out", str(tmp_path / "x.avi")]) == 2
    assert main(["demo", "iocgym/Nope-v0", "--out", str(out)]) == 2
    assert main(["demo", "iocgym/InvertedPendulum-v0", "--agent", "ensemble-ioc", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("iocgym: error:") == 3 and "Traceback" not in err


def test_act_and_predict_run_under_the_agents_thread_count():
    import torch

    from iocgym.agents.baselines.sb3 import SB3Agent

    seen = []

    class Stub:
        def act(self, obs):
            seen.append(torch.get_num_threads())
            return obs

        def predict(self, obs, *args):
            seen.append(torch.get_num_threads())
            return obs, None

    agent = SB3Agent(n_threads=1)
    agent.model_, agent._policy = object(), Stub()
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        agent.act(np.zeros(2))
        agent.predict(np.zeros(2))
        assert seen == [1, 1] and torch.get_num_threads() == 2  # restored after each call
    finally:
        torch.set_num_threads(before)


def test_reward_only_normalization_evaluates(tmp_path):
    # VecNormalize(norm_obs=False) has no obs_rms: evaluation and save/load must still work and
    # agree with a hand-written rollout of the raw env
    agent = SB3Agent("ppo", env_id="Pendulum-v1", total_timesteps=256, n_eval_episodes=2, eval_points=0,
                     hyperparams={"n_envs": 2, "n_steps": 64, "batch_size": 64,
                                  "normalize": {"norm_obs": False, "norm_reward": True}}).fit()
    res = agent.evaluate()
    np.testing.assert_allclose(res.returns, _manual_returns(agent, lambda: gym.make("Pendulum-v1"), res.seeds), rtol=1e-6)
    loaded = SB3Agent.load(agent.save(tmp_path / "ppo"))
    np.testing.assert_allclose(loaded.evaluate().returns, res.returns, rtol=1e-6)


# ---------------------------------------------------------------------------- bad input
_TINY_PPO = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}


@pytest.fixture(scope="module")
def tiny_agents():
    """Two 64-step PPO agents on the pendulum (its table adds PeriodicFeatures): plain and with VecNormalize."""
    import iocgym  # noqa: F401

    plain = SB3Agent("ppo", env_id="iocgym/InvertedPendulum-v0", total_timesteps=64, n_eval_episodes=1,
                     hyperparams={**_TINY_PPO, "normalize": False}).fit()
    normed = SB3Agent("ppo", env_id="iocgym/InvertedPendulum-v0", total_timesteps=64, n_eval_episodes=1,
                      hyperparams={**_TINY_PPO, "normalize": True}).fit()
    return plain, normed


@pytest.mark.parametrize("budget", [0, -1, 2.5, "abc", "64", True, float("nan")])
def test_bad_training_budgets_are_rejected(budget):
    with pytest.raises(ValueError, match="total_timesteps must be an integer >= 1"):
        SB3Agent("ppo", env_id="Pendulum-v1", total_timesteps=budget).fit()
    # fit(total_timesteps=0) used to fall back silently to the table's budget
    with pytest.raises(ValueError, match="total_timesteps must be an integer >= 1"):
        SB3Agent("ppo", env_id="Pendulum-v1").fit(total_timesteps=budget)


def test_bad_settings_hyperparams_and_env_ids_are_value_errors():
    env = "Pendulum-v1"
    with pytest.raises(ValueError, match=r"unknown ppo hyperparameter\(s\) \['bogus'\]; allowed: .*'n_steps'"):
        SB3Agent("ppo", env_id=env, total_timesteps=64, hyperparams={"bogus": 1}).fit()
    with pytest.raises(ValueError, match=r"\['tau'\]"):  # a SAC argument given to PPO
        SB3Agent("ppo", env_id=env, total_timesteps=64, hyperparams={"tau": 0.1}).fit()
    with pytest.raises(ValueError, match="set on SB3Agent itself"):
        SB3Agent("ppo", env_id=env, total_timesteps=64, hyperparams={"seed": 3}).fit()
    with pytest.raises(ValueError, match="hyperparams must be a dict"):
        SB3Agent("ppo", env_id=env, total_timesteps=64, hyperparams=[1]).fit()
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'; allowed: ppo, sac, td3"):
        SB3Agent("dqn", env_id=env, total_timesteps=64).fit()
    with pytest.raises(ValueError, match="n_threads must be an integer >= 1"):
        SB3Agent("ppo", env_id=env, n_threads="x").fit()
    with pytest.raises(ValueError, match="seed must be an integer"):
        SB3Agent("ppo", env_id=env, total_timesteps=64, seed="x").fit()
    with pytest.raises(ValueError, match="n_envs must be an integer >= 1"):
        SB3Agent("ppo", env_id=env, total_timesteps=64, hyperparams={"n_envs": "abc"}).fit()
    with pytest.raises(ValueError, match="'lin_X'"):
        SB3Agent("ppo", env_id=env, total_timesteps=64, hyperparams={"learning_rate": "lin_abc"}).fit()
    with pytest.raises(ValueError, match="unknown environment id 'iocgym/Nope-v0'"):
        SB3Agent("ppo", env_id="iocgym/Nope-v0", total_timesteps=64, hyperparams=_TINY_PPO).fit()
    with pytest.raises(ValueError, match="env_wrapper 'no_such_module_xyz:W' cannot be imported"):
        SB3Agent("ppo", env_id=env, total_timesteps=64, hyperparams={"env_wrapper": "no_such_module_xyz:W"}).fit()
    with pytest.raises(ValueError, match="not fitted"):
        SB3Agent().act(np.zeros(2))


def test_act_checks_the_base_observation_shape_and_values(tiny_agents):
    agent = tiny_agents[0]
    assert agent.model_.observation_space.shape == (3,)  # PeriodicFeatures: (cos q, sin q, qdot)
    assert agent.act(np.zeros(2)).shape == (1,) and agent.act(np.zeros((4, 2))).shape == (4, 1)
    # a 3-vector used to pass the wrapper silently (its last entry dropped)
    for bad in (np.zeros(3), np.zeros((4, 3)), 0.0, "abc"):
        with pytest.raises(ValueError, match=r"observations must have shape \(2,\) or \(n, 2\)"):
            agent.act(bad)
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="n_episodes must be an integer >= 1"):
        agent.evaluate(n_episodes="abc")


def test_same_seed_same_parameters_at_a_tiny_budget():
    import iocgym  # noqa: F401

    def params(seed):
        agent = SB3Agent("ppo", env_id="iocgym/InvertedPendulum-v0", total_timesteps=64, seed=seed,
                         hyperparams=_TINY_PPO).fit()
        return np.concatenate([p.detach().numpy().ravel() for p in agent.model_.policy.parameters()])

    a = params(4)
    np.testing.assert_array_equal(a, params(4))
    assert not np.array_equal(a, params(5))


@pytest.mark.parametrize("verbose", [0, 1])
def test_fit_leaves_no_log_folder_and_verbose_still_prints(verbose, tmp_path, monkeypatch, capsys):
    """SB3's default logger makes an empty ``SB3-<date>`` folder in the temporary directory per fit."""
    import tempfile

    import iocgym  # noqa: F401

    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    SB3Agent("ppo", env_id="iocgym/InvertedPendulum-v0", total_timesteps=64, verbose=verbose,
             hyperparams=_TINY_PPO).fit()
    assert list(tmp_path.iterdir()) == []
    printed = capsys.readouterr().out
    assert ("total_timesteps" in printed) == (verbose >= 1)


def test_save_refuses_a_file_and_a_resave_leaves_no_stale_normalizer(tiny_agents, tmp_path):
    plain, normed = tiny_agents
    assert plain.normalizer_ is None and normed.normalizer_ is not None
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        plain.save(target)
    assert target.read_text() == "keep me"
    folder = tmp_path / "agent"
    normed.save(folder)
    plain.save(folder)  # the normalized agent's vecnormalize.pkl used to survive and be loaded
    assert SB3Agent.load(folder).normalizer_ is None
    assert not (folder / "vecnormalize.pkl").exists()
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
    normed.save(folder)
    loaded = SB3Agent.load(folder)
    assert loaded.normalizer_ is not None
    obs = np.array([0.3, -0.2])
    np.testing.assert_allclose(loaded.act(obs), normed.act(obs), rtol=1e-6)


def test_load_gives_clear_errors_for_corrupt_missing_or_mixed_files(tiny_agents, tmp_path):
    import json
    import shutil

    plain, normed = tiny_agents
    good = plain.save(tmp_path / "good")
    meta = json.loads((good / "agent.json").read_text())

    def variant(name, **files):
        folder = tmp_path / name
        shutil.copytree(good, folder)
        for fname, content in files.items():
            path = folder / fname.replace("_", ".")
            path.unlink() if content is None else path.write_bytes(content)
        return folder

    cases = {
        "not json": (dict(agent_json=b"{not json"), "is not valid JSON"),
        "not utf-8": (dict(agent_json=b"\xff\xfe\x00"), "is not valid JSON"),
        "a list": (dict(agent_json=b"[1, 2]"), "holds a JSON list"),
        "foreign": (dict(agent_json=b'{"algo": "ppo"}'), r"lacks key\(s\)"),
        "bad algo": (dict(agent_json=json.dumps({**meta, "algo": "dqn"}).encode()), "unknown algorithm 'dqn'"),
        "bad type": (dict(agent_json=json.dumps({**meta, "seed": "x"}).encode()), "'seed' has the wrong type"),
        "unknown env": (dict(agent_json=json.dumps({**meta, "env_id": "iocgym/Nope-v0"}).encode()),
                        "unknown environment id"),
        "corrupt zip": (dict(model_zip=b"garbage"), "does not match agent.json"),
    }
    for name, (files, message) in cases.items():
        with pytest.raises(ValueError, match=message):
            SB3Agent.load(variant(name.replace(" ", "-"), **files))
    with pytest.raises(FileNotFoundError, match="no model.zip") as info:
        SB3Agent.load(variant("no-zip", model_zip=None))
    assert isinstance(info.value, ValueError)
    with pytest.raises(ValueError, match="holds no agent.json"):
        SB3Agent.load(variant("no-json", agent_json=None))
    with pytest.raises(ValueError, match="folder path"):
        SB3Agent.load(None)
    # a folder written before agent.json listed its files: the algorithm must still match the zip
    legacy = {k: v for k, v in meta.items() if k != "files"}
    with pytest.raises(ValueError, match="cannot be loaded as the SAC model"):
        SB3Agent.load(variant("old-sac", agent_json=json.dumps({**legacy, "algo": "sac"}).encode()))
    old = variant("old-ok", agent_json=json.dumps(legacy).encode())
    np.testing.assert_allclose(SB3Agent.load(old).act(np.zeros(2)), plain.act(np.zeros(2)), rtol=1e-6)


def test_load_keeps_the_constructor_settings_and_a_failed_refit_keeps_the_fit(tiny_agents, tmp_path):
    from sklearn.base import clone

    plain, _ = tiny_agents
    loaded = SB3Agent.load(plain.save(tmp_path / "agent"))
    for name in ("total_timesteps", "hyperparams", "quick", "eval_points", "verbose"):
        assert loaded.get_params()[name] == plain.get_params()[name], name
    assert clone(loaded).get_params()["hyperparams"] == plain.hyperparams  # a clone would train as the original
    assert SB3Agent.load(plain.set_params(total_timesteps=np.int64(64)).save(tmp_path / "np")).total_timesteps == 64
    plain.set_params(total_timesteps=64)
    env_id, model = loaded.env_id_, loaded.model_
    with pytest.raises(ValueError, match="unknown environment id 'NoSuchEnv-v9'"):
        loaded.fit("NoSuchEnv-v9")
    assert loaded.env_id_ == env_id and loaded.model_ is model  # not pointed at the failed env
