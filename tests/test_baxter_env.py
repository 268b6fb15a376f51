"""Tests of the Baxter MJCF model and iocgym/BaxterMailDelivery-v0 (thesis 4.7.3.2)."""

import itertools
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import iocgym  # noqa: F401
from iocgym.datasets import mail_delivery as md
from iocgym.envs.baxter_mail_delivery import (
    OBS_INDEX, TOOL_DOWN, BaxterMailDeliveryEnv, MailDeliveryDemonstrator, frames_from_observation,
)
from iocgym.envs.baxter_model import ARM_JOINTS, JOINT_RANGE, baxter_xml, dh_forward_kinematics, solve_ik


@pytest.fixture(scope="module")
def env():
    e = BaxterMailDeliveryEnv(action_type="target")
    yield e
    e.close()


def test_forward_kinematics_matches_dh_table():
    model = mujoco.MjModel.from_xml_string(baxter_xml(left="active", right="active"))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        adr = [model.jnt_qposadr[model.joint(f"{side}_{j}").id] for j in ARM_JOINTS]
        hand = model.body(f"{side}_hand").id
        ee = model.site(f"{side}_ee").id if side == "left" else None
        for q in rng.uniform(JOINT_RANGE[:, 0], JOINT_RANGE[:, 1], size=(25, 7)):
            data.qpos[adr] = q
            mujoco.mj_kinematics(model, data)
            T = dh_forward_kinematics(q, side)
            assert np.abs(data.xpos[hand] - T[:3, 3]).max() < 1e-6
            assert np.abs(data.xmat[hand].reshape(3, 3) - T[:3, :3]).max() < 1e-6
            if ee is not None:  # suction-cup tip 0.10 m along hand z
                assert np.abs(data.site_xpos[ee] - dh_forward_kinematics(q, side, tool_offset=0.10)[:3, 3]).max() < 1e-6
    # published zero pose of the right hand (robots.md 3.2)
    np.testing.assert_allclose(dh_forward_kinematics(np.zeros(7), "right")[:3, 3], [0.797, -0.992, 0.321], atol=1e-3)


@pytest.mark.parametrize("action_type", ["displacement", "target", "torque"])
def test_check_env(action_type):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    e = gym.make("iocgym/BaxterMailDelivery-v0", action_type=action_type)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(e.unwrapped, skip_render_check=True)
        sb3_check_env(e.unwrapped)
    e.close()


def test_same_seed_same_layout_and_rollout():
    runs = []
    for _ in range(2):
        e = gym.make("iocgym/BaxterMailDelivery-v0", motor_noise=0.01, tag_noise=0.002, tag_dropout=0.2)
        obs, info = e.reset(seed=123)
        e.action_space.seed(7)
        traj = [obs]
        for _ in range(20):
            obs, *_ = e.step(e.action_space.sample())
            traj.append(obs)
        runs.append((info["layout"], np.array(traj)))
        e.close()
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    e = gym.make("iocgym/BaxterMailDelivery-v0")
    assert e.reset(seed=1)[1]["layout"] != e.reset(seed=2)[1]["layout"]
    e.close()


def _key_points(layout):
    P = layout.positions
    pts = [P[0] + [0, 0, md.MAIL_THICKNESS], P[0] + [0, 0, md.LIFT + 0.01]]
    for i in (1, 2):
        pts += [P[i] + [0, 0, md.VIA_DIP + md.MAIL_THICKNESS], P[i] + [0, 0, md.LIFT + 0.01]]
    for i in (3, 4, 5):
        pts += [P[i] + [0, 0, md.RELEASE_HEIGHT], P[i] + [0, 0, md.BOX_APPROACH + 0.01]]
    return pts


