"""``iocgym/ImageToMotionWriting-v0``: the Baxter arm executes 147-D motions and draws them (thesis 5.6)."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import iocgym  # noqa: F401
from iocgym.core.baxter_kinematics import ARM_JOINTS
from iocgym.datasets import image_motion as im
from iocgym.datasets.uji import load_uji
from iocgym.envs.image_to_motion_writing import (
    MOTION_CENTER,
    MOTION_SCALE,
    ImageToMotionWritingEnv,
    action_to_motion,
    motion_to_action,
)

IMAGE_MSE_BOUND = 2e-3
"""Per-pixel MSE (images in [0, 1]) between a dataset image and what the simulated arm draws with
that sample's motion; measured ~1e-4 - 4e-4 (servo tracking error ~0.1-0.3 mm on a 10 cm letter,
a 28-pixel image has 3.6 mm pixels)."""


@pytest.fixture(scope="module")
def synthetic_pairs():
    """Pairs built from the single-stroke novel symbols (no UJI needed)."""
    paths = im.novel_symbol_paths()
    names = ["square", "triangle", "Sigma"]
    return im.generate_pairs([paths[n][0] for n in names], labels=names)


@pytest.fixture(scope="module")
def uji_pairs(uji_v1_dir):
    chars = load_uji(1, root=uji_v1_dir, writers=["w03"])
    return im.build_image_motion(chars, n_per_char=1, chars="aeg36", seed=0)


def test_model_constants_agree_with_the_mujoco_model():
    env = ImageToMotionWritingEnv()
    m, d = env.model, env.data
    d.qpos[env._qadr] = im.Q_CENTER
    mujoco.mj_forward(m, d)
    # the pen tip sits at the centre of the writing surface, pen pointing down
    np.testing.assert_allclose(d.site_xpos[env._tip], im.SURFACE_CENTER, atol=2e-5)
    R = d.site_xmat[env._tip].reshape(3, 3)
    np.testing.assert_allclose(R[:, 2], -im.SURFACE_NORMAL, atol=1e-4)
    # the surface geom's top face is the writing plane
    g = m.geom("surface").id
    assert d.geom_xpos[g][2] + m.geom_size[g][2] == pytest.approx(im.SURFACE_CENTER[2], abs=1e-9)
    # the effort weight of the iLQR is the joint-space inertia of this model at Q_CENTER
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    dof = [m.jnt_dofadr[m.joint(f"left_{j}").id] for j in ARM_JOINTS]
    np.testing.assert_allclose(M[np.ix_(dof, dof)], im.INERTIA_CENTER, atol=1e-4)
    env.close()


def test_action_motion_conversion():
    a = np.random.default_rng(0).uniform(-1, 1, im.MOTION_DIM)
    np.testing.assert_allclose(motion_to_action(action_to_motion(a)), a, atol=1e-12)
    # the centre motion holds the arm at Q_CENTER
    np.testing.assert_allclose(im.motions_to_joints(MOTION_CENTER[None])[0], np.broadcast_to(im.Q_CENTER, (im.N_STEPS, 7)),
                               atol=1e-12)
    assert MOTION_SCALE.shape == (im.MOTION_DIM,) and np.all(MOTION_SCALE > 0)


def _execute_sample(env, pairs, i):
    env.reset(options={"index": i})
    obs, reward, terminated, truncated, info = env.step(motion_to_action(pairs.motions[i]).astype(np.float32))
    return obs, reward, terminated, truncated, info


def test_executing_a_samples_motion_reproduces_its_image(synthetic_pairs):
    pairs = synthetic_pairs
    env = ImageToMotionWritingEnv(pairs=pairs, symbols="all")
    assert np.abs(motion_to_action(pairs.motions)).max() < 1.0  # the data set fits the action box
    for i in range(len(pairs)):
        obs, reward, terminated, truncated, info = _execute_sample(env, pairs, i)
        assert terminated and not truncated
        np.testing.assert_array_equal(obs, np.round(pairs.images[i] * 255).astype(np.uint8))
        mse = float(np.mean((info["drawn_image"] - pairs.images[i]) ** 2))
        assert mse < IMAGE_MSE_BOUND, (pairs.labels[i], mse)
        path_rmse = np.sqrt(np.mean(np.sum((info["path"] - pairs.paths[i]) ** 2, axis=1)))
        assert path_rmse < 1e-3
        assert info["off_surface"] < 5e-4 and info["ink_fraction"] == 1.0
        # reward = -pixel squared error - off-surface penalty, computed independently
        expected = -np.sum((info["drawn_image"].astype(np.float64) - pairs.images[i]) ** 2) - 1000.0 * np.mean(np.abs(info["height"]))
        assert reward == pytest.approx(expected, rel=1e-9)
    env.close()


def test_executing_uji_samples_reproduces_their_images(uji_pairs):
    env = ImageToMotionWritingEnv(pairs=uji_pairs, symbols="all")
    assert np.abs(motion_to_action(uji_pairs.motions)).max() < 1.0
    for i in range(len(uji_pairs)):
        _, _, _, _, info = _execute_sample(env, uji_pairs, i)
        assert np.mean((info["drawn_image"] - uji_pairs.images[i]) ** 2) < IMAGE_MSE_BOUND
    env.close()


def test_pen_above_the_surface_draws_nothing_and_is_penalized():
    env = ImageToMotionWritingEnv(symbols="novel")
    env.reset(seed=0)
    # lift the pen: bend the shoulder (s1) up by 0.1 rad for the whole motion
    motion = MOTION_CENTER.copy()
    motion[1 * 21:1 * 21 + 20] -= 0.1
    _, reward, _, _, info = env.step(motion_to_action(motion).astype(np.float32))
    assert info["ink_fraction"] == 0.0 and info["drawn_image"].max() == 0.0
    assert info["off_surface"] > 0.02
    target = info["target_image"].astype(np.float64)
    assert reward == pytest.approx(-np.sum(target**2) - 1000.0 * info["off_surface"])
    env.close()


def test_pushing_into_the_surface_is_stopped_by_contact():
    env = ImageToMotionWritingEnv(symbols="novel")
    env.reset(seed=0)
    motion = MOTION_CENTER.copy()
    motion[1 * 21:1 * 21 + 20] += 0.05  # the straight-down target lies ~4 cm below the surface
    _, _, _, _, info = env.step(motion_to_action(motion).astype(np.float32))
    # the arm is placed at the first posture (pen 2.7 cm inside the desk): contact pushes the pen
    # out within a few recorded samples, and the servo then presses it on the board
    assert info["height"][0] < -0.02
    assert np.abs(info["height"][5:]).max() < 1e-3
    assert info["ink_fraction"] > 0.9
    env.close()


def test_the_kinematic_writing_cost_is_the_negative_reward(synthetic_pairs):
    """``im.writing_cost`` (what the posterior search minimizes) against the simulated env's reward."""
    env = ImageToMotionWritingEnv(symbols="novel")
    _, info = env.reset(seed=0, options={"index": 0})
    target = info["target_image"].astype(np.float64)
    cost = im.writing_cost(target)
    lifted = synthetic_pairs.motions[0].copy()
    lifted[1 * 21 + 20] -= 0.05  # the shoulder turns over the motion: the pen rises to ~2.8 cm
    for motion in (synthetic_pairs.motions[0], synthetic_pairs.motions[1], lifted):
        _, reward, _, _, info = env.step(motion_to_action(motion).astype(np.float32))
        assert np.allclose(action_to_motion(motion_to_action(motion)), motion)  # no action clipping involved
        assert -reward == pytest.approx(cost(motion[None])[0], rel=0.01, abs=0.5)  # the servo path is 0.1-0.3 mm off
    assert info["ink_fraction"] < 0.9 and info["off_surface"] > 0.005  # the lifted one left the board
    env.close()


