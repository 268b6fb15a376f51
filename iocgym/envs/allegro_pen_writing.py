"""AllegroPenWriting-v0: a 16-DOF Allegro hand writes with a pen held by three fingers (3.6.2)."""

from __future__ import annotations

import math

from iocgym._gl import default_mujoco_gl
default_mujoco_gl()

from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco import MujocoEnv

from iocgym.core.checks import integer
from iocgym.envs import allegro_model as am
from iocgym.envs._checks import check_render_args, finite_float, reset_options, whole_number
from iocgym.envs._rendering import close_mujoco_renderer, render_frame, state_without_renderer
from iocgym.envs.letters import letter_path

_TRIPOD_JOINTS = np.array([am.JOINT_NAMES.index(f"{f}_j{k}") for f in am.TRIPOD for k in range(4)])


def _rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis * angle) of a rotation matrix."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return 0.5 * vee
    if np.pi - angle < 1e-4:  # near a half turn: axis from the symmetric part
        axis = np.sqrt(np.maximum((np.diag(R) + 1.0) / 2.0, 0.0))
        axis *= np.sign(vee + (vee == 0))
        return axis / np.linalg.norm(axis) * angle
    return vee * (angle / (2.0 * np.sin(angle)))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow for single small vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class TripodGrasp:
    """The object-level impedance grasp of a pen held by three fingertips (3.6.2, Fig. 3.11).

    Every physics step, the pen (a free body) is pulled toward the fingertips' virtual frame
    by a spatial spring-damper: translational stiffness ``stiffness`` (N/m) and rotational
    ``rot_stiffness`` (N m/rad) about the transverse axes, the axial axis at the same natural
    frequency, each critically damped relative to the frame's own (finite-difference) motion.
    The opposite wrench goes to the three fingertips as the minimum-norm tip forces with that
    resultant force and moment, so contact on the pen pushes back on the fingers. Written for
    speed in scalar arithmetic (it runs at every 1 ms physics step): the virtual frame inline
    (the formulas of :func:`~iocgym.envs.allegro_model.virtual_frame`), the tip forces
    ``f = -A^T (A A^T)^-1 [F; M]`` of the 6x6 normal equations in closed form
    (:func:`_tip_forces`; ``tests/test_tripod_grasp.py`` checks both against the plain matrix
    formulation and numpy's minimum-norm least squares). The wrench saturates at ``MAX_FORCE`` /
    ``MAX_TORQUE`` (a grasp slips beyond some load; it also bounds the explicitly integrated
    forces when random actions slam the fingers), finite-difference frame velocities are
    clipped, and nearly collinear tips keep the previous frame's axes.
    """

    MAX_FORCE = 20.0  # N: the grasp slips beyond this (and explicit integration stays bounded)
    MAX_TORQUE = 0.4  # N m
    MAX_FRAME_SPEED = 1.0  # m/s: finite-difference frame velocities are clipped to these
    MAX_FRAME_SPIN = 20.0  # rad/s

    def __init__(self, model: mujoco.MjModel, tip_sites: list[int], tip_bodies: list[int], pen_body: int,
                 pen_dof: int, stiffness: float, rot_stiffness: float) -> None:
        if not (math.isfinite(stiffness) and math.isfinite(rot_stiffness) and min(stiffness, rot_stiffness) > 0):
            raise ValueError(f"grasp stiffnesses must be positive finite numbers, got {stiffness!r}, {rot_stiffness!r}")
        self.model, self.tip_sites, self.tip_bodies = model, tip_sites, tip_bodies
        self.pen_body, self.pen_dof, self.stiffness = pen_body, pen_dof, float(stiffness)
        inertia = model.body_inertia[pen_body].copy()
        self._rot_k = float(rot_stiffness) * inertia / inertia[:2].max()
        self._rot_d = 2.0 * np.sqrt(self._rot_k * inertia)
        self._lin_d = 2.0 * np.sqrt(self.stiffness * float(model.body_mass[pen_body]))
        self._rot_k_t, self._rot_d_t = tuple(self._rot_k.tolist()), tuple(self._rot_d.tolist())
        self._inv_dt = 1.0 / float(model.opt.timestep)
        self._zero3 = np.zeros(3)
        self._tip_force = np.zeros(3)
        self._prev: tuple[tuple, tuple] | None = None  # (frame origin, frame axes as a row-major 9-tuple)

    def reset(self) -> None:
        """Forget the previous frame (call after a reset or a teleport)."""
        self._prev = None

    def apply(self, d: mujoco.MjData) -> None:
        """Write the pen wrench to ``xfrc_applied`` and the tip reaction to ``qfrc_applied``.

        Scalar arithmetic on Python floats (3x3 matrices as row-major 9-tuples): at this size it
        is several times faster than numpy's small-array calls, and this runs every physics step.
        The tip forces solve the 6x6 normal equations ``A A^T y = [F; M]`` by block elimination:
        with ``r_i`` the tips relative to the pen and ``q_i`` relative to their centroid,
        ``H y_M = M - c x F / 3`` (``H = sum |q_i|^2 I - q_i q_i^T``, ``c = sum r_i``),
        ``y_F = (F + c x y_M) / 3`` and ``f_i = -(y_F + y_M x r_i)``.
        """
        tips = d.site_xpos[self.tip_sites].tolist()
        (p0x, p0y, p0z), (p1x, p1y, p1z), (p2x, p2y, p2z) = tips
        ax, ay, az = p1x - p0x, p1y - p0y, p1z - p0z
        bx, by, bz = p2x - p0x, p2y - p0y, p2z - p0z
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        area2 = nx * nx + ny * ny + nz * nz
        ox, oy, oz = (p0x + p1x + p2x) / 3.0, (p0y + p1y + p2y) / 3.0, (p0z + p1z + p2z) / 3.0
        prev = self._prev
        if area2 < 1e-14 and prev is not None:  # (nearly) collinear tips: keep the last frame's axes
            Rv = prev[1]
        elif area2 == 0.0:
            raise ValueError("the fingertips are collinear: the pen's virtual frame is undefined")
        else:
            s = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
            xx, xy, xz = ax * s, ay * s, az * s
            s = 1.0 / math.sqrt(area2)
            zx, zy, zz = nx * s, ny * s, nz * s
            yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
            Rv = (xx, yx, zx, xy, yy, zy, xz, yz, zz)  # columns x, y, z
        if prev is None:
            vf = wf = (0.0, 0.0, 0.0)
        else:
            inv_dt = self._inv_dt
            po = prev[0]
            vf = _clip3(((ox - po[0]) * inv_dt, (oy - po[1]) * inv_dt, (oz - po[2]) * inv_dt), self.MAX_FRAME_SPEED)
            r = _rotvec9(_mul_abt(Rv, prev[1]))
            wf = _clip3((r[0] * inv_dt, r[1] * inv_dt, r[2] * inv_dt), self.MAX_FRAME_SPIN)
        self._prev = ((ox, oy, oz), Rv)
        px, py, pz = d.xpos[self.pen_body].tolist()
        Rp = tuple(d.xmat[self.pen_body].tolist())
        dof = self.pen_dof
        vx, vy, vz, wbx, wby, wbz = d.qvel[dof:dof + 6].tolist()  # free joint: angular velocity in the body frame
        k, c = self.stiffness, self._lin_d
        F = _clip3((k * (ox - px) + c * (vf[0] - vx), k * (oy - py) + c * (vf[1] - vy), k * (oz - pz) + c * (vf[2] - vz)),
                   self.MAX_FORCE)
        e = _mul_atv(Rp, _rotvec9(_mul_abt(Rv, Rp)))  # orientation error in the pen's body frame
        wb = _mul_atv(Rp, wf)
        (kx, ky, kz), (dx, dy, dz) = self._rot_k_t, self._rot_d_t
        M = _clip3(_mul_av(Rp, (kx * e[0] + dx * (wb[0] - wbx), ky * e[1] + dy * (wb[1] - wby), kz * e[2] + dz * (wb[2] - wbz))),
                   self.MAX_TORQUE)
        xfrc = d.xfrc_applied[self.pen_body]
        xfrc[0], xfrc[1], xfrc[2], xfrc[3], xfrc[4], xfrc[5] = F[0], F[1], F[2], M[0], M[1], M[2]
        r = ((p0x - px, p0y - py, p0z - pz), (p1x - px, p1y - py, p1z - pz), (p2x - px, p2y - py, p2z - pz))
        qfrc = d.qfrc_applied
        qfrc[:] = 0.0
        f = self._tip_force
        for i, fi in enumerate(_tip_forces(r, F, M)):
            f[0], f[1], f[2] = fi
            mujoco.mj_applyFT(self.model, d, f, self._zero3, np.asarray(tips[i]), self.tip_bodies[i], qfrc)


