"""Tests of iocgym/KukaLetterWriting-v0 and its MJCF models (thesis 3.6.2-3.6.3)."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import iocgym  # noqa: F401
from iocgym.envs.kuka_model import ROBOTS, asset_path, build_mjcf, dh_forward_kinematics

ENV_ID = "iocgym/KukaLetterWriting-v0"


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_mjcf_forward_kinematics_equals_dh_table(robot):
    """robots.md 1.2 / 2.2 DH tables vs the MJCF flange site at random joint angles."""
    m = mujoco.MjModel.from_xml_path(str(asset_path(robot)))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    site = m.site("flange").id
    lo, hi = m.jnt_range[:7].T
    for _ in range(25):
        q = rng.uniform(lo, hi)
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        T = dh_forward_kinematics(robot, q)
        assert np.max(np.abs(d.site_xpos[site] - T[:3, 3])) < 1e-6
        assert np.max(np.abs(d.site_xmat[site].reshape(3, 3) - T[:3, :3])) < 1e-6
    # pen tip 0.12 m beyond the flange along flange z (robots.md 5.1)
    tip = d.site_xpos[m.site("pen_tip").id]
    assert np.allclose(tip, T[:3, 3] + 0.12 * T[:3, 2], atol=1e-9)


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_assets_match_builder_and_robots_md(robot):
    assert asset_path(robot).read_text() == build_mjcf(robot)
    m = mujoco.MjModel.from_xml_path(str(asset_path(robot)))
    spec = ROBOTS[robot]
    assert np.allclose(m.actuator_ctrlrange[:7, 1], [lk.tau_max for lk in spec.links])
    assert np.allclose(m.jnt_range[:7, 1], [lk.range for lk in spec.links])
    assert np.allclose(m.body_mass[[m.body(f"link{i}").id for i in range(1, 8)]], [lk.mass for lk in spec.links])
    assert np.allclose(m.dof_damping[:7], 0.5)


@pytest.mark.parametrize("action_type", ["impedance", "cartesian", "torque"])
def test_check_env_gymnasium_and_sb3(action_type):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(ENV_ID, action_type=action_type, duration=0.5).unwrapped
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)
    env.close()


def _rollout(seed, actions, **kw):
    env = gym.make(ENV_ID, **kw)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(np.append(obs, r))
        if term or trunc:
            break
    env.close()
    return np.array(out[1:])


def test_same_seed_same_rollout():
    acts = np.random.default_rng(0).uniform(-1, 1, (40, 7)).astype(np.float32)
    a = _rollout(3, acts)
    b = _rollout(3, acts)
    c = _rollout(4, acts)
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:, :7], c[:, :7])


def test_bad_actions_raise_and_out_of_range_is_clipped():
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array([np.nan, 0, 0, 0, 0, 0, 0], dtype=np.float32))
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array([np.inf, 0, 0, 0, 0, 0, 0], dtype=np.float32))
    big = np.array([3.0, -5.0, 2.0, 0.5, 9.0, -2.0, 0.0], dtype=np.float32)
    a = _rollout(0, [big] * 5)
    b = _rollout(0, [np.clip(big, -1, 1)] * 5)
    assert np.array_equal(a, b)


def test_unknown_letter_lists_available():
    with pytest.raises(ValueError, match="GShape"):
        gym.make(ENV_ID).reset(options={"letter": "not-a-letter"})
    with pytest.raises(ValueError, match="unknown reset option"):
        gym.make(ENV_ID).reset(options={"lettr": "G"})
    with pytest.raises(ValueError, match="allowed"):
        gym.make(ENV_ID, action_type="force")


def test_action_encoding_roundtrip():
    env = gym.make(ENV_ID).unwrapped
    th = 0.3
    E = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    K = (E * [900.0, 150.0]) @ E.T
    a = env.encode_impedance_action(np.array([0.02, -0.03]), K, 4.0, 500.0)
    phys = env.decode_action(a)
    assert np.allclose(phys["x_ref"], [0.02, -0.03], atol=1e-6)
    assert np.allclose(phys["K"], K, rtol=1e-4, atol=1e-3)
    assert np.isclose(phys["f_n"], 4.0, atol=1e-5) and np.isclose(phys["k_n"], 500.0, rtol=1e-4)


def test_writes_letter_and_push_is_applied():
    """Stiff tracking of the target writes G within a few mm; a scheduled push shows in info."""
    env = gym.make(ENV_ID, duration=2.0).unwrapped
    push = {"phase": 0.5, "duration": 0.2, "force": 5.0, "direction": "radial"}
    obs, info = env.reset(seed=0, options={"letter": "G", "perturbation": [push]})
    path = info["target_path"]
    assert np.isclose(np.ptp(path, axis=0).max(), 0.12)
    errs, forces, contact = [], [], []
    while True:
        a = env.encode_impedance_action(path[min(env._t + 1, env.n_steps)], 2000.0 * np.eye(2), 3.0, 300.0)
        obs, r, term, trunc, info = env.step(a)
        errs.append(info["tracking_error"])
        forces.append(np.linalg.norm(info["perturbation"]))
        contact.append(info["in_contact"])
        if term:
            break
    assert len(errs) == env.n_steps
    assert np.sqrt(np.mean(np.square(errs))) < 5e-3
    assert np.max(forces) == pytest.approx(5.0, rel=0.05)
    k0 = int(0.5 * env.n_steps)
    assert forces[k0 - 2] == 0.0 and forces[k0 + 5] > 0.0
    assert np.mean(contact) > 0.95


def test_board_options_and_lwr():
    env = gym.make(ENV_ID, robot="lwr4", board="upright").unwrapped
    obs, info = env.reset(seed=0, options={"board_tilt": {"amplitude": 0.1, "period": 1.0}})
    assert np.allclose(info["board_rotation"][:, 2], [-1, 0, 0])
    assert abs(obs[16]) < 1e-3  # pen tip starts on the board
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample() * 0)
    assert np.all(np.isfinite(obs))


def test_uji_letter_source(monkeypatch):
    from pathlib import Path

    root = Path("/work/shared/datasets")
    if not (root / "uji" / "v1").is_dir():
        pytest.skip("UJI v1 files not available")
    monkeypatch.setenv("IOCGYM_DATA", str(root))
    from iocgym.envs import letters

    letters._uji_characters.cache_clear()
    env = gym.make(ENV_ID, duration=1.0).unwrapped
    _, info = env.reset(seed=0, options={"letter": "a", "source": "uji", "scale": 0.1})
    path = info["target_path"]
    assert np.isclose(np.ptp(path, axis=0).max(), 0.1)
    # minimum-jerk time law: starts and ends at rest
    assert np.linalg.norm(path[1] - path[0]) < 0.05 * np.linalg.norm(path[len(path) // 2 + 1] - path[len(path) // 2])
    with pytest.raises(ValueError, match="available"):
        env.reset(options={"letter": "no such", "source": "uji"})


def test_observation_equals_fresh_forward_kinematics():
    """The step's observation equals one recomputed from scratch (mj_forward on a copy of the state)."""
    env = gym.make(ENV_ID, duration=1.0).unwrapped
    obs, info = env.reset(seed=1, options={"board_tilt": {"amplitude": 0.05, "period": 0.5}})
    rng = np.random.default_rng(0)
    m = env.model
    for _ in range(12):
        obs, *_ = env.step(rng.uniform(-0.3, 0.3, 7).astype(np.float32))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.mocap_pos[:], d.mocap_quat[:] = env.data.qpos, env.data.qvel, env.data.mocap_pos, env.data.mocap_quat
    mujoco.mj_forward(m, d)
    site = m.site("pen_tip").id
    board = m.body("board").id
    R, p0 = d.xmat[board].reshape(3, 3), d.xpos[board]
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)  # (angular, linear), world
    assert np.allclose(obs[:7], d.qpos[:7]) and np.allclose(obs[7:14], d.qvel[:7])
    assert np.allclose(obs[14:17], R.T @ (d.site_xpos[site] - p0), atol=1e-12)
    assert np.allclose(obs[17:20], R.T @ vel[3:], atol=1e-10)
    assert obs[21] == pytest.approx(env._t / env.n_steps)
    path = env.target_path
    look = [path[min(env._t + env.lookahead_stride * (k + 1), env.n_steps)] for k in range(env.n_lookahead)]
    assert np.array_equal(obs[22:], np.ravel(look))