def test_every_layout_is_reachable(env):
    m, d = env.model, env.data
    points = []
    # the corners of every sampling region (1 cm beyond, for the demonstrator's jitter) at the working heights
    for i, name in enumerate(md.OBJECTS):
        (x0, x1), (y0, y1) = md.REGIONS[name]
        z0 = md.TABLE_Z + (md.BOX_SIZE[2] if name.startswith("box") else 0.0)
        hs = ((md.RELEASE_HEIGHT, md.BOX_APPROACH + 0.01) if name.startswith("box")
              else (md.MAIL_THICKNESS, md.LIFT + 0.02))
        points += [np.array([x, y, z0 + h]) for x, y, h in itertools.product((x0 - 0.01, x1 + 0.01), (y0 - 0.01, y1 + 0.01), hs)]
    # and the key points of layouts drawn by reset
    for seed in range(25):
        env.reset(seed=seed)
        points += _key_points(env.layout)
    for p in points:
        q, err = solve_ik(m, d, "left_ee", p, TOOL_DOWN, q0=env.home_qpos, iters=300)
        assert err < 1e-4, f"unreachable {p}"
        assert np.all(q >= JOINT_RANGE[:, 0] - 1e-9) and np.all(q <= JOINT_RANGE[:, 1] + 1e-9)


def test_demonstrator_always_succeeds(env):
    for k in range(9):
        mode = k % 3
        obs, info = env.reset(seed=500 + k, options={"mode": mode})
        pol = MailDeliveryDemonstrator(env, seed=k)
        total = 0.0
        for _ in range(500):
            obs, r, term, trunc, info = env.step(pol.act(obs))
            total += r
            if term:
                break
        assert term and info["is_success"] and info["executed_mode"] == mode
        assert total > env.success_bonus  # progress is positive along the demonstration
        with pytest.raises(RuntimeError, match=r"episode is over \(the mail was delivered into box \d\)"):
            env.step(pol.act(obs))  # the bonus is paid once


def test_frames_observation_matches_truth(env):
    obs, info = env.reset(seed=3)
    np.testing.assert_allclose(frames_from_observation(obs), info["frames"], atol=1e-12)
    np.testing.assert_allclose(obs[OBS_INDEX["ee_pos"]], md.HOME_EE, atol=0.03)


def test_tag_noise_and_dropout():
    e = BaxterMailDeliveryEnv(tag_noise=0.01, tag_dropout=0.5)
    obs, info = e.reset(seed=0)
    held = obs[OBS_INDEX["tag_pos"]].copy()
    drops = 0
    for _ in range(10):
        obs, *_ , info = e.step(np.zeros(4, dtype=np.float32))
        vis = obs[OBS_INDEX["tag_visible"]].astype(bool)
        pos = obs[OBS_INDEX["tag_pos"]].reshape(6, 3)
        np.testing.assert_array_equal(pos[~vis], held.reshape(6, 3)[~vis])  # unseen tags repeat the last pose
        assert np.all(np.abs(pos[vis] - info["frames"][vis, :3, 3]) < 0.06)
        drops += (~vis).sum()
        held = obs[OBS_INDEX["tag_pos"]].copy()
    assert drops > 0
    e.close()


def test_move_box_and_human_guidance(env):
    obs, info = env.reset(seed=4, options={"move_box": {"box": 1, "step": 2, "delta": [0.05, 0.0]}})
    x0 = info["layout"]["box1"][0]
    for _ in range(3):
        obs, *_, info = env.step(np.append(obs[OBS_INDEX["ee_pos"]], -1.0).astype(np.float32))
    assert info["layout"]["box1"][0] == pytest.approx(x0 + 0.05)
    # a person pulling towards the mail moves the hand against the controller holding still
    start = None
    for human in (None, {"mode": 0, "start": 0, "stop": 50, "stiffness": 400.0, "max_force": 30.0}):
        opts = {} if human is None else {"human": human}
        obs, info = env.reset(seed=5, options=opts)
        hold = obs[OBS_INDEX["ee_pos"]].copy()
        for _ in range(30):
            obs, *_, info = env.step(np.append(hold, -1.0).astype(np.float32))
        d = np.linalg.norm(obs[OBS_INDEX["ee_pos"]] - (info["mail_pos"] + [0, 0, md.MAIL_THICKNESS]))
        if human is None:
            start = d
        else:
            assert np.linalg.norm(info["human_force"]) > 0
            assert d < start - 0.01