def _tip_forces(r: tuple, F: tuple, M: tuple) -> tuple:
    """The minimum-norm forces ``f_i`` at points ``r_i`` (relative to the pen) with resultant ``-F``
    and moment ``-M`` about the pen: the block elimination of ``A A^T y = [F; M]`` described in
    :meth:`TripodGrasp.apply`, ``f = -A^T y``."""
    cx, cy, cz = r[0][0] + r[1][0] + r[2][0], r[0][1] + r[1][1] + r[2][1], r[0][2] + r[1][2] + r[2][2]
    mx, my, mz = cx / 3.0, cy / 3.0, cz / 3.0
    h = [0.0] * 6  # H = sum |q|^2 I - q q^T (symmetric: xx, yy, zz, xy, xz, yz)
    for rx, ry, rz in r:
        qx, qy, qz = rx - mx, ry - my, rz - mz
        h[0] += qy * qy + qz * qz
        h[1] += qx * qx + qz * qz
        h[2] += qx * qx + qy * qy
        h[3] -= qx * qy
        h[4] -= qx * qz
        h[5] -= qy * qz
    b = (M[0] - (cy * F[2] - cz * F[1]) / 3.0, M[1] - (cz * F[0] - cx * F[2]) / 3.0, M[2] - (cx * F[1] - cy * F[0]) / 3.0)
    yMx, yMy, yMz = _solve_sym3(h, b)
    yFx = (F[0] + cy * yMz - cz * yMy) / 3.0
    yFy = (F[1] + cz * yMx - cx * yMz) / 3.0
    yFz = (F[2] + cx * yMy - cy * yMx) / 3.0
    return tuple((-(yFx + yMy * rz - yMz * ry), -(yFy + yMz * rx - yMx * rz), -(yFz + yMx * ry - yMy * rx))
                 for rx, ry, rz in r)


