"""KukaAllegroWriting-v0: the composed arm + hand model, the start pose, writing on a tilting board."""

import mujoco
import numpy as np
import pytest

from iocgym.envs import allegro_model as am
from iocgym.envs.kuka_allegro_writing import PALM_OFFSET, KukaAllegroWritingEnv, build_spec


def test_composed_model_keeps_the_hand_kinematics():
    model = build_spec().compile()
    data = mujoco.MjData(model)
    assert model.nu == 7 + 16 and model.opt.timestep == am.TIMESTEP
    rng = np.random.default_rng(0)
    q = rng.uniform(am.JOINT_RANGES[:, 0], am.JOINT_RANGES[:, 1])
    for name, value in zip(am.JOINT_NAMES, q):
        data.qpos[model.jnt_qposadr[model.joint(f"hand_{name}").id]] = value
    data.qpos[model.jnt_qposadr[model.joint("joint2").id]] = 0.7
    mujoco.mj_kinematics(model, data)
    palm = model.body("hand_palm").id
    R, p = data.xmat[palm].reshape(3, 3), data.xpos[palm]
    flange = model.site("flange").id
    np.testing.assert_allclose(p, data.site_xpos[flange] + data.site_xmat[flange].reshape(3, 3)[:, 2] * PALM_OFFSET, atol=1e-12)
    tips = am.fingertip_positions(q)
    for f in am.FINGERS:
        np.testing.assert_allclose(R.T @ (data.site(f"hand_{f}_tip").xpos - p), tips[f], atol=1e-9)


def test_start_pose_puts_the_pen_on_the_word_start():
    env = KukaAllegroWritingEnv()
    env.reset(seed=0)
    tip = env.pen_tip_board()
    np.testing.assert_allclose(tip[:2], env.word_path[0], atol=1e-3)
    assert abs(tip[2]) < 1e-3
    env.close()


@pytest.mark.parametrize("tilt", [None, {"amplitude_deg": 10.0, "period": 2.0}])
def test_writing_keeps_the_pen_on_the_board(tilt):
    env = KukaAllegroWritingEnv(horizon=200, tilt=tilt)
    env.reset(seed=0)
    contact, heights = [], []
    for _ in range(200):
        _, _, terminated, _, info = env.step(np.zeros(3))
        assert not terminated
        contact.append(info["contact"])
        heights.append(info["pen_tip"][2])
    assert np.mean(contact) > 0.9  # the compliance absorbs the tilt the arm is not told about
    assert np.max(np.abs(heights)) < 0.01
    env.close()


def test_bad_input():
    with pytest.raises(ValueError, match="unknown word"):
        KukaAllegroWritingEnv(word="hello")
    with pytest.raises(ValueError, match="unknown tilt key"):
        KukaAllegroWritingEnv(tilt={"speed": 1})
    env = KukaAllegroWritingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array([np.nan, 0, 0]))
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"letter": "e"})
    env.close()


def _first_step(env):
    obs, _ = env.reset(seed=0)
    return obs, *env.step(np.array([0.3, -0.2, 0.1]))[:2]


def test_rejected_reset_options_change_nothing():
    fresh = _first_step(KukaAllegroWritingEnv(horizon=20))
    env = KukaAllegroWritingEnv(horizon=20)
    env.reset(seed=0)
    bad = [({"word_height": np.nan}, "word_height must be a finite number"), ({"word_height": 0.0}, "positive word height"),
           ({"word_height": None}, "word_height must be a finite number, got None"), ({"word_height": 5.0}, "out of reach"),
           ({"height": 0.02}, r"unknown reset option\(s\) \['height'\]; allowed: tilt, word, word_height"),
           ({"word": "hello", "tilt": {"amplitude_deg": 5.0}}, "unknown word"),
           ({"tilt": {"axis": [np.inf, 0, 0]}}, "finite non-zero 3-vector axis"), ({"tilt": "abc"}, "tilt must be None or a dict")]
    for options, match in bad:
        with pytest.raises(ValueError, match=match):
            env.reset(options=options)
        assert env.word_height == 0.03 and env.word_name == "heee" and env._tilt is None
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(options="abc")
    for x, y in zip(_first_step(env), fresh):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("kwargs, match", [
    ({"horizon": 0}, "horizon must be a whole number >= 2"),
    ({"horizon": 1}, "horizon must be a whole number >= 2"),
    ({"horizon": -5}, "horizon must be a whole number >= 2"),
    ({"arm_stiffness": np.nan}, "arm_stiffness"),
    ({"normal_stiffness": -1.0}, "normal_stiffness"),
    ({"press_depth": np.inf}, "press_depth"),
    ({"action_scale": np.nan}, "action_scale"),
    ({"word_height": 5.0}, "out of reach"),
    ({"tilt": {"axis": [np.inf, 0.0, 0.0]}}, "finite non-zero 3-vector axis"),
    ({"render_mode": "bogus"}, "render_mode must be one of"),
    ({"height": 0}, "height must be a whole number of pixels >= 1"),
])
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KukaAllegroWritingEnv(**kwargs)