def test_bad_arguments():
    with pytest.raises(ValueError, match="action_type"):
        BaxterMailDeliveryEnv(action_type="joint")
    e = BaxterMailDeliveryEnv()
    with pytest.raises(ValueError, match="unknown reset option"):
        e.reset(seed=0, options={"colour": 1})
    with pytest.raises(ValueError, match="mode"):
        e.reset(seed=0, options={"mode": 5})
    e.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        e.step(np.zeros(3))
    e.close()


def test_render_rgb_array():
    e = gym.make("iocgym/BaxterMailDelivery-v0", render_mode="rgb_array", width=64, height=48)
    e.reset(seed=0)
    img = e.render()  # real offscreen rendering (EGL/OSMesa), as CI installs it
    assert img.shape == (48, 64, 3) and img.std() > 0
    e.close()


def test_person_gives_up_exactly_when_the_robot_resists_long_enough():
    # the robot holds a fixed reference while a person pulls towards the mail; the resistance
    # rho = -(K (ref - tip)) . f / |f| recomputed here from the observation must reach the
    # threshold for ceil(give_up_time / dt) consecutive steps exactly at the give-up step
    e = BaxterMailDeliveryEnv(action_type="target", stiffness=1500.0)
    thr, t_give = 20.0, 0.1  # 0.1 s = 5 steps of 0.02 s
    human = {"mode": 0, "start": 3, "stiffness": 400.0, "max_force": 30.0, "give_up_force": thr,
             "give_up_time": t_give}
    obs, _ = e.reset(seed=5, options={"human": human})
    ref = obs[OBS_INDEX["ee_pos"]].copy()
    act = np.append(ref, -1.0).astype(np.float32)
    ref_clipped = np.clip(act[:3].astype(np.float64), e.action_space.low[:3], e.action_space.high[:3])
    rho, active = [], []
    for _ in range(40):
        obs, *_, info = e.step(act)
        f = info["human_force"]
        n = np.linalg.norm(f)
        active.append(n > 0)
        rho.append(-(1500.0 * (ref_clipped - obs[OBS_INDEX["ee_pos"]])) @ f / n if n > 0 else 0.0)
    need = int(np.ceil(t_give / e.dt - 1e-9))
    run, expect = 0, None
    for k, r in enumerate(rho):
        if not active[k]:
            continue
        run = run + 1 if r >= thr else 0
        if run >= need:
            expect = k
            break
    assert expect is not None and expect >= 3 + need - 1
    assert e.human_gave_up_step == expect
    assert all(active[3:expect + 1]) and not any(active[expect + 1:])  # lets go from the next step on
    # a threshold the robot never reaches: the person never gives up
    e.reset(seed=5, options={"human": {**human, "give_up_force": 1e6}})
    for _ in range(20):
        e.step(act)
    assert e.human_gave_up_step is None and np.linalg.norm(e.human_force) > 0
    e.close()


def test_trajectory_guided_person_keeps_the_demonstration_pace(env):
    lay = md.sample_layout(3)
    env.reset(seed=0, options={"mode": 1, "layout": lay, "human": {"mode": 2, "guide": "trajectory"}})
    env.holding = True
    env.visited[:] = [False, True]  # orange passed: the part of mode 2's path after the via dip
    g0 = env._human_goal()
    path, dip = env._human_path()
    i0 = dip + int(np.argmin(np.linalg.norm(path[dip:] - env.ee_pos, axis=1)))
    np.testing.assert_allclose(g0, path[i0])
    env.step_count += 3  # three steps later: 3 x 0.02 s = 6 samples of 0.01 s further, wherever the hand is
    np.testing.assert_allclose(env._human_goal(), path[min(i0 + 6, len(path) - 1)])