def _clip3(v: tuple, limit: float) -> tuple:
    """A 3-vector scaled down to Euclidean norm ``limit`` if it is longer."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n > limit:
        s = limit / n
        return (v[0] * s, v[1] * s, v[2] * s)
    return v


def _mul_abt(a: tuple, b: tuple) -> tuple:
    """``A @ B.T`` of row-major 3x3 tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b1 + a2 * b2, a0 * b3 + a1 * b4 + a2 * b5, a0 * b6 + a1 * b7 + a2 * b8,
            a3 * b0 + a4 * b1 + a5 * b2, a3 * b3 + a4 * b4 + a5 * b5, a3 * b6 + a4 * b7 + a5 * b8,
            a6 * b0 + a7 * b1 + a8 * b2, a6 * b3 + a7 * b4 + a8 * b5, a6 * b6 + a7 * b7 + a8 * b8)


def _mul_av(a: tuple, v: tuple) -> tuple:
    """``A @ v`` of a row-major 3x3 tuple."""
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
            a[6] * v[0] + a[7] * v[1] + a[8] * v[2])


def _mul_atv(a: tuple, v: tuple) -> tuple:
    """``A.T @ v`` of a row-major 3x3 tuple."""
    return (a[0] * v[0] + a[3] * v[1] + a[6] * v[2], a[1] * v[0] + a[4] * v[1] + a[7] * v[2],
            a[2] * v[0] + a[5] * v[1] + a[8] * v[2])


