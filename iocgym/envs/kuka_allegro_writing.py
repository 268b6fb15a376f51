"""KukaAllegroWriting-v0: the Allegro hand on the KUKA iiwa writes a cursive word on a tilting board (3.6.2)."""

from __future__ import annotations


from iocgym._gl import default_mujoco_gl
default_mujoco_gl()

from functools import lru_cache
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco import MujocoEnv

from iocgym.envs import allegro_model as am
from iocgym.envs._checks import check_render_args, finite_float, reset_options, whole_number
from iocgym.envs._rendering import close_mujoco_renderer, render_frame, state_without_renderer
from iocgym.envs.allegro_pen_writing import TripodGrasp, _cross, _rotvec
from iocgym.envs.controllers import OperationalSpaceImpedance
from iocgym.envs.kuka_model import asset_path
from iocgym.envs.letters import letter_path

PALM_OFFSET = 0.095  # palm origin beyond the flange along flange z (robots.md 5.3; adapter unknown)
HOME = np.array([0.0, 0.83, 0.0, -1.40, 0.0, 0.91, 0.0])  # robots.md 5.2 q_c, iiwa flat board


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


@lru_cache(maxsize=1)
def _tcp_in_palm() -> tuple[np.ndarray, np.ndarray]:
    """The reference grasp's pen tip and pen axis in the palm frame."""
    tips = am.fingertip_positions(am.reference_qpos())
    o, R = am.virtual_frame(tips["th"], tips["ff"], tips["mf"])
    return o + am.PEN_TIP_OFFSET * R[:, 2], R[:, 2]


def build_spec() -> mujoco.MjSpec:
    """The KUKA iiwa 14 model (``assets/kuka_iiwa14.xml``) with its pen replaced by the Allegro
    hand and tripod-held pen (``assets/allegro_pen.xml``), composed with ``MjSpec.attach``.

    The palm is mounted ``PALM_OFFSET`` beyond the flange with its axes along the flange's; a
    palm-fixed site ``hand_tcp`` marks the reference grasp's pen tip (the arm controller's
    task point). The board's collision affinity is extended to the pen tip's contact group.
    """
    arm = mujoco.MjSpec.from_file(str(asset_path("iiwa14")))
    hand = mujoco.MjSpec.from_file(str(am.MODEL_FILE))
    pen_src = mujoco.MjSpec.from_file(str(am.MODEL_FILE))
    for actuator in list(pen_src.actuators):  # the pen subtree must not bring the servos twice
        pen_src.delete(actuator)
    arm.delete(arm.body("pen"))
    arm.option.timestep = hand.option.timestep = pen_src.option.timestep = am.TIMESTEP  # no attach conflict
    palm = hand.body("palm")
    palm.pos = [0.0, 0.0, PALM_OFFSET]
    palm.quat = [1.0, 0.0, 0.0, 0.0]
    tcp, _ = _tcp_in_palm()
    palm.add_site(name="tcp", pos=tcp.tolist(), size=[0.003, 0, 0], rgba=[1, 0, 0, 0.5])
    arm.site("flange").attach_body(palm, "hand_", "")
    arm.worldbody.add_frame().attach_body(pen_src.body("pen"), "hand_", "")
    arm.geom("board_geom").conaffinity = 3
    arm.visual.quality.shadowsize = 0
    return arm


