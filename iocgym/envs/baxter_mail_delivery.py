"""``iocgym/BaxterMailDelivery-v0``: assisted mail delivery with AR-tag task frames (thesis 4.7.3.2).

A Baxter left arm with a suction cup picks up a piece of mail and delivers it into one of three
mailboxes; which box is right depends on which via area (cyan or orange) the mail passed
(Fig. 4.19-4.20). The constraint comes only from demonstrations: the environment tells nobody
the rule except through ``info`` (the latent true mode and the success flag).
"""

from __future__ import annotations

from typing import Any

from iocgym._gl import default_mujoco_gl
default_mujoco_gl()

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from iocgym.datasets.mail_delivery import (
    BOX_OPENING,
    BOX_SIZE,
    HOME_EE,
    MAIL_THICKNESS,
    MODE_BOX,
    MODE_VIA,
    OBJECTS,
    RELEASE_HEIGHT,
    TABLE_Z,
    VIA_DIP,
    VIA_HEIGHT,
    VIA_RADIUS,
    Demonstration,
    Layout,
    demonstrate,
    layout_from_options,
    sample_layout,
)
from iocgym.core.checks import integer
from iocgym.envs._checks import (check_action, check_camera, check_render_args, finite_float, is_finite_number,
                                 reset_options, whole_number)
from iocgym.envs._rendering import render_frame, state_without_renderer
from iocgym.envs.baxter_model import ARM_JOINTS, JOINT_RANGE, TORQUE_LIMIT, baxter_xml, solve_ik
from iocgym.envs.controllers import OperationalSpaceImpedance

__all__ = ["BaxterMailDeliveryEnv", "MailDeliveryDemonstrator", "OBS_INDEX", "frames_from_observation",
           "TOOL_DOWN", "WORKSPACE_LOW", "WORKSPACE_HIGH"]

TOOL_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""End-effector orientation held by the controller: suction cup pointing down, hand x forward."""
WORKSPACE_LOW = np.array([0.30, -0.35, TABLE_Z])
WORKSPACE_HIGH = np.array([0.85, 0.75, 0.35])
"""Bounds (base frame, m) of end-effector targets; ``"target"`` actions live in this box."""
GRASP_TOLERANCE = (0.03, 0.02)
"""Suction engages when the cup tip is within 0.03 m (plane) and 0.02 m (height) of the mail top."""
_SEED_POSTURE = np.array([0.11, -0.5, -1.16, 1.89, -1.98, -1.06, -0.78])

OBS_INDEX: dict[str, slice] = {
    "ee_pos": slice(0, 3),
    "ee_quat": slice(3, 7),
    "ee_vel": slice(7, 10),
    "holding": slice(10, 11),
    "qpos": slice(11, 18),
    "qvel": slice(18, 25),
    "tag_pos": slice(25, 43),
    "tag_quat": slice(43, 67),
    "tag_visible": slice(67, 73),
    "time": slice(73, 74),
}
"""Slices of the flat observation vector (see :class:`BaxterMailDeliveryEnv`)."""
OBS_DIM = 74
_HUMAN_PATH_DT = 0.01
"""Sampling step (s) of the simulated person's own demonstration of their mode (``human`` option)."""


def _mode_index(name: str, value: Any) -> int:
    """A mode given as an integer (Python or numpy) 0, 1 or 2; anything else is a ValueError."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not 0 <= value <= 2:
        raise ValueError(f"{name} must be an integer 0, 1 or 2, got {value!r}")
    return int(value)


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
    yaw = np.asarray(yaw, dtype=float)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def frames_from_observation(obs: np.ndarray) -> np.ndarray:
    """The six observed AR-tag frames ``(6, 4, 4)`` (eq. 2.23's ``[T^m, b^m]``) of an observation."""
    obs = np.asarray(obs, dtype=float)
    if obs.shape != (OBS_DIM,):
        raise ValueError(f"expected an observation of shape ({OBS_DIM},), got {obs.shape}")
    pos = obs[OBS_INDEX["tag_pos"]].reshape(6, 3)
    quat = obs[OBS_INDEX["tag_quat"]].reshape(6, 4)
    T = np.zeros((6, 4, 4))
    for i in range(6):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, quat[i] / np.linalg.norm(quat[i]))
        T[i, :3, :3] = R.reshape(3, 3)
    T[:, :3, 3] = pos
    T[:, 3, 3] = 1.0
    return T