def test_a_motion_driven_into_the_board_writes_off_its_kinematic_path(synthetic_pairs):
    """Why ``im.writing_cost`` charges depth: the env's board stops the pen and friction drags it, so
    the image drawn by forward kinematics is not what the env writes (the search had exploited that)."""
    env = ImageToMotionWritingEnv(symbols="novel")
    _, info = env.reset(seed=0, options={"index": 0})
    target = info["target_image"].astype(np.float64)
    gaps, executed, kinematic = [], [], []
    for push in (0.0, 0.01):  # the shoulder turns into the board over the motion: 0 / ~4.9 mm deep at the end
        motion = synthetic_pairs.motions[0].copy()
        motion[1 * 21 + 20] += push
        drawn = env.written_image(motion)[0].astype(np.float64)
        fk = im.draw_images(motion[None], ink_threshold=im.INK_THRESHOLD)[0].astype(np.float64)
        gaps.append(np.sum((drawn - fk) ** 2))
        executed.append(np.sum((drawn - target) ** 2))
        kinematic.append(im.writing_cost(target, penetration_weight=0.0)(motion[None])[0])
    assert im.writing_paths(motion[None])[1].min() < -0.004
    assert gaps[0] < 1.0 and gaps[1] > 20.0  # on the surface the env writes the kinematic image; pressed it does not
    assert kinematic[1] < 0.5 * executed[1]  # without the depth term the pressed motion looks far better than it writes
    assert im.writing_cost(target)(motion[None])[0] > executed[1]  # with it, no better than it writes
    env.close()