def test_bad_human_keys():
    e = BaxterMailDeliveryEnv(action_type="target")
    for bad in ({"give_up_force": -1.0}, {"give_up_force": float("nan")}, {"give_up_time": -0.1},
                {"give_up_time": float("inf")}, {"guide": "bogus"}, {"patience": 1.0}):
        with pytest.raises(ValueError, match="human|give_up|guide"):
            e.reset(seed=0, options={"human": {"mode": 1, **bad}})
    e.close()
    t = BaxterMailDeliveryEnv(action_type="torque")
    with pytest.raises(ValueError, match="torque"):
        t.reset(seed=0, options={"human": {"mode": 1, "give_up_force": 10.0}})
    t.reset(seed=0, options={"human": {"mode": 1}})  # without the give-up rule torque control is fine
    t.close()


def _first_steps(e, options=None):
    obs, info = e.reset(seed=0, options=options)
    out = [obs, info["mode"]]
    for _ in range(3):
        out += e.step(np.array([0.3, 0.3, -0.5, 1.0]))[:2]
    return out


def test_rejected_reset_options_change_nothing():
    opts = {"human": {"mode": 1}}
    fresh = _first_steps(BaxterMailDeliveryEnv(), opts)
    e = BaxterMailDeliveryEnv()
    _first_steps(e, opts)
    bad = [({"mode": 5}, "mode must be an integer 0, 1 or 2"), ({"mode": 1.7}, "mode must be an integer"),
           ({"mode": "2"}, "mode must be an integer"), ({"mode": True}, "mode must be an integer"),
           ({"human": {"mode": 1, "stiffness": np.nan}}, "human 'stiffness' must be a finite number >= 0"),
           ({"human": {"mode": 1, "stiffness": np.inf}}, "stiffness"),
           ({"human": {"mode": 1, "max_force": np.nan}}, "human 'max_force' must be a finite number >= 0"),
           ({"human": {"mode": 1.5}}, "human 'mode' must be an integer"),
           ({"mode": 0, "move_box": 5}, "move_box must be a dict or a list"),
           ({"mode": 0, "layout": {"mail": [np.nan, 0.0]}}, "layout"),
           ({"mode": 0, "motor_noise": None}, "motor_noise must be a finite number >= 0, got None"),
           ({"mode": 0, "qpos": [10.0] * 7}, r"qpos\[0\] = 10 rad is outside the s0 joint range .*\(\+-0.1 rad\)"),
           ({"mode": 0, "move_box": {"box": 1, "step": 2.7, "delta": [0.05, 0.0]}},
            "move_box step must be a whole number >= 0, got 2.7"),
           ({"mode": 0, "move_box": {"box": 1, "step": None, "delta": [0.05, 0.0]}}, "move_box step"),
           ({"mode": 0, "move_box": {"box": 1, "step": 3, "delta": [0.05, 0.0], "foo": 1}}, "unknown move_box keys"),
           ({"mode": 0, "move_box": {"box": True, "step": 3, "delta": [0.05, 0.0]}}, "move_box box must be 0, 1 or 2"),
           ({"mode": 0, "move_box": {"box": "x", "step": 3, "delta": [0.05, 0.0]}}, "move_box box must be 0, 1 or 2"),
           ({"mode": 0, "move_box": {"box": 1, "step": 3, "to": "far"}}, "move_box 'to'/'delta' must be")]
    for options, match in bad:
        with pytest.raises(ValueError, match=match):
            e.reset(options=options)
    with pytest.raises(ValueError, match="options must be a dict"):
        e.reset(options="abc")
    for x, y in zip(_first_steps(e, opts), fresh):
        np.testing.assert_array_equal(x, y)
    assert e.reset(seed=0, options={"mode": np.int64(2)})[1]["mode"] == 2  # numpy integers are integers