def test_joint_damping_compensation_removes_most_lag():
    """A compliant arm lags behind its reference mostly because of its own joint damping (0.5 N m s/rad)."""
    rmse = {}
    for comp in (False, True):
        env = gym.make(ENV_ID, joint_damping_compensation=comp).unwrapped  # 4 s: the benchmark speed
        obs, info = env.reset(seed=0, options={"letter": "N"})
        path, errs = info["target_path"], []
        for t in range(env.n_steps):
            obs, r, term, trunc, info = env.step(env.encode_impedance_action(path[t + 1], 150.0 * np.eye(2), 3.0, 300.0))
            errs.append(info["tracking_error"])
        rmse[comp] = np.sqrt(np.mean(np.square(errs)))
    assert rmse[True] < 0.6 * rmse[False], rmse


def _first_step(env):
    obs, info = env.reset(seed=0)
    out = env.step(np.full(env.action_space.shape, 0.3, dtype=np.float32))
    return obs, info["target_path"], out[0], out[1]


def _assert_same_steps(a, b):
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_step_after_the_episode_is_over_asks_for_reset():
    for env_id in (ENV_ID, "iocgym/KukaLetterWritingGoal-v0"):
        env = gym.make(env_id, duration=0.05).unwrapped
        env.reset(seed=0)
        for _ in range(env.n_steps):
            terminated = env.step(np.zeros(7))[2]
        assert terminated
        with pytest.raises(RuntimeError, match=r"episode is over \(phase 1 reached, .*\); call reset\(\)"):
            env.step(np.zeros(7))
        env.reset(seed=0)
        env.step(np.zeros(7))
        env.close()


