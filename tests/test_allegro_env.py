"""AllegroPenWriting-v0: kinematics against robots.md, the virtual frame, the simulated grasp."""

import mujoco
import numpy as np
import pytest

from iocgym.envs import allegro_model as am
from iocgym.envs.allegro_pen_writing import _TRIPOD_JOINTS, AllegroPenWritingEnv


def test_model_file_is_up_to_date():
    assert am.MODEL_FILE.read_text() == am.build_mjcf()


def test_fingertips_match_the_published_tip_centres():
    # robots.md 4.4: tip-sphere centres in the palm frame (rounded to 0.1 mm there)
    tips = am.fingertip_positions(np.zeros(16))
    np.testing.assert_allclose(tips["ff"], [0, 0.0553, 0.1334], atol=6e-5)
    np.testing.assert_allclose(tips["mf"], [0, 0, 0.1362], atol=6e-5)
    np.testing.assert_allclose(tips["rf"], [0, -0.0553, 0.1334], atol=6e-5)
    q = np.zeros(16)
    q[12] = 1.396
    np.testing.assert_allclose(am.fingertip_positions(q)["th"], [0.1317, 0.0383, -0.0747], atol=6e-5)
    # robots.md 5.3: the reference tripod has all three tip spacings 0.034 m
    t = am.fingertip_positions(am.reference_qpos())
    for a, b in [("th", "ff"), ("ff", "mf"), ("mf", "th")]:
        assert abs(np.linalg.norm(t[a] - t[b]) - 0.034) < 5e-4


def test_mujoco_model_matches_numpy_kinematics_at_random_joints():
    model = mujoco.MjModel.from_xml_path(str(am.MODEL_FILE))
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in am.JOINT_NAMES]
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(am.JOINT_RANGES[:, 0], am.JOINT_RANGES[:, 1])
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        tips = am.fingertip_positions(q)
        for f in am.FINGERS:
            world = data.site(f"{f}_tip").xpos
            palm = am.PALM_ROT.T @ (world - am.PALM_POS)
            np.testing.assert_allclose(palm, tips[f], atol=1e-6)


def test_virtual_frame_is_right_handed_and_orthonormal():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(200, 3, 3))
    origin, R = am.virtual_frame(pts[:, 0], pts[:, 1], pts[:, 2])
    np.testing.assert_allclose(origin, pts.mean(axis=1), atol=1e-12)
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # x axis from thumb to index; z along (p_i - p_t) x (p_m - p_t)
    x = (pts[:, 1] - pts[:, 0]) / np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 0], x, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", R[:, :, 2], np.cross(pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0])) > 0)


def test_degenerate_fingertips_are_a_clear_error():
    with pytest.raises(ValueError, match="collinear"):
        am.virtual_frame(np.zeros(3), np.array([1.0, 0, 0]), np.array([2.0, 0, 0]))
    with pytest.raises(ValueError, match="coincident"):
        am.virtual_frame(np.ones(3), np.ones(3), np.zeros(3))


def _hold(env, q, seconds=0.3):
    action = env.joints_to_action(q[_TRIPOD_JOINTS])
    info = {}
    for _ in range(int(seconds / env.dt)):
        _, _, _, _, info = env.step(action)
    return info


def test_simulated_pen_tip_equals_kappa_free_of_contact():
    env = AllegroPenWritingEnv()
    rng = np.random.default_rng(2)
    checked = 0
    while checked < 4:
        q = am.reference_qpos() + rng.uniform(-0.08, 0.08, 16)
        q = np.clip(q, am.JOINT_RANGES[:, 0], am.JOINT_RANGES[:, 1])
        if am.pen_tip(q)[2] < 0.008:  # keep the pen well above the paper
            continue
        env.reset(seed=0, options={"qpos": q})
        info = _hold(env, q)
        assert info["normal_force"] == 0.0
        q_now = env.data.qpos[env._qadr]
        error = np.linalg.norm(env.pen_tip_position() - env.kappa(q_now))
        assert error < 1e-3, error
        checked += 1
    env.close()


def test_paper_contact_pushes_back_on_the_fingers():
    q = am.reference_qpos()
    # targets that would put the pen tip 4 mm into the paper (gradient steps on kappa's height)
    pressed = q.copy()
    for _ in range(100):
        if am.pen_tip(pressed)[2] < am.PEN_TIP_RADIUS - 0.004:
            break
        grad = np.array([(am.pen_tip(pressed + 1e-6 * e)[2] - am.pen_tip(pressed)[2]) / 1e-6 for e in np.eye(16)])
        grad[~np.isin(np.arange(16), _TRIPOD_JOINTS)] = 0.0
        pressed -= 0.002 * grad / np.linalg.norm(grad)
    assert am.pen_tip(pressed)[2] < am.PEN_TIP_RADIUS - 0.004
    heights, forces = {}, {}
    for paper in (True, False):
        env = AllegroPenWritingEnv(init_noise=0.0)
        if not paper:  # the same hand and targets with the paper made non-colliding
            env.model.geom_contype[env._paper_geom] = 0
            env.model.geom_conaffinity[env._paper_geom] = 0
        env.reset(seed=0, options={"qpos": q})
        info = _hold(env, pressed, seconds=0.5)
        heights[paper] = env.kappa(env.data.qpos[env._qadr])[2]
        forces[paper] = info["normal_force"]
        if paper:
            assert env.pen_tip_position()[2] > am.PEN_TIP_RADIUS - 0.0015  # the paper holds the pen up
        env.close()
    assert forces[True] > 0.05 and forces[False] == 0.0
    # the contact force reaches the fingers: their joints end >= 0.2 mm (in kappa height) higher
    assert heights[True] > heights[False] + 0.0002