def test_reset_options_and_observation_types():
    env = ImageToMotionWritingEnv(symbols="novel", observation_dtype="float32")
    obs, info = env.reset(seed=0, options={"index": 3, "occlusion": 1})
    assert info["label"] == "Sigma" and info["occluded_quadrant"] == 1 and info["source"] == "novel"
    assert obs.dtype == np.float32 and obs.shape == (28, 28)
    assert obs[:14, 14:].max() == 0.0
    np.testing.assert_array_equal(obs[14:], info["target_image"][14:])
    obs, info = env.reset(options={"symbols": "digits", "index": 0})
    assert info["label"].isdigit()
    obs, info = env.reset(options={"symbols": "letters", "occlusion": "random"})
    assert info["label"].isalpha() and 0 <= info["occluded_quadrant"] <= 3
    for bad in ({"index": 10**6}, {"symbols": "greek"}, {"occlusion": 7}, {"colour": 1}):
        with pytest.raises(ValueError):
            env.reset(options=bad)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(5))
    with pytest.raises(ValueError, match="observation_dtype"):
        ImageToMotionWritingEnv(observation_dtype="int16")
    env.close()


def test_steps_are_deterministic_and_render_shows_the_drawing():
    env = gym.make("iocgym/ImageToMotionWriting-v0", symbols="novel", render_mode="rgb_array")
    env.reset(seed=4)
    before = env.render()
    action = motion_to_action(MOTION_CENTER + 0.02 * np.random.default_rng(1).normal(size=147) * (np.arange(147) % 21 < 20))
    r1 = env.step(action.astype(np.float32))[1]
    after = env.render()
    env.reset(seed=4)
    r2 = env.step(action.astype(np.float32))[1]
    r3 = env.step(action.astype(np.float32))[1]  # again without a reset: a fresh attempt, same target
    assert r1 == r2 == r3
    assert before.shape == after.shape == (360, 480, 3) and before.dtype == np.uint8
    assert np.any(before != after)
    env.close()


def test_rejected_reset_options_change_nothing():
    def first_step(env):
        obs, info = env.reset(seed=0)
        return obs, info["index"], env.step(np.zeros(147, dtype=np.float32))[1]

    fresh = first_step(ImageToMotionWritingEnv())
    env = ImageToMotionWritingEnv()
    env.reset(seed=0)
    bad = [({"symbols": "greek"}, "symbols must be one of"), ({"symbols": ["letters"]}, "symbols must be one of"),
           ({"symbols": "digits", "index": 10**6}, "index"), ({"symbols": "novel", "occlusion": 7}, "occlusion")]
    for options, match in bad:
        with pytest.raises(ValueError, match=match):
            env.reset(options=options)
        assert env._set == "letters"
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(options="abc")
    env.step(np.zeros(147, dtype=np.float32))
    obs, index, reward = first_step(env)
    np.testing.assert_array_equal(obs, fresh[0])
    assert (index, reward) == fresh[1:]


def test_render_arguments():
    with pytest.raises(ValueError, match="render_mode must be one of"):
        ImageToMotionWritingEnv(render_mode="bogus")
    for kwargs in ({"width": 0}, {"height": -2}):
        with pytest.raises(ValueError, match="pixels >= 1"):
            ImageToMotionWritingEnv(render_mode="rgb_array", **kwargs)
    env = ImageToMotionWritingEnv(symbols="novel")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env = ImageToMotionWritingEnv(symbols="novel", render_mode="rgb_array", width=1024, height=96)
    env.reset(seed=0)
    assert env.render().shape == (96, 1024, 3)  # wider than MuJoCo's default 640-pixel framebuffer
    env.close()


def test_no_ink_beyond_the_desk_or_under_it():
    """The surface height is that of an infinite plane; ink needs the desk under the tip."""
    from iocgym.envs.image_to_motion_writing import DESK_HALF_UV, DESK_THICKNESS

    env = ImageToMotionWritingEnv(symbols="novel")
    u = np.linspace(-0.02, 0.02, 9)
    on = np.column_stack([u, np.zeros_like(u)])
    h = np.full(len(u), -0.001)  # pressed 1 mm: ink on the desk
    assert sum(len(s) for s in env.drawn_strokes(on, h)) == len(u)
    beyond = on + [DESK_HALF_UV[0] + 0.05, 0.0]  # past the desk's edge, at the same height
    assert env.drawn_strokes(beyond, h) == []
    under = np.full(len(u), -DESK_THICKNESS - 0.05)  # under the desk, inside its footprint
    assert env.drawn_strokes(on, under) == []
    env.close()


# ---------------------------------------------------------------- mutation-audit additions


def test_ink_fraction_is_the_share_of_the_path_below_the_ink_threshold(synthetic_pairs):
    """``ink_fraction`` = mean(height < 1.5 mm) (the documented ``ink_threshold``), on a motion whose
    pen rises steadily from the surface to ~2.8 cm, so the share depends on the threshold."""
    env = ImageToMotionWritingEnv(symbols="novel")
    env.reset(seed=0, options={"index": 0})
    motion = synthetic_pairs.motions[0].copy()
    motion[1 * 21 + 20] -= 0.05  # the shoulder turns over the motion: the pen rises
    _, _, _, _, info = env.step(motion_to_action(motion).astype(np.float32))
    h = info["height"]
    share = np.mean(h < 1.5e-3)
    assert 0.02 < share < 0.9 and np.mean(h < 3e-3) > share  # the threshold matters here
    assert info["ink_fraction"] == pytest.approx(share, abs=1e-12)
    env.close()