def _scene_xml() -> tuple[str, str]:
    """Asset and worldbody fragments of the table, the AR-tagged objects (mocap bodies)."""
    assets = """    <texture name="artag" type="2d" builtin="checker" rgb1="0 0 0" rgb2="1 1 1" width="64" height="64" mark="edge" markrgb="0 0 0"/>
    <material name="artag" texture="artag" texrepeat="2 2"/>
    <material name="table" rgba="0.55 0.42 0.3 1"/>"""
    tag = '<geom type="box" size="0.025 0.025 0.0006" pos="{pos}" material="artag" class="static"/>'
    hx, hy, hz = BOX_SIZE[0] / 2, BOX_SIZE[1] / 2, BOX_SIZE[2] / 2
    wall = 0.01
    box_geoms = lambda rgba: "\n".join([  # noqa: E731 - geoms relative to the box frame (top centre)
        f'<geom type="box" size="{hx} {hy} 0.004" pos="0 0 {-2 * hz + 0.004}" rgba="{rgba}" class="static"/>',
        f'<geom type="box" size="{wall / 2} {hy} {hz}" pos="{hx - wall / 2} 0 {-hz}" rgba="{rgba}" class="static"/>',
        f'<geom type="box" size="{wall / 2} {hy} {hz}" pos="{-hx + wall / 2} 0 {-hz}" rgba="{rgba}" class="static"/>',
        f'<geom type="box" size="{hx} {wall / 2} {hz}" pos="0 {hy - wall / 2} {-hz}" rgba="{rgba}" class="static"/>',
        f'<geom type="box" size="{hx} {wall / 2} {hz}" pos="0 {-hy + wall / 2} {-hz}" rgba="{rgba}" class="static"/>',
        tag.format(pos=f"{-hx + wall / 2} 0 0.001").replace('size="0.025 0.025', 'size="0.004 0.025'),
    ])
    box_rgba = ("0.2 0.45 0.85 1", "0.85 0.55 0.2 1", "0.7 0.35 0.1 1")
    world = [
        f'<geom name="table" type="box" pos="0.62 0.2 {TABLE_Z - 0.02}" size="0.38 0.65 0.02" material="table" '
        f'contype="1" conaffinity="2"/>',
        f'<geom name="table_leg" type="box" pos="0.62 0.2 {(TABLE_Z - 0.04 - 0.93) / 2}" '
        f'size="0.05 0.05 {(0.93 + TABLE_Z - 0.04) / 2}" rgba="0.4 0.3 0.2 1" class="static"/>',
        f'<body name="mail" mocap="true"><geom name="mail_geom" type="box" size="0.045 0.03 {MAIL_THICKNESS / 2}" '
        f'pos="0 0 {MAIL_THICKNESS / 2}" rgba="0.95 0.95 0.9 1" class="static"/>'
        + tag.format(pos=f"0 0 {MAIL_THICKNESS + 0.0006}").replace('size="0.025 0.025', 'size="0.018 0.018') + "</body>",
        f'<body name="cyan" mocap="true"><geom name="cyan_geom" type="cylinder" size="{VIA_RADIUS} 0.0008" pos="0 0 0.0008" '
        f'rgba="0 0.8 0.85 1" class="static"/>' + tag.format(pos="0 0 0.002").replace("0.025 0.025", "0.02 0.02") + "</body>",
        f'<body name="orange" mocap="true"><geom name="orange_geom" type="cylinder" size="{VIA_RADIUS} 0.0008" pos="0 0 0.0008" '
        f'rgba="1 0.55 0 1" class="static"/>' + tag.format(pos="0 0 0.002").replace("0.025 0.025", "0.02 0.02") + "</body>",
    ]
    for b in range(3):
        world.append(f'<body name="box{b}" mocap="true">{box_geoms(box_rgba[b])}</body>')
    return assets, "\n".join(world)


QPOS_RANGE_TOLERANCE = 0.1
"""How far (rad) a ``reset(options={"qpos": ...})`` angle may lie beyond its joint range (soft limits)."""