@pytest.mark.parametrize("timeout", [0.02, 0.1])
def test_step_after_a_pen_lift_termination_asks_for_reset(timeout):
    env = gym.make(ENV_ID, action_type="torque", lift_timeout=timeout).unwrapped
    env.reset(seed=0)
    lift = np.zeros(7)
    lift[1] = -0.3  # a shoulder torque that lifts the pen off the board
    lifted = 0
    for k in range(env.n_steps - 1):
        _, _, terminated, _, info = env.step(lift)
        lifted = 0 if info["in_contact"] else lifted + 1
        if terminated:
            break
    # ends once the pen has been off for the timeout: exactly timeout / dt steps (0.1 s had been 11
    # steps of 10 ms, its time summed in floating point)
    assert terminated and lifted == round(timeout / env.dt) and info["phase"] < 1.0
    assert info["pen_lift_time"] == pytest.approx(timeout)
    with pytest.raises(RuntimeError, match="lift_timeout"):
        env.step(lift)
    env.reset(seed=0)
    assert not env.step(np.zeros(7))[2]
    env.close()


def test_rejected_reset_options_change_nothing():
    fresh = _first_step(gym.make(ENV_ID, duration=0.5).unwrapped)
    env = gym.make(ENV_ID, duration=0.5).unwrapped
    env.reset(seed=0)
    path = env.target_path
    bad = [
        ({"letter": "N", "board": "bad"}, "board must be a dict"),
        ({"letter": "N", "board_tilt": {"amplitude": 0.1, "axis": [0, np.inf, 0]}}, "finite non-zero axis"),
        ({"letter": "N", "perturbation": 5}, "perturbation must be a dict or a list"),
        ({"scale": None}, "scale must be a finite number, got None"),
        ({"board_tilt": {"amplitude": None}}, "amplitude must be a finite number"),
    ]
    for options, match in bad:
        with pytest.raises(ValueError, match=match):
            env.reset(options=options)
        np.testing.assert_array_equal(env.target_path, path)
    for options in ("abc", ["letter"]):
        with pytest.raises(ValueError, match="options must be a dict"):
            env.reset(options=options)
    _assert_same_steps(_first_step(env), fresh)
    # out of reach is found only by the reset's IK: the task stays the previous one, step asks for a reset
    with pytest.raises(ValueError, match="out of reach"):
        env.reset(options={"letter": "N", "board": {"position": [3.0, 0.0, 0.5]}})
    np.testing.assert_array_equal(env.target_path, path)
    with pytest.raises(RuntimeError, match="the last reset failed"):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    _assert_same_steps(_first_step(env), fresh)


