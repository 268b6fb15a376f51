"""Smoke suite over every registered ``iocgym/`` environment.

Run it alone with ``python -m pytest tests/test_env_smoke.py``. For each id: gymnasium's
``check_env`` (render check included), Stable-Baselines3's ``check_env``, seeded determinism of
a 50-step random rollout, a pickle round trip, the ``rgb_array`` frame shape, and ``close()``.
"""

from __future__ import annotations

import gc
import pickle
import sys
import warnings

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator
import numpy as np
import pytest

import iocgym  # noqa: F401  (registers the environments)
from iocgym.envs import env_ids

IDS = env_ids()


def _rollout(env: gym.Env, seed: int, n_steps: int = 50) -> tuple[list, list]:
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    observations, rewards = [obs], []
    for _ in range(n_steps):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        observations.append(obs)
        rewards.append(float(reward))
        if terminated or truncated:
            obs, _ = env.reset()
            observations.append(obs)
    return observations, rewards


def _flat(observations: list) -> np.ndarray:
    return np.concatenate([gym.spaces.flatten(gym.spaces.Box(-np.inf, np.inf, np.shape(o)), o)
                           if not isinstance(o, dict) else np.concatenate([np.ravel(v) for v in o.values()])
                           for o in observations])


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, render_mode="rgb_array").unwrapped
    # check_env makes one env per declared render mode; "human" needs a display (GLFW window),
    # which headless CI does not have, so only the offscreen modes are exercised here.
    env.metadata = {**env.metadata, "render_modes": [m for m in env.metadata["render_modes"] if m != "human"]}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(env, skip_render_check=False)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id)
    # SB3 calls compute_reward on what it is given; gymnasium 1.x wrappers do not forward it
    target = env.unwrapped if hasattr(env.unwrapped, "compute_reward") else env
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(target, warn=False)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_rollouts_are_identical(env_id):
    a, b = gym.make(env_id), gym.make(env_id)
    try:
        obs_a, rew_a = _rollout(a, seed=123)
        obs_b, rew_b = _rollout(b, seed=123)
        np.testing.assert_array_equal(_flat(obs_a), _flat(obs_b))
        np.testing.assert_array_equal(rew_a, rew_b)
        obs_c, _ = _rollout(a, seed=124)
        assert not np.array_equal(_flat(obs_a), _flat(obs_c))  # the seed matters
        # the same seed repeats its episode in an instance that has run another one (no state
        # such as controller gains or caches leaks from one episode into the next)
        obs_again, rew_again = _rollout(a, seed=123)
        np.testing.assert_array_equal(_flat(obs_a), _flat(obs_again))
        np.testing.assert_array_equal(rew_a, rew_again)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip_gives_an_equivalent_env(env_id):
    # Gymnasium's MuJoCo envs pickle through EzPickle (constructor arguments, not simulator
    # state), so the contract checked is: the unpickled env is a working copy that behaves
    # identically from the same seed.
    env = gym.make(env_id)
    try:
        env.reset(seed=7)
        clone = pickle.loads(pickle.dumps(env))
        out = []
        for e in (env, clone):
            e.reset(seed=11)
            e.action_space.seed(11)
            out.append(e.step(e.action_space.sample()))
        np.testing.assert_array_equal(_flat([out[0][0]]), _flat([out[1][0]]))
        assert out[0][1] == out[1][1]
        clone.close()
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_render_rgb_array_shape_and_close(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and min(frame.shape[:2]) >= 32
    assert frame.std() > 0  # not a blank image
    env.close()
    env.close()  # closing twice is harmless
    env.reset(seed=1)  # a closed env renders again with a new context (it drew black frames)
    assert env.render().std() > 0
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_a_copy_made_mid_episode_continues_it_or_asks_for_a_reset(env_id):
    """Copies of the EzPickle-built KukaLetterWriting envs are rebuilt from the constructor arguments
    (step then asks for a reset; it was an AttributeError); the others carry the episode, after a
    render too (the renderer's GL context is left out)."""
    import copy

    from iocgym.envs.kuka_letter_writing import KukaLetterWritingEnv

    env = gym.make(env_id, render_mode="rgb_array")
    try:
        env.reset(seed=3)
        env.action_space.seed(3)
        env.step(env.action_space.sample())
        env.render()
        clone = copy.deepcopy(env)
        action = env.action_space.sample()
        if isinstance(env.unwrapped, KukaLetterWritingEnv):
            with pytest.raises(RuntimeError, match="call reset"):
                clone.step(action)
            clone.reset(seed=3)
            assert clone.render().std() > 0
        else:
            np.testing.assert_array_equal(clone.render(), env.render())  # the same scene (pose included)
            ours, theirs = env.step(action), clone.step(action)
            np.testing.assert_array_equal(_flat([ours[0]]), _flat([theirs[0]]))
            assert ours[1:4] == theirs[1:4]
        clone.close()
        del clone
        gc.collect()
        assert env.render().std() > 0  # the closed copy's context was current: the original drew black
    finally:
        env.close()


# the envs with a window of their own (the others render rgb_array only, which gymnasium.make
# wraps in its pygame HumanRendering); read off the classes, without making the envs
HUMAN_IDS = [i for i in IDS if "human" in load_env_creator(gym.spec(i).entry_point).metadata["render_modes"]]


@pytest.mark.parametrize("env_id", HUMAN_IDS)
def test_human_render_mode_without_a_display_is_a_clear_error(env_id, monkeypatch):
    # without a display GLFW would abort the whole process in C (an assertion in glfwGetVideoMode)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match=r"render_mode='human' opens a window and needs a display"):
        gym.make(env_id, render_mode="human")


def _readme_env_rows() -> dict[str, str]:
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    return {m.group(1): m.group(2) for m in re.finditer(r"^\| `(iocgym/[A-Za-z]+-v\d)` \| [^|]+ \| ([^|]+) \|", text, re.M)}


@pytest.mark.parametrize("env_id", IDS)
def test_readme_env_table_states_the_default_spaces(env_id):
    cell = _readme_env_rows()[env_id]  # every registered id has a row
    env = gym.make(env_id)
    action, observation = cell.split(" / ")
    low, high = np.unique(env.action_space.low), np.unique(env.action_space.high)
    assert f"`Box{env.action_space.shape}`" in action and f"[{low[0]:g}, {high[0]:g}]" in action
    if isinstance(env.observation_space, gym.spaces.Dict):
        for key, space in env.observation_space.spaces.items():
            assert f"`{key}` {space.shape}" in observation, (key, observation)
    else:
        assert f"`Box{env.observation_space.shape}`" in observation
    env.close()


def test_the_egl_default_is_set_on_linux_only(monkeypatch):
    """MuJoCo refuses to import with MUJOCO_GL=egl on macOS and Windows: iocgym's modules had set it
    everywhere, breaking every MuJoCo env (Gymnasium's too) there."""
    import os
    import sys

    from iocgym._gl import default_mujoco_gl

    for platform, expected in (("darwin", None), ("win32", None), ("linux", "egl")):
        monkeypatch.delenv("MUJOCO_GL", raising=False)
        monkeypatch.setattr(sys, "platform", platform)
        default_mujoco_gl()
        assert os.environ.get("MUJOCO_GL") == expected, platform
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    default_mujoco_gl()
    assert os.environ["MUJOCO_GL"] == "osmesa"  # the user's choice stays


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_say_what_is_wrong(env_id):
    """A wrong shape names the shape, NaN names NaN (Baxter and ImageToMotion had said only
    "must be a finite array of shape (4,), got (4,)" for a NaN; the pendulum had taken any shape)."""
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    shape = env.action_space.shape
    with pytest.raises(ValueError, match=rf"action must have shape \({shape[0]},\), got \({shape[0] + 1},\)"):
        env.step(np.zeros(shape[0] + 1))
    with pytest.raises(ValueError, match=r"action must have shape .*, got \(1, "):
        env.step(np.zeros((1, *shape)))
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.full(shape, np.nan))
    env.close()