def _rotvec9(R: tuple) -> tuple:
    """:func:`_rotvec` of a row-major 3x3 tuple."""
    cos = (R[0] + R[4] + R[8] - 1.0) / 2.0
    angle = math.acos(min(1.0, max(-1.0, cos)))
    vx, vy, vz = R[7] - R[5], R[2] - R[6], R[3] - R[1]
    if angle < 1e-6:
        return (0.5 * vx, 0.5 * vy, 0.5 * vz)
    if math.pi - angle < 1e-4:  # near a half turn: the matrix version's symmetric-part axis
        return tuple(_rotvec(np.array(R).reshape(3, 3)).tolist())
    s = angle / (2.0 * math.sin(angle))
    return (vx * s, vy * s, vz * s)


def _solve_sym3(h: list, b: tuple) -> tuple:
    """``H^-1 b`` for a symmetric 3x3 ``H`` given as (xx, yy, zz, xy, xz, yz), by its adjugate."""
    a, e, i, b_, c, f = h  # H = [[a, b_, c], [b_, e, f], [c, f, i]]
    A, B, C = e * i - f * f, c * f - b_ * i, b_ * f - c * e
    E, F, I = a * i - c * c, b_ * c - a * f, a * e - b_ * b_
    inv_det = 1.0 / (a * A + b_ * B + c * C)
    return ((A * b[0] + B * b[1] + C * b[2]) * inv_det, (B * b[0] + E * b[1] + F * b[2]) * inv_det,
            (C * b[0] + F * b[1] + I * b[2]) * inv_det)