@pytest.mark.parametrize("kwargs, match", [
    ({"tracking_weight": np.nan}, "tracking_weight"),
    ({"effort_weight": -1.0}, "effort_weight"),
    ({"max_reference_acceleration": -1.0}, "max_reference_acceleration"),
    ({"max_reference_acceleration": np.nan}, "max_reference_acceleration"),
    ({"action_type": "cartesian", "cartesian_stiffness": (1000.0,)}, "cartesian_stiffness"),
    ({"action_type": "cartesian", "cartesian_stiffness": (np.nan, 1000.0)}, "cartesian_stiffness"),
    ({"cartesian_normal_force": np.nan}, "cartesian_normal_force"),
    ({"board_friction": -0.1}, "board_friction"),
    ({"reset_noise_scale": np.nan}, "reset_noise_scale"),
    ({"render_mode": "bogus"}, "render_mode must be one of"),
    ({"render_mode": "rgb_array", "width": 0}, "width must be a whole number of pixels >= 1"),
    ({"height": -5}, "height must be a whole number of pixels >= 1"),
])
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


def test_render_without_render_mode_warns_and_returns_none():
    env = gym.make(ENV_ID, duration=0.5).unwrapped
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()


@pytest.mark.parametrize("robot", ["iiwa14", "lwr4"])
def test_the_default_camera_sees_the_pen_tip(robot):
    """A ray from the default camera to the pen tip meets no arm link first (``board_cam``, the
    default until 2026-12-24, looked down through the arm)."""
    import mujoco

    env = gym.make(ENV_ID, robot=robot, render_mode="rgb_array", width=64, height=64).unwrapped
    env.reset(seed=0)
    m, d = env.model, env.data
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, env.camera_name)
    tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "pen_tip")
    pen_body = m.site_bodyid[tip_site]
    for k in range(3):
        mujoco.mj_forward(m, d)
        origin, tip = d.cam_xpos[cam].copy(), d.site_xpos[tip_site].copy()
        geom = np.zeros(1, dtype=np.int32)
        dist = mujoco.mj_ray(m, d, origin, (tip - origin) / np.linalg.norm(tip - origin), None, 1, -1, geom)
        assert m.geom_bodyid[geom[0]] == pen_body or dist >= np.linalg.norm(tip - origin) - 0.005, \
            (env.camera_name, k, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, geom[0]))
        for _ in range(100):
            env.step(np.zeros(7, dtype=np.float32))
    assert env.render().shape == (64, 64, 3)
    env.close()


def _impedance_tip_path(n_steps=150, **kwargs):
    env = gym.make(ENV_ID, frame_skip=2, **kwargs).unwrapped
    _, info = env.reset(seed=0)
    path, tips = info["target_path"], []
    for _ in range(n_steps):
        a = env.encode_impedance_action(path[min(env._t + 1, env.n_steps)], 150.0 * np.eye(2), 3.0, 300.0)
        obs, _, term, _, _ = env.step(a)
        tips.append(obs[14:17].copy())
        if term:
            break
    return np.array(tips)


def test_reference_acceleration_feed_forward_in_both_controllers():
    """The inertial feed-forward ``Lambda_p a_ref`` acts in the Python controller as in MuJoCo's
    (measured: 6.8 and 6.7 mm of tip path change, the two controllers within 0.32 mm)."""
    paths = {(c, acc): _impedance_tip_path(controller=c, reference_acceleration=acc)
             for c in ("mujoco", "python") for acc in (True, False)}
    for c in ("mujoco", "python"):
        assert np.abs(paths[c, True] - paths[c, False]).max() > 3e-3, c
    assert np.abs(paths["python", True] - paths["mujoco", True]).max() < 1e-3


def test_torque_actions_without_gravity_compensation_are_raw():
    sag = {}
    for compensate in (True, False):
        env = gym.make(ENV_ID, action_type="torque", torque_gravity_compensation=compensate, board="upright",
                       lift_timeout=5.0).unwrapped
        obs, _ = env.reset(seed=0)
        tip0 = obs[14:17].copy()
        for _ in range(50):
            obs, *_ = env.step(np.zeros(7))
        sag[compensate] = np.linalg.norm(obs[14:17] - tip0)
        assert (np.abs(env.data.qfrc_gravcomp).max() > 1.0) == compensate
    assert sag[True] < 1e-3 and sag[False] > 0.05