@pytest.mark.parametrize("kwargs", [{"width": 0}, {"height": -1}, {"render_mode": "bogus"}])
def test_bad_render_arguments(kwargs):
    with pytest.raises(ValueError, match="pixels >= 1|render_mode must be one of"):
        BaxterMailDeliveryEnv(**kwargs)


def test_the_persons_schedule_takes_whole_control_steps():
    env = gym.make("iocgym/BaxterMailDelivery-v0").unwrapped
    for key, bad in (("start", None), ("stop", "10"), ("start", 2.5)):
        with pytest.raises(ValueError, match=f"human '{key}' must be a whole number of control steps"):
            env.reset(seed=0, options={"human": {"mode": 1, key: bad}})
    env.reset(seed=0, options={"human": {"mode": 1, "start": 5.0, "stop": 50}})  # 5.0 is step 5
    env.close()


def test_render_fps_follows_the_control_period():
    assert BaxterMailDeliveryEnv().metadata["render_fps"] == 50  # dt = 5 x 4 ms
    env = BaxterMailDeliveryEnv(frame_skip=10)
    assert env.dt == pytest.approx(0.04) and env.metadata["render_fps"] == 25
    assert BaxterMailDeliveryEnv.metadata["render_fps"] == 50  # the class's default is not changed


def test_large_frames_are_drawn_whole():
    """The offscreen buffer grows with the requested frame (the MJCF's is 640 x 480)."""
    e = gym.make("iocgym/BaxterMailDelivery-v0", render_mode="rgb_array", width=1024, height=768)
    e.reset(seed=0)
    img = e.render()
    assert img.shape == (768, 1024, 3)
    assert img[:288].max(axis=2).mean() > 0 and img[:, 640:].max(axis=2).mean() > 0  # not black beyond 640 x 480
    e.close()


def test_unknown_camera_is_refused():
    with pytest.raises(ValueError, match="camera_name must be None .* one of .*overview"):
        BaxterMailDeliveryEnv(render_mode="rgb_array", camera_name="no_such_cam")


def test_reset_accepts_a_state_just_beyond_the_soft_joint_limits():
    """MuJoCo's limits are soft: a rollout's own qpos can pass them by a few hundredths of a radian."""
    e = BaxterMailDeliveryEnv()
    hi = np.asarray(JOINT_RANGE, dtype=float)[:, 1]
    q = hi + 0.04
    e.reset(seed=0, options={"mode": 0, "qpos": q})
    np.testing.assert_allclose(e.data.qpos[e._qadr], q)
    e.close()


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: the class docstring's potential, grasp, visit and delivery rules recomputed
# from obs / info and the task constants; torque limits typed in from robots.md 3.2.
_BAXTER_TAU = np.array([50.0, 100.0, 50.0, 50.0, 15.0, 15.0, 15.0])


def _potential(obs, info):
    F = info["frames"][:, :3, 3]
    mail, tip = info["mail_pos"], obs[OBS_INDEX["ee_pos"]]
    if not info["holding"]:
        return -np.linalg.norm(tip - (mail + [0, 0, md.MAIL_THICKNESS]))
    cyan, orange = info["visited"]["cyan"], info["visited"]["orange"]
    if not (cyan or orange):
        return 1.0 - min(np.linalg.norm(F[i] + [0, 0, md.VIA_DIP] - mail) for i in (1, 2))
    if cyan and orange:
        return 1.0
    boxes = (3,) if cyan else (4, 5)  # mode 0: cyan -> box 0; modes 1, 2: orange -> box 1 / box 2
    return 2.0 - min(np.linalg.norm(F[b] + [0, 0, md.RELEASE_HEIGHT - md.MAIL_THICKNESS] - mail) for b in boxes)