def test_bad_actions_and_options():
    env = AllegroPenWritingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.full(12, np.nan))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5))
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"colour": "red"})
    with pytest.raises(ValueError, match="available"):
        env.reset(options={"letter": "Omega", "source": "lasa"})
    env.reset(seed=3)
    a = env.step(np.full(12, 5.0))[0]
    env.reset(seed=3)
    b = env.step(np.ones(12))[0]
    np.testing.assert_array_equal(a, b)  # out-of-range actions are clipped to [-1, 1]
    env.close()


def _first_step(env):
    obs, info = env.reset(seed=0)
    out = env.step(np.full(12, 0.2))
    return obs, info["reference"], out[0], out[1]


def test_rejected_reset_options_change_nothing():
    fresh = _first_step(AllegroPenWritingEnv())
    env = AllegroPenWritingEnv()
    env.reset(seed=0)
    bad = [({"scale": np.nan}, "scale must be a finite number > 0"), ({"scale": 0}, "scale"),
           ({"scale": None}, "scale must be a finite number > 0, got None"), ({"letter": "Zzz"}, "available"),
           ({"scale": 0.03, "qpos": np.zeros(15)}, "qpos")]
    for options, match in bad:
        with pytest.raises(ValueError, match=match):
            env.reset(options=options)
        assert env.scale == 0.025 and env.letter == "GShape"
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(options="abc")
    for x, y in zip(_first_step(env), fresh):
        np.testing.assert_array_equal(x, y)


def test_frame_skip_sets_render_fps():
    assert AllegroPenWritingEnv().metadata["render_fps"] == 100
    env = AllegroPenWritingEnv(frame_skip=5, horizon=4)
    assert env.metadata["render_fps"] == 200 and env.dt == pytest.approx(0.005)
    env.reset(seed=0)
    env.step(np.zeros(12))
    for frame_skip in (0, -1, 2.5):
        with pytest.raises(ValueError, match="frame_skip must be a positive integer"):
            AllegroPenWritingEnv(frame_skip=frame_skip)


@pytest.mark.parametrize("kwargs, match", [
    ({"grasp_stiffness": np.nan}, "grasp_stiffness"),
    ({"grasp_rot_stiffness": 0.0}, "grasp_rot_stiffness"),
    ({"lift_penalty": np.nan}, "lift_penalty"),
    ({"effort": -1.0}, "effort"),
    ({"init_noise": np.inf}, "init_noise"),
    ({"scale": None}, "scale must be a finite number"),
    ({"render_mode": "bogus"}, "render_mode must be one of"),
    ({"width": 0}, "width must be a whole number of pixels >= 1"),
])
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AllegroPenWritingEnv(**kwargs)


def test_render_without_render_mode_warns_and_returns_none():
    env = AllegroPenWritingEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()


def test_horizon_is_a_whole_number_of_steps():
    for bad in (2.7, 1, "200", None):
        with pytest.raises(ValueError, match="horizon must be a whole number >= 2"):
            AllegroPenWritingEnv(horizon=bad)
    env = AllegroPenWritingEnv(horizon=50.0)
    assert env.horizon == 50 and type(env.horizon) is int
    env.close()


def test_reset_options_apply_to_their_episode_only():
    env = AllegroPenWritingEnv(horizon=20)
    obs0, info0 = env.reset(seed=0)
    _, info = env.reset(seed=0, options={"scale": 0.04})
    assert env.scale == 0.04 and not np.allclose(info["reference"], info0["reference"])
    obs, info = env.reset(seed=0)  # the constructor's letter and size again
    assert env.scale == 0.025
    np.testing.assert_array_equal(obs, obs0)
    np.testing.assert_array_equal(info["reference"], info0["reference"])
    # the start tip is over the letter's first point (the letter frame's reference[0])
    np.testing.assert_allclose(obs[32:34], env.reference[0], atol=1e-12)
    env.close()


def test_a_pen_through_the_paper_ends_the_episode():
    """A tip below the sheet's underside (tunnelled through it) terminates, flagged in info."""
    env = AllegroPenWritingEnv()
    env.reset(seed=0)
    obs, _, terminated, truncated, info = env.step(np.zeros(12))
    assert not terminated and info["pen_through_paper"] is False
    qadr = env._pen_qadr
    env.data.qpos[qadr + 2] -= 0.05  # put the pen 5 cm lower: its tip is under the paper
    env.data.qvel[:] = 0.0
    mujoco.mj_forward(env.model, env.data)
    obs, reward, terminated, truncated, info = env.step(np.zeros(12))
    assert terminated and not truncated and info["pen_through_paper"] is True
    # charged as the rest of the letter off the paper: ending early never pays better than writing on
    remaining = env.horizon - env._t
    assert info["reward_through_paper"] == pytest.approx(-remaining * (-info["reward_tracking"] + env.lift_penalty))
    terms = ("reward_tracking", "reward_lift", "reward_effort", "reward_through_paper")
    assert reward == pytest.approx(sum(info[k] for k in terms))
    assert reward < -remaining * env.lift_penalty
    env.close()