class BaxterMailDeliveryEnv(gymnasium.Env):
    """Assisted mail delivery on a Baxter (thesis 4.7.3.2, Fig. 4.19-4.28, Table 4.1).

    **Scene.** The MJCF Baxter of :mod:`iocgym.envs.baxter_model` (left arm active with a suction
    cup; right arm a fixed-pose body carrying the wrist camera of Fig. 4.20), a table, a mail
    location, a cyan and an orange via area and three mailboxes, each carrying an AR tag (a
    checker-textured marker). Layouts are drawn per ``reset(seed)`` by
    :func:`iocgym.datasets.mail_delivery.sample_layout` (documented ranges there).

    **Grasp model (kept cheap on purpose).** The mail and the other objects are mocap bodies: the
    suction cup engages when commanded (grasp > 0) with its tip within :data:`GRASP_TOLERANCE` of
    the mail top, after which the mail moves rigidly with the tip; on release (grasp <= 0) the mail
    falls straight down: into a box if its centre is over that box's opening (within
    ``BOX_OPENING`` in the box frame), else onto the table. The only simulated contact is
    suction cup vs table, so a step costs ``frame_skip`` cheap MuJoCo steps (4 ms each, the
    impedance law recomputed at every one of them, i.e. at 250 Hz; ``implicitfast`` integrator).

    **Modes.** 0 = mail -> cyan -> box 0; 1 = mail -> orange -> box 1; 2 = mail -> orange -> box 2.
    An area is *visited* when the carried mail is within ``VIA_RADIUS`` of its centre in the plane
    and less than ``VIA_HEIGHT`` above the table. ``is_success`` = the mail went into the box of the
    mode whose via area (and only that one) was visited. ``info["mode"]`` is the intended (latent)
    mode set by ``reset(options={"mode": m})`` (default drawn uniformly), used by scripted humans and
    for Table 4.1's "followed the intended mode" (``info["executed_mode"] == info["mode"]``).

    **Action** (``action_type``):

    * ``"displacement"`` (default): ``Box(-1, 1, (4,))``; ``a[:3] * max_step`` is added to the current
      end-effector position to give the reference of the shared operational-space impedance
      controller (:class:`~iocgym.envs.controllers.OperationalSpaceImpedance`, eq. 2.2 / 3.1),
      which also holds the cup pointing down; ``a[3] > 0`` commands suction.
    * ``"target"``: ``Box((WORKSPACE_LOW, -1), (WORKSPACE_HIGH, 1))``: an absolute reference position
      plus the suction command.
    * ``"torque"``: ``Box(-1, 1, (8,))``: joint torques as fractions of the torque limits
      (50, 100, 50, 50, 15, 15, 15 N m) plus the suction command (for RL baselines).

    Gravity is compensated by the robot itself (``gravcomp`` on the arm links, like Baxter's
    built-in compensation), so the impedance controller runs with ``compensate_bias=False``.

    **Observation** ``Box(-inf, inf, (74,), float64)``; slices in :data:`OBS_INDEX`:
    end-effector position (3), quaternion w x y z (4), linear velocity (3), holding flag (1), arm
    joint positions (7) and velocities (7), the six AR-tag positions (18) and quaternions (24) as the
    camera reports them (order mail, cyan, orange, box 0, box 1, box 2; Gaussian position noise
    ``tag_noise`` m and yaw noise ``tag_yaw_noise`` rad; with probability ``tag_dropout`` a tag is
    not seen in a step and its last reported pose is repeated), tag visibility flags (6) and the
    elapsed time in seconds (1). :func:`frames_from_observation` turns an observation into the
    ``(6, 4, 4)`` frames of eq. 2.23.

    **Reward.** Potential-based progress plus bonuses:
    ``r = Phi(s') - Phi(s) + success_bonus * [success] - wrong_box_penalty * [delivered, not success]``
    with ``Phi = -d(tip, mail)`` before the grasp, ``1 - min_area d(mail, area dip point)`` while
    carrying before any area is visited, ``2 - min_box d(mail, release point)`` over the boxes
    consistent with the visited area afterwards (``1`` if both areas were visited: nothing is
    consistent any more). On the delivery step ``Phi`` is held (progress 0), so that step pays the
    bonus or penalty alone. Components are in ``info``.

    **Info** (after ``reset`` and every ``step``): ``mode`` (the intended mode), ``executed_mode``
    (the mode the finished episode realized, -1 until the mail is in a consistent box),
    ``is_success``, ``visited`` (``{"cyan": bool, "orange": bool}``), ``holding``,
    ``delivered_box`` (-1 until delivered), ``layout`` (``{name: [x, y, yaw]}``), ``frames`` (the
    true ``(6, 4, 4)`` task frames, the mail's following the cup while held), ``mail_pos`` (3,),
    ``human_force`` (3,, N, the simulated person's pull this step), ``reward_progress`` and
    ``reward_bonus`` (the reward's two parts, which it is the sum of), ``time`` (s).

    **Termination** when the mail is delivered into a box (right or wrong); truncation by the
    registered ``max_episode_steps`` (500 steps = 10 s). ``step`` after termination raises a
    ``RuntimeError`` (call ``reset``); after truncation the episode may go on.

    **Reset options.** ``layout`` (a :class:`~iocgym.datasets.mail_delivery.Layout`, a ``(6, 2)``
    array of (x, y) or ``(6, 3)`` of (x, y, yaw), or ``{name: [x, y(, yaw)]}``), ``mode`` (intended
    mode), ``qpos`` (7 initial joint angles), ``motor_noise`` (override for this episode; the tag
    noise and dropout are constructor arguments), ``move_box`` (a dict or a list of dicts
    ``{"box": b, "step": k, "to": [x, y]}`` or ``"delta": [dx, dy]`` - a person relocates a mailbox,
    Fig. 4.23, 4.25), ``human`` (a dict ``{"mode": m, "start": k0, "stop": k1, "stiffness": 300.0,
    "max_force": 40.0, "guide": "key_point", "lookahead": 0.1}``: a simulated person who intends mode
    ``m`` pulls the end-effector with ``F = clip(stiffness (p_goal - p_tip), max_force)`` during steps
    ``[k0, k1)``; before the grasp ``p_goal`` is the mail; then with ``guide="key_point"`` the next key
    point of mode ``m`` - the dip point of its area until that area is visited, then its box's release
    point; with ``guide="path"`` the point ``lookahead`` m ahead (along the path, never going back) of
    the nearest point of mode ``m``'s demonstrator path in the current layout (:func:`demonstrate`
    without jitter) - its part up to the via dip while no area is visited, its part from the dip to
    the box afterwards: the person guides the hand the way they would demonstrate mode ``m``;
    with ``guide="trajectory"`` the same path *in time*: from its point nearest to the hand when the
    current part began (the person's first step before any visit, the first area visit after it)
    the goal advances one path sample per 0.01 s (the demonstrator's pace; ``lookahead`` unused);
    with ``guide="plan"`` the key ``"plan"``, a ``(K, 3)`` array, is the person's own timed plan:
    ``p_goal = plan[min(k, K - 1)]`` at step ``k`` (e.g. their demonstration of ``m`` at their mean
    pace, see :func:`iocgym.benchmarks.mail_delivery_tables.person_plan`), and the optional
    ``"plan_redirect"`` (same form) replaces it once an area other than mode ``m``'s has been
    visited (the person redirects the delivery to their box instead of going back to their area);
    Fig. 4.26-4.27). Optional, all off by default (the person above is then unchanged):
    ``"after_visit": True`` - the person pulls only once an area has been visited;
    ``"give_up_force": f`` (N), ``"give_up_time": 0.5`` (s), ``"give_up_impulse"`` (N s) - the
    person *lets go when the robot resists*: at the end of every step the resistance
    ``rho = -(K (p_ref - p_tip)) . F / |F|`` (the arm's impedance spring force against the pull) is
    recorded in :attr:`human_resistance`; once ``rho >= f`` for ``ceil(give_up_time / dt)``
    consecutive steps (or, with ``give_up_impulse``, once ``sum rho dt`` over such consecutive steps
    reaches it) the person stops pulling for the rest of the episode (from the next step;
    :attr:`human_gave_up_step` is that step) - "the robot chooses to ignore the guidance" (4.7.3.2 D).

    Args:
        action_type: ``"displacement"``, ``"target"`` or ``"torque"``.
        frame_skip: MuJoCo steps per env step (``dt = frame_skip * timestep``, default 0.02 s).
        timestep: MuJoCo step (s).
        max_step: metres per unit displacement action.
        stiffness: translational stiffness (N/m), scalar or 3 values (critical damping designed by
            the controller); ``orientation_stiffness`` in N m/rad.
        motor_noise: std of a Gaussian joint-torque disturbance per step, as a fraction of each
            joint's torque limit (robot motor noise, 4.7.3.2 C).
        tag_noise, tag_yaw_noise, tag_dropout: AR-tag camera noise (see Observation).
        success_bonus, wrong_box_penalty: reward terms.
        reset_noise_scale: uniform joint noise (rad) around the home posture at reset.
        render_mode, width, height, camera_name: rendering (``"overview"``, ``"right_wrist_camera"``).

    ## Version History
    * v0: initial version (iocgym 0.1). Since then (development, before any release), additive
      and off by default, so earlier episodes repeat exactly: the ``human`` option's ``guide="path"``
      (then ``"trajectory"`` and ``"plan"`` with ``plan_redirect``), and its ``after_visit`` and
      ``give_up_force`` / ``give_up_time`` / ``give_up_impulse`` keys (a person who lets go when the
      arm resists); :attr:`human_resistance` and :attr:`human_gave_up_step`. Stricter argument checks
      (valid input behaves as before): integer modes only, all reset options checked before any is set;
      ``step`` after termination raises (it had paid the delivery bonus again on every step);
      ``render_fps`` follows ``frame_skip`` and ``timestep`` (it was 50 for every ``dt``).
      2026-12-25: frames larger than 640 x 480 are drawn whole (the offscreen buffer was fixed at
      that size, the rest came back black); ``qpos`` outside the joint ranges, unknown ``move_box``
      keys, fractional steps and an unknown ``camera_name`` are refused.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 50}  # per instance: 1 / dt

    _episode_started = False  # set by reset: a new env has no episode to step

    def __init__(
        self,
        action_type: str = "displacement",
        frame_skip: int = 5,
        timestep: float = 0.004,
        max_step: float = 0.02,
        stiffness: float | tuple[float, float, float] = 1500.0,
        orientation_stiffness: float = 60.0,
        motor_noise: float = 0.0,
        tag_noise: float = 0.0,
        tag_yaw_noise: float = 0.0,
        tag_dropout: float = 0.0,
        success_bonus: float = 10.0,
        wrong_box_penalty: float = 5.0,
        reset_noise_scale: float = 0.01,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        camera_name: str = "overview",
    ) -> None:
        if action_type not in ("displacement", "target", "torque"):
            raise ValueError(f"action_type must be 'displacement', 'target' or 'torque', got {action_type!r}")
        integer("frame_skip", frame_skip, 1, noun="a positive integer")
        for name, v in (("max_step", max_step), ("orientation_stiffness", orientation_stiffness)):
            if not (is_finite_number(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        for name, v in (("motor_noise", motor_noise), ("tag_noise", tag_noise), ("tag_yaw_noise", tag_yaw_noise),
                        ("success_bonus", success_bonus), ("wrong_box_penalty", wrong_box_penalty),
                        ("reset_noise_scale", reset_noise_scale)):
            if not (is_finite_number(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (is_finite_number(tag_dropout) and 0.0 <= tag_dropout < 1.0):
            raise ValueError(f"tag_dropout must lie in [0, 1), got {tag_dropout!r}")
        K = np.broadcast_to(np.asarray(stiffness, dtype=float), (3,)).copy()
        if not np.all(np.isfinite(K)) or np.any(K <= 0):
            raise ValueError(f"stiffness must be positive (scalar or 3 values), got {stiffness!r}")
        check_render_args(render_mode, self.metadata["render_modes"], width, height)
        self.action_type = action_type
        self.frame_skip = int(frame_skip)
        self.max_step = float(max_step)
        self.K = K
        self.motor_noise = float(motor_noise)
        self.tag_noise, self.tag_yaw_noise, self.tag_dropout = float(tag_noise), float(tag_yaw_noise), float(tag_dropout)
        self.success_bonus, self.wrong_box_penalty = float(success_bonus), float(wrong_box_penalty)
        self.reset_noise_scale = float(reset_noise_scale)

        assets, world = _scene_xml()
        self.xml = baxter_xml(timestep=timestep, assets=assets, worldbody=world, model_name="baxter_mail_delivery")
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        check_camera(self.model, camera_name)
        vis = self.model.vis.global_  # the offscreen framebuffer must hold the whole frame
        vis.offwidth, vis.offheight = max(vis.offwidth, int(width)), max(vis.offheight, int(height))
        self.metadata = {**self.metadata, "render_fps": max(1, int(round(1.0 / self.dt)))}
        self.data = mujoco.MjData(self.model)
        self._jnt = np.array([self.model.joint(f"left_{j}").id for j in ARM_JOINTS])
        self._qadr = self.model.jnt_qposadr[self._jnt]
        self._dadr = self.model.jnt_dofadr[self._jnt]
        self._act = np.array([self.model.actuator(f"left_{j}_motor").id for j in ARM_JOINTS])
        self._ee = self.model.site("left_ee").id
        self._hand_body = self.model.body("left_hand").id
        self._mocap = np.array([self.model.body_mocapid[self.model.body(n).id] for n in OBJECTS])
        # home posture: the cup tip at HOME_EE pointing down (solved once by damped least squares)
        q_home, err = solve_ik(self.model, self.data, "left_ee", HOME_EE, TOOL_DOWN, q0=_SEED_POSTURE, iters=500)
        if err > 1e-4:
            raise RuntimeError(f"home posture IK failed (error {err:.2e})")
        self.home_qpos = q_home
        self.controller = OperationalSpaceImpedance(
            self.model, "left_ee", dofs=self._dadr, posture=q_home, orientation_stiffness=orientation_stiffness,
            posture_stiffness=5.0, compensate_bias=False)
        self._principal = (self.K.copy(), np.eye(3))

        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
        if action_type == "target":
            self.action_space = spaces.Box(np.append(WORKSPACE_LOW, -1.0).astype(np.float32),
                                           np.append(WORKSPACE_HIGH, 1.0).astype(np.float32), dtype=np.float32)
        else:
            n = 4 if action_type == "displacement" else 8
            self.action_space = spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)

        self.render_mode = render_mode
        self.width, self.height, self.camera_name = int(width), int(height), camera_name
        self._renderer = None
        self.layout: Layout = sample_layout(0)
        self._reset_state()

    # ------------------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Seconds per environment step."""
        return float(self.model.opt.timestep * self.frame_skip)

    def _reset_state(self) -> None:
        self.holding = False
        self.delivered_box = -1
        self.visited = np.zeros(2, dtype=bool)
        self.mode = 0
        self.step_count = 0
        self._human: dict[str, Any] | None = None
        self._moves: list[dict[str, Any]] = []
        self._motor_noise = self.motor_noise
        self._mail_pos = np.zeros(3)
        self._obs_tags = np.zeros((6, 7))
        self._visible = np.ones(6)
        self.human_force = np.zeros(3)
        self.human_resistance = 0.0
        self.human_gave_up_step: int | None = None
        self._visit: tuple[int, np.ndarray] | None = None
        self._prev_ref: np.ndarray | None = None

    def _set_objects(self) -> None:
        self.data.mocap_pos[self._mocap] = self.layout.positions
        self.data.mocap_quat[self._mocap] = _yaw_quat(self.layout.yaw)
        self.data.mocap_pos[self._mocap[0]] = self._mail_pos

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options)
        known = {"layout", "mode", "qpos", "motor_noise", "move_box", "human"}
        unknown = set(options) - known
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: {sorted(known)}")
        # check every option before anything is changed: a rejected reset leaves the env as it was
        if "layout" in options:  # a dry run (a dict layout draws its other objects from a throwaway generator)
            layout_from_options(options["layout"], np.random.default_rng(0))
        mode = options.get("mode", None)
        if mode is not None:
            mode = _mode_index("mode", mode)
        motor_noise = self.motor_noise
        if "motor_noise" in options:
            motor_noise = finite_float("motor_noise", options["motor_noise"], minimum=0.0)
        moves = self._parse_moves(options.get("move_box"))
        human = self._parse_human(options.get("human"))
        if "qpos" in options:
            q = np.asarray(options["qpos"], dtype=float)
            if q.shape != (7,) or not np.all(np.isfinite(q)):
                raise ValueError(f"qpos must be 7 finite joint angles, got {options['qpos']!r}")
            # MuJoCo's joint limits are soft (a rollout's own qpos can pass them by a few hundredths
            # of a radian, and such a state must reset): refused only clearly beyond them
            lo, hi = np.asarray(JOINT_RANGE, dtype=float).T
            outside = np.flatnonzero((q < lo - QPOS_RANGE_TOLERANCE) | (q > hi + QPOS_RANGE_TOLERANCE))
            if outside.size:
                j = int(outside[0])
                raise ValueError(f"qpos[{j}] = {q[j]:g} rad is outside the {ARM_JOINTS[j]} joint range "
                                 f"[{lo[j]:g}, {hi[j]:g}] (+-{QPOS_RANGE_TOLERANCE:g} rad)")
        super().reset(seed=seed)
        self._reset_state()
        rng = self.np_random
        self.layout = layout_from_options(options["layout"], rng) if "layout" in options else sample_layout(rng)
        self.mode = int(rng.integers(3)) if mode is None else mode
        self._motor_noise = motor_noise
        self._moves = moves
        self._human = human
        mujoco.mj_resetData(self.model, self.data)
        if "qpos" not in options:
            q = self.home_qpos + rng.uniform(-self.reset_noise_scale, self.reset_noise_scale, size=7)
        self.data.qpos[self._qadr] = q
        self._mail_pos = self.layout.positions[0].copy()
        self._set_objects()
        mujoco.mj_forward(self.model, self.data)
        self._phi = self._potential()
        self._observe_tags(first=True)
        if self.render_mode == "human":
            self.render()
        self._episode_started = True
        return self._get_obs(), self._info(0.0, 0.0)

    def _parse_moves(self, spec: Any) -> list[dict[str, Any]]:
        if spec is None:
            return []
        if not isinstance(spec, (dict, list, tuple)):
            raise ValueError(f"move_box must be a dict or a list of dicts, got {type(spec).__name__} {spec!r}")
        items = [spec] if isinstance(spec, dict) else list(spec)
        out = []
        for it in items:
            if not isinstance(it, dict) or "box" not in it or "step" not in it or ("to" in it) == ("delta" in it):
                raise ValueError("move_box entries must be dicts {'box': b, 'step': k, 'to': [x, y]} or with 'delta'")
            unknown = set(it) - {"box", "step", "to", "delta"}
            if unknown:
                raise ValueError(f"unknown move_box keys {sorted(unknown)}; allowed: box, step, to, delta")
            if isinstance(it["box"], bool) or it["box"] not in (0, 1, 2):
                raise ValueError(f"move_box box must be 0, 1 or 2, got {it['box']!r}")
            try:
                v = np.asarray(it.get("to", it.get("delta")), dtype=float)
            except (TypeError, ValueError):
                v = np.full(0, np.nan)
            if v.shape != (2,) or not np.all(np.isfinite(v)):
                raise ValueError(f"move_box 'to'/'delta' must be [x, y], got {it.get('to', it.get('delta'))!r}")
            step = whole_number("move_box step", it["step"], 0)
            out.append({"box": int(it["box"]), "step": step, "xy": v, "relative": "delta" in it})
        return out

    def _parse_human(self, spec: Any) -> dict[str, Any] | None:
        if spec is None:
            return None
        if not isinstance(spec, dict) or "mode" not in spec:
            raise ValueError("human must be a dict {'mode': m, 'start': k0, 'stop': k1, 'stiffness': ..., 'max_force': ...}")
        allowed = {"mode", "start", "stop", "stiffness", "max_force", "guide", "lookahead", "give_up_force",
                   "give_up_time", "give_up_impulse", "plan", "plan_redirect", "after_visit"}
        if set(spec) - allowed:
            raise ValueError(f"unknown human keys {sorted(set(spec) - allowed)}; allowed: {sorted(allowed)}")
        h = {"mode": _mode_index("human 'mode'", spec["mode"]), "start": whole_number("human 'start'", spec.get("start", 0), unit=" of control steps"),
             "stop": whole_number("human 'stop'", spec.get("stop", 10**9), unit=" of control steps"),
             "stiffness": finite_float("human 'stiffness'", spec.get("stiffness", 300.0), minimum=0.0),
             "max_force": finite_float("human 'max_force'", spec.get("max_force", 40.0), minimum=0.0),
             "guide": spec.get("guide", "key_point"), "lookahead": float(spec.get("lookahead", 0.10)),
             "give_up_force": spec.get("give_up_force", None), "give_up_time": float(spec.get("give_up_time", 0.5)),
             "give_up_impulse": spec.get("give_up_impulse", None), "after_visit": spec.get("after_visit", False)}
        if not isinstance(h["after_visit"], (bool, np.bool_)):
            raise ValueError(f"human 'after_visit' must be a bool, got {h['after_visit']!r}")
        if h["guide"] not in ("key_point", "path", "trajectory", "plan"):
            raise ValueError(f"human 'guide' must be 'key_point', 'path', 'trajectory' or 'plan', got {h['guide']!r}")
        if (h["guide"] == "plan") != ("plan" in spec):
            raise ValueError("human 'plan' (a (K, 3) array of goal positions, one per step) goes with guide='plan' "
                             "and only with it")
        if "plan_redirect" in spec and "plan" not in spec:
            raise ValueError("human 'plan_redirect' goes with 'plan'")
        for key in ("plan", "plan_redirect"):
            if key in spec:
                plan = np.asarray(spec[key], dtype=float)
                if plan.ndim != 2 or plan.shape[1] != 3 or len(plan) < 1 or not np.all(np.isfinite(plan)):
                    raise ValueError(f"human {key!r} must be a finite (K, 3) array with K >= 1, got shape {plan.shape}")
                h[key] = plan
        if h["mode"] not in (0, 1, 2) or h["stiffness"] < 0 or h["max_force"] < 0 or h["stop"] < h["start"] \
                or not (np.isfinite(h["lookahead"]) and h["lookahead"] > 0):
            raise ValueError(f"invalid human guidance {spec!r}")
        if h["give_up_force"] is not None:
            h["give_up_force"] = float(h["give_up_force"])
            if not (np.isfinite(h["give_up_force"]) and h["give_up_force"] >= 0):
                raise ValueError(f"human 'give_up_force' must be None or a finite force >= 0 (N), got "
                                 f"{spec['give_up_force']!r}")
            if self.action_type == "torque":
                raise ValueError("human 'give_up_force' needs the impedance controller's reference: action_type "
                                 "'target' or 'displacement', not 'torque'")
        if h["give_up_impulse"] is not None:
            h["give_up_impulse"] = float(h["give_up_impulse"])
            if h["give_up_force"] is None or not (np.isfinite(h["give_up_impulse"]) and h["give_up_impulse"] > 0):
                raise ValueError(f"human 'give_up_impulse' must be a positive impulse (N s) and needs "
                                 f"'give_up_force', got {spec['give_up_impulse']!r}")
        if not (np.isfinite(h["give_up_time"]) and h["give_up_time"] >= 0):
            raise ValueError(f"human 'give_up_time' must be finite and >= 0 (s), got {spec.get('give_up_time')!r}")
        h["path"], h["progress"], h["anchor"] = None, 0, None
        h["resisted"] = 0  # consecutive steps the robot has resisted (give_up_force)
        return h

    # ------------------------------------------------------------------------------------------
    @property
    def ee_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._ee].copy()

    def _consistent_boxes(self) -> list[int]:
        if self.visited.all() or not self.visited.any():
            return []
        via = 1 if self.visited[0] else 2
        return [MODE_BOX[m] for m in range(3) if MODE_VIA[m] == via]

    def _potential(self) -> float:
        P = self.layout.positions
        tip = self.ee_pos
        if not self.holding:
            return -float(np.linalg.norm(tip - (self._mail_pos + [0, 0, MAIL_THICKNESS])))
        mail = self._mail_pos
        if not self.visited.any():
            dips = P[1:3] + np.array([0.0, 0.0, VIA_DIP])
            return 1.0 - float(np.min(np.linalg.norm(dips - mail, axis=1)))
        boxes = self._consistent_boxes()
        if not boxes:
            return 1.0
        rel = P[boxes] + np.array([0.0, 0.0, RELEASE_HEIGHT - MAIL_THICKNESS])
        return 2.0 - float(np.min(np.linalg.norm(rel - mail, axis=1)))

    def _human_path(self) -> tuple[np.ndarray, int]:
        """Mode ``H``'s nominal carry path in the current layout (the demonstrator's motion without
        jitter, dense samples from the grasp to the release) and the index of its via dip."""
        h = self._human
        key = self.layout.positions.tobytes() + self.layout.yaw.tobytes()
        if h["path"] is None or h["path"][0] != key:
            demo = demonstrate(self.layout, h["mode"], rng=0, jitter=0.0, height_jitter=0.0,
                               reach_time=(2.0, 2.0), carry_time=(4.0, 4.0), dwell_time=(0.3, 0.3),
                               dt=_HUMAN_PATH_DT)
            path = demo.pos[demo.grasp]
            via = self.layout.positions[MODE_VIA[h["mode"]]]
            near = np.linalg.norm(path[:, :2] - via[:2], axis=1) < VIA_RADIUS
            dip = int(np.argmin(np.where(near, path[:, 2], np.inf)))
            h["path"] = (key, path, dip)
            h["progress"] = 0
            h["anchor"] = None
        return h["path"][1], h["path"][2]

    def _human_goal(self) -> np.ndarray:
        """Where the simulated person pulls the hand (see ``human`` in the class docstring)."""
        m = self._human["mode"]
        P = self.layout.positions
        if not self.holding:
            return self._mail_pos + np.array([0.0, 0.0, MAIL_THICKNESS])
        if self._human["guide"] == "plan":  # the person's own timed plan: goal plan[k] at step k
            plan = self._human["plan"]
            if "plan_redirect" in self._human and self.visited.any() and not self.visited[MODE_VIA[m] - 1]:
                plan = self._human["plan_redirect"]  # another area was passed: the person's redirection
            return plan[min(self.step_count, len(plan) - 1)].copy()
        if self._human["guide"] == "trajectory":
            # the person leads the hand along their own demonstration of mode H *in time*: the goal
            # starts at the point of the current part of the path nearest to the hand when that part
            # began (the person's first step before any area is visited; the step of the first area
            # visit after it, so the person keeps time with the via area even if they join later)
            # and advances at the demonstration's own pace (one path sample per 0.01 s)
            path, dip = self._human_path()
            part = int(self.visited.any())
            lo, hi = (0, dip + 1) if not part else (dip, len(path))
            a = self._human.get("anchor")
            if a is None or a[0] != part:
                k0, tip = (self.step_count, self.data.site_xpos[self._ee]) if not part or self._visit is None \
                    else self._visit
                i0 = int(np.clip(self._human["progress"], lo, hi - 1))
                i = i0 + int(np.argmin(np.linalg.norm(path[i0:hi] - tip, axis=1)))
                a = self._human["anchor"] = (part, i, k0)
            j = a[1] + int(round((self.step_count - a[2]) * self.dt / _HUMAN_PATH_DT))
            self._human["progress"] = min(j, hi - 1)
            return path[min(j, hi - 1)].copy()
        if self._human["guide"] == "path":
            # pure pursuit along the person's own way of doing mode H: the point `lookahead` m
            # (along the path) ahead of the nearest point, on the part before the via dip while no
            # area is visited, else on the part after it (towards H's box: once the mail passed an
            # area the person redirects the delivery, Fig. 4.26-4.27); progress never goes back
            path, dip = self._human_path()
            lo, hi = (0, dip + 1) if not self.visited.any() else (dip, len(path))
            i0 = int(np.clip(self._human["progress"], lo, hi - 1))
            seg = path[i0:hi]
            i = i0 + int(np.argmin(np.linalg.norm(seg - self.data.site_xpos[self._ee], axis=1)))
            self._human["progress"] = i
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path[i:hi], axis=0), axis=1))])
            j = i + int(np.searchsorted(arc, self._human["lookahead"]))
            return path[min(j, hi - 1)].copy()
        if not self.visited[MODE_VIA[m] - 1]:
            return P[MODE_VIA[m]] + np.array([0.0, 0.0, VIA_DIP + MAIL_THICKNESS])
        return P[MODE_BOX[m]] + np.array([0.0, 0.0, RELEASE_HEIGHT])

    def _reference(self, action: np.ndarray) -> np.ndarray:
        if self.action_type == "displacement":
            return np.clip(self.ee_pos + self.max_step * action[:3], WORKSPACE_LOW, WORKSPACE_HIGH)
        return np.clip(action[:3], WORKSPACE_LOW, WORKSPACE_HIGH)

    def step(self, action: np.ndarray):
        if not self._episode_started:
            raise RuntimeError("call reset() before step(): this env has no episode yet")
        if self.delivered_box >= 0:
            raise RuntimeError(f"the episode is over (the mail was delivered into box {self.delivered_box}); "
                               "call reset()")
        action = check_action(action, self.action_space.shape)
        action = np.clip(action, self.action_space.low, self.action_space.high)
        for mv in self._moves:
            if mv["step"] == self.step_count:
                pos = self.layout.positions[3 + mv["box"], :2]
                xy = pos + mv["xy"] if mv["relative"] else mv["xy"]
                self.layout = self.layout.with_object(3 + mv["box"], xy)
                self._set_objects()
        noise = (self.np_random.normal(0.0, self._motor_noise, size=7) * TORQUE_LIMIT
                 if self._motor_noise > 0 else np.zeros(7))
        human_on = (self._human is not None and self._human["start"] <= self.step_count < self._human["stop"]
                    and self.human_gave_up_step is None and (not self._human["after_visit"] or self.visited.any()))
        ref = None if self.action_type == "torque" else self._reference(action)
        if ref is not None:
            # reference velocity of eq. 2.2: the displacement per step, or the change of target
            prev = ref if self._prev_ref is None else self._prev_ref
            xd_ref = (ref - (self.ee_pos if self.action_type == "displacement" else prev)) / self.dt
            self._prev_ref = ref
        lo, hi = -TORQUE_LIMIT, TORQUE_LIMIT
        for _ in range(self.frame_skip):
            if ref is None:
                tau = action[:7] * TORQUE_LIMIT
            else:
                tau = self.controller.torque(self.data, ref, self.K, xd_ref=xd_ref, R_ref=TOOL_DOWN,
                                             principal=self._principal, check=False)
            self.data.ctrl[self._act] = np.clip(tau + noise, lo, hi)
            if human_on:
                f = self._human["stiffness"] * (self._human_goal() - self.data.site_xpos[self._ee])
                norm = np.linalg.norm(f)
                if norm > self._human["max_force"]:
                    f *= self._human["max_force"] / norm
                self.human_force = f
                mujoco.mj_applyFT(self.model, self.data, f, np.zeros(3), self.data.site_xpos[self._ee],
                                  self._hand_body, self.data.qfrc_applied)
            mujoco.mj_step(self.model, self.data)
            if human_on:
                self.data.qfrc_applied[:] = 0.0
            if self.holding:
                self._mail_pos = self.data.site_xpos[self._ee] - np.array([0.0, 0.0, MAIL_THICKNESS])
                self.data.mocap_pos[self._mocap[0]] = self._mail_pos
                self._check_visits()
        if not human_on:
            self.human_force = np.zeros(3)
        mujoco.mj_forward(self.model, self.data)
        self.human_resistance = 0.0
        if human_on and self._human["give_up_force"] is not None:
            self._give_up_check(ref)
        self._suction(action[-1] > 0.0)
        self.step_count += 1
        terminated = self.delivered_box >= 0
        success = self.is_success
        phi = self._potential() if not terminated else self._phi
        progress = phi - self._phi
        self._phi = phi
        bonus = 0.0
        if terminated:
            bonus = self.success_bonus if success else -self.wrong_box_penalty
        reward = float(progress + bonus)
        self._observe_tags()
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, bool(terminated), False, self._info(progress, bonus)

    def _give_up_check(self, ref: np.ndarray) -> None:
        """The person's give-up rule (``human`` keys ``give_up_force``, ``give_up_time``): the
        resistance ``rho = -(K (p_ref - p_tip)) . f_h / |f_h|`` (N) is the arm's impedance spring
        force against the person's pull ``f_h`` at the end of the step; after
        ``ceil(give_up_time / dt)`` consecutive steps with ``rho >= give_up_force`` the person lets
        go for the rest of the episode (from the next step)."""
        f = self.human_force
        n = float(np.linalg.norm(f))
        rho = -float((self.K * (ref - self.data.site_xpos[self._ee])) @ f) / n if n > 0 else 0.0
        self.human_resistance = rho
        h = self._human
        h["resisted"] = h["resisted"] + 1 if rho >= h["give_up_force"] else 0
        h["impulse"] = h.get("impulse", 0.0) + rho * self.dt if rho >= h["give_up_force"] else 0.0
        if h["resisted"] >= max(int(np.ceil(h["give_up_time"] / self.dt - 1e-9)), 1) or (
                h["give_up_impulse"] is not None and h["impulse"] >= h["give_up_impulse"]):
            self.human_gave_up_step = self.step_count

    def _check_visits(self) -> None:
        P = self.layout.positions
        d = np.linalg.norm(P[1:3, :2] - self._mail_pos[:2], axis=1)
        low = (self._mail_pos[2] - TABLE_Z) < VIA_HEIGHT
        was = self.visited.any()
        self.visited |= (d < VIA_RADIUS) & low
        if not was and self.visited.any():  # the first area visit (the trajectory-guided person's clock)
            self._visit = (self.step_count, self.data.site_xpos[self._ee].copy())

    def _suction(self, on: bool) -> None:
        tip = self.ee_pos
        if on and not self.holding:
            top = self._mail_pos + np.array([0.0, 0.0, MAIL_THICKNESS])
            if (np.linalg.norm(tip[:2] - top[:2]) < GRASP_TOLERANCE[0] and abs(tip[2] - top[2]) < GRASP_TOLERANCE[1]):
                self.holding = True
        elif not on and self.holding:
            self.holding = False
            mail = self._mail_pos.copy()
            for b in range(3):
                T = self.layout.positions[3 + b]
                c, s = np.cos(self.layout.yaw[3 + b]), np.sin(self.layout.yaw[3 + b])
                dx, dy = mail[:2] - T[:2]
                lx, ly = c * dx + s * dy, -s * dx + c * dy
                if abs(lx) < BOX_OPENING and abs(ly) < BOX_OPENING and mail[2] > T[2] - 0.01:
                    self.delivered_box = b
                    mail[2] = T[2] - BOX_SIZE[2] + 0.008
                    break
            else:
                mail[2] = TABLE_Z
            self._mail_pos = mail
            self.data.mocap_pos[self._mocap[0]] = mail
            mujoco.mj_forward(self.model, self.data)

    @property
    def executed_mode(self) -> int:
        """The mode the finished episode realized (-1 until the mail is in a consistent box)."""
        if self.delivered_box < 0:
            return -1
        for m in range(3):
            want = np.zeros(2, dtype=bool)
            want[MODE_VIA[m] - 1] = True
            if MODE_BOX[m] == 3 + self.delivered_box and np.array_equal(self.visited, want):
                return m
        return -1

    @property
    def is_success(self) -> bool:
        return self.executed_mode >= 0

    # ------------------------------------------------------------------------------------------
    def _observe_tags(self, first: bool = False) -> None:
        rng = self.np_random
        pos = self.layout.positions.copy()
        pos[0] = self._mail_pos
        yaw = self.layout.yaw.copy()
        if self.tag_noise > 0:
            pos = pos + rng.normal(0.0, self.tag_noise, size=pos.shape)
        if self.tag_yaw_noise > 0:
            yaw = yaw + rng.normal(0.0, self.tag_yaw_noise, size=6)
        seen = np.ones(6, dtype=bool) if first or self.tag_dropout == 0 else rng.random(6) >= self.tag_dropout
        new = np.column_stack([pos, _yaw_quat(yaw)])
        self._obs_tags[seen] = new[seen]
        self._visible = seen.astype(float)

    def _get_obs(self) -> np.ndarray:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self._ee])
        jacp = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, None, self._ee)
        vel = jacp @ self.data.qvel
        return np.concatenate([
            self.data.site_xpos[self._ee], quat, vel, [float(self.holding)],
            self.data.qpos[self._qadr], self.data.qvel[self._dadr],
            self._obs_tags[:, :3].ravel(), self._obs_tags[:, 3:].ravel(), self._visible,
            [self.step_count * self.dt],
        ]).astype(np.float64)

    def _info(self, progress: float, bonus: float) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "executed_mode": self.executed_mode,
            "is_success": self.is_success,
            "visited": {"cyan": bool(self.visited[0]), "orange": bool(self.visited[1])},
            "holding": self.holding,
            "delivered_box": self.delivered_box,
            "layout": self.layout.as_dict(),
            "frames": self.layout.frames() if not self.holding else self._frames_with_mail(),
            "mail_pos": self._mail_pos.copy(),
            "human_force": self.human_force.copy(),
            "reward_progress": float(progress),
            "reward_bonus": float(bonus),
            "time": self.step_count * self.dt,
        }

    def _frames_with_mail(self) -> np.ndarray:
        F = self.layout.frames()
        F[0, :3, 3] = self._mail_pos
        return F

    # ------------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode (pass render_mode='rgb_array')")
            return None
        if self._renderer is None:
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self._renderer = MujocoRenderer(self.model, self.data, width=self.width, height=self.height,
                                            camera_name=self.camera_name)
        return render_frame(self._renderer, self.render_mode)

    def __getstate__(self) -> dict:
        return state_without_renderer(self)  # a copy continues the episode, rendering with a new context

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class MailDeliveryDemonstrator:
    """Scripted kinesthetic-like demonstrator for the env (4.7.3.2 A): follows
    :func:`iocgym.datasets.mail_delivery.demonstrate`'s minimum-jerk via-point path for ``mode``
    from the current tip position, through the env's operational-space action.

    ``act(obs)`` returns an action for the env's ``action_type`` (``"target"`` or
    ``"displacement"``); the plan is made on the first call after :meth:`reset`.
    """

    def __init__(self, env: gymnasium.Env, mode: int | None = None, seed: int | None = None, **demo_kwargs: Any):
        self.env = env.unwrapped
        if self.env.action_type == "torque":
            raise ValueError("the demonstrator drives the operational-space actions ('target' or 'displacement')")
        self.mode = mode
        self.rng = np.random.default_rng(seed)
        self.demo_kwargs = demo_kwargs
        self.plan: Demonstration | None = None

    def reset(self) -> None:
        self.plan = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        env = self.env
        if self.plan is None:
            mode = env.mode if self.mode is None else self.mode
            self.plan = demonstrate(env.layout, mode, self.rng, start=obs[OBS_INDEX["ee_pos"]], dt=env.dt,
                                    **self.demo_kwargs)
        t = obs[OBS_INDEX["time"]][0] + env.dt
        target, grasp = self.plan.at(t)
        g = 1.0 if grasp else -1.0
        if env.action_type == "target":
            return np.append(target, g).astype(np.float32)
        disp = np.clip((target - obs[OBS_INDEX["ee_pos"]]) / env.max_step, -1.0, 1.0)
        return np.append(disp, g).astype(np.float32)