class KukaAllegroWritingEnv(MujocoEnv):
    """The Allegro hand on a KUKA iiwa 14 writes a cursive word on a board a person may tilt (Fig. 3.14).

    The hand holds the pen with the tripod grasp of ``AllegroPenWriting-v0`` (its servos keep
    the reference grasp; the pen follows the fingertips' virtual frame through the same
    object-level impedance grasp, whose compliance lets the pen give way to the board). The arm
    carries the hand with the shared operational-space impedance controller
    (:class:`iocgym.envs.controllers.OperationalSpaceImpedance`) on the palm-fixed site
    ``hand_tcp`` (the nominal pen tip): stiffness ``arm_stiffness`` tangential and
    ``normal_stiffness`` along the board normal, critically damped, orientation held so the
    pen axis is normal to the nominal board, nullspace posture at robots.md's q_c. The arm
    follows the word along the **nominal** board plane pressed ``press_depth`` into it; it is
    not told about the tilt (as in the thesis, the compliance absorbs it).

    ## Action space
    ``Box(-1, 1, (3,), float32)``: a residual offset of the arm's reference from the scripted
    word path, in the nominal board frame (tangent x, y and normal), times ``action_scale``
    metres. Zero follows the word. Out-of-range actions are clipped; NaN/inf raise ValueError.

    ## Observation space
    ``Box(-inf, inf, (31,), float64)``: arm joint angles (7) and velocities (7); pen tip in the
    (current) board frame (3); normal contact force (1); phase (1); the next 6 word points
    minus the pen tip in board x-y (12).

    ## Rewards
    ``-(|tip_xy - ref_xy| / word_height)^2 - lift_penalty * (pen off the board)``; terms in ``info``.

    ## Starting state
    Deterministic: the arm at the IK posture that puts the pen tip on the word's first point, the
    hand at its tripod posture and the pen placed in the fingertips' frame; ``reset(seed=...)``
    seeds ``np_random`` (as in every Gymnasium env, not the spaces: seed those with
    ``action_space.seed``), but nothing of the start is random.

    ## Episode end
    Truncated after ``horizon`` steps; terminated if the simulation becomes non-finite. (The end
    of the word is a time limit here, as in ``AllegroPenWriting-v0``; ``KukaLetterWriting-v0``
    terminates at its phase 1, where a lifted pen also ends the task. Every one of them observes
    its phase, so a value function can see the end coming either way.)

    ## Reset options
    ``word`` ("heee": LASA's cursive shape, always installed; "allegro": UJI v1 letters of one
    writer joined into a cursive word), ``word_height`` (m), ``tilt``
    (``{"amplitude_deg": 10, "period": 4.0, "axis": [1, 0, 0]}`` in the board frame, or
    ``None``): the "human" board rotation schedule. Options apply to that episode only: a reset
    without them writes the constructor's word, height and tilt.

    ## Info
    After ``reset``: ``word`` (its name) and ``tilt`` (bool: whether the board tilts). After
    ``step``: ``tracking_error`` (m), ``reward_tracking`` / ``reward_lift`` (the reward's two terms,
    which it is the sum of), ``contact`` (bool), ``normal_force`` (N), ``pen_tip`` (3,) in the
    current board frame (m), ``reference`` (2,) the word point the tip is scored against.

    ## Arguments
    | Parameter | Default | Meaning |
    | --- | --- | --- |
    | ``word``, ``word_height`` | ``"heee"``, 0.03 | the word and its height (m; ``"allegro"``: each letter's size) |
    | ``horizon`` | 600 | steps of 10 ms per episode |
    | ``tilt`` | None | the board rotation schedule (see Reset options) |
    | ``press_depth`` | 0.01 | how far the arm's reference lies below the nominal board (m) |
    | ``arm_stiffness``, ``normal_stiffness`` | 1500, 300 | the arm's tangential and normal stiffness (N/m) |
    | ``action_scale`` | 0.02 | metres per unit of action |
    | ``lift_penalty`` | 1.0 | reward weight of the pen off the board |
    | ``grasp_stiffness``, ``grasp_rot_stiffness`` | 2000 N/m, 4 N m/rad | the object-level impedance grasp |
    | ``render_mode``, ``width``, ``height`` | None, 480, 360 | rendering (the frame's size in pixels) |

    ## Version history
    - v0: initial version (iocgym 0.1). The grasp's arithmetic was later rewritten for speed
      (:class:`~iocgym.envs.allegro_pen_writing.TripodGrasp`); trajectories agree with the earlier
      code to rounding (joint angles within 2e-9 rad over 60 random steps), so the id is unchanged.
      Stricter argument checks since (valid input behaves as before), e.g. an out-of-reach word height.
      The word height is ``word_height`` (constructor and reset option; it was ``height``, and the
      frame height ``height_px``: ``width``/``height`` are now the frame size, as in the other envs);
      reset options apply to their episode only (they had stayed for later plain resets).
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 100}
    N_PREVIEW = 6

    _episode_started = False  # set by reset: a new env has no episode to step

    def __init__(
        self,
        word: str = "heee",
        word_height: float = 0.03,
        horizon: int = 600,
        tilt: dict[str, Any] | None = None,
        press_depth: float = 0.01,
        arm_stiffness: float = 1500.0,
        normal_stiffness: float = 300.0,
        action_scale: float = 0.02,
        lift_penalty: float = 1.0,
        grasp_stiffness: float = 2000.0,
        grasp_rot_stiffness: float = 4.0,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
    ) -> None:
        horizon = whole_number("horizon", horizon, 2)
        for name, value in (("arm_stiffness", arm_stiffness), ("normal_stiffness", normal_stiffness),
                            ("grasp_stiffness", grasp_stiffness), ("grasp_rot_stiffness", grasp_rot_stiffness)):
            finite_float(name, value, minimum=0.0, strict=True)
        for name, value in (("press_depth", press_depth), ("action_scale", action_scale), ("lift_penalty", lift_penalty)):
            finite_float(name, value, minimum=0.0)
        check_render_args(render_mode, self.metadata["render_modes"], width, height)
        self.word_name, self.word_height = word, finite_float("word_height", word_height)
        self.horizon = int(horizon)
        self.press_depth, self.action_scale, self.lift_penalty = float(press_depth), float(action_scale), float(lift_penalty)
        self.arm_stiffness, self.normal_stiffness = float(arm_stiffness), float(normal_stiffness)
        self.grasp_stiffness, self.grasp_rot_stiffness = float(grasp_stiffness), float(grasp_rot_stiffness)
        self._tilt = self._parse_tilt(tilt)
        self._word = self._word_path(word, self.word_height)
        self._frame_skip = 10
        self.fullpath = ""  # the model is composed in memory (build_spec), not read from one file
        self.width, self.height = width, height
        self.model, self.data = self._initialize_simulation()
        self.init_qpos, self.init_qvel = self.data.qpos.copy(), self.data.qvel.copy()
        self.frame_skip = self._frame_skip
        self.observation_space = spaces.Box(-np.inf, np.inf, (19 + 2 * self.N_PREVIEW,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.render_mode, self.camera_name, self.camera_id = render_mode, None, None
        from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

        self.mujoco_renderer = MujocoRenderer(
            self.model, self.data, {"distance": 1.1, "azimuth": 150.0, "elevation": -25.0, "lookat": np.array([0.6, 0.0, 0.25])},
            width, height, 1000, None, None, None,
        )
        m = self.model
        self._arm_qadr = np.array([m.jnt_qposadr[m.joint(f"joint{i}").id] for i in range(1, 8)])
        self._arm_vadr = np.array([m.jnt_dofadr[m.joint(f"joint{i}").id] for i in range(1, 8)])
        self._hand_qadr = np.array([m.jnt_qposadr[m.joint(f"hand_{n}").id] for n in am.JOINT_NAMES])
        self._hand_act = np.array([m.actuator(f"hand_{n.replace('_j', '_a')}").id for n in am.JOINT_NAMES])
        self._arm_act = np.array([m.actuator(f"motor{i}").id for i in range(1, 8)])
        self._tau_max = m.actuator_ctrlrange[self._arm_act, 1].copy()
        self._tip_sites = [m.site(f"hand_{f}_tip").id for f in am.TRIPOD]
        self._tip_bodies = [m.body(f"hand_{f}_tip").id for f in am.TRIPOD]
        self._pen_body = m.body("hand_pen").id
        self._pen_qadr = m.jnt_qposadr[m.joint("hand_pen_free").id]
        self._pen_vadr = m.jnt_dofadr[m.joint("hand_pen_free").id]
        self._pen_tip_site = m.site("hand_pen_tip").id
        self._pen_tip_geom = m.geom("hand_pen_tip_geom").id
        self._board_geom = m.geom("board_geom").id
        self._board_mocap = m.body_mocapid[m.body("board").id]
        self._board_pos0 = m.body_pos[m.body("board").id].copy()
        self._board_R0 = np.empty(9)
        mujoco.mju_quat2Mat(self._board_R0, m.body_quat[m.body("board").id])
        self._board_R0 = self._board_R0.reshape(3, 3)
        _, axis_palm = _tcp_in_palm()
        self._R_palm_nominal = self._palm_rotation(axis_palm, self._board_R0)
        self.controller = OperationalSpaceImpedance(
            m, "hand_tcp", dofs=self._arm_vadr, posture=HOME, orientation_stiffness=30.0, posture_stiffness=10.0,
        )
        self.grasp = TripodGrasp(m, self._tip_sites, self._tip_bodies, self._pen_body, int(self._pen_vadr),
                                 self.grasp_stiffness, self.grasp_rot_stiffness)
        n = self._board_R0[:, 2]
        self._K = self._board_R0 @ np.diag([self.arm_stiffness, self.arm_stiffness, self.normal_stiffness]) @ self._board_R0.T
        self._normal0 = n
        self._q_start = self._solve_ik(self._word_world(0))
        self._task0 = (self.word_name, self.word_height, self._tilt, self._word, self._q_start)  # a plain reset's
        self._t = 0

    # ------------------------------------------------------------------ model and task
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = build_spec().compile()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    @staticmethod
    def _parse_tilt(tilt: dict[str, Any] | None) -> tuple[float, float, np.ndarray] | None:
        if tilt is None:
            return None
        if not isinstance(tilt, dict):
            raise ValueError(f"tilt must be None or a dict with keys amplitude_deg, period, axis, got {tilt!r}")
        unknown = set(tilt) - {"amplitude_deg", "period", "axis"}
        if unknown:
            raise ValueError(f"unknown tilt key(s) {sorted(unknown)}; allowed: amplitude_deg, period, axis")
        amp = finite_float("tilt amplitude_deg", tilt.get("amplitude_deg", 10.0))
        period = finite_float("tilt period", tilt.get("period", 4.0))
        axis = np.asarray(tilt.get("axis", [1.0, 0.0, 0.0]), dtype=np.float64)
        if not (np.isfinite(amp) and np.isfinite(period) and period > 0 and axis.shape == (3,)
                and np.all(np.isfinite(axis)) and np.linalg.norm(axis) > 0):
            raise ValueError(f"tilt needs a finite amplitude_deg, a positive period and a finite non-zero 3-vector axis, "
                             f"got {tilt!r}")
        return np.deg2rad(amp), period, axis / np.linalg.norm(axis)

    @staticmethod
    def _word_path(word: str, height: float, n: int = 400) -> np.ndarray:
        """The word's path (n, 2) in board coordinates (metres), centred: "heee" scaled to
        ``height``; "allegro" with each letter's larger side scaled to it (letters are not
        aligned on a baseline, so the word is about ``height`` high: 0.031 m at 0.03)."""
        if not (np.isfinite(height) and height > 0):
            raise ValueError(f"word_height must be a positive word height in metres, got {height}")
        if word == "allegro":
            return _uji_word("allegro", height, n)
        if word == "heee":
            path = letter_path("heee", "lasa", 1.0, n)
            extent = np.ptp(path, axis=0)
            return path * (height / extent[1])
        raise ValueError(f"unknown word {word!r}; allowed: 'heee' (LASA), 'allegro' (UJI v1)")

    def _board_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if self._tilt is None:
            return self._board_pos0, self._board_R0
        amp, period, axis = self._tilt
        return self._board_pos0, self._board_R0 @ _axis_angle(axis, amp * np.sin(2 * np.pi * t / period))

    def _word_board(self, k: int | np.ndarray) -> np.ndarray:
        """The word point(s) at step(s) ``k`` (linear interpolation along the path's samples)."""
        return self._word_point(self._word, k)

    def _word_point(self, word: np.ndarray, k: int | np.ndarray) -> np.ndarray:
        """The point(s) of the word path ``word`` at step(s) ``k``."""
        s = np.clip(np.asarray(k, dtype=np.float64) / self.horizon, 0.0, 1.0) * (len(word) - 1)
        grid = np.arange(len(word))
        return np.stack([np.interp(s, grid, word[:, j]) for j in range(2)], axis=-1)

    def _word_world(self, k: int) -> np.ndarray:
        p = self._word_board(k)
        return self._board_pos0 + self._board_R0 @ np.array([p[0], p[1], 0.0])

    @staticmethod
    def _palm_rotation(axis_palm: np.ndarray, R_board: np.ndarray) -> np.ndarray:
        """Palm (= flange) orientation that points the grasp's pen axis into the board (-normal)."""
        target = -R_board[:, 2]
        v = _cross(axis_palm, target)
        s, c = np.linalg.norm(v), float(axis_palm @ target)
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        return np.eye(3) + K + K @ K * ((1 - c) / max(s**2, 1e-12))

    def _solve_ik(self, target: np.ndarray) -> np.ndarray:
        """Damped least squares for the arm: ``hand_tcp`` at ``target``, palm at its nominal orientation."""
        m, d = self.model, mujoco.MjData(self.model)
        d.qpos[self._hand_qadr] = am.reference_qpos()
        q = HOME.copy()
        site = m.site("hand_tcp").id
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        palm = m.body("hand_palm").id
        for _ in range(300):
            d.qpos[self._arm_qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            err_p = target - d.site_xpos[site]
            err_r = _rotvec(self._R_palm_nominal @ d.xmat[palm].reshape(3, 3).T)
            if np.linalg.norm(err_p) < 1e-7 and np.linalg.norm(err_r) < 1e-6:
                break
            mujoco.mj_jacSite(m, d, jp, jr, site)
            J = np.vstack([jp, jr])[:, self._arm_vadr]
            e = np.concatenate([err_p, err_r])
            q = q + J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), e)
        d.qpos[self._arm_qadr] = q
        mujoco.mj_kinematics(m, d)
        residual = max(np.linalg.norm(target - d.site_xpos[site]),
                       np.linalg.norm(_rotvec(self._R_palm_nominal @ d.xmat[palm].reshape(3, 3).T)))
        if residual > 1e-5:
            raise ValueError(f"the word start {target} is out of reach of the arm (IK residual {residual:.2e}); "
                             f"use a smaller word height")
        return q

    # ------------------------------------------------------------------ simulation
    def _step_mujoco_simulation(self, ctrl: np.ndarray, n_frames: int) -> None:
        """``ctrl`` = the arm's reference point (3,) in world coordinates; ``self._xd_ref`` its velocity."""
        for i in range(n_frames):
            t = self.data.time
            pos, R = self._board_pose(t)
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, R.ravel())
            self.data.mocap_pos[self._board_mocap] = pos
            self.data.mocap_quat[self._board_mocap] = quat
            if i % 2 == 0:  # arm torques at 500 Hz, held for two 1 ms physics steps
                tau = self.controller.torque(
                    self.data, ctrl, self._K, xd_ref=self._xd_ref, R_ref=self._R_palm_nominal, check=False
                )
                self.data.ctrl[self._arm_act] = np.clip(tau, -self._tau_max, self._tau_max)
            self.grasp.apply(self.data)
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_rnePostConstraint(self.model, self.data)

    def contact_force(self) -> float:
        total, wrench = 0.0, np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if {c.geom1, c.geom2} == {self._pen_tip_geom, self._board_geom}:
                mujoco.mj_contactForce(self.model, self.data, i, wrench)
                total += wrench[0]
        return float(total)

    def pen_tip_board(self) -> np.ndarray:
        """The pen tip in the current board frame (x, y in the plane, z above it)."""
        pos, R = self._board_pose(self.data.time)
        return R.T @ (self.data.site_xpos[self._pen_tip_site] - pos)

    @property
    def word_path(self) -> np.ndarray:
        """The word path ``(n, 2)`` in board coordinates."""
        return self._word.copy()

    # ------------------------------------------------------------------ gymnasium API
    def _get_obs(self) -> np.ndarray:
        tip = self.pen_tip_board()
        preview = self._word_board(self._t + 1 + np.arange(self.N_PREVIEW)) - tip[:2]
        phase = min(self._t / self.horizon, 1.0)
        d = self.data
        return np.concatenate([d.qpos[self._arm_qadr], d.qvel[self._arm_vadr], tip, [self.contact_force(), phase], preview.ravel()])

    def reset_model(self) -> np.ndarray:
        raise RuntimeError("KukaAllegroWritingEnv resets through reset(seed, options)")

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options)
        unknown = set(options) - {"word", "word_height", "tilt"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: tilt, word, word_height")
        # check every option before anything is changed: a rejected reset leaves the env as it was;
        # options apply to this episode only (a plain reset writes the constructor's task)
        word_name, word_height, tilt, word, q_start = self._task0
        if "tilt" in options:
            tilt = self._parse_tilt(options["tilt"])
        if "word" in options or "word_height" in options:
            word_name = options.get("word", word_name)
            word_height = finite_float("word_height", options.get("word_height", word_height))
            word = self._word_path(word_name, word_height)
            q_start = self._solve_ik(self._board_pos0 + self._board_R0 @ np.array([*self._word_point(word, 0), 0.0]))
        super(MujocoEnv, self).reset(seed=seed)
        self.word_name, self.word_height, self._tilt, self._word, self._q_start = word_name, word_height, tilt, word, q_start
        mujoco.mj_resetData(self.model, self.data)
        q_hand = am.reference_qpos()
        self.data.qpos[self._arm_qadr] = self._q_start
        self.data.qpos[self._hand_qadr] = q_hand
        self.data.ctrl[self._hand_act] = q_hand
        mujoco.mj_kinematics(self.model, self.data)
        tips = self.data.site_xpos[self._tip_sites]
        o, R = am.virtual_frame(tips[0], tips[1], tips[2])
        self.data.qpos[self._pen_qadr:self._pen_qadr + 3] = o
        self.data.qpos[self._pen_qadr + 3:self._pen_qadr + 7] = am.mat_to_quat(R)
        self._t = 0
        self.grasp.reset()
        self._xd_ref = np.zeros(3)
        mujoco.mj_forward(self.model, self.data)
        self._episode_started = True
        return self._get_obs(), {"word": self.word_name, "tilt": self._tilt is not None}

    def step(self, action: np.ndarray):
        if not self._episode_started:
            raise RuntimeError("call reset() before step(): this env has no episode yet")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError("action contains NaN or infinite values; actions must be finite (they are clipped to [-1, 1])")
        action = np.clip(action, -1.0, 1.0)
        self._t += 1
        offset = self._board_R0 @ (self.action_scale * action)
        ref = self._word_world(self._t) - self.press_depth * self._normal0 + offset
        # velocity feed-forward of the scripted path (removes the damping lag of eq. 3.1)
        self._xd_ref = (self._word_world(self._t + 1) - self._word_world(self._t)) / self.dt
        self.do_simulation(ref, self._frame_skip)
        tip = self.pen_tip_board()
        target = self._word_board(self._t)
        force = self.contact_force()
        err = float(np.linalg.norm(tip[:2] - target))
        lifted = force <= 0.0
        reward = -((err / self.word_height) ** 2 + self.lift_penalty * lifted)
        finite = bool(np.all(np.isfinite(self.data.qpos)))
        obs = self._get_obs() if finite else np.zeros(self.observation_space.shape)
        info = {"tracking_error": err, "contact": not lifted, "normal_force": force, "pen_tip": tip,
                "reference": target.copy(), "reward_tracking": -(err / self.word_height) ** 2, "reward_lift": -self.lift_penalty * lifted}
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), not finite, self._t >= self.horizon and finite, info

    def __getstate__(self) -> dict:
        return state_without_renderer(self)  # a copy continues the episode, rendering with a new context

    def close(self) -> None:
        close_mujoco_renderer(getattr(self, "mujoco_renderer", None))  # a later render opens a new context

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode (pass render_mode='rgb_array')")
            return None
        return render_frame(self.mujoco_renderer, self.render_mode)

    def do_simulation(self, ctrl, n_frames) -> None:
        self._step_mujoco_simulation(np.asarray(ctrl, dtype=np.float64), n_frames)


def _uji_word(word: str, height: float, n: int) -> np.ndarray:
    """A cursive word from UJI v1: one writer's letters, each scaled to ``height``, placed left to
    right with a small gap and joined by the pen staying down (connecting strokes)."""
    from iocgym.datasets import load_uji, resample_curve
    from iocgym.datasets.letters import normalize_character

    chars = load_uji(1, labels=sorted(set(word)))
    pieces, cursor = [], 0.0
    for letter in word:
        options = sorted((c for c in chars if c.label == letter), key=lambda c: (c.n_strokes, c.writer, c.session))
        strokes = normalize_character(options[0].strokes, size=1.0)
        pts = np.concatenate(strokes)
        pts = pts - np.array([pts[:, 0].min(), 0.0])
        pieces.append(pts + np.array([cursor, 0.0]))
        cursor += np.ptp(pts[:, 0]) + 0.15
    path = resample_curve(np.concatenate(pieces), n)
    path = path - (path.min(axis=0) + path.max(axis=0)) / 2
    return path * height
