"""``iocgym/KukaLetterWriting-v0``: a 7-DOF KUKA arm writes a letter under variable impedance."""

from __future__ import annotations

import math

from iocgym._gl import default_mujoco_gl
default_mujoco_gl()

from typing import Any, Sequence

import gymnasium
import mujoco
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.spaces import Box

from iocgym.core.checks import integer
from iocgym.envs._checks import check_camera, check_render_args, finite_float, is_finite_number, reset_options, whole_number
from iocgym.envs._rendering import close_mujoco_renderer, render_frame
from iocgym.envs.controllers import MujocoCartesianImpedance, OperationalSpaceImpedance
from iocgym.envs.kuka_model import ROBOTS, asset_path
from iocgym.envs.letters import SOURCES, letter_path

ACTION_TYPES = ("impedance", "cartesian", "torque")
CONTROLLERS = ("mujoco", "python")
BOARDS = ("flat", "upright")
PUSH_DIRECTIONS = ("tangential", "normal", "radial")
PUSH_PROFILES = ("half-sine", "constant")

# Board frames: columns (u, v, n) in the base frame; u = letter x, v = letter "up", n = normal
# pointing out of the board towards the pen (robots.md 5.2 planes and writing areas).
_R_FLAT = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
_R_UPRIGHT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_BOARD_DEFAULTS = {
    ("iiwa14", "flat"): ((0.625, 0.0, 0.15), _R_FLAT, (0, 0.83, 0, -1.40, 0, 0.91, 0)),
    ("iiwa14", "upright"): ((0.70, 0.0, 0.60), _R_UPRIGHT, (-0.05, 0.22, 0.05, -1.79, 0.01, -0.44, 0)),
    ("lwr4", "flat"): ((0.575, 0.0, 0.15), _R_FLAT, (0, -0.76, 0, 1.51, 0, -0.87, 0)),
    ("lwr4", "upright"): ((0.70, 0.0, 0.55), _R_UPRIGHT, (-0.15, -0.35, 0.19, 1.58, 0.09, 0.36, 0)),
}

DEFAULT_CAMERA_CONFIG = {"trackbodyid": -1, "distance": 2.2, "azimuth": 150.0, "elevation": -25.0, "lookat": np.array([0.4, 0.0, 0.4])}


def lift_timed_out(lift_time: Any, lift_timeout: float) -> Any:
    """Whether the pen has been off the board for ``lift_timeout`` s (``lift_time`` is a whole
    number of steps times ``dt``, exact up to round-off; arrays broadcast)."""
    return lift_time >= lift_timeout - 1e-9