@pytest.mark.parametrize("kwargs, match", [
    ({"n_lookahead": 2.5}, "n_lookahead must be a whole number >= 0"),
    ({"lookahead_stride": 0}, "lookahead_stride must be a whole number >= 1"),
    ({"duration": None}, "duration must be a finite number > 0"),
    ({"posture_damping": -1.0}, "posture_damping must be None or finite >= 0"),
    ({"render_mode": "rgb_array", "camera_name": "no_such_cam"}, r"camera_name must be None \(the free camera\) or one of"),
])
def test_more_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: the class docstring's formulas recomputed from the observation and the
# MuJoCo data, robots.md's torque limits, closed-form rotations and Jacobians from mj_ functions.
TAU_MAX_IIWA = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])  # robots.md 1.1


def _rotation(axis, angle):
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.parametrize("action_type", ["impedance", "torque"])
def test_reward_terms_are_the_documented_formulas(action_type):
    """tracking 1e4 ||p_uv - target||^2, lift 1.0 when the tip is >= 1 mm above the board, effort
    0.1 mean((qfrc_actuator / tau_max)^2); reward = -(sum); recomputed from obs and data."""
    env = gym.make(ENV_ID, action_type=action_type, duration=0.6, lift_timeout=5.0).unwrapped
    _, info = env.reset(seed=2)
    path = info["target_path"]
    rng = np.random.default_rng(5)
    lifted_seen = contact_seen = 0
    for t in range(1, env.n_steps + 1):
        if action_type == "torque":
            a = np.zeros(7)
            a[1] = -0.3 if t < 20 else 0.0  # lifts the pen off the board, then lets it fall back
        else:
            a = rng.uniform(-1, 1, 7)
        obs, reward, term, _, info = env.step(a.astype(np.float32))
        tip = obs[14:17]
        np.testing.assert_array_equal(info["target"], path[t])
        np.testing.assert_allclose(info["tip"], tip[:2], atol=1e-15)
        tracking = 1e4 * np.sum((tip[:2] - path[t]) ** 2)
        lift = 0.0 if tip[2] < 1e-3 else 1.0
        effort = 0.1 * np.mean((env.data.qfrc_actuator[:7] / TAU_MAX_IIWA) ** 2)
        assert info["tracking_error"] == pytest.approx(np.linalg.norm(tip[:2] - path[t]), rel=1e-12, abs=1e-15)
        assert info["reward_tracking"] == pytest.approx(-tracking, rel=1e-12, abs=1e-12)
        assert info["reward_lift"] == -lift and info["in_contact"] == (lift == 0.0)
        assert info["reward_effort"] == pytest.approx(-effort, rel=1e-12, abs=1e-15)
        assert reward == pytest.approx(-(tracking + lift + effort), rel=1e-12, abs=1e-12)
        lifted_seen += lift > 0
        contact_seen += lift == 0
        assert term == (t == env.n_steps)
    assert contact_seen > 0 and (action_type == "impedance" or lifted_seen > 0)
    env.close()


