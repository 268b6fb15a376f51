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
    pressed = _pressed_targets()  # targets that would put the pen tip 4 mm into the paper
    assert am.pen_tip(pressed)[2] < am.PEN_TIP_RADIUS - 0.004
    heights, forces = {}, {}
    for paper in (True, False):
        env = AllegroPenWritingEnv(init_noise=0.0)
        if not paper:  # the same hand and targets with the paper made non-colliding
            env.model.geom_contype[env._paper_geom] = 0
            env.model.geom_conaffinity[env._paper_geom] = 0
            env._paper_bottom = -np.inf  # no sheet to pass through: the episode goes on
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


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: the class docstring's reward / observation / episode-end rules recomputed
# from info, obs and the MuJoCo data; joint ranges typed in from robots.md 4.3-4.4; the grasp's
# spring-damper checked against its documented design (critical damping from the pen's mass and
# inertia as MuJoCo compiled them).
_FINGER_RANGE = [(-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618)]
_THUMB_RANGE = [(0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719)]
_TRIPOD_RANGE = np.array(_THUMB_RANGE + _FINGER_RANGE + _FINGER_RANGE)  # action order: thumb, index, middle
_TRIPOD_QIDX = np.r_[12:16, 0:4, 4:8]  # of the 16 observed joint angles (index, middle, ring, thumb)


def _pressed_targets():
    """Tripod joint targets that would put the pen tip ~4 mm into the paper (gradient steps on kappa)."""
    q = am.reference_qpos()
    pressed = q.copy()
    for _ in range(100):
        if am.pen_tip(pressed)[2] < am.PEN_TIP_RADIUS - 0.004:
            break
        grad = np.array([(am.pen_tip(pressed + 1e-6 * e)[2] - am.pen_tip(pressed)[2]) / 1e-6 for e in np.eye(16)])
        grad[~np.isin(np.arange(16), _TRIPOD_JOINTS)] = 0.0
        pressed -= 0.002 * grad / np.linalg.norm(grad)
    return pressed


def test_reward_terms_and_servo_targets_are_the_documented_formulas():
    """tracking = (|tip_xy - ref_xy(t)| / scale)^2, lift_penalty when the tip force is 0, effort 0.01
    |a_t - a_{t-1}|^2 (a_0 = the start posture's normalized joint angles), reward = -(sum); actions map
    affinely onto the robots.md joint ranges."""
    env = AllegroPenWritingEnv(horizon=60, init_noise=0.0)
    obs, info = env.reset(seed=0)
    ref_path, offset = env.reference, info["offset"]
    lo, hi = _TRIPOD_RANGE.T
    prev = 2 * (obs[_TRIPOD_QIDX] - lo) / (hi - lo) - 1
    hold = prev.copy()
    press = 2 * (_pressed_targets()[_TRIPOD_QIDX] - lo) / (hi - lo) - 1
    rng = np.random.default_rng(0)
    contacts = 0
    for t in range(1, 41):
        a = (hold if t <= 10 else press) + rng.normal(scale=0.01, size=12)
        obs, reward, term, trunc, info = env.step(a)
        np.testing.assert_allclose(env.data.ctrl[_TRIPOD_JOINTS], lo + (np.clip(a, -1, 1) + 1) / 2 * (hi - lo), atol=1e-12)
        tip = env.data.site_xpos[env._pen_tip_site] - np.array([*offset, 0.0])
        np.testing.assert_allclose(info["pen_tip"], tip, atol=1e-15)
        np.testing.assert_allclose(obs[32:35], tip, atol=1e-15)
        np.testing.assert_array_equal(info["reference"], ref_path[t])
        tracking = np.sum((tip[:2] - ref_path[t]) ** 2) / 0.025**2
        lifted = info["normal_force"] <= 0.0
        effort = np.sum((np.clip(a, -1, 1) - prev) ** 2)
        prev = np.clip(a, -1, 1)
        assert info["reward_tracking"] == pytest.approx(-tracking, rel=1e-12)
        assert info["reward_lift"] == -1.0 * lifted and info["contact"] == (not lifted)
        assert info["reward_effort"] == pytest.approx(-0.01 * effort, rel=1e-12, abs=1e-15)
        assert reward == pytest.approx(-(tracking + lifted + 0.01 * effort), rel=1e-12)
        assert info["phase"] == pytest.approx(t / 60) and obs[39] == pytest.approx(t / 60)
        contacts += not lifted
        assert not term and not trunc
    assert 5 < contacts < 30  # both branches of the lift penalty were exercised
    env.close()


def test_observation_preview_and_pen_axis():
    """obs 35-37: the unit vector from the grasp centre (pen body origin) toward the pen tip; obs 40-51:
    the next 6 reference points minus the tip, clamped to the letter's end."""
    env = AllegroPenWritingEnv(horizon=8)
    env.reset(seed=1)
    ref = env.reference
    rng = np.random.default_rng(2)
    for t in range(1, 9):
        obs, *_ = env.step(rng.uniform(-0.2, 0.2, 12))
        d = env.data
        axis = d.site_xpos[env._pen_tip_site] - d.xpos[env._pen_body]
        np.testing.assert_allclose(obs[35:38], axis / np.linalg.norm(axis), atol=1e-12)
        idx = [min(t + 1 + k, 8) for k in range(6)]
        np.testing.assert_allclose(obs[40:52], (ref[idx] - obs[32:34]).ravel(), atol=1e-15)
    env.close()