class AllegroPenWritingEnv(MujocoEnv):
    """The Allegro hand of 3.6.2 writing a letter with a pen held by thumb, index and middle finger.

    The palm is fixed above a sheet of paper (the plane z = 0). The pen's pose follows the
    virtual object frame of the three fingertips (origin = mean of the tips, axes from cross
    products of tip-to-tip vectors, pen tip ``PEN_TIP_OFFSET`` along the pen axis; Fig. 3.11,
    :func:`iocgym.envs.allegro_model.virtual_frame`). In simulation this is an **object-level
    impedance grasp**: the pen is a free rigid body pulled toward the virtual frame by a
    spatial spring-damper (``grasp_stiffness``, ``grasp_rot_stiffness``, critically damped),
    and the opposite wrench is applied to the three fingertips (the minimum-norm tip forces
    with that resultant force and moment). Paper contact on the pen tip therefore pushes back on
    the fingers through the grasp, as a real grasp would, while a pen free of contact sits at
    kappa(q) (:meth:`kappa`).

    ## Action space
    ``Box(-1, 1, (12,), float32)``: position-servo targets of the tripod's joints in the order
    thumb j0-j3, index j0-j3, middle j0-j3 (robots.md joints 12-15, 0-3, 4-7), each mapped
    affinely from [-1, 1] onto its joint range. The ring finger is held curled at its reference
    pose. Out-of-range actions are clipped; NaN or infinite actions raise a ValueError.

    ## Observation space
    ``Box(-inf, inf, (52,), float64)``:

    | index | observation |
    | --- | --- |
    | 0-15 | joint angles (index, middle, ring, thumb; 4 each) |
    | 16-31 | joint velocities |
    | 32-34 | pen-tip position in the letter frame (m): the paper frame shifted in x-y by ``info["offset"]``, the frame of the reference points and of :meth:`kappa` |
    | 35-37 | pen axis (unit vector from grasp toward tip) in the paper frame |
    | 38 | pen-tip normal contact force (N) |
    | 39 | task phase in [0, 1] |
    | 40-51 | the next ``N_PREVIEW = 6`` reference points of the letter minus the pen tip (x, y) |

    ## Rewards
    ``reward = -(tracking + lift_penalty * (pen off the paper) + effort * |a_t - a_{t-1}|^2)``
    with ``tracking = (|tip_xy - ref_xy(phase)| / scale)^2``, less the through-paper charge on the
    step that ends an episode that way (see "Episode end"). Each term is in ``info``.

    ## Episode end
    Truncated after ``horizon`` steps (``phase`` reaches 1); terminated (then ``step`` is a
    ``RuntimeError`` until ``reset``) if the simulation becomes
    non-finite or the pen tip has passed through the paper (its centre below the sheet's
    underside, ``info["pen_through_paper"]``: a pen swung fast, e.g. by random actions that cross
    the fingertips, can tunnel through the 4 mm sheet in one physics step; writing never does).
    That last step is charged ``(horizon - t) * (tracking + lift_penalty)``, the rest of the letter
    as if the pen stayed there off the paper (``info["reward_through_paper"]``), so that ending an
    episode this way never pays better than writing on. (The end of the letter is a time limit here and in
    ``KukaAllegroWriting-v0``, whereas ``KukaLetterWriting-v0`` terminates at its phase 1, where a
    lifted pen also ends the task; each observes its phase, so a value function can see the end
    coming either way.)

    ## Reset options
    ``reset(options={"letter": "e", "source": "uji"|"lasa", "scale": 0.025, "qpos": ...})``:
    the letter to write (:func:`iocgym.envs.letters.letter_path`; unknown letters list the
    available ones), its size in metres, and optionally an initial hand pose (16 joint angles,
    clipped to the joint ranges).
    Options apply to that episode only: a reset without them writes the constructor's letter.
    The default letter is LASA's ``GShape`` (always installed); the thesis's "e" is
    ``letter="e", source="uji"`` (needs UJI v1 in the data home).
    The default start is the reference tripod grasp (robots.md 5.3) with seeded joint noise
    ``init_noise`` (rad), its pen tip hovering above the letter's first point.

    ## Info
    After ``reset``: ``reference`` (2,) the letter's first point and ``offset`` (2,) where the letter
    frame's origin lies on the paper (the letter is written around the pen tip's start), m.
    After ``step``: ``tracking_error`` (m, x-y distance of the tip from the reference point),
    ``reward_tracking`` / ``reward_lift`` / ``reward_effort`` / ``reward_through_paper`` (the terms
    of the reward, which they sum to), ``contact`` (bool), ``normal_force`` (N), ``pen_tip`` (3,) and ``kappa`` (3,)
    (the simulated tip and the kinematic kappa(q), letter frame, m), ``reference`` (2,) the point
    the tip is scored against, ``phase``, ``pen_through_paper`` (bool, see "Episode end").
    The pen tip, pen axis, contact and reward are read from the MuJoCo data as ``mj_step`` leaves
    them, i.e. the kinematics at the start of the last physics sub-step (1 ms), as Gymnasium's own
    MuJoCo envs read bodies; the joint angles and velocities are after it. Writing at the letters'
    speed the two differ by well under a millimetre; under fast random actions by up to ~6 mm.

    ## Arguments
    | Parameter | Default | Meaning |
    | --- | --- | --- |
    | ``letter``, ``source`` | ``"GShape"``, ``"lasa"`` | the letter (:func:`iocgym.envs.letters.letter_path`) |
    | ``scale`` | 0.025 | letter size (m, > 0) |
    | ``horizon`` | 200 | steps per episode (the reference has ``horizon + 1`` points) |
    | ``frame_skip`` | 10 | physics steps of 1 ms per env step |
    | ``grasp_stiffness``, ``grasp_rot_stiffness`` | 2000 N/m, 4 N m/rad | the object-level impedance grasp |
    | ``lift_penalty``, ``effort`` | 1.0, 0.01 | reward weights |
    | ``init_noise`` | 0.01 | joint noise of the start pose (rad) |
    | ``render_mode``, ``width``, ``height`` | None, 480, 360 | rendering (camera ``paper_cam``) |

    ## Version history
    - v0: initial version (iocgym 0.1). The grasp's arithmetic was later rewritten for speed
      (:class:`~iocgym.envs.allegro_pen_writing.TripodGrasp`); trajectories agree with the earlier
      code to rounding (joint angles within 2e-9 rad over 60 random steps), so the id is unchanged.
      Stricter argument checks since (valid input behaves as before); ``render_fps`` follows ``frame_skip``.
      Reset options apply to their episode only (a letter, source or scale given to one reset had
      stayed for later plain resets). A step after termination is a ``RuntimeError`` (it had gone
      on, charging the through-paper penalty again); stepping past the horizon (truncation) is allowed.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"]}  # render_fps = 1 / dt, set per instance
    N_PREVIEW = 6

    _episode_started = False  # set by reset: a new env has no episode to step
    _terminated = False  # set by step: a terminated episode is not stepped on

    def __init__(
        self,
        letter: str = "GShape",
        source: str = "lasa",
        scale: float = 0.025,
        horizon: int = 200,
        frame_skip: int = 10,
        grasp_stiffness: float = 2000.0,
        grasp_rot_stiffness: float = 4.0,
        lift_penalty: float = 1.0,
        effort: float = 0.01,
        init_noise: float = 0.01,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
    ) -> None:
        horizon = whole_number("horizon", horizon, 2)
        integer("frame_skip", frame_skip, 1, noun="a positive integer")
        for name, value in (("grasp_stiffness", grasp_stiffness), ("grasp_rot_stiffness", grasp_rot_stiffness)):
            finite_float(name, value, minimum=0.0, strict=True)
        for name, value in (("lift_penalty", lift_penalty), ("effort", effort), ("init_noise", init_noise)):
            finite_float(name, value, minimum=0.0)
        check_render_args(render_mode, self.metadata["render_modes"], width, height)
        self.letter, self.source, self.scale = letter, source, finite_float("scale", scale, minimum=0.0, strict=True)
        self.horizon = int(horizon)
        self.grasp_stiffness, self.grasp_rot_stiffness = float(grasp_stiffness), float(grasp_rot_stiffness)
        self.lift_penalty, self.effort, self.init_noise = float(lift_penalty), float(effort), float(init_noise)
        self._reference = letter_path(letter, source, self.scale, self.horizon + 1)
        self._task0 = (self.letter, self.source, self.scale, self._reference)  # what a plain reset writes
        obs_space = spaces.Box(-np.inf, np.inf, (40 + 2 * self.N_PREVIEW,), np.float64)
        super().__init__(
            str(am.MODEL_FILE), frame_skip, obs_space, render_mode=render_mode, width=width, height=height,
            camera_name="paper_cam",
        )
        self.metadata = {**self.metadata, "render_fps": int(np.round(1.0 / self.dt))}
        self.action_space = spaces.Box(-1.0, 1.0, (len(_TRIPOD_JOINTS),), np.float32)
        m = self.model
        self._tip_sites = [m.site(f"{f}_tip").id for f in am.TRIPOD]
        self._tip_bodies = [m.body(f"{f}_tip").id for f in am.TRIPOD]
        self._pen_body = m.body("pen").id
        self._pen_tip_site = m.site("pen_tip").id
        self._pen_tip_geom = m.geom("pen_tip_geom").id
        self._paper_geom = m.geom("paper").id
        # the paper's underside: a tip centre below it has passed through the sheet
        self._paper_bottom = float(m.geom_pos[self._paper_geom][2] - m.geom_size[self._paper_geom][2])
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in am.JOINT_NAMES])
        self._vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in am.JOINT_NAMES])
        self._pen_qadr = m.jnt_qposadr[m.joint("pen_free").id]
        self._pen_vadr = m.jnt_dofadr[m.joint("pen_free").id]
        self._lo, self._hi = am.JOINT_RANGES[:, 0], am.JOINT_RANGES[:, 1]
        self.grasp = TripodGrasp(m, self._tip_sites, self._tip_bodies, self._pen_body, int(self._pen_vadr),
                                 self.grasp_stiffness, self.grasp_rot_stiffness)
        self._t = 0
        self._prev_action = np.zeros(len(_TRIPOD_JOINTS))
        self._offset = np.zeros(2)

    def __getstate__(self) -> dict:
        return state_without_renderer(self)  # a copy continues the episode, rendering with a new context

    def close(self) -> None:
        close_mujoco_renderer(getattr(self, "mujoco_renderer", None))  # a later render opens a new context

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode (pass render_mode='rgb_array')")
            return None
        return render_frame(self.mujoco_renderer, self.render_mode)

    # ------------------------------------------------------------------ kinematics for learners
    def kappa(self, q: np.ndarray) -> np.ndarray:
        """kappa(q): pen-tip position in the paper frame for (n, 16) or (16,) joint angles (numpy FK).

        Evaluations only, as the Alg. 2 decoder needs (3.5.2); includes the letter offset so
        that it is in the same frame as :attr:`reference`.
        """
        return am.pen_tip(q) - np.array([*self._offset, 0.0])

    def kappa_tripod(self, q_tripod: np.ndarray) -> np.ndarray:
        """kappa for the 12 tripod joints (action order) with the ring finger at its reference pose."""
        q_tripod = np.asarray(q_tripod, dtype=np.float64)
        full = np.broadcast_to(am.reference_qpos(), q_tripod.shape[:-1] + (16,)).copy()
        full[..., _TRIPOD_JOINTS] = q_tripod
        return self.kappa(full.reshape(-1, 16)).reshape(q_tripod.shape[:-1] + (3,))

    @property
    def reference(self) -> np.ndarray:
        """The letter's target path ``(horizon + 1, 2)`` in the paper frame (metres)."""
        return self._reference.copy()

    def action_to_joints(self, action: np.ndarray) -> np.ndarray:
        """Tripod joint targets (rad) of normalized actions (..., 12)."""
        lo, hi = self._lo[_TRIPOD_JOINTS], self._hi[_TRIPOD_JOINTS]
        return lo + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (hi - lo)

    def joints_to_action(self, q_tripod: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_joints` (joint angles (..., 12) -> actions in [-1, 1])."""
        lo, hi = self._lo[_TRIPOD_JOINTS], self._hi[_TRIPOD_JOINTS]
        return np.clip(2.0 * (np.asarray(q_tripod) - lo) / (hi - lo) - 1.0, -1.0, 1.0)

    # ------------------------------------------------------------------ simulation
    def _step_mujoco_simulation(self, ctrl: np.ndarray, n_frames: int) -> None:
        self.data.ctrl[:] = ctrl
        for _ in range(n_frames):
            self.grasp.apply(self.data)
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_rnePostConstraint(self.model, self.data)

    def contact_force(self) -> float:
        """Normal force (N) between the pen tip and the paper."""
        total = 0.0
        wrench = np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if {c.geom1, c.geom2} == {self._pen_tip_geom, self._paper_geom}:
                mujoco.mj_contactForce(self.model, self.data, i, wrench)
                total += wrench[0]
        return float(total)

    def pen_tip_position(self) -> np.ndarray:
        """The simulated pen-tip centre in the paper frame (letter offset removed)."""
        return self.data.site_xpos[self._pen_tip_site] - np.array([*self._offset, 0.0])

    # ------------------------------------------------------------------ gymnasium API
    def _phase(self) -> float:
        return min(self._t / self.horizon, 1.0)

    def _get_obs(self) -> np.ndarray:
        d = self.data
        tip = self.pen_tip_position()
        axis = d.xmat[self._pen_body].reshape(3, 3)[:, 2]
        idx = np.minimum(self._t + 1 + np.arange(self.N_PREVIEW), self.horizon)
        preview = (self._reference[idx] - tip[:2]).ravel()
        return np.concatenate([
            d.qpos[self._qadr], d.qvel[self._vadr], tip, axis, [self.contact_force(), self._phase()], preview,
        ])

    def reset_model(self) -> np.ndarray:
        raise RuntimeError("AllegroPenWritingEnv resets through reset(seed, options)")

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options)
        unknown = set(options) - {"letter", "source", "scale", "qpos"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: letter, source, scale, qpos")
        # check every option before anything is changed: a rejected reset leaves the env as it was
        letter, source, scale, reference = self._task0  # options apply to this episode only
        if {"letter", "source", "scale"} & set(options):
            letter = options.get("letter", letter)
            source = options.get("source", source)
            scale = finite_float("scale", options.get("scale", scale), minimum=0.0, strict=True)
            reference = letter_path(letter, source, scale, self.horizon + 1)
        if "qpos" in options:
            q = np.asarray(options["qpos"], dtype=np.float64)
            if q.shape != (16,) or not np.all(np.isfinite(q)):
                raise ValueError(f"options['qpos'] must be 16 finite joint angles, got shape {q.shape}")
        super(MujocoEnv, self).reset(seed=seed)
        self.letter, self.source, self.scale, self._reference = letter, source, scale, reference
        mujoco.mj_resetData(self.model, self.data)
        if "qpos" not in options:
            q = am.reference_qpos() + self.np_random.normal(0.0, self.init_noise, 16)
        q = np.clip(q, self._lo, self._hi)
        self.data.qpos[self._qadr] = q
        self.data.ctrl[:] = q
        origin, R = am.pen_pose(q)
        self.data.qpos[self._pen_qadr:self._pen_qadr + 3] = origin
        self.data.qpos[self._pen_qadr + 3:self._pen_qadr + 7] = am.mat_to_quat(R)
        # The letter is written around the start point of the pen tip.
        self._offset = am.pen_tip(q)[:2] - self._reference[0]
        self._t = 0
        self.grasp.reset()
        self._prev_action = self.joints_to_action(q[_TRIPOD_JOINTS])
        mujoco.mj_forward(self.model, self.data)
        self._episode_started, self._terminated = True, False
        return self._get_obs(), {"reference": self._reference[0].copy(), "offset": self._offset.copy()}

    def step(self, action: np.ndarray):
        if not self._episode_started:
            raise RuntimeError("call reset() before step(): this env has no episode yet")
        if self._terminated:  # stepping on would charge the through-paper penalty again
            raise RuntimeError("the episode is over (terminated: the pen went through the paper or the simulation "
                               "became non-finite); call reset()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError("action contains NaN or infinite values; actions must be finite (they are clipped to [-1, 1])")
        action = np.clip(action, -1.0, 1.0)
        ctrl = self.data.ctrl.copy()
        ctrl[_TRIPOD_JOINTS] = self.action_to_joints(action)
        self.do_simulation(ctrl, self.frame_skip)
        self._t += 1
        tip = self.pen_tip_position()
        ref = self._reference[min(self._t, self.horizon)]
        force = self.contact_force()
        tracking = float(np.sum((tip[:2] - ref) ** 2) / self.scale**2)
        lifted = force <= 0.0
        effort = float(np.sum((action - self._prev_action) ** 2))
        self._prev_action = action
        reward = -(tracking + self.lift_penalty * lifted + self.effort * effort)
        finite = bool(np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel)))
        # a pen swung fast enough (crossed fingertips flip the grasp) can pass through the 4 mm sheet
        # within one physics step and stay under it, where pressing on the paper from below would
        # read as writing: the episode ends there, charged as if the pen stayed there, off the paper,
        # for the rest of the letter (ending early must not pay better than writing on)
        through = finite and float(self.data.site_xpos[self._pen_tip_site][2]) < self._paper_bottom
        through_penalty = (self.horizon - self._t) * (tracking + self.lift_penalty) if through else 0.0
        reward -= through_penalty
        obs = self._get_obs() if finite else np.zeros(self.observation_space.shape)
        info = {
            "tracking_error": float(np.linalg.norm(tip[:2] - ref)), "reward_tracking": -tracking,
            "reward_lift": -self.lift_penalty * lifted, "reward_effort": -self.effort * effort,
            "contact": not lifted, "normal_force": force, "pen_tip": tip, "reference": ref.copy(),
            "kappa": self.kappa(self.data.qpos[self._qadr]), "phase": self._phase(),
            "pen_through_paper": through, "reward_through_paper": -through_penalty,
        }
        if self.render_mode == "human":
            self.render()
        truncated = self._t >= self.horizon
        terminated = not finite or through
        self._terminated = terminated
        return obs, float(reward), terminated, truncated and not terminated, info