def test_render_without_render_mode_warns_and_returns_none():
    env = KukaAllegroWritingEnv(horizon=20)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()


def test_horizon_is_a_whole_number_of_steps():
    for bad in (2.7, 0, True):
        with pytest.raises(ValueError, match="horizon must be a whole number >= 2"):
            KukaAllegroWritingEnv(horizon=bad)


def test_reset_options_apply_to_their_episode_only():
    env = KukaAllegroWritingEnv(horizon=20)
    fresh = _first_step(env)
    _, info = env.reset(seed=0, options={"word_height": 0.02, "tilt": {"amplitude_deg": 5.0}})
    assert info["tilt"] and env.word_height == 0.02
    _, info = env.reset(seed=0)  # the constructor's task again
    assert not info["tilt"] and env.word_height == 0.03
    for x, y in zip(_first_step(env), fresh):
        np.testing.assert_array_equal(x, y)


def test_frame_size_is_width_and_height():
    env = KukaAllegroWritingEnv(horizon=5, render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    assert env.render().shape == (48, 64, 3)
    env.close()


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: the docstring's reward, preview and episode-end rules recomputed from info,
# obs and the word path (linear interpolation of its samples at s = t / horizon).


def _word_at(path, k, horizon):
    s = np.clip(np.asarray(k, dtype=float) / horizon, 0.0, 1.0) * (len(path) - 1)
    return np.stack([np.interp(s, np.arange(len(path)), path[:, j]) for j in range(2)], axis=-1)


def test_reward_terms_and_preview_are_the_documented_formulas():
    """reward = -(|tip_xy - ref_xy| / word_height)^2 - lift_penalty [no tip force]; obs 19-30 are the
    next 6 word points minus the tip; a residual action of +1 along the normal lifts the pen."""
    horizon = 40
    env = KukaAllegroWritingEnv(horizon=horizon)
    env.reset(seed=0)
    word = env.word_path
    lifted_seen = contact_seen = 0
    for t in range(1, 25):
        a = np.array([0.2, -0.1, 1.0 if 10 <= t < 18 else 0.0])  # raise the reference 2 cm for a while
        obs, reward, term, trunc, info = env.step(a)
        tip = env.pen_tip_board()
        np.testing.assert_allclose(info["pen_tip"], tip, atol=1e-15)
        np.testing.assert_allclose(obs[14:17], tip, atol=1e-15)
        ref = _word_at(word, t, horizon)
        np.testing.assert_allclose(info["reference"], ref, atol=1e-15)
        err = np.linalg.norm(tip[:2] - ref)
        lifted = info["normal_force"] <= 0.0
        assert info["tracking_error"] == pytest.approx(err, rel=1e-12)
        assert info["reward_tracking"] == pytest.approx(-(err / 0.03) ** 2, rel=1e-12)
        assert info["reward_lift"] == -1.0 * lifted and info["contact"] == (not lifted)
        assert reward == pytest.approx(-(err / 0.03) ** 2 - lifted, rel=1e-12)
        np.testing.assert_allclose(obs[19:31], (_word_at(word, t + 1 + np.arange(6), horizon) - tip[:2]).ravel(), atol=1e-15)
        assert obs[18] == pytest.approx(t / horizon)
        lifted_seen += lifted
        contact_seen += not lifted
    assert lifted_seen > 0 and contact_seen > 0
    env.close()


def test_episode_truncates_after_exactly_horizon_steps():
    env = KukaAllegroWritingEnv(horizon=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(3))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    env.close()


def test_arm_stiffness_is_tangential_and_normal_stiffness_along_the_board_normal():
    """The stiffness the arm controller is given: arm_stiffness in the board plane, normal_stiffness
    along its normal (the nominal board's axes), for the controller's reference ``ctrl``."""
    env = KukaAllegroWritingEnv(horizon=5, arm_stiffness=1200.0, normal_stiffness=250.0)
    env.reset(seed=0)
    seen = []
    original = env.controller.torque

    def spy(data, x_ref, K, **kw):
        seen.append(np.array(K, dtype=float))
        return original(data, x_ref, K, **kw)

    env.controller.torque = spy
    env.step(np.zeros(3))
    R = env.data.xmat[env.model.body("board").id].reshape(3, 3)  # the nominal board (no tilt)
    assert seen
    for K in seen:
        np.testing.assert_allclose(K @ R[:, 2], 250.0 * R[:, 2], atol=1e-9)
        np.testing.assert_allclose(K @ R[:, 0], 1200.0 * R[:, 0], atol=1e-9)
        np.testing.assert_allclose(K @ R[:, 1], 1200.0 * R[:, 1], atol=1e-9)
    env.close()