@pytest.mark.parametrize("mode", [0, 1])
def test_reward_is_the_documented_potential_difference_plus_bonus(env, mode):
    obs, info = env.reset(seed=40 + mode, options={"mode": mode})
    pol = MailDeliveryDemonstrator(env, seed=mode)
    phi = _potential(obs, info)
    stages = set()
    for _ in range(500):
        obs, r, term, trunc, info = env.step(pol.act(obs))
        if term:
            assert info["reward_progress"] == 0.0 and info["reward_bonus"] == 10.0 and r == 10.0
            break
        new = _potential(obs, info)
        assert info["reward_progress"] == pytest.approx(new - phi, abs=1e-12)
        assert r == pytest.approx(new - phi, abs=1e-12) and info["reward_bonus"] == 0.0
        stages.add((info["holding"], info["visited"]["cyan"] or info["visited"]["orange"]))
        phi = new
    assert term and {(False, False), (True, False), (True, True)} <= stages


def test_displacement_actions_move_the_reference_by_max_step_from_the_tip():
    """reference = clip(tip + 0.02 a[:3], WORKSPACE_LOW, WORKSPACE_HIGH), the workspace of the docs."""
    from iocgym.envs.baxter_mail_delivery import WORKSPACE_HIGH, WORKSPACE_LOW

    np.testing.assert_allclose(WORKSPACE_LOW, [0.30, -0.35, md.TABLE_Z])
    np.testing.assert_allclose(WORKSPACE_HIGH, [0.85, 0.75, 0.35])
    e = BaxterMailDeliveryEnv()
    obs, _ = e.reset(seed=0)
    seen = []
    original = e.controller.torque
    e.controller.torque = lambda data, x_ref, K, **kw: (seen.append(np.array(x_ref)), original(data, x_ref, K, **kw))[1]
    rng = np.random.default_rng(1)
    for _ in range(5):
        a = rng.uniform(-1, 1, 4)
        tip = obs[OBS_INDEX["ee_pos"]].copy()
        seen.clear()
        obs, *_ = e.step(a.astype(np.float32))
        ref = np.clip(tip + 0.02 * a[:3].astype(np.float32), WORKSPACE_LOW, WORKSPACE_HIGH)
        assert len(seen) == e.frame_skip  # the law is recomputed at every MuJoCo step, same reference
        for x_ref in seen:
            np.testing.assert_allclose(x_ref, ref, atol=1e-6)
    e.close()