def _number_pair(value: Any) -> tuple[float, float]:
    """``(lo, hi)`` of a two-number range; anything else (None, one number, strings) gives NaNs, which
    the caller's range check refuses with its ValueError."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or len(value) != 2 \
            or not all(is_finite_number(v) for v in value):
        return math.nan, math.nan
    return float(value[0]), float(value[1])


def _rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (URDF convention, robots.md)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


_TASK_ATTRS = ("_letter", "_source", "_scale", "_target", "_target_ext", "_look_table", "_target_rows",
               "_board_pos0", "_board_R0", "_tilt", "_pushes")
"""What ``_set_task`` sets: restored when a reset fails after it (the task stays the previous one)."""


class KukaLetterWritingEnv(MujocoEnv, utils.EzPickle):
    r"""
    ## Description
    A 7-DOF KUKA arm (LBR iiwa 14 R820 by default, LWR4+ with ``robot="lwr4"``) holds a pen at
    its flange and writes a target letter on a writing board (thesis 3.6.2-3.6.3, Fig. 3.15-3.16).
    The arm is torque controlled through the shared operational-space impedance controller of
    :mod:`iocgym.envs.controllers` (eq. 2.2 / 3.1: gravity and bias compensation, stiffness
    ``K_t``, damping critical to ``K_t`` through the arm's apparent mass, nullspace posture task,
    pen kept normal to the board by a rotational stiffness). By default
    (``controller="mujoco"``) :class:`~iocgym.envs.controllers.MujocoCartesianImpedance` has
    MuJoCo evaluate the spring-damper at every 2 ms physics step (Cartesian site-transmission
    actuators, body ``gravcomp``), with an inertial and velocity feed-forward of the reference;
    ``controller="python"`` uses :class:`~iocgym.envs.controllers.OperationalSpaceImpedance`,
    held over the ``frame_skip`` sub-steps (stable with ``frame_skip`` <= 2 for stiff gains). The agent
    chooses the reference point and the stiffness ellipse in the board plane at every step, so
    a policy learned by inverse optimal control (``StructuredCostIOC``, eq. 3.5-3.7) can be
    executed directly. Scheduled external forces on the pen tip emulate a person pushing the
    arm (3.6.3); the board may be moved or tilted (a human-held board, 3.6.2).

    The models are written from ../shared/robots.md by :mod:`iocgym.envs.kuka_model` (joint
    ranges, torque limits, masses, inertias, damping 0.5 N m s/rad). The pen tip is a sphere with a
    soft contact (``solref`` -5000 -150) on a board with friction 0.2 (``board_friction``).

    ## Board frame
    Letters live in the board frame ``(u, v, n)``: ``u`` is the letter's x (to the right as seen
    from the robot), ``v`` its "up", ``n`` the board normal pointing out of the board towards
    the pen; the origin is the centre of the writing area on the surface. ``board="flat"`` is
    the plane z = 0.15 m in front of the robot (iiwa centre x = 0.625 m, LWR x = 0.575 m),
    ``board="upright"`` a vertical board at x = 0.70 m facing the robot (robots.md 5.2).

    ## Action Space
    All actions are ``Box(-1, 1, (n,), float32)``; out-of-range values are clipped to [-1, 1]
    before they are mapped (in the impedance modes the physical values are in ``info``), NaN or infinite values raise
    a ``ValueError``. Log maps are ``k = k_min (k_max / k_min)^((a + 1) / 2)`` with
    ``(k_min, k_max) = stiffness_range`` (default 30-3000 N/m).

    ``action_type="impedance"`` (default), ``n = 7``:

    | Num | Action | Map of a in [-1, 1] | Unit |
    |-----|--------|---------------------|------|
    | 0 | reference u | ``a * workspace_half_size`` (0.1) | m |
    | 1 | reference v | ``a * workspace_half_size`` | m |
    | 2 | principal stiffness k_1 (along the ellipse axis at angle theta) | log map | N/m |
    | 3 | principal stiffness k_2 (orthogonal axis) | log map | N/m |
    | 4 | ellipse angle theta from u towards v | ``a * pi / 2`` | rad |
    | 5 | pen pressing force f_n (feed-forward along -n) | ``(a + 1) / 2 * normal_force_range[1]`` (0-10) | N |
    | 6 | normal stiffness k_n (reference on the surface, n = 0) | log map | N/m |

    ``action_type="cartesian"``, ``n = 2``: actions 0-1 above; ``K = cartesian_stiffness``
    (default diag(1000, 1000) N/m), ``f_n = cartesian_normal_force`` (3 N),
    ``k_n = cartesian_normal_stiffness`` (300 N/m). 300 N/m keeps the pen on the board along the
    env's own letters; faster paths with sharp corners (hand drawings in the studio) lift it for
    longer than ``lift_timeout`` and need a stiffer normal (the studio uses 1000 N/m).

    ``action_type="torque"``, ``n = 7``: joint torques ``a_i * tau_max_i`` added to the gravity
    and bias compensation ``qfrc_bias`` (``torque_gravity_compensation=True``, the default: gravity by
    the links' MuJoCo ``gravcomp``, Coriolis and centrifugal terms added to the command) for
    reinforcement-learning baselines; with ``False`` the torques are raw: the links' ``gravcomp`` is
    switched off, so the arm sags under gravity unless the agent holds it; tau_max of robots.md (iiwa 320, 320, 176, 176, 110, 40, 40
    N m).

    In the impedance modes the damping acts on the velocity error to the reference velocity,
    estimated by the backward difference of successive reference points and limited to
    ``max_reference_speed`` (0.5 m/s); ``reference_velocity=False`` uses a zero reference
    velocity (eq. 3.5 as written). The second difference (limited to
    ``max_reference_acceleration``, 5 m/s^2) gives an inertial feed-forward ``Lambda_p a_ref``
    (``reference_acceleration=True``), so compliant gains do not turn into tracking lag while
    disturbances still meet ``K``. Joint-motor torques are clipped to the tabulated limits, the
    Cartesian actuator forces to +/- 200 N (+/- 30 N m).

    What a compliant ``K`` still yields to while writing is the arm's own viscous joint damping
    (0.5 N m s/rad per joint, robots.md) and the board's sliding friction: at 150 N/m and the
    10-16 cm/s of a LASA letter they leave the pen several mm behind the reference and let it
    cut sharp corners, the joint damping being the larger part. So in the impedance modes the
    controller also cancels the joint damping (``joint_damping_compensation=True``, the default):
    ``dof_damping * dq`` from the state at the step start is added to the bias compensation and
    held over the sub-steps like the Coriolis term, as the joint controllers of a
    torque-controlled KUKA do. The board friction stays a disturbance the stiffness has to
    resist; the torque mode's compensation is gravity and bias only.

    ## Observation Space
    ``Box(-inf, inf, (22 + 2 * n_lookahead,), float64)``:

    | Num | Observation | Unit |
    |-----|-------------|------|
    | 0-6 | joint positions joint1..joint7 | rad |
    | 7-13 | joint velocities | rad/s |
    | 14-16 | pen-tip position in the board frame (u, v, n) | m |
    | 17-19 | pen-tip velocity in the board frame | m/s |
    | 20 | contact normal force at the pen tip (MuJoCo touch sensor, last sub-step) | N |
    | 21 | task phase in [0, 1] (step / episode steps) | - |
    | 22-... | the next ``n_lookahead`` (5) target points (u, v), ``lookahead_stride`` (10) steps apart | m |

    ## Rewards
    ``reward = -(tracking_cost + lift_penalty + effort)``, each term in ``info``:

    - ``tracking_cost = tracking_weight * ||p_uv - target_uv(phase)||^2`` (1e4 per m^2);
    - ``lift_penalty = lift_weight`` (1.0) on steps without pen-board contact. The pen is in
      contact when its tip is less than ``contact_distance`` (1 mm) above the board: the
      frictional contact micro-bounces (sub-0.2 mm hops under sliding friction), so the
      instantaneous force flickers while the pen never leaves the paper visibly;
    - ``effort = effort_weight * mean((tau / tau_max)^2)`` (0.1), ``tau`` the total actuation
      torque (``qfrc_actuator``).

    ## Starting State
    The arm starts with the pen tip on the board at the letter's first point, pen axis along
    ``-n``, found by damped-least-squares inverse kinematics from the robots.md seed posture,
    plus uniform joint noise in ``+/- reset_noise_scale`` (1e-3 rad); zero velocity.

    ## Episode End
    Terminated when the phase reaches 1 (``duration`` seconds, 4 s by default = 400 steps of
    10 ms) or when the pen has been off the board for ``lift_timeout`` (0.5 s = 50 consecutive
    steps; counted in steps, so a timeout that is a whole number of steps ends after exactly that
    many).

    ## Info
    After ``reset``: ``letter``, ``source``, ``scale`` (the episode's task; ``letter`` as given, e.g.
    "G"), ``target_path`` ``(n_steps + 1, 2)`` (board frame, m), ``n_steps``, ``dt``,
    ``board_position`` (3,) and ``board_rotation`` (3, 3) (world), ``tracking_error`` (m),
    ``in_contact``, ``normal_force`` (N), ``perturbation`` (3,).
    After ``step``: ``tracking_error`` (m), ``in_contact``, ``normal_force`` (N, the touch
    sensor), ``perturbation`` (3,, the push on the pen tip this step, board frame, N), ``phase``,
    ``target`` (2,) and ``tip`` (2,) (board frame, m), ``pen_lift_time`` (s), ``reward_tracking``
    / ``reward_lift`` / ``reward_effort`` (the reward's three terms, negative, which it is the sum
    of); in the impedance and Cartesian modes also ``x_ref`` (the reference (u, v), m) and
    ``impedance`` (``(k_1, k_2, theta, f_n, k_n)``: N/m, N/m, rad, N, N/m).

    ## Reset options
    ``reset(options={...})`` with any of (they apply to that episode only):

    | Key | Default | Meaning |
    |-----|---------|---------|
    | ``letter`` | constructor ``letter`` ("GShape") | LASA shape name ("G" means "GShape") or a UJI label; an unknown one lists the available ones |
    | ``source`` | ``"lasa"`` | ``"lasa"`` or ``"uji"`` (UJI Pen Characters v1 from the data home) |
    | ``scale`` | 0.12 | larger side of the letter's bounding box, m (10-15 cm in the thesis setting) |
    | ``perturbation`` | ``[]`` | list of pushes ``{"phase": p0 in [0, 1), "duration": s (0.2), "force": N or (2,)/(3,) board-frame vector, "direction": "tangential"/"normal"/"radial" (optional), "profile": "half-sine"/"constant"}`` applied at the pen tip; with a direction, ``force`` is a signed magnitude along the target path's tangent (or its in-plane normal, rotated +90 deg; "radial" is a synonym) at ``p0`` |
    | ``board`` | the ``board`` preset | ``{"position": (3,), "rpy": (3,)}`` board origin and the rotation applied to the preset orientation |
    | ``board_tilt`` | ``None`` | a human-held board: ``{"amplitude": rad, "period": s, "axis": (3,) board-frame axis (default u)}`` rotates the board by ``amplitude sin(2 pi t / period)`` about its origin |

    ## Arguments
    | Parameter | Default | Description |
    |-----------|---------|-------------|
    | ``robot`` | ``"iiwa14"`` | ``"iiwa14"`` or ``"lwr4"`` |
    | ``action_type`` | ``"impedance"`` | see Action Space |
    | ``letter``, ``source``, ``scale`` | ``"GShape"``, ``"lasa"``, 0.12 | default task (reset options override) |
    | ``duration`` | 4.0 | seconds per letter |
    | ``frame_skip`` | 5 | 2 ms MuJoCo steps per env step (dt = 10 ms) |
    | ``controller`` | ``"mujoco"`` | ``"mujoco"`` (per-sub-step, default) or ``"python"`` (see Description) |
    | ``reference_velocity``, ``reference_acceleration`` | True, True | feed-forward of the commanded reference motion |
    | ``dynamics_refresh`` | 5 | ``controller="mujoco"``: env steps between updates of the task inertia / nullspace projector |
    | ``joint_damping_compensation`` | True | impedance modes: cancel the joints' viscous damping (0.5 N m s/rad) in the bias compensation, as a torque-controlled arm's friction compensation does (see Description); False = the dynamics before this option existed |
    | ``contact_distance`` | 1e-3 | m, see Rewards |
    | ``board`` | ``"flat"`` | board preset |
    | ``board_friction`` | 0.2 | sliding friction of pen tip and board |
    | ``stiffness_range`` | (30, 3000) | N/m, log-mapped stiffness actions |
    | ``cartesian_stiffness``, ``cartesian_normal_force``, ``cartesian_normal_stiffness`` | diag(1000, 1000), 3, 300 | the fixed impedance of ``action_type="cartesian"`` (N/m, N, N/m) |
    | ``torque_gravity_compensation`` | True | ``action_type="torque"``: compensate ``qfrc_bias`` (gravity and Coriolis); False: raw torques, ``gravcomp`` off |
    | ``max_reference_speed``, ``max_reference_acceleration`` | 0.5, 5.0 | limits of the reference feed-forward (m/s, m/s^2) |
    | ``reset_noise_scale`` | 1e-3 | uniform joint noise at reset (rad) |
    | ``default_camera_config`` | None | the free camera (``camera_name=None``); None: a view of arm and board |
    | ``normal_force_range`` | (0, 10) | N |
    | ``workspace_half_size`` | 0.1 | m |
    | ``orientation_stiffness``, ``posture_stiffness``, ``posture_damping`` | 50, 10, 0.5 | controller gains (N m/rad, N m s/rad) |
    | ``n_lookahead``, ``lookahead_stride`` | 5, 10 | preview of the target in the observation |
    | ``tracking_weight``, ``lift_weight``, ``effort_weight`` | 1e4, 1.0, 0.1 | reward weights |
    | ``lift_timeout`` | 0.5 | s |
    | ``render_mode``, ``width``, ``height``, ``camera_name`` | None, 480, 480, ``"writing_cam"`` | rendering (``"rgb_array"`` offscreen, shadows off; ``"board_cam"`` looks down the board normal, behind the arm; None: the free camera) |

    ## Version History
    * v0: initial version (iocgym 0.1). Since then (development, before any release): the joint
      damping is compensated in the impedance modes (``joint_damping_compensation=False``
      restores the first dynamics); a faster step (same physics and observations to ~1e-11,
      scalar code instead of small numpy arrays). Stricter argument checks (valid input behaves as
      before): a rejected reset option leaves the task unchanged, ``step`` after termination (phase
      1, or the pen lifted for ``lift_timeout``) raises a ``RuntimeError``. The lift time is
      counted in whole steps (it had been summed in floating point, so 0.1 s ended after 11 steps
      of 10 ms and 0.5 s after 50; now 10 and 50). The default
      camera is ``writing_cam`` (the board from the side): ``board_cam`` had shown only the arm.
      Fixes of 2026-12-25: ``torque_gravity_compensation=False`` switches the links' ``gravcomp``
      off (it had left gravity compensated, dropping only the Coriolis terms); with
      ``controller="python"`` the ``reference_acceleration`` feed-forward acts (it was ignored;
      the default MuJoCo controller is unchanged); a push at phase 1 (never applied) and an unknown
      ``camera_name`` (the free camera, silently) are refused.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}

    def __init__(
        self,
        robot: str = "iiwa14",
        action_type: str = "impedance",
        letter: str = "GShape",
        source: str = "lasa",
        scale: float = 0.12,
        duration: float = 4.0,
        frame_skip: int = 5,
        board: str = "flat",
        board_friction: float = 0.2,
        stiffness_range: tuple[float, float] = (30.0, 3000.0),
        normal_force_range: tuple[float, float] = (0.0, 10.0),
        workspace_half_size: float = 0.1,
        cartesian_stiffness: tuple[float, float] = (1000.0, 1000.0),
        cartesian_normal_force: float = 3.0,
        cartesian_normal_stiffness: float = 300.0,
        torque_gravity_compensation: bool = True,
        reference_velocity: bool = True,
        max_reference_speed: float = 0.5,
        reference_acceleration: bool = True,
        max_reference_acceleration: float = 5.0,
        orientation_stiffness: float = 50.0,
        posture_stiffness: float = 10.0,
        posture_damping: float = 0.5,
        dynamics_refresh: int = 5,
        controller: str = "mujoco",
        contact_distance: float = 1e-3,
        n_lookahead: int = 5,
        lookahead_stride: int = 10,
        tracking_weight: float = 1e4,
        lift_weight: float = 1.0,
        effort_weight: float = 0.1,
        lift_timeout: float = 0.5,
        reset_noise_scale: float = 1e-3,
        default_camera_config: dict[str, Any] | None = None,
        camera_name: str | None = "writing_cam",
        width: int = 480,
        height: int = 480,
        joint_damping_compensation: bool = True,
        **kwargs: Any,
    ) -> None:
        utils.EzPickle.__init__(
            self, robot, action_type, letter, source, scale, duration, frame_skip, board, board_friction,
            stiffness_range, normal_force_range, workspace_half_size, cartesian_stiffness, cartesian_normal_force,
            cartesian_normal_stiffness, torque_gravity_compensation, reference_velocity, max_reference_speed,
            reference_acceleration, max_reference_acceleration,
            orientation_stiffness, posture_stiffness, posture_damping, dynamics_refresh, controller, contact_distance, n_lookahead, lookahead_stride, tracking_weight, lift_weight,
            effort_weight, lift_timeout, reset_noise_scale, default_camera_config, camera_name,
            width, height, joint_damping_compensation, **kwargs,
        )
        if robot not in ROBOTS:
            raise ValueError(f"unknown robot {robot!r}; allowed: {sorted(ROBOTS)}")
        if action_type not in ACTION_TYPES:
            raise ValueError(f"unknown action_type {action_type!r}; allowed: {ACTION_TYPES}")
        if source not in SOURCES:
            raise ValueError(f"unknown source {source!r}; allowed: {SOURCES}")
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; allowed: {CONTROLLERS}")
        if not is_finite_number(contact_distance) or contact_distance < 0:
            raise ValueError(f"contact_distance must be >= 0 m, got {contact_distance}")
        if board not in BOARDS:
            raise ValueError(f"unknown board {board!r}; allowed: {BOARDS}")
        k_lo, k_hi = _number_pair(stiffness_range)
        if not (0 < k_lo < k_hi < np.inf):
            raise ValueError(f"stiffness_range must satisfy 0 < k_min < k_max < inf, got {stiffness_range}")
        f_lo, f_hi = _number_pair(normal_force_range)
        if not (0 <= f_lo <= f_hi < np.inf) or f_lo != 0.0:
            raise ValueError(f"normal_force_range must be (0, f_max) with f_max >= 0, got {normal_force_range}")
        for name, value in (("duration", duration), ("scale", scale), ("workspace_half_size", workspace_half_size),
                            ("lift_timeout", lift_timeout), ("max_reference_speed", max_reference_speed),
                            ("max_reference_acceleration", max_reference_acceleration),
                            ("cartesian_normal_stiffness", cartesian_normal_stiffness)):
            finite_float(name, value, minimum=0.0, strict=True)
        for name, value in (("tracking_weight", tracking_weight), ("lift_weight", lift_weight),
                            ("effort_weight", effort_weight), ("cartesian_normal_force", cartesian_normal_force),
                            ("board_friction", board_friction), ("reset_noise_scale", reset_noise_scale)):
            finite_float(name, value, minimum=0.0)
        k_cart = np.asarray(cartesian_stiffness, dtype=np.float64)
        if k_cart.shape != (2,) or not np.all(np.isfinite(k_cart)) or np.any(k_cart <= 0):
            raise ValueError(f"cartesian_stiffness must be two positive finite stiffnesses (N/m), got {cartesian_stiffness!r}")
        check_render_args(kwargs.get("render_mode"), self.metadata["render_modes"], width, height)
        integer("frame_skip", frame_skip, 1, noun="a positive integer")
        whole_number("n_lookahead", n_lookahead, 0)
        whole_number("lookahead_stride", lookahead_stride, 1)
        self.robot = robot
        self.action_type = action_type
        self._default_task = {"letter": letter, "source": source, "scale": float(scale)}
        self.duration = float(duration)
        self.board_preset = board
        self.stiffness_range = (k_lo, k_hi)
        self.normal_force_range = (f_lo, f_hi)
        self.workspace_half_size = float(workspace_half_size)
        self.cartesian_stiffness = np.asarray(cartesian_stiffness, dtype=np.float64)
        self.cartesian_normal_force = float(cartesian_normal_force)
        self.cartesian_normal_stiffness = float(cartesian_normal_stiffness)
        self.torque_gravity_compensation = bool(torque_gravity_compensation)
        self.reference_velocity = bool(reference_velocity)
        self.max_reference_speed = float(max_reference_speed)
        self.reference_acceleration = bool(reference_acceleration)
        self.max_reference_acceleration = float(max_reference_acceleration)
        self.n_lookahead = int(n_lookahead)
        self.lookahead_stride = int(lookahead_stride)
        self.tracking_weight = float(tracking_weight)
        self.lift_weight = float(lift_weight)
        self.effort_weight = float(effort_weight)
        self.contact_distance = float(contact_distance)
        self.controller_type = controller
        self.lift_timeout = float(lift_timeout)
        self.reset_noise_scale = float(reset_noise_scale)
        self.joint_damping_compensation = bool(joint_damping_compensation)

        obs_dim = 22 + 2 * self.n_lookahead
        observation_space = Box(low=-np.inf, high=np.inf, shape=(obs_dim,), dtype=np.float64)
        MujocoEnv.__init__(
            self,
            str(asset_path(robot)),
            int(frame_skip),
            observation_space=observation_space,
            default_camera_config=DEFAULT_CAMERA_CONFIG if default_camera_config is None else default_camera_config,
            camera_name=camera_name,
            width=width,
            height=height,
            **kwargs,
        )
        self.metadata = {
            "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
            "render_fps": int(np.round(1.0 / self.dt)),
        }
        m = self.model
        check_camera(m, camera_name)
        if action_type == "torque" and not self.torque_gravity_compensation:
            m.body_gravcomp[:] = 0.0  # raw torques: the robot's own gravity compensation is off too
        self._tip_site = m.site("pen_tip").id
        self._pen_body = m.body("pen").id
        self._board_body_mocap = m.body_mocapid[m.body("board").id]
        self._tip_geom = m.geom("pen_tip_geom").id
        self._touch_adr = int(m.sensor_adr[m.sensor("pen_touch").id])
        board_geom = m.geom("board_geom").id
        m.geom_friction[[self._tip_geom, board_geom], 0] = float(board_friction)
        self._tau_max = m.actuator_ctrlrange[:7, 1].copy()
        self._dt = float(self.dt)  # cached: MujocoEnv.dt is a property
        self._inv_dt = 1.0 / self._dt
        self._act_shape = ({"impedance": 7, "cartesian": 2, "torque": 7}[action_type],)
        self.n_steps = int(round(self.duration / self.dt))
        if self.n_steps < 2:
            raise ValueError(f"duration {duration} s is shorter than two steps of {self.dt} s")
        n_act = {"impedance": 7, "cartesian": 2, "torque": 7}[action_type]
        self.action_space = Box(low=-1.0, high=1.0, shape=(n_act,), dtype=np.float32)
        pos0, R0, seed = _BOARD_DEFAULTS[(robot, board)]
        self._board_pos_preset = np.array(pos0, dtype=np.float64)
        self._board_R_preset = R0.copy()
        self._seed_q = np.array(seed, dtype=np.float64)
        if controller == "mujoco":
            self.controller: OperationalSpaceImpedance = MujocoCartesianImpedance(
                m, "pen_tip", dofs=range(7), posture=self._seed_q,
                orientation_stiffness=orientation_stiffness, posture_stiffness=posture_stiffness,
                posture_damping=posture_damping, refresh_every=dynamics_refresh,
                compensate_joint_damping=self.joint_damping_compensation,
            )
        else:
            self.controller = OperationalSpaceImpedance(
                m, "pen_tip", dofs=range(7), posture=self._seed_q,
                orientation_stiffness=orientation_stiffness, posture_stiffness=posture_stiffness,
                posture_damping=posture_damping, compensate_joint_damping=self.joint_damping_compensation,
            )
            MujocoCartesianImpedance(m, "pen_tip", dofs=range(7), orientation_stiffness=orientation_stiffness).disable(self.data)
        self._motors = np.arange(7)
        self._jac = np.zeros((3, m.nv))
        # views into data made once (MjData buffers never move) and scratch buffers of _get_obs
        d = self.data
        self._qpos7, self._qvel7, self._qvel_all = d.qpos[:7], d.qvel[:7], d.qvel
        self._qfrc_actuator7 = d.qfrc_actuator[:7]
        self._tip_xpos = d.site_xpos[self._tip_site]
        self._sensordata = d.sensordata
        self._pv = np.zeros((2, 3))
        self._pv0, self._pv1 = self._pv[0], self._pv[1]
        self._tipvel_b = np.zeros((2, 3))
        self._tip_row = self._tipvel_b[0]
        self._tipvel_flat = self._tipvel_b.reshape(6)
        self._obs_extra = np.zeros(2)
        self._path_cache: dict[tuple, tuple] = {}
        self._ik_data = mujoco.MjData(m)
        self._ik_cache: dict[tuple, np.ndarray] = {}
        self._qfrc = np.zeros(m.nv)
        self._zero3 = np.zeros(3)
        self._push_active = False
        self._obs = np.zeros(obs_dim)
        self._look_idx = self.lookahead_stride * np.arange(1, self.n_lookahead + 1)
        self._k_lo, self._k_ratio = k_lo, k_hi / k_lo
        self._cart_k = (float(self.cartesian_stiffness[0]), float(self.cartesian_stiffness[1]))
        self._set_task(self._default_task, perturbation=[], board=None, board_tilt=None)
        # not reset yet (a new env, or a copy: EzPickle rebuilds copies from the constructor
        # arguments): step() asks for a reset instead of failing on the missing episode state
        self._t = self.n_steps
        self._lift_time = 0.0
        self._lifted_steps = 0

    # ------------------------------------------------------------------ action mapping
    def _log_map(self, a: np.ndarray | float) -> np.ndarray:
        k_lo, k_hi = self.stiffness_range
        return k_lo * (k_hi / k_lo) ** ((np.asarray(a) + 1.0) / 2.0)

    def _log_unmap(self, k: np.ndarray | float) -> np.ndarray:
        k_lo, k_hi = self.stiffness_range
        k = np.clip(np.asarray(k, dtype=np.float64), k_lo, k_hi)
        return 2.0 * np.log(k / k_lo) / np.log(k_hi / k_lo) - 1.0

    def decode_action(self, action: np.ndarray) -> dict[str, Any]:
        """Physical values of a (clipped) action: reference ``x_ref`` (2,) m, stiffness ``K``
        (2, 2) N/m in board (u, v) axes, its principal values and angle, ``f_n``, ``k_n``; or
        ``tau`` for torque actions."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if self.action_type == "torque":
            return {"tau": a * self._tau_max}
        x_ref = a[:2] * self.workspace_half_size
        if self.action_type == "cartesian":
            k12 = self.cartesian_stiffness
            theta, f_n, k_n = 0.0, self.cartesian_normal_force, self.cartesian_normal_stiffness
        else:
            k12 = self._log_map(a[2:4])
            theta = float(a[4]) * np.pi / 2.0
            f_n = (a[5] + 1.0) / 2.0 * self.normal_force_range[1]
            k_n = float(self._log_map(a[6]))
        c, s = np.cos(theta), np.sin(theta)
        E = np.array([[c, -s], [s, c]])
        K = (E * k12) @ E.T
        return {"x_ref": x_ref, "K": K, "k_principal": np.asarray(k12, dtype=np.float64), "theta": theta, "f_n": float(f_n), "k_n": float(k_n)}

    def encode_impedance_action(
        self, x_ref: np.ndarray, K: np.ndarray, f_n: float = 3.0, k_n: float = 300.0
    ) -> np.ndarray:
        """The normalized ``impedance`` action (7,) for a board-frame reference ``x_ref`` (2,) m,
        an in-plane stiffness ``K`` (2, 2) N/m (symmetric PSD; eigenvalues clipped to
        ``stiffness_range``), pressing force ``f_n`` N and normal stiffness ``k_n`` N/m; the
        ``cartesian`` action is ``x_ref / workspace_half_size``. Inverse of :meth:`decode_action`
        up to clipping."""
        x_ref = np.asarray(x_ref, dtype=np.float64)
        K = np.asarray(K, dtype=np.float64)
        if x_ref.shape != (2,) or K.shape != (2, 2) or not (np.all(np.isfinite(x_ref)) and np.all(np.isfinite(K))):
            raise ValueError(f"x_ref must be finite (2,) and K finite (2, 2), got {x_ref.shape}, {K.shape}")
        a_ref = np.clip(x_ref / self.workspace_half_size, -1.0, 1.0)
        if self.action_type == "cartesian":
            return a_ref.astype(np.float32)
        if self.action_type != "impedance":
            raise ValueError(f"encode_impedance_action needs action_type 'impedance' or 'cartesian', not {self.action_type!r}")
        k, E = np.linalg.eigh(0.5 * (K + K.T))
        theta = float(np.arctan2(E[1, 1], E[0, 1]))  # angle of the axis of k[1]
        k1, k2 = k[1], k[0]
        theta = (theta + np.pi / 2.0) % np.pi - np.pi / 2.0  # an axis, not a direction
        a_f = 2.0 * np.clip(f_n, 0.0, self.normal_force_range[1]) / max(self.normal_force_range[1], 1e-12) - 1.0
        out = np.concatenate([a_ref, self._log_unmap([k1, k2]), [theta / (np.pi / 2.0), a_f, float(self._log_unmap(k_n))]])
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ task set-up
    def _parse_pushes(self, pushes: Any, target: np.ndarray) -> list[dict[str, Any]]:
        """The scheduled pushes of the ``perturbation`` option for the target path ``target``."""
        if pushes is None:
            return []
        if isinstance(pushes, dict):
            pushes = [pushes]
        if not isinstance(pushes, (list, tuple)):
            raise ValueError(f"perturbation must be a dict or a list of dicts, got {type(pushes).__name__} {pushes!r}")
        out = []
        for i, p in enumerate(pushes):
            if not isinstance(p, dict):
                raise ValueError(f"perturbation {i} must be a dict with keys phase, duration, force, direction, profile")
            unknown = set(p) - {"phase", "duration", "force", "direction", "profile"}
            if unknown:
                raise ValueError(f"perturbation {i}: unknown keys {sorted(unknown)}; allowed: phase, duration, force, direction, profile")
            phase = finite_float(f"perturbation {i}: phase", p.get("phase"), minimum=0.0)
            dur = finite_float(f"perturbation {i}: duration (s)", p.get("duration", 0.2), minimum=0.0, strict=True)
            if phase >= 1.0:  # a push starting at phase 1 would start after the last step
                raise ValueError(f"perturbation {i}: phase must be in [0, 1), got {phase}")
            profile = p.get("profile", "half-sine")
            if profile not in PUSH_PROFILES:
                raise ValueError(f"perturbation {i}: unknown profile {profile!r}; allowed: {PUSH_PROFILES}")
            force = np.asarray(p.get("force", np.nan), dtype=np.float64)
            if not np.all(np.isfinite(force)):
                raise ValueError(f"perturbation {i}: force must be finite, got {force}")
            direction = p.get("direction")
            k0 = int(round(phase * self.n_steps))
            if direction is not None:
                if direction not in PUSH_DIRECTIONS:
                    raise ValueError(f"perturbation {i}: unknown direction {direction!r}; allowed: {PUSH_DIRECTIONS}")
                if force.ndim != 0:
                    raise ValueError(f"perturbation {i}: with a direction, force is a scalar magnitude in N")
                tangent = target[min(k0 + 1, self.n_steps)] - target[max(k0 - 1, 0)]
                nrm = np.linalg.norm(tangent)
                tangent = tangent / nrm if nrm > 1e-12 else np.array([1.0, 0.0])
                d2 = tangent if direction == "tangential" else np.array([-tangent[1], tangent[0]])
                f_board = np.array([d2[0], d2[1], 0.0]) * float(force)
            elif force.shape == (2,):
                f_board = np.array([force[0], force[1], 0.0])
            elif force.shape == (3,):
                f_board = force.copy()
            else:
                raise ValueError(f"perturbation {i}: force must be a scalar with a direction, or a (2,)/(3,) board-frame vector")
            n_push = max(1, int(round(dur / self.dt)))
            out.append({"start": k0, "steps": n_push, "force": f_board, "profile": profile, "phase": phase, "duration": dur})
        return out

    def _set_task(self, task: dict[str, Any], perturbation: Any, board: Any, board_tilt: Any) -> None:
        """Check all task options, then set them (a rejected option leaves the previous task)."""
        source = task["source"]
        if source not in SOURCES:
            raise ValueError(f"unknown source {source!r}; allowed: {SOURCES}")
        scale = finite_float("scale", task["scale"])
        key = (str(task["letter"]), source, scale)
        cached = self._path_cache.get(key)
        if cached is None:  # letter look-up and resampling are done once per task, not at every reset
            path = letter_path(task["letter"], source, scale, self.n_steps + 1)
            path.setflags(write=False)
            ext = np.concatenate([path, np.repeat(path[-1:], self.n_lookahead * self.lookahead_stride + 1, axis=0)])
            n_rows = len(ext) - self.n_lookahead * self.lookahead_stride
            # row t: the next n_lookahead target points seen from step t (observation entries 22-...)
            look = ext[np.arange(n_rows)[:, None] + self._look_idx[None, :]].reshape(n_rows, 2 * self.n_lookahead)
            cached = self._path_cache[key] = (path, ext, look, [tuple(r) for r in path.tolist()])
        pos, R = self._board_pos_preset.copy(), self._board_R_preset.copy()
        if board is not None:
            if not isinstance(board, dict) or set(board) - {"position", "rpy"}:
                raise ValueError("board must be a dict with keys 'position' (3,) and/or 'rpy' (3,)")
            if "position" in board:
                pos = np.asarray(board["position"], dtype=np.float64)
            if "rpy" in board:
                rpy = np.asarray(board["rpy"], dtype=np.float64)
                if rpy.shape != (3,) or not np.all(np.isfinite(rpy)):
                    raise ValueError(f"board rpy must be 3 finite angles, got {board['rpy']}")
                R = _rpy_matrix(rpy) @ R
            if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise ValueError(f"board position must be 3 finite numbers, got {board.get('position')}")
        tilt = None
        if board_tilt is not None:
            if not isinstance(board_tilt, dict) or set(board_tilt) - {"amplitude", "period", "axis"}:
                raise ValueError("board_tilt must be a dict with keys amplitude (rad), period (s), axis (3,)")
            amp = finite_float("board_tilt amplitude", board_tilt.get("amplitude", 0.0))
            period = finite_float("board_tilt period", board_tilt.get("period", 2.0))
            axis = np.asarray(board_tilt.get("axis", (1.0, 0.0, 0.0)), dtype=np.float64)
            if not (period > 0 and axis.shape == (3,) and np.all(np.isfinite(axis)) and np.linalg.norm(axis) > 0):
                raise ValueError(f"board_tilt needs a finite amplitude, a period > 0 and a finite non-zero axis (3,), "
                                 f"got {board_tilt}")
            tilt = (amp, period, axis / np.linalg.norm(axis))
        pushes = self._parse_pushes(perturbation, cached[0])
        self._letter = str(task["letter"])
        self._source = source
        self._scale = scale
        self._target, self._target_ext, self._look_table, self._target_rows = cached
        self._board_pos0, self._board_R0 = pos, R
        self._tilt = tilt
        self._pushes = pushes

    def _board_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if self._tilt is None:
            return self._board_pos0, self._board_R0
        amp, period, axis = self._tilt
        return self._board_pos0, self._board_R0 @ _axis_angle(axis, amp * np.sin(2.0 * np.pi * t / period))

    def _apply_board(self, pos: np.ndarray, R: np.ndarray) -> None:
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, R.ravel())
        self.data.mocap_pos[self._board_body_mocap] = pos
        self.data.mocap_quat[self._board_body_mocap] = quat
        self._bp, self._bR = pos, R
        self._bp_list, self._bR_rows = pos.tolist(), R.tolist()

    def _solve_ik(self, p_world: np.ndarray, pen_dir: np.ndarray) -> np.ndarray:
        key = (self.robot, tuple(np.round(p_world, 9)), tuple(np.round(pen_dir, 9)))
        if key in self._ik_cache:
            return self._ik_cache[key].copy()
        m, d = self.model, self._ik_data
        q = self._seed_q.copy()
        lo, hi = m.jnt_range[:7, 0], m.jnt_range[:7, 1]
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for _ in range(200):
            d.qpos[:7] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            p = d.site_xpos[self._tip_site]
            z = d.site_xmat[self._tip_site].reshape(3, 3)[:, 2]
            err = np.concatenate([p_world - p, np.cross(z, pen_dir)])
            if np.linalg.norm(err) < 1e-9:
                break
            mujoco.mj_jacSite(m, d, jp, jr, self._tip_site)
            J = np.vstack([jp[:, :7], jr[:, :7]])
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), err)
            # a little pull to the seed posture in the nullspace keeps the elbow where robots.md put it
            N = np.eye(7) - np.linalg.pinv(J) @ J
            dq += N @ (0.1 * (self._seed_q - q))
            q = np.clip(q + dq, lo, hi)
        if np.linalg.norm(err) > 1e-5:
            raise ValueError(
                f"the letter start {p_world} (pen direction {pen_dir}) is out of reach of {self.robot} "
                f"(IK residual {np.linalg.norm(err):.2e}); move the board or shrink the letter"
            )
        self._ik_cache[key] = q.copy()
        return q

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options)
        unknown = set(options) - {"letter", "source", "scale", "perturbation", "board", "board_tilt"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: letter, source, scale, perturbation, board, board_tilt")
        task = {**self._default_task, **{k: options[k] for k in ("letter", "source", "scale") if k in options}}
        previous = {k: getattr(self, k) for k in _TASK_ATTRS if hasattr(self, k)}
        self._set_task(task, options.get("perturbation"), options.get("board"), options.get("board_tilt"))
        try:
            return super().reset(seed=seed)
        except ValueError:  # e.g. the letter's start out of reach: found only by the IK of reset_model
            for k, v in previous.items():
                setattr(self, k, v)
            self._t = self.n_steps  # the simulation was reset half-way: step() asks for a reset
            raise

    def reset_model(self) -> np.ndarray:
        self._t = 0
        self._lift_time = 0.0
        self._lifted_steps = 0
        self._x_ref_prev: np.ndarray | None = None
        self._xd_ref_prev: np.ndarray | None = None
        pos, R = self._board_pose(0.0)
        self._apply_board(pos, R)
        p_start = pos + R[:, :2] @ self._target[0]
        q = self._solve_ik(p_start, -R[:, 2])
        noise = self.np_random.uniform(-self.reset_noise_scale, self.reset_noise_scale, size=7)
        qpos = self.init_qpos.copy()
        qpos[:7] = q + noise
        self.set_state(qpos, np.zeros(self.model.nv))
        self.controller.posture = q.copy()
        if hasattr(self.controller, "reset_cache"):
            self.controller.reset_cache()
        self._push_active = False
        self.data.qfrc_applied[:] = 0.0
        if self.controller_type == "mujoco":
            if self.action_type == "torque":
                self.controller.disable(self.data)
            else:
                self.controller.set(self.data, self.data.site_xpos[self._tip_site].copy(), np.zeros(3), R, np.zeros(3),
                                    R_ref=self.data.site_xmat[self._tip_site].reshape(3, 3).copy())
        self._R_ref0 = self.data.site_xmat[self._tip_site].reshape(3, 3).copy()
        self._R_ref0_board = R.T @ self._R_ref0
        # set_state's mj_forward ran with the actuator gains the controller left in the model at
        # the end of the previous episode; recompute so the first observation's contact force
        # comes from this episode's controller (same seed, same episode, in any instance).
        mujoco.mj_forward(self.model, self.data)
        return self._get_obs()

    def _get_obs(self) -> np.ndarray:
        """Observation after a step. ``mj_step`` leaves kinematics from the start of its last
        sub-step; positions are refreshed here (``mj_kinematics`` + ``mj_comPos``), the
        contact force is that of the last sub-step (<= 2 ms old). Written into preallocated
        buffers (views into ``data`` are made once) and concatenated into a new array."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, self._jac, None, self._tip_site)
        pv = self._pv
        np.subtract(self._tip_xpos, self._bp, out=self._pv0)
        np.dot(self._jac, self._qvel_all, out=self._pv1)
        np.dot(pv, self._bR, out=self._tipvel_b)  # rows: tip position, tip velocity, in the board frame (u, v, n)
        self._fn = fn = float(self._sensordata[self._touch_adr])  # MuJoCo touch sensor at the pen tip
        self._tip_b = self._tip_row.copy()
        extra = self._obs_extra
        extra[0] = fn
        extra[1] = self._t / self.n_steps
        return np.concatenate((self._qpos7, self._qvel7, self._tipvel_flat, extra, self._look_table[self._t]))

    def _push_force(self, k: int) -> np.ndarray:
        f = np.zeros(3)
        for p in self._pushes:
            j = k - p["start"]
            if 0 <= j < p["steps"]:
                w = np.sin(np.pi * (j + 0.5) / p["steps"]) if p["profile"] == "half-sine" else 1.0
                f += w * p["force"]
        return f

    def _lifted_too_long(self) -> bool:
        return lift_timed_out(self._lift_time, self.lift_timeout)

    def step(self, action: np.ndarray):
        # Scalar code for the 2-7 action entries and 3-vectors: numpy's per-call overhead on tiny
        # arrays is what an env step of this size spends its time on (see iocgym bench env-speed).
        if self._t >= self.n_steps or self._lifted_too_long():
            raise RuntimeError("the episode is over (phase 1 reached, the pen off the board for "
                               "lift_timeout, or the last reset failed) or was never started (a new env, or a "
                               "copy: copies are rebuilt from the constructor arguments); call reset()")
        a = action
        if type(a) is not np.ndarray or a.dtype.char not in "fd":
            a = np.asarray(action, dtype=np.float64)
        if a.shape != self._act_shape:
            raise ValueError(f"action must have shape {self._act_shape}, got {a.shape}")
        al = a.tolist()
        if not math.isfinite(sum(al)) and not all(map(math.isfinite, al)):
            raise ValueError(f"action contains NaN or infinite values: {a}; actions must be finite (clipped to [-1, 1])")
        if min(al) < -1.0 or max(al) > 1.0:
            al = [-1.0 if x < -1.0 else (1.0 if x > 1.0 else x) for x in al]
        d = self.data
        if self._tilt is not None:
            pos, R = self._board_pose(self._t * self._dt)
            self._apply_board(pos, R)  # mocap pose: acts on contacts from the next sub-step on
        R = self._bR
        x_ref_b = None
        K_b = None
        if self.action_type == "torque":
            tau = np.array(al) * self._tau_max
            if self.torque_gravity_compensation:  # Coriolis (gravity itself is MuJoCo's gravcomp)
                tau += d.qfrc_bias[:7] - d.qfrc_gravcomp[:7]
            d.ctrl[:7] = np.minimum(np.maximum(tau, -self._tau_max), self._tau_max)
        else:
            hw = self.workspace_half_size
            xu, xv = al[0] * hw, al[1] * hw
            if self.action_type == "cartesian":
                k1, k2 = self._cart_k
                theta, f_n, k_n = 0.0, self.cartesian_normal_force, self.cartesian_normal_stiffness
            else:
                k_lo, ratio = self._k_lo, self._k_ratio
                k1 = k_lo * ratio ** ((al[2] + 1.0) * 0.5)
                k2 = k_lo * ratio ** ((al[3] + 1.0) * 0.5)
                theta = al[4] * (math.pi / 2.0)
                f_n = (al[5] + 1.0) * 0.5 * self.normal_force_range[1]
                k_n = k_lo * ratio ** ((al[6] + 1.0) * 0.5)
            (R00, R01, R02), (R10, R11, R12), (R20, R21, R22) = self._bR_rows
            b0, b1, b2 = self._bp_list
            # reference point in the world: R (xu, xv, 0) + board origin
            x_ref_w = (R00 * xu + R01 * xv + b0, R10 * xu + R11 * xv + b1, R20 * xu + R21 * xv + b2)
            # reference velocity / acceleration by differences, in board coordinates (u, v, n);
            # a tilting board moves the world reference, so there they are world differences
            xd_ref = xdd_ref = None
            tilt = self._tilt is not None
            x_cur = x_ref_w if tilt else (xu, xv, 0.0)
            prev = self._x_ref_prev
            if self.reference_velocity and prev is not None:
                inv_dt = self._inv_dt
                v0, v1, v2 = (x_cur[0] - prev[0]) * inv_dt, (x_cur[1] - prev[1]) * inv_dt, (x_cur[2] - prev[2]) * inv_dt
                speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                if speed > self.max_reference_speed:
                    f = self.max_reference_speed / speed
                    v0, v1, v2 = v0 * f, v1 * f, v2 * f
                xd_ref = (v0, v1, v2)
                pv = self._xd_ref_prev
                if self.reference_acceleration and pv is not None:
                    w0, w1, w2 = (v0 - pv[0]) * inv_dt, (v1 - pv[1]) * inv_dt, (v2 - pv[2]) * inv_dt
                    acc = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
                    if acc > self.max_reference_acceleration:
                        f = self.max_reference_acceleration / acc
                        w0, w1, w2 = w0 * f, w1 * f, w2 * f
                    xdd_ref = (w0, w1, w2)
            self._x_ref_prev = x_cur
            self._xd_ref_prev = xd_ref
            xd_b, xdd_b = xd_ref, xdd_ref
            if tilt:  # world -> board coordinates of the current board
                R_ref = R @ self._R_ref0_board
                if xd_ref is not None:
                    v0, v1, v2 = xd_ref
                    xd_b = (R00 * v0 + R10 * v1 + R20 * v2, R01 * v0 + R11 * v1 + R21 * v2, R02 * v0 + R12 * v1 + R22 * v2)
                if xdd_ref is not None:
                    v0, v1, v2 = xdd_ref
                    xdd_b = (R00 * v0 + R10 * v1 + R20 * v2, R01 * v0 + R11 * v1 + R21 * v2, R02 * v0 + R12 * v1 + R22 * v2)
            else:
                R_ref = self._R_ref0
            if self.controller_type == "mujoco":
                # pressing force f_n along -n; velocity and inertial feed-forward of the reference
                self.controller.set_planar(d, x_ref_w, (k1, k2, k_n), R, theta, xd_ref=xd_b, xdd_ref=xdd_b,
                                           force=(0.0, 0.0, -f_n), R_ref=R_ref, compensate_coriolis=True)
            else:
                c, s_ = math.cos(theta), math.sin(theta)
                E = R @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])  # principal axes, world
                k3 = np.array([k1, k2, k_n])
                xd_w = None if xd_ref is None else (np.array(xd_ref) if tilt else R @ np.array(xd_b))
                xdd_w = None if xdd_ref is None else (np.array(xdd_ref) if tilt else R @ np.array(xdd_b))
                tau = self.controller.torque(
                    d, np.array(x_ref_w), (E * k3) @ E.T, xd_ref=xd_w, xdd_ref=xdd_w, force=R[:, 2] * (-f_n),
                    R_ref=R_ref, principal=(k3, E), check=False
                )
                d.ctrl[:7] = np.minimum(np.maximum(tau, -self._tau_max), self._tau_max)
            x_ref_b = (xu, xv)
            K_b = (k1, k2, theta, f_n, k_n)
        if self._pushes or self._push_active:
            push_b = self._push_force(self._t) if self._pushes else self._zero3
            pushing = bool(push_b.any())
            if self._push_active or pushing:
                self._qfrc[:] = 0.0
                if pushing:
                    mujoco.mj_applyFT(self.model, d, R @ push_b, self._zero3, d.site_xpos[self._tip_site], self._pen_body, self._qfrc)
                d.qfrc_applied[:] = self._qfrc
                self._push_active = pushing
        else:
            push_b = self._zero3
        mujoco.mj_step(self.model, d, nstep=self.frame_skip)
        self._t += 1
        obs = self._get_obs()
        target = self._target[self._t].copy()  # not a view of the cached letter path: infos own their arrays
        g0, g1 = self._target_rows[self._t]
        tu, tv, tn = self._tip_row.tolist()
        e_u, e_v = tu - g0, tv - g1
        err2 = e_u * e_u + e_v * e_v
        in_contact = tn < self.contact_distance
        self._lifted_steps = 0 if in_contact else self._lifted_steps + 1
        self._lift_time = self._lifted_steps * self._dt
        tracking_cost = self.tracking_weight * err2
        lift_penalty = 0.0 if in_contact else self.lift_weight
        # total actuation torque (joint motors + Cartesian impedance actuators), normalized
        tau_rel = self._qfrc_actuator7 / self._tau_max
        effort = self.effort_weight * float(tau_rel @ tau_rel) / 7.0
        reward = -(tracking_cost + lift_penalty + effort)
        terminated = bool(self._t >= self.n_steps or self._lifted_too_long())
        info = {
            "tracking_error": math.sqrt(err2),
            "in_contact": in_contact,
            "normal_force": self._fn,
            "perturbation": push_b.copy() if self._pushes else np.zeros(3),
            "phase": self._t / self.n_steps,
            "target": target,
            "tip": self._tip_b[:2],
            "pen_lift_time": self._lift_time,
            "reward_tracking": -tracking_cost,
            "reward_lift": -lift_penalty,
            "reward_effort": -effort,
        }
        if x_ref_b is not None:
            info["x_ref"] = x_ref_b
            info["impedance"] = K_b
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, False, info

    def close(self) -> None:
        close_mujoco_renderer(getattr(self, "mujoco_renderer", None))  # a later render opens a new context

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode (pass render_mode='rgb_array')")
            return None
        return render_frame(self.mujoco_renderer, self.render_mode)

    def _get_reset_info(self) -> dict[str, Any]:
        return {
            "letter": self._letter,
            "source": self._source,
            "scale": self._scale,
            "target_path": self._target.copy(),
            "n_steps": self.n_steps,
            "dt": self.dt,
            "board_position": self._bp.copy(),
            "board_rotation": self._bR.copy(),
            "tracking_error": float(np.linalg.norm(self._tip_b[:2] - self._target[0])),
            "in_contact": bool(self._tip_b[2] < self.contact_distance),
            "normal_force": float(self._fn),
            "perturbation": np.zeros(3),
        }

    @property
    def target_path(self) -> np.ndarray:
        """The current letter's target path ``(n_steps + 1, 2)`` in board coordinates (m)."""
        return self._target.copy()