def test_a_terminated_allegro_episode_is_not_stepped_on():
    import mujoco

    from iocgym.envs.allegro_pen_writing import AllegroPenWritingEnv

    env = AllegroPenWritingEnv()
    env.reset(seed=0)
    env.data.qpos[env._pen_qadr + 2] -= 0.05  # the pen tip under the paper: the next step terminates
    env.data.qvel[:] = 0.0
    mujoco.mj_forward(env.model, env.data)
    assert env.step(np.zeros(12))[2]
    with pytest.raises(RuntimeError, match="the episode is over .*call reset"):
        env.step(np.zeros(12))  # it had gone on, charging the through-paper penalty again
    env.reset(seed=0)
    env.step(np.zeros(12))  # a reset starts a new episode
    env.close()


def test_human_rendering_with_an_unreachable_display_is_an_error_not_an_abort():
    """GLFW aborts the process (C assert) when DISPLAY names no server; this is a RuntimeError first."""
    import subprocess

    code = ("import gymnasium as gym, iocgym\n"
            "try:\n    gym.make('iocgym/KukaLetterWriting-v0', render_mode='human')\n"
            "except RuntimeError as exc:\n    print('refused:', exc)\n")
    env = {**__import__("os").environ, "DISPLAY": ":987"}
    env.pop("WAYLAND_DISPLAY", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-1500:]
    assert "refused: render_mode='human' opens a window, but GLFW cannot reach the display ':987'" in out.stdout