def test_torque_actions_are_fractions_of_the_robots_md_limits():
    e = BaxterMailDeliveryEnv(action_type="torque")
    e.reset(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(3):
        a = rng.uniform(-0.2, 0.2, 8)
        a[0] = 1.5  # beyond the box: the limit
        e.step(a)
        np.testing.assert_allclose(e.data.ctrl[e._act], np.clip(a[:7], -1, 1) * _BAXTER_TAU, rtol=1e-6)
    e.close()


def test_reset_joint_noise_is_uniform_within_the_noise_scale(env):
    dev = np.array([env.reset(seed=s)[0][OBS_INDEX["qpos"]] - env.home_qpos for s in range(30)])
    assert np.all(np.abs(dev) <= 0.01)
    assert dev.min() < -0.008 and dev.max() > 0.008 and 70 < np.sum(dev < 0) < 140


def test_suction_engages_within_the_documented_tolerance(env):
    """Within 0.03 m of the mail top in the plane and 0.02 m in height (GRASP_TOLERANCE), with suction on."""
    m, d = env.model, env.data
    cases = [((0.0, 0.0, 0.015), True), ((0.0, 0.0, 0.025), False), ((0.025, 0.0, 0.005), True),
             ((0.0, 0.035, 0.005), False), ((0.02, -0.02, 0.01), True)]
    for offset, engages in cases:
        env.reset(seed=6)
        top = env._mail_pos + np.array([0.0, 0.0, md.MAIL_THICKNESS])
        q, err = solve_ik(m, d, "left_ee", top + np.array(offset), TOOL_DOWN, q0=env.home_qpos, iters=300)
        assert err < 1e-4  # the cases lie >= 5 mm from the tolerance's edges
        d.qpos[env._qadr], d.qvel[:] = q, 0.0
        mujoco.mj_forward(m, d)
        env._suction(True)
        assert env.holding == engages, offset


def test_via_area_is_visited_within_its_radius_and_height(env):
    """Visited when the carried mail is within VIA_RADIUS (0.06 m) of the area centre in the plane and
    less than VIA_HEIGHT (0.09 m) above the table."""
    cases = [((0.0, 0.0, 0.08), True), ((0.0, 0.0, 0.10), False), ((0.055, 0.0, 0.02), True),
             ((0.0, -0.065, 0.02), False), ((0.04, 0.04, 0.05), True)]
    for area, flag in ((1, "cyan"), (2, "orange")):
        for (dx, dy, h), visited in cases:
            env.reset(seed=7)
            c = env.layout.positions[area]
            env._mail_pos = np.array([c[0] + dx, c[1] + dy, md.TABLE_Z + h])
            env._check_visits()
            assert env.visited[area - 1] == visited and not env.visited[2 - area], (flag, dx, dy, h)


@pytest.mark.parametrize("yaw", [0.7, -0.6])
def test_release_over_a_turned_box_uses_the_box_frame(env, yaw):
    """Delivered when the released mail's centre is over the opening: |x|, |y| < BOX_OPENING in the
    frame of the box (turned by its yaw)."""
    lay = md.sample_layout(11)
    xy_yaw = np.column_stack([lay.positions[:, :2], lay.yaw])
    xy_yaw[4, 2] = yaw  # box 1
    c, s = np.cos(yaw), np.sin(yaw)
    for local, inside in (((0.85, -0.85), True), ((0.85, 0.85), True), ((1.1, 0.0), False), ((0.3, -1.15), False)):
        env.reset(seed=0, options={"layout": xy_yaw, "mode": 1})
        box = env.layout.positions[4]
        lx, ly = np.array(local) * md.BOX_OPENING
        env.holding = True
        env._mail_pos = np.array([box[0] + c * lx - s * ly, box[1] + s * lx + c * ly, box[2] + 0.03])
        env._suction(False)
        assert (env.delivered_box == 1) == inside, local


def test_observation_is_the_documented_mujoco_state(env):
    """ee position / quaternion / linear velocity of the cup tip site (mj_objectVelocity), the holding
    flag, arm joint positions and velocities, the elapsed time."""
    obs, _ = env.reset(seed=8)
    m, d = env.model, env.data
    ee = m.site("left_ee").id
    rng = np.random.default_rng(0)
    for k in range(1, 6):
        target = obs[OBS_INDEX["ee_pos"]] + rng.uniform(-0.03, 0.03, 3)
        obs, *_ = env.step(np.append(target, -1.0).astype(np.float32))
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, ee, vel, 0)  # (angular, linear), world
        np.testing.assert_allclose(obs[OBS_INDEX["ee_pos"]], d.site_xpos[ee], atol=1e-12)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, obs[OBS_INDEX["ee_quat"]])
        np.testing.assert_allclose(R.reshape(3, 3), d.site_xmat[ee].reshape(3, 3), atol=1e-9)
        np.testing.assert_allclose(obs[OBS_INDEX["ee_vel"]], vel[3:], atol=1e-9)
        assert np.abs(vel[3:]).max() > 1e-3
        np.testing.assert_array_equal(obs[OBS_INDEX["holding"]], [0.0])
        jnt = [m.joint(f"left_{j}").id for j in ARM_JOINTS]
        np.testing.assert_array_equal(obs[OBS_INDEX["qpos"]], d.qpos[m.jnt_qposadr[jnt]])
        np.testing.assert_array_equal(obs[OBS_INDEX["qvel"]], d.qvel[m.jnt_dofadr[jnt]])
        assert obs[OBS_INDEX["time"]][0] == pytest.approx(k * 0.02)