def test_impedance_actions_decode_by_the_documented_maps_into_the_actuators():
    """x_ref = a * 0.1 m, k = 30 (3000 / 30)^((a + 1) / 2) N/m, theta = a pi / 2, f_n = (a + 1) / 2 * 10 N,
    clipped to [-1, 1] first; the MuJoCo Cartesian actuators get k_1, k_2, k_n along the ellipse axes
    ``board R Rz(theta)``."""
    env = gym.make(ENV_ID, duration=0.3).unwrapped
    _, info = env.reset(seed=0)
    m = env.model
    imp = [m.actuator(f"imp_{c}").id for c in "xyz"]
    frame_mocap = m.body_mocapid[m.body("impedance_frame").id]
    R, origin = info["board_rotation"], info["board_position"]
    rng = np.random.default_rng(3)
    for _ in range(8):
        raw = rng.uniform(-1.3, 1.3, 7)
        a = np.clip(raw, -1, 1)
        _, _, _, _, info = env.step(raw.astype(np.float32))
        a = a.astype(np.float32).astype(np.float64)
        logk = lambda x: 30.0 * 100.0 ** ((x + 1) / 2)  # noqa: E731
        k1, k2, theta, f_n, k_n = info["impedance"]
        np.testing.assert_allclose(info["x_ref"], 0.1 * a[:2], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose([k1, k2, k_n], [logk(a[2]), logk(a[3]), logk(a[6])], rtol=1e-12)
        assert theta == pytest.approx(a[4] * np.pi / 2, rel=1e-12, abs=1e-15)
        assert f_n == pytest.approx((a[5] + 1) / 2 * 10.0, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(-m.actuator_biasprm[imp, 1], [k1, k2, k_n], rtol=1e-12)
        Rf = np.zeros(9)
        mujoco.mju_quat2Mat(Rf, env.data.mocap_quat[frame_mocap])
        c, s = np.cos(theta), np.sin(theta)
        np.testing.assert_allclose(Rf.reshape(3, 3), R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), atol=1e-9)
        np.testing.assert_allclose(env.data.mocap_pos[frame_mocap], origin + R[:, :2] @ (0.1 * a[:2]), atol=1e-12)
    env.close()


def test_pushes_follow_their_profile_direction_and_duration_and_act_in_the_board_frame():
    """A half-sine radial push (force F sin(pi (j + 1/2) / N) along the tangent rotated +90 deg) and a
    constant (2,) board-frame push, each lasting round(duration / dt) steps from round(phase * n_steps);
    the generalized force applied is J^T (R f) at the pen tip (J from mj_jac at the step's start)."""
    env = gym.make(ENV_ID, duration=1.0, lift_timeout=5.0).unwrapped
    pushes = [{"phase": 0.2, "duration": 0.12, "force": 4.0, "direction": "radial"},
              {"phase": 0.6, "duration": 0.05, "force": [1.0, -2.0], "profile": "constant"}]
    _, info = env.reset(seed=0, options={"letter": "G", "perturbation": pushes})
    path, R, n = info["target_path"], info["board_rotation"], env.n_steps
    k0 = round(0.2 * n)
    tangent = path[k0 + 1] - path[k0 - 1]
    tangent /= np.linalg.norm(tangent)
    radial = np.array([-tangent[1], tangent[0], 0.0])
    m, d = env.model, env.data
    site, pen = m.site("pen_tip").id, m.body("pen").id
    for k in range(n):  # k = the step's index (phase k / n at its start)
        expect = np.zeros(3)
        if k0 <= k < k0 + 12:
            expect = 4.0 * np.sin(np.pi * (k - k0 + 0.5) / 12) * radial
        if 60 <= k < 65:
            expect = np.array([1.0, -2.0, 0.0])
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jacp, None, d.site_xpos[site].copy(), pen)
        a = env.encode_impedance_action(path[k + 1], 1500.0 * np.eye(2), 3.0, 300.0)
        _, _, _, _, info = env.step(a)
        np.testing.assert_allclose(info["perturbation"], expect, atol=1e-12)
        np.testing.assert_allclose(d.qfrc_applied, jacp.T @ (R @ expect), atol=1e-9)
    env.close()


def test_board_tilt_follows_the_documented_schedule():
    """``amplitude sin(2 pi t / period)`` about the board-frame axis (default u), t = the step's start
    time; the flat preset is the plane z = 0.15 at x = 0.625 with u = -y (the robot's right), v = +x."""
    env = gym.make(ENV_ID, duration=0.3).unwrapped
    _, info = env.reset(seed=0, options={"board_tilt": {"amplitude": 0.2, "period": 0.25}})
    R0 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns u, v, n
    np.testing.assert_allclose(info["board_rotation"], R0, atol=1e-12)
    np.testing.assert_allclose(info["board_position"], [0.625, 0.0, 0.15], atol=1e-12)
    board = env.model.body("board").id
    for k in range(12):
        env.step(np.zeros(7, dtype=np.float32))
        expect = R0 @ _rotation([1.0, 0.0, 0.0], 0.2 * np.sin(2 * np.pi * k * env.dt / 0.25))
        np.testing.assert_allclose(env.data.xmat[board].reshape(3, 3), expect, atol=1e-9)
        np.testing.assert_allclose(env.data.xpos[board], [0.625, 0.0, 0.15], atol=1e-12)
    env.close()