def test_episode_truncates_after_exactly_horizon_steps():
    env = AllegroPenWritingEnv(horizon=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(12))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    env.close()


def test_start_pose_noise_is_gaussian_with_init_noise_std():
    """The start is the robots.md 5.3 tripod grasp plus N(0, init_noise^2) per joint (0.01 rad), clipped."""
    grasp = {"ff": (-0.124, 1.61, 0.335, 1.348), "mf": (0.038, 1.188, 0.861, 1.17), "th": (1.372, 0.485, 0.806, -0.161)}
    q_ref = am.reference_qpos()
    for f, values in grasp.items():
        np.testing.assert_allclose(q_ref[4 * am.FINGERS.index(f):4 * am.FINGERS.index(f) + 4], values, atol=1e-12)
    env = AllegroPenWritingEnv()
    dev = np.array([env.reset(seed=s)[0][:16] - q_ref for s in range(40)])
    free = (q_ref - am.JOINT_RANGES[:, 0] > 0.05) & (am.JOINT_RANGES[:, 1] - q_ref > 0.05)  # not clipped
    assert free.sum() >= 12
    assert dev[:, free].std() == pytest.approx(0.01, rel=0.12)
    assert abs(dev[:, free].mean()) < 0.002
    env.close()


def _pen_at_virtual_frame(env, offset=np.zeros(3), R_err=np.eye(3), v=np.zeros(3), w_body=np.zeros(3)):
    """A copy of the data with the pen at the tips' virtual frame (moved by ``offset``, turned by
    ``R_err`` in its body frame, given velocities) and the grasp's previous frame = this one (frame at rest)."""
    import copy

    d = copy.copy(env.data)
    m, g = env.model, env.grasp
    mujoco.mj_kinematics(m, d)
    p_t, p_i, p_m = (d.site_xpos[s].copy() for s in g.tip_sites)  # thumb, index, middle
    o = (p_t + p_i + p_m) / 3
    x = (p_i - p_t) / np.linalg.norm(p_i - p_t)
    z = np.cross(p_i - p_t, p_m - p_t)
    z /= np.linalg.norm(z)
    Rv = np.column_stack([x, np.cross(z, x), z])
    Rp = Rv @ R_err
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, Rp.ravel())
    a = env._pen_qadr
    d.qpos[a:a + 3], d.qpos[a + 3:a + 7] = o + offset, quat
    b = env._pen_vadr
    d.qvel[b:b + 3], d.qvel[b + 3:b + 6] = v, w_body
    mujoco.mj_kinematics(m, d)
    g._prev = (tuple(o), tuple(Rv.ravel()))
    return d, Rp


def test_grasp_spring_damper_is_critically_damped_from_the_pen_inertia():
    """F = k (o - p) - 2 sqrt(k m) v; about the transverse axes M = k_r e - 2 sqrt(k_r I_x) w, the axial
    axis at the same natural frequency (k_z = k_r I_z / I_x), critically damped too (body frame)."""
    env = AllegroPenWritingEnv()
    env.reset(seed=0)
    m, g = env.model, env.grasp
    pen = env._pen_body
    mass, inertia = float(m.body_mass[pen]), m.body_inertia[pen].copy()
    np.testing.assert_allclose(m.body_iquat[pen], [1, 0, 0, 0])  # principal axes = pen body axes
    assert inertia[0] == inertia[1]
    k, k_r = 2000.0, 4.0
    delta, v = np.array([1e-3, -2e-3, 0.5e-3]), np.array([0.05, 0.02, -0.03])
    d, _ = _pen_at_virtual_frame(env, offset=delta, v=v)
    g.apply(d)
    np.testing.assert_allclose(d.xfrc_applied[pen, :3], -k * delta - 2 * np.sqrt(k * mass) * v, rtol=1e-7)
    np.testing.assert_allclose(d.xfrc_applied[pen, 3:], 0.0, atol=1e-9)
    beta, w = 0.02, np.array([0.0, 0.5, -0.8])
    c, s = np.cos(beta), np.sin(beta)
    d, Rp = _pen_at_virtual_frame(env, R_err=np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), w_body=w)
    g.apply(d)
    k_axes = k_r * inertia / inertia[0]
    expect_body = -k_axes * np.array([beta, 0.0, 0.0]) - 2 * np.sqrt(k_axes * inertia) * w
    np.testing.assert_allclose(Rp.T @ d.xfrc_applied[pen, 3:], expect_body, rtol=1e-6, atol=1e-10)
    gamma = 0.05
    c, s = np.cos(gamma), np.sin(gamma)
    d, Rp = _pen_at_virtual_frame(env, R_err=np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]))
    g.apply(d)
    np.testing.assert_allclose(Rp.T @ d.xfrc_applied[pen, 3:], [0, 0, -k_r * inertia[2] / inertia[0] * gamma], rtol=1e-6,
                               atol=1e-10)
    assert np.sqrt(k_axes[2] / inertia[2]) == pytest.approx(np.sqrt(k_r / inertia[0]))
    env.close()
