"""Goal-conditioned variants (iocgym.envs.goal_wrappers): the GoalEnv contract and SAC + HER."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import iocgym  # noqa: F401  (registers the environments)

warnings.filterwarnings("ignore")
GOAL_IDS = ["iocgym/KukaLetterWritingGoal-v0", "iocgym/BaxterMailDeliveryGoal-v0"]


def _rollout(env, seed, n):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    steps = []
    for _ in range(n):
        nxt, r, term, trunc, info = env.step(env.action_space.sample())
        steps.append((nxt, r, term, trunc, info))
        if term or trunc:
            break
    return obs, steps


@pytest.mark.parametrize("env_id", GOAL_IDS)
@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_compute_reward_and_flags_reproduce_step(env_id, reward_type):
    from gymnasium_robotics.core import GoalEnv

    env = gym.make(env_id, reward_type=reward_type)
    base = env.unwrapped
    assert isinstance(base, GoalEnv)
    assert set(env.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    obs, steps = _rollout(env, seed=3, n=40)
    assert env.observation_space.contains(obs)
    for nxt, r, term, trunc, info in steps:
        # the GoalEnv contract: reward == compute_reward(achieved, desired, info)
        assert r == base.compute_reward(nxt["achieved_goal"], nxt["desired_goal"], info)
        assert term == base.compute_terminated(nxt["achieved_goal"], nxt["desired_goal"], info)
        assert base.compute_truncated(nxt["achieved_goal"], nxt["desired_goal"], info) is False
    # HER relabels a batch at once: the vectorized reward equals the per-sample one
    A = np.stack([s[0]["achieved_goal"] for s in steps])
    D = np.roll(A, 3, axis=0)  # goals achieved at other steps, as "future" relabelling draws them
    infos = np.array([s[4] for s in steps], dtype=object)
    batch = base.compute_reward(A, D, infos)
    assert batch.shape == (len(steps),)
    np.testing.assert_array_equal(batch, [base.compute_reward(a, d, i) for a, d, i in zip(A, D, infos)])
    # a 2-D batch (n, k) keeps its shape (the dense reward's info values were flattened to (n k,))
    n = len(steps) // 2 * 2
    grid = base.compute_reward(A[:n].reshape(2, n // 2, -1), D[:n].reshape(2, n // 2, -1), infos[:n].reshape(2, n // 2))
    np.testing.assert_array_equal(grid, batch[:n].reshape(2, n // 2))
    flags = base.compute_truncated(A[:n].reshape(2, n // 2, -1), D[:n].reshape(2, n // 2, -1), infos[:n].reshape(2, n // 2))
    assert flags.shape == (2, n // 2) and not flags.any()
    env.close()


def test_kuka_dense_goal_reward_is_the_base_env_reward():
    goal, base = gym.make("iocgym/KukaLetterWritingGoal-v0"), gym.make("iocgym/KukaLetterWriting-v0")
    g_obs, _ = goal.reset(seed=11)
    b_obs, _ = base.reset(seed=11)
    np.testing.assert_array_equal(g_obs["observation"], b_obs)
    rng = np.random.default_rng(0)
    for _ in range(25):
        a = rng.uniform(-1, 1, size=goal.action_space.shape).astype(np.float32)
        go, gr, gt, _, gi = goal.step(a)
        bo, br, bt, _, bi = base.step(a)
        np.testing.assert_array_equal(go["observation"], bo)
        assert gr == pytest.approx(br, rel=1e-12, abs=1e-12) and gt == bt
        # the goals are the tip and the target the base env reports
        np.testing.assert_allclose(go["achieved_goal"][:2], bi["tip"])
        np.testing.assert_allclose(go["desired_goal"][:2], bi["target"])
    goal.close(), base.close()


def test_baxter_goal_is_met_by_the_scripted_demonstrator_of_the_intended_mode():
    from iocgym.envs.baxter_mail_delivery import MailDeliveryDemonstrator

    for mode in (0, 2):
        env = gym.make("iocgym/BaxterMailDeliveryGoal-v0")
        demo = MailDeliveryDemonstrator(env, seed=mode)
        obs, info = env.reset(seed=5, options={"mode": mode})
        want = np.zeros(2)
        want[0 if mode == 0 else 1] = 1.0
        np.testing.assert_array_equal(obs["desired_goal"][2:], [1.0, *want])
        r, term, trunc = -1.0, False, False
        while not (term or trunc):
            obs, r, term, trunc, info = env.step(demo.act(obs["observation"]))
        assert term and info["is_success"] and r == 0.0
        assert info["executed_mode"] == mode  # the base env agrees the intended mode was executed
        assert obs["achieved_goal"][2] == 1.0
        env.close()


def test_sac_with_her_trains_on_a_goal_env():
    from stable_baselines3 import HerReplayBuffer

    from iocgym.agents.baselines.sb3 import SB3Agent

    agent = SB3Agent("sac", env_id="iocgym/BaxterMailDeliveryGoal-v0", total_timesteps=160, n_eval_episodes=2,
                     hyperparams={"learning_starts": 80, "batch_size": 32, "env_kwargs": {"max_episode_steps": 40}})
    agent.fit()
    assert isinstance(agent.model_.replay_buffer, HerReplayBuffer)
    assert agent.model_._n_updates > 0  # gradient steps on relabelled goals happened
    res = agent.evaluate()
    assert res.successes is not None and res.lengths.max() <= 40
    obs, _ = gym.make("iocgym/BaxterMailDeliveryGoal-v0").reset(seed=0)
    assert agent.act(obs).shape == (4,)


def test_bad_options():
    with pytest.raises(ValueError, match="reward_type"):
        gym.make("iocgym/BaxterMailDeliveryGoal-v0", reward_type="shaped")
    with pytest.raises(ValueError, match="distance_threshold"):
        gym.make("iocgym/KukaLetterWritingGoal-v0", distance_threshold=0.0)


def test_compute_reward_accepts_the_empty_info_slots_of_sb3_buffers():
    env = gym.make("iocgym/KukaLetterWritingGoal-v0").unwrapped
    a = np.zeros((2, 3))
    d = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    r = env.compute_reward(a, d, np.array([{}, {}], dtype=object))  # HER pre-fills infos with {}
    np.testing.assert_allclose(r, [0.0, -env.tracking_weight * 1e-4])
    env.close()


def test_rejected_mode_leaves_the_goal_env_usable():
    def first_step(env):
        obs, _ = env.reset(seed=0)
        return obs, env.step(np.zeros(4))[:2]

    fresh = first_step(gym.make("iocgym/BaxterMailDeliveryGoal-v0").unwrapped)
    env = gym.make("iocgym/BaxterMailDeliveryGoal-v0").unwrapped
    env.reset(seed=0)
    for mode in (5, -1, 1.7):
        with pytest.raises(ValueError, match="mode must be an integer 0, 1 or 2"):
            env.reset(options={"mode": mode})
    assert env.mode in (0, 1, 2)
    env.step(np.zeros(4))  # the intended mode's goal is still defined
    (obs, (nxt, r)), (obs0, (nxt0, r0)) = first_step(env), fresh
    assert r == r0
    for k in obs:
        np.testing.assert_array_equal(obs[k], obs0[k])
        np.testing.assert_array_equal(nxt[k], nxt0[k])


def test_kuka_goal_env_render_without_mode_and_bad_render_mode():
    env = gym.make("iocgym/KukaLetterWritingGoal-v0", duration=0.5).unwrapped
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()
    with pytest.raises(ValueError, match="render_mode must be one of"):
        gym.make("iocgym/KukaLetterWritingGoal-v0", render_mode="bogus")


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: the closed forms of the class docstrings evaluated on hand-made goal pairs.


def test_kuka_sparse_reward_needs_contact_and_the_distance_threshold():
    """0 if the tip is in contact (n < contact_distance, 1 mm) and within 5 mm in the board plane, else -1."""
    env = gym.make("iocgym/KukaLetterWritingGoal-v0", reward_type="sparse").unwrapped
    d = np.zeros(3)
    cases = [((0.003, 0.0035, 0.0005), 0.0), ((0.003, 0.0035, 0.0015), -1.0), ((0.004, 0.0035, 0.0), -1.0),
             ((-0.0049, 0.0, -0.001), 0.0)]
    for a, r in cases:
        assert env.compute_reward(np.array(a), d, {}) == r, a
    np.testing.assert_array_equal(env.compute_reward(np.array([c[0] for c in cases]), np.zeros((4, 3)), [{}] * 4),
                                  [c[1] for c in cases])
    dense = gym.make("iocgym/KukaLetterWritingGoal-v0").unwrapped
    a = np.array([0.003, -0.004, 0.002])
    assert dense.compute_reward(a, d, {"reward_effort": -0.25}) == pytest.approx(-(1e4 * 25e-6 + 1.0) - 0.25)
    env.close(), dense.close()


def test_baxter_goal_reward_closed_forms():
    """sparse: 0 iff the mail is in a box within BOX_OPENING sqrt(2) (0.0707 m) of the desired box and both
    via flags match; dense: -(plane distance) - 0.5 per unmet flag; terminated iff in a box."""
    sparse = gym.make("iocgym/BaxterMailDeliveryGoal-v0").unwrapped
    dense = gym.make("iocgym/BaxterMailDeliveryGoal-v0", reward_type="dense").unwrapped
    d = np.array([0.6, 0.2, 1.0, 0.0, 1.0])
    cases = [((0.6 + 0.06, 0.2, 1.0, 0.0, 1.0), 0.0, -0.06), ((0.6 + 0.045, 0.2 + 0.045, 1.0, 0.0, 1.0), 0.0, -0.045 * np.sqrt(2)),
             ((0.6 + 0.075, 0.2, 1.0, 0.0, 1.0), -1.0, -0.075), ((0.6, 0.2, 1.0, 1.0, 1.0), -1.0, -0.5),
             ((0.6, 0.2 - 0.03, 0.0, 1.0, 0.0), -1.0, -0.03 - 1.5)]
    for a, r_sparse, r_dense in cases:
        a = np.array(a)
        assert sparse.compute_reward(a, d, {}) == r_sparse, a
        assert dense.compute_reward(a, d, {}) == pytest.approx(r_dense, abs=1e-12), a
        assert sparse.compute_terminated(a, d, {}) == (a[2] == 1.0)
    sparse.close(), dense.close()


def test_kuka_goal_height_is_measured_from_the_desired_goal():
    """Fetch convention for HER: desired = achieved is a success and has no lift penalty, lifted
    or not; a letter target (n = 0) keeps the base env's contact test; info=None is no effort."""
    env = gym.make("iocgym/KukaLetterWritingGoal-v0", reward_type="sparse").unwrapped
    dense = gym.make("iocgym/KukaLetterWritingGoal-v0").unwrapped
    lifted = np.array([0.02, 0.05, 0.004])  # 4 mm above the board (contact_distance 1 mm)
    on_board = np.array([0.02, 0.05, 0.0])
    assert env.compute_reward(lifted, lifted, {}) == 0.0
    assert env.compute_reward(lifted, on_board, {}) == -1.0
    assert env.compute_reward(on_board + [0.003, 0, 0], on_board, {}) == 0.0  # 3 mm off, within 5 mm
    batch = np.stack([lifted, on_board])
    np.testing.assert_array_equal(env.compute_reward(batch, batch, [{}, {}]), [0.0, 0.0])
    assert dense.compute_reward(lifted, lifted, None) == 0.0
    expected = -(dense.tracking_weight * 0.0 + dense.lift_weight * 1.0)
    assert dense.compute_reward(lifted, on_board, None) == pytest.approx(expected)
    env.close()
    dense.close()