@pytest.mark.parametrize("compensate", [True, False])
def test_torque_actions_are_fractions_of_robots_md_limits_plus_bias(compensate):
    """tau = clip(a tau_max + (qfrc_bias - qfrc_gravcomp if compensated), +-tau_max), robots.md limits."""
    env = gym.make(ENV_ID, action_type="torque", torque_gravity_compensation=compensate, duration=0.2).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(4)
    for _ in range(6):
        a = rng.uniform(-0.05, 0.05, 7)
        a[6] = 1.2  # beyond the box: clipped to the limit
        bias = (env.data.qfrc_bias[:7] - env.data.qfrc_gravcomp[:7]).copy()
        env.step(a)
        tau = np.clip(a, -1, 1) * TAU_MAX_IIWA + (bias if compensate else 0.0)
        np.testing.assert_allclose(env.data.ctrl[:7], np.clip(tau, -TAU_MAX_IIWA, TAU_MAX_IIWA), rtol=1e-12, atol=1e-9)
    env.close()


def test_reset_joint_noise_is_uniform_within_the_noise_scale():
    """qpos = IK solution + U(-reset_noise_scale, reset_noise_scale) per joint (1e-3 rad)."""
    q_ik = gym.make(ENV_ID, reset_noise_scale=0.0).unwrapped
    q_ik.reset(seed=0)
    q0 = q_ik.data.qpos[:7].copy()
    env = gym.make(ENV_ID).unwrapped
    dev = []
    for seed in range(30):
        env.reset(seed=seed)
        dev.append(env.data.qpos[:7] - q0)
    dev = np.array(dev)
    assert np.all(np.abs(dev) <= 1e-3)
    assert dev.min() < -8e-4 and dev.max() > 8e-4
    assert 70 < np.sum(dev < 0) < 140  # 210 draws, about half negative
    env.close(), q_ik.close()


@pytest.mark.parametrize("robot, board, centre", [
    ("iiwa14", "flat", (0.625, 0.0, 0.15)), ("lwr4", "flat", (0.575, 0.0, 0.15)),
    ("iiwa14", "upright", (0.70, 0.0, 0.60)), ("lwr4", "upright", (0.70, 0.0, 0.55)),
])
def test_board_presets_are_the_robots_md_writing_areas(robot, board, centre):
    """robots.md 5.2: flat boards z = 0.15 (centre x 0.625 iiwa / 0.575 LWR), upright boards x = 0.70
    facing the robot (centre z of the areas 0.475-0.725 iiwa / 0.425-0.675 LWR); u = the robot's right
    (-y), v = letter up, n out of the board towards the pen; the pen starts on the board."""
    env = gym.make(ENV_ID, robot=robot, board=board, duration=0.1).unwrapped
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(info["board_position"], centre, atol=1e-12)
    u, v, n = info["board_rotation"].T
    np.testing.assert_allclose(u, [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(v, [1, 0, 0] if board == "flat" else [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(n, [0, 0, 1] if board == "flat" else [-1, 0, 0], atol=1e-12)
    assert abs(obs[16]) < 1e-3 and np.linalg.norm(obs[14:16] - info["target_path"][0]) < 1e-3
    env.close()


def test_observed_contact_force_is_the_normal_force_on_the_pen_tip():
    """obs 20 / info normal_force: the pen-tip touch sensor, i.e. the summed normal contact force of the
    pen-tip geom (mj_contactForce of the last sub-step's contacts), >= 0."""
    env = gym.make(ENV_ID, duration=0.3).unwrapped
    _, info = env.reset(seed=0)
    path = info["target_path"]
    m, d = env.model, env.data
    tip = m.geom("pen_tip_geom").id
    pressed = 0
    for t in range(1, env.n_steps + 1):
        obs, _, _, _, info = env.step(env.encode_impedance_action(path[t], 1000.0 * np.eye(2), 6.0, 300.0))
        f = np.zeros(6)
        total = 0.0
        for i in range(d.ncon):
            if tip in (d.contact[i].geom1, d.contact[i].geom2):
                mujoco.mj_contactForce(m, d, i, f)
                total += f[0]
        assert obs[20] == info["normal_force"] >= 0.0
        assert obs[20] == pytest.approx(total, rel=1e-6, abs=1e-9)
        pressed += total > 1.0
    assert pressed >= 2  # the frictional contact micro-bounces: the last sub-step often has none
    env.close()
