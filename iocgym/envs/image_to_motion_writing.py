"""``iocgym/ImageToMotionWriting-v0``: from a symbol image to the Baxter joint motion that writes it (thesis 5.6)."""

from __future__ import annotations


from iocgym._gl import default_mujoco_gl
default_mujoco_gl()

from functools import lru_cache
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces, utils

from iocgym.datasets import image_motion as im
from iocgym.envs._checks import check_action, check_render_args, is_finite_number, reset_options
from iocgym.envs.baxter_model import ARM_JOINTS, JOINT_RANGE, baxter_xml

__all__ = ["ImageToMotionWritingEnv", "MOTION_CENTER", "MOTION_SCALE", "SYMBOL_SETS", "target_set",
           "motion_to_action", "action_to_motion"]

MOTION_CENTER = np.concatenate([np.append(np.full(im.N_RBF, q), 0.0) for q in im.Q_CENTER])
"""(147,) the motion that holds the arm at :data:`iocgym.datasets.image_motion.Q_CENTER` (pen at the
centre of the writing area): every RBF weight of joint ``j`` is ``Q_CENTER[j]`` (the normalized
RBFs sum to one), the linear term 0."""
_JOINT_SCALE = np.array([0.75, 0.6, 0.4, 1.5, 0.5, 0.9, 1.0])
MOTION_SCALE = np.repeat(_JOINT_SCALE, im.N_RBF + 1)
"""(147,) radians per unit action, per joint (all 21 coefficients of a joint share one scale):
``motion = MOTION_CENTER + MOTION_SCALE * action``. The scales are about 1.5 times the largest
deviation of a coefficient from :data:`MOTION_CENTER` over the 2,360 pairs of
``load_image_motion(n_per_char=40)`` (generator version 3: all 925 single-stroke UJI v1 originals
and their sigma-lognormal copies; 0.48, 0.39, 0.25, 0.98, 0.31, 0.58, 0.66 rad), rounded up, so
data-set motions lie inside the action box. The coefficients are a ridge fit towards each
trajectory's mean posture (:data:`iocgym.datasets.image_motion.MOTION_RIDGE`), so they stay
within a few times the joint excursions (at most 0.25 rad from ``Q_CENTER``); the plain
least-squares fit of generator versions 1-2 needed scales of 3-15 rad because the linear feature
is nearly a combination of the normalized RBFs. Joint targets are clipped to the joint ranges, so
random actions are safe but mostly far from any letter."""

SYMBOL_SETS = ("letters", "digits", "all", "novel")

# Fallback glyphs (unit size, y up) for a clean checkout without UJI Pen Characters: single strokes
# drawn here, not human samples. Used only when the UJI v1 files are absent.
def _arc(cx, cy, rx, ry, a0, a1, n=80):
    a = np.linspace(a0, a1, n)
    return np.stack([cx + rx * np.cos(a), cy + ry * np.sin(a)], axis=1)


def _poly(*pts):
    return im._polyline(pts, 80)


_FALLBACK = {
    "c": _arc(0, 0, 1, 1, 0.25 * np.pi, 1.75 * np.pi),
    "l": _poly([0, 1], [0, -1]),
    "o": _arc(0, 0, 0.8, 1, 0.5 * np.pi, 2.5 * np.pi),
    "u": np.concatenate([_poly([-1, 1], [-1, -0.3]), _arc(0, -0.3, 1, 0.7, np.pi, 2 * np.pi), _poly([1, -0.3], [1, 1])]),
    "v": _poly([-1, 1], [0, -1], [1, 1]),
    "w": _poly([-1, 1], [-0.5, -1], [0, 0.5], [0.5, -1], [1, 1]),
    "z": _poly([-1, 1], [1, 1], [-1, -1], [1, -1]),
    "n": np.concatenate([_poly([-1, -1], [-1, 0.3]), _arc(0, 0.3, 1, 0.7, np.pi, 0), _poly([1, 0.3], [1, -1])]),
    "0": _arc(0, 0, 0.6, 1, 0.5 * np.pi, 2.5 * np.pi),
    "1": _poly([-0.4, 0.6], [0.2, 1], [0.2, -1]),
    "2": np.concatenate([_arc(0, 0.5, 0.8, 0.5, np.pi, -0.2 * np.pi), _poly([0.64, 0.2], [-0.8, -1], [0.8, -1])]),
    "3": np.concatenate([_arc(0, 0.5, 0.7, 0.5, 0.8 * np.pi, -0.5 * np.pi), _arc(0, -0.5, 0.8, 0.5, 0.5 * np.pi, -0.8 * np.pi)]),
}


@lru_cache(maxsize=8)
def _uji_targets() -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Images, labels and writers of every single-stroke UJI v1 sample (cached on disk), or None."""
    from iocgym.datasets._home import cache_home, read_cache_npz, write_cache_npz
    from iocgym.datasets.uji import load_uji, v1_digest

    try:
        digest = v1_digest()  # the key: another copy of UJI with other contents gets its own targets
    except FileNotFoundError:
        return None
    path = cache_home() / "image_motion" / f"targets_uji1_v{im.GENERATOR_VERSION}_{digest[:12]}.npz"
    cached = read_cache_npz(path, ("images", "labels", "writers"))
    if cached is not None:
        return cached
    try:
        chars = im.single_stroke_characters(load_uji(1))
    except (FileNotFoundError, ValueError):
        return None
    refs = [im.letter_reference(c.strokes[0]) for c in chars]
    images = im.paths_to_images(refs)
    labels = np.array([c.label for c in chars])
    writers = np.array([c.writer for c in chars])
    write_cache_npz(path, images=images, labels=labels, writers=writers)
    return images, labels, writers


def target_set(symbols: str = "letters", pairs: im.ImageMotionPairs | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, str]:
    """Target images ``(M, 28, 28)``, their labels, the motions that write them (or None) and the source.

    ``pairs`` (an :class:`~iocgym.datasets.image_motion.ImageMotionPairs`) supplies images *and* motions;
    otherwise letters and digits are the single-stroke UJI v1 samples rendered by the 5.6.1
    pipeline (the built-in fallback glyphs without UJI), and ``"novel"`` are the 5.6.6 symbols.
    """
    if symbols not in SYMBOL_SETS:
        raise ValueError(f"symbols must be one of {SYMBOL_SETS}, got {symbols!r}")
    if symbols == "novel":
        nov = im.novel_symbols()
        return np.stack(list(nov.values())), np.array(list(nov)), None, "novel"
    keep = {"letters": str.isalpha, "digits": str.isdigit, "all": lambda s: True}[symbols]
    if pairs is not None:
        mask = np.array([keep(str(lb)) for lb in pairs.labels], dtype=bool)
        if not mask.any():
            raise ValueError(f"the given pairs have no {symbols}")
        return pairs.images[mask], pairs.labels[mask], pairs.motions[mask], "pairs"
    uji = _uji_targets()
    if uji is not None:
        images, labels, _ = uji
        source = "uji1"
    else:
        labels = np.array(list(_FALLBACK))
        images = im.paths_to_images([_FALLBACK[k] for k in labels])
        source = "fallback"
    mask = np.array([keep(str(lb)) for lb in labels], dtype=bool)
    return images[mask], labels[mask], None, source


def action_to_motion(action: np.ndarray) -> np.ndarray:
    """``MOTION_CENTER + MOTION_SCALE * action`` (147,) -> raw RBF coefficients (rad)."""
    return MOTION_CENTER + MOTION_SCALE * np.asarray(action, dtype=np.float64)


def motion_to_action(motion: np.ndarray) -> np.ndarray:
    """The normalized action ``(motion - MOTION_CENTER) / MOTION_SCALE`` of raw coefficients."""
    return (np.asarray(motion, dtype=np.float64) - MOTION_CENTER) / MOTION_SCALE


def _look_at(pos: np.ndarray, target: np.ndarray) -> str:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` (image up ~ world +z)."""
    z = pos - target
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return " ".join(f"{v:.5f}" for v in (*x, *y))


DESK_HALF_UV = (0.40, 0.30)
"""Half extent (m) of the desk along the surface's ``u`` (base y) and ``v`` (base -x) axes."""
DESK_THICKNESS = 0.06
"""The desk slab's thickness (m): a tip deeper than this below the surface is under the desk."""


def _scene() -> tuple[str, str]:
    cx, cy, cz = im.SURFACE_CENTER
    hu, hv, ht = DESK_HALF_UV[0], DESK_HALF_UV[1], DESK_THICKNESS / 2
    assets = '    <material name="paper" rgba="0.96 0.96 0.93 1"/>\n    <material name="desk" rgba="0.55 0.42 0.3 1"/>'
    cam = np.array([cx + 0.62, cy + 0.30, cz + 0.62])
    world = (
        # the desk is the collision surface (6 cm thick, so a pen driven into it is pushed back
        # out instead of tunnelling through); the paper on it is only drawn
        f'<geom name="surface" type="box" pos="{cx} {cy} {cz - ht}" size="{hv} {hu} {ht}" material="desk" '
        f'contype="1" conaffinity="2" solref="0.004 1" solimp="0.95 0.99 0.001" friction="0.3 0.005 0.0001"/>\n'
        f'<geom name="paper" type="box" pos="{cx} {cy} {cz + 0.0001}" size="0.16 0.16 0.0001" material="paper" '
        f'class="static"/>\n'
        f'<camera name="writing" pos="{cam[0]} {cam[1]} {cam[2]}" xyaxes="{_look_at(cam, im.SURFACE_CENTER)}" fovy="45"/>'
    )
    return assets, world


class ImageToMotionWritingEnv(gymnasium.Env, utils.EzPickle):
    r"""Write the symbol shown in an image with a 7-DOF Baxter arm: one decision per episode (thesis 5.6).

    ## Description
    The observation is a 28x28 image of a symbol (5.6.1 pipeline: ink = 255 on black). The agent
    answers with one 147-D motion: 20 RBF weights + a linear term per joint of the left arm
    (eq. 3.9, joint-major, :mod:`iocgym.datasets.image_motion`). The environment executes that
    joint trajectory (:data:`~iocgym.datasets.image_motion.DURATION` = 3 s) on the MuJoCo Baxter
    of :mod:`iocgym.envs.baxter_model` holding a 0.12 m pen over a writing surface
    (the plane ``z = -0.10`` m of robots.md 5.2, mirrored to the left arm), records the pen-tip
    path, renders what the pen drew - the path where the tip touches the surface - through the
    same image pipeline and rewards pixel agreement (5.6.6). The episode then ends.

    **Execution.** The arm starts at the trajectory's first posture and velocity (a first posture
    with the pen inside the desk is pushed out by the contact within a few steps); a joint-space
    computed-torque impedance servo ``tau = M(q) (qddot_d + kp e + kd edot) + c(q, qdot) + b qdot``
    (``e = q_d - q``, recursive Newton-Euler on the model, ``kd = 2 sqrt(kp)``: every joint
    error is a critically damped 60 rad/s spring; ``b`` the joint damping; gravity is the
    robot's own compensation, ``gravcomp``; torques clipped to the Baxter limits) tracks the
    trajectory, clipped to the joint ranges, at ``timestep`` (4 ms): the pen path is typically
    within ~0.1-0.3 mm of the motion's forward kinematics (median RMS 0.18 mm, at most ~1.3 mm
    on 20 data-set motions). The pen is a capsule in frictional contact with the surface, so a motion
    that drives the pen into the board is stopped by it, and a pen above the board draws nothing.

    ## Action space
    ``Box(-1, 1, (147,), float32)``: ``motion = MOTION_CENTER + MOTION_SCALE * action``
    (:data:`MOTION_CENTER` holds the arm at the centre of the writing area; :data:`MOTION_SCALE` is
    0.75, 0.6, 0.4, 1.5, 0.5, 0.9 and 1.0 rad per unit for joints 1-7, shared by a joint's 21
    coefficients; :func:`motion_to_action` / :func:`action_to_motion` convert).

    ## Observation space
    ``Box(0, 255, (28, 28), uint8)`` (``observation_dtype="float32"``: ``Box(0, 1, (28, 28), float32)``),
    the target image; with occlusion one quadrant is blacked out (5.6.5).

    ## Rewards
    ``reward = -sum_pixels (drawn - target)^2 - off_surface_weight * off_surface``, images in
    [0, 1] (the full target, not the occluded observation), ``off_surface`` = the mean absolute
    height (m) of the pen tip above the surface over the motion (the thesis reports ~1e-4 m for
    decoded motions).

    ## Episode end
    Terminated after the single step. No truncation. Unlike the multi-step envs, ``step`` again
    without a ``reset`` is allowed: a fresh attempt at the same target, from the same start posture
    (a black-box cost for trajectory search).

    ## Info
    ``drawn_image`` (28, 28) float32, ``target_image`` (28, 28) float32, ``path`` (T, 2) pen path in the
    surface frame (m), ``height`` (T,) tip height (m), ``off_surface`` (m), ``pixel_error``
    (the summed squared error), ``ink_fraction`` (share of the path on the surface), ``label``,
    ``index``, ``symbols``, ``source`` (``"uji1"``, ``"pairs"``, ``"novel"`` or ``"fallback"``),
    ``occluded_quadrant`` (-1 for none), ``motion`` (the raw coefficients executed). ``reset``'s info
    holds only what is known before the motion: ``label``, ``index``, ``symbols``, ``source``,
    ``occluded_quadrant`` and ``target_image``.

    ## Reset options
    ``symbols`` (``"letters"``, ``"digits"``, ``"all"``, ``"novel"``; default the constructor's),
    ``index`` (a fixed sample of that set), ``occlusion`` (``None``/``False``: none; ``True`` or
    ``"random"``: a random quadrant; 0-3: that quadrant, 0 = top left, 1 = top right, 2 = bottom
    left, 3 = bottom right).

    ## Rendering
    ``rgb_array`` from the ``writing`` camera: the arm, the ink of the last step and, as insets,
    the target and the drawn image. :meth:`render_pose` renders the arm at any recorded posture
    of :meth:`execute` with a given ink, to animate a motion.

    ## Arguments
    ``symbols`` (``"letters"``), ``pairs`` (an :class:`~iocgym.datasets.image_motion.ImageMotionPairs` to draw targets
    and reference motions from; default: the UJI v1 single-stroke samples, rendered), ``occlusion``
    (default per reset), ``observation_dtype`` (``"uint8"``/``"float32"``), ``off_surface_weight``
    (1000 per m), ``ink_threshold`` (tip height (m) below which the pen draws, 1.5 mm),
    ``kp`` (servo bandwidth squared, 3600 1/s^2), ``timestep`` (0.004 s), ``render_mode``,
    ``width`` and ``height`` (480 x 360).

    ## Version History
    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        symbols: str = "letters",
        pairs: im.ImageMotionPairs | None = None,
        occlusion: Any = None,
        observation_dtype: str = "uint8",
        off_surface_weight: float = im.OFF_SURFACE_WEIGHT,
        ink_threshold: float = im.INK_THRESHOLD,
        kp: float = 3600.0,
        timestep: float = 0.004,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
    ) -> None:
        utils.EzPickle.__init__(self, symbols, pairs, occlusion, observation_dtype, off_surface_weight, ink_threshold,
                                kp, timestep, render_mode, width, height)
        if observation_dtype not in ("uint8", "float32"):
            raise ValueError(f"observation_dtype must be 'uint8' or 'float32', got {observation_dtype!r}")
        for name, v in (("off_surface_weight", off_surface_weight), ("ink_threshold", ink_threshold), ("kp", kp)):
            if not is_finite_number(v) or v < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        check_render_args(render_mode, self.metadata["render_modes"], width, height)
        if pairs is not None and not isinstance(pairs, im.ImageMotionPairs):
            raise ValueError(f"pairs must be an ImageMotionPairs, got {type(pairs).__name__}")
        self._parse_occlusion(occlusion)
        self.symbols = symbols
        self.pairs = pairs
        self.occlusion = occlusion
        self.observation_dtype = observation_dtype
        self.off_surface_weight = float(off_surface_weight)
        self.ink_threshold = float(ink_threshold)
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self._targets: dict[str, tuple] = {}
        self._load_targets(symbols)

        assets, world = _scene()
        self.xml = baxter_xml(left_tool="pen", right_camera=False, timestep=timestep, assets=assets, worldbody=world,
                              model_name="baxter_image_to_motion")
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        jnt = np.array([self.model.joint(f"left_{j}").id for j in ARM_JOINTS])
        self._qadr = self.model.jnt_qposadr[jnt]
        self._dadr = self.model.jnt_dofadr[jnt]
        self._act = np.array([self.model.actuator(f"left_{j}_motor").id for j in ARM_JOINTS])
        self._tip = self.model.site("left_ee").id
        self._kp = float(kp)
        self._kd = 2.0 * np.sqrt(float(kp))
        n_sim = int(round(im.DURATION / self.model.opt.timestep))
        self._n_sim = n_sim
        phase = np.linspace(0.0, 1.0, n_sim + 1)
        basis = im.rbf_basis()
        self._phi = basis.features(phase)  # (n_sim + 1, 21)
        self._dphi = basis.derivative(phase) / im.DURATION
        h = 1.0 / n_sim
        self._ddphi = (basis.derivative(np.clip(phase + h, 0, 1)) - basis.derivative(np.clip(phase - h, 0, 1))) / (
            2 * h) / im.DURATION**2
        self._record = np.round(np.linspace(0, n_sim, im.N_STEPS)).astype(int)

        shape = im.IMAGE_SHAPE
        if observation_dtype == "uint8":
            self.observation_space = spaces.Box(0, 255, shape=shape, dtype=np.uint8)
        else:
            self.observation_space = spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(im.MOTION_DIM,), dtype=np.float32)
        self._renderer = None
        self._ink: np.ndarray | None = None
        self._index = 0
        self._quadrant = -1
        self._set = symbols
        self._last_info: dict[str, Any] | None = None

    # ------------------------------------------------------------------------------------------
    @staticmethod
    def _parse_occlusion(occlusion: Any) -> None:
        if occlusion is None or occlusion is False or occlusion is True or occlusion == "random":
            return
        if isinstance(occlusion, (int, np.integer)) and 0 <= int(occlusion) <= 3:
            return
        raise ValueError(f"occlusion must be None, False, True, 'random' or a quadrant 0-3, got {occlusion!r}")

    def _load_targets(self, symbols: str) -> tuple:
        if not isinstance(symbols, str) or symbols not in SYMBOL_SETS:
            raise ValueError(f"symbols must be one of {SYMBOL_SETS}, got {symbols!r}")
        if symbols not in self._targets:
            self._targets[symbols] = target_set(symbols, self.pairs)
        return self._targets[symbols]

    @property
    def targets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, str]:
        """``(images, labels, motions or None, source)`` of the current symbol set."""
        return self._load_targets(self._set)

    def _observation(self) -> np.ndarray:
        img = self.targets[0][self._index].astype(np.float32).copy()
        if self._quadrant >= 0:
            r, c = divmod(self._quadrant, 2)
            h, w = img.shape[0] // 2, img.shape[1] // 2
            img[r * h:(r + 1) * h, c * w:(c + 1) * w] = 0.0
        if self.observation_dtype == "uint8":
            return np.round(img * 255.0).astype(np.uint8)
        return img

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options)
        known = {"symbols", "index", "occlusion"}
        unknown = set(options) - known
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: {sorted(known)}")
        # check every option before anything is changed: a rejected reset leaves the env as it was
        symbols = options.get("symbols", self.symbols)
        images, labels, _, _ = self._load_targets(symbols)
        idx = options.get("index")
        if idx is not None and (not isinstance(idx, (int, np.integer)) or not 0 <= int(idx) < len(images)):
            raise ValueError(f"index must be an integer in [0, {len(images)}), got {idx!r}")
        occ = options.get("occlusion", self.occlusion)
        self._parse_occlusion(occ)
        super().reset(seed=seed)
        self._set = symbols
        self._index = int(idx) if idx is not None else int(self.np_random.integers(len(images)))
        if occ is True or occ == "random":
            self._quadrant = int(self.np_random.integers(4))
        elif occ is None or occ is False:
            self._quadrant = -1
        else:
            self._quadrant = int(occ)
        self._ink = None
        self._last_info = None
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = im.Q_CENTER
        mujoco.mj_forward(self.model, self.data)
        return self._observation(), self._reset_info()

    def _reset_info(self) -> dict[str, Any]:
        images, labels, _, source = self.targets
        return {"label": str(labels[self._index]), "index": self._index, "symbols": self._set, "source": source,
                "occluded_quadrant": self._quadrant, "target_image": images[self._index].astype(np.float32)}

    def reference_motion(self, index: int | None = None) -> np.ndarray | None:
        """The motion (147,) that wrote target ``index`` (default the current one), when known (``pairs``)."""
        motions = self.targets[2]
        return None if motions is None else motions[self._index if index is None else int(index)].copy()

    # ------------------------------------------------------------------------------------------
    def execute(self, motion: np.ndarray) -> dict[str, np.ndarray]:
        """Run raw coefficients ``(147,)`` on the simulated arm; returns ``path``, ``height``, ``joints``."""
        motion = np.asarray(motion, dtype=np.float64).reshape(-1)
        if motion.shape != (im.MOTION_DIM,) or not np.all(np.isfinite(motion)):
            raise ValueError(f"motion must be {im.MOTION_DIM} finite coefficients, got shape {motion.shape}")
        W = motion.reshape(im.N_JOINTS, im.N_RBF + 1).T  # (21, 7)
        q_des = np.clip(self._phi @ W, JOINT_RANGE[:, 0], JOINT_RANGE[:, 1])
        qd_des = self._dphi @ W
        qdd_des = self._ddphi @ W
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qadr] = q_des[0]
        d.qvel[self._dadr] = qd_des[0]
        mujoco.mj_forward(m, d)
        qa, da, act = self._qadr, self._dadr, self._act
        kp, kd = self._kp, self._kd
        damping = m.dof_damping[da]
        rne = np.zeros(m.nv)
        rec = set(self._record.tolist())
        tips = np.empty((im.N_STEPS, 3))
        joints = np.empty((im.N_STEPS, 7))
        k = 0
        for i in range(self._n_sim + 1):
            if i in rec:
                mujoco.mj_kinematics(m, d)
                tips[k] = d.site_xpos[self._tip]
                joints[k] = d.qpos[qa]
                k += 1
            if i == self._n_sim:
                break
            # computed-torque impedance: M(q) (qddot_d + kp e + kd edot) + c(q, qdot) by recursive
            # Newton-Euler (gravity is the robot's own compensation) + the joint damping
            d.qacc[da] = qdd_des[i] + kp * (q_des[i] - d.qpos[qa]) + kd * (qd_des[i] - d.qvel[da])
            mujoco.mj_rne(m, d, 1, rne)
            tau = rne[da] - d.qfrc_gravcomp[da] + damping * d.qvel[da]
            d.ctrl[act] = tau  # the motors clamp to their ctrlrange (the Baxter torque limits)
            mujoco.mj_step(m, d)
        uv, h = im.base_to_surface(tips)
        return {"path": uv, "height": h, "joints": joints, "tips": tips}

    def drawn_strokes(self, uv: np.ndarray, h: np.ndarray) -> list[np.ndarray]:
        """The runs of a pen path ``uv`` (surface frame) whose tip height ``h`` is below ``ink_threshold``
        where there is desk to write on: within its footprint and not below its slab (a pen beyond the
        desk's edge or under it draws nothing)."""
        uv, h = np.asarray(uv), np.asarray(h)
        on_desk = (np.abs(uv[:, 0]) <= DESK_HALF_UV[0]) & (np.abs(uv[:, 1]) <= DESK_HALF_UV[1]) & (h >= -DESK_THICKNESS)
        return im.pen_down_strokes(uv, np.where(on_desk, h, np.inf), self.ink_threshold)

    def written_image(self, motion: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], dict[str, np.ndarray]]:
        """Run raw coefficients ``(147,)`` (:meth:`execute`) and draw the ink: ``(image (28, 28), strokes, execute's
        output)``. ``step`` scores this image; it is also how to score a motion outside the action box."""
        out = self.execute(motion)
        strokes = self.drawn_strokes(out["path"], out["height"])
        return im.paths_to_images([strokes])[0], strokes, out

    def step(self, action: np.ndarray):
        action = check_action(action, self.action_space.shape)
        action = np.clip(action, -1.0, 1.0)
        motion = action_to_motion(action)
        drawn, strokes, out = self.written_image(motion)
        target = self.targets[0][self._index].astype(np.float32)
        pixel_error = float(np.sum((drawn.astype(np.float64) - target) ** 2))
        off_surface = float(np.mean(np.abs(out["height"])))
        reward = -pixel_error - self.off_surface_weight * off_surface
        self._ink = strokes
        info = self._reset_info()
        info.update(drawn_image=drawn, path=out["path"], height=out["height"], off_surface=off_surface,
                    pixel_error=pixel_error, ink_fraction=float(np.mean(out["height"] < self.ink_threshold)),
                    motion=motion)
        self._last_info = info
        return self._observation(), float(reward), True, False, info

    # ------------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            gymnasium.logger.warn("render() called without a render_mode (pass render_mode='rgb_array')")
            return None
        return self._render_scene(self._ink or [], insets=True)

    def render_pose(self, joints: np.ndarray, ink: list[np.ndarray] | tuple = (), preview: bool = False) -> np.ndarray:
        """An ``rgb_array`` frame of the arm at ``joints`` (7 left-arm angles, rad) with ``ink`` drawn
        on the surface (strokes ``(n, 2)`` in the surface frame, m), without the image insets.
        ``preview=True`` renders without shadows and reflections and draws the ink as thin lines:
        about 10x faster with software GL (llvmpipe) once a letter's ink is on the surface.

        For animating an executed motion: :meth:`execute` returns the ``joints`` and ``path`` of
        every recorded step. Sets the arm's joint positions in :attr:`data` (the next
        :meth:`step` resets them); needs ``render_mode="rgb_array"``.
        """
        if self.render_mode != "rgb_array":
            raise ValueError(f"render_pose needs render_mode='rgb_array', got {self.render_mode!r}")
        q = np.asarray(joints, dtype=np.float64).reshape(-1)
        if q.shape != (len(ARM_JOINTS),) or not np.all(np.isfinite(q)):
            raise ValueError(f"joints must be {len(ARM_JOINTS)} finite angles, got shape {q.shape}")
        self.data.qpos[self._qadr] = q
        self.data.qvel[self._dadr] = 0.0
        mujoco.mj_forward(self.model, self.data)
        return self._render_scene([np.asarray(s, dtype=np.float64).reshape(-1, 2) for s in ink], insets=False,
                                  preview=preview)

    def _render_scene(self, ink: list[np.ndarray], insets: bool, preview: bool = False) -> np.ndarray:
        if self._renderer is None:
            vis = self.model.vis.global_  # the offscreen framebuffer must hold the frame
            vis.offwidth, vis.offheight = max(vis.offwidth, self.width), max(vis.offheight, self.height)
            self._renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
        r = self._renderer
        r.update_scene(self.data, camera="writing")
        scn = r.scene
        scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(not preview)
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(not preview)
        kind, width = (mujoco.mjtGeom.mjGEOM_LINE, 3.0) if preview else (mujoco.mjtGeom.mjGEOM_CAPSULE, 0.002)
        for stroke in ink:
            pts = im.surface_to_base(stroke, 0.001)
            for a, b in zip(pts[:-1], pts[1:]):
                if scn.ngeom >= scn.maxgeom:
                    break
                g = scn.geoms[scn.ngeom]
                mujoco.mjv_initGeom(g, kind, np.zeros(3), np.zeros(3), np.zeros(9),
                                    np.array([0.05, 0.05, 0.6, 1.0], dtype=np.float32))
                mujoco.mjv_connector(g, kind, width, a, b)
                scn.ngeom += 1
        frame = r.render().copy()
        if not insets:
            return frame
        # insets: the target (top left) and, after a step, the drawn image (next to it)
        scale = max(2, min(self.width, self.height) // 112)
        panels = [self.targets[0][self._index]]
        if self._last_info is not None:
            panels.append(self._last_info["drawn_image"])
        for j, img in enumerate(panels):
            big = np.kron(np.asarray(img, dtype=np.float64), np.ones((scale, scale)))
            px = (255 * big).astype(np.uint8)
            y0, x0 = 4, 4 + j * (px.shape[1] + 4)
            if y0 + px.shape[0] <= frame.shape[0] and x0 + px.shape[1] <= frame.shape[1]:
                frame[y0:y0 + px.shape[0], x0:x0 + px.shape[1]] = px[..., None]
        return frame

    # EzPickle rebuilds a copy from the constructor arguments; the target chosen at reset is
    # carried over too, because step() without reset() writes that target again: a copy sent to
    # a worker scores the same letter (it had scored the set's first one)
    _TARGET_STATE = ("_index", "_quadrant", "_ink", "_set", "_last_info", "_np_random", "_np_random_seed")

    def __getstate__(self) -> dict:
        state = utils.EzPickle.__getstate__(self)
        state["_target_state"] = {k: self.__dict__[k] for k in self._TARGET_STATE if k in self.__dict__}
        d = self.data  # the arm's pose, so that a copy renders what the original shows
        state["_sim_state"] = (d.qpos.copy(), d.qvel.copy(), d.ctrl.copy(), d.act.copy(), float(d.time))
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        target = state.pop("_target_state", {})
        sim = state.pop("_sim_state", None)
        utils.EzPickle.__setstate__(self, state)
        self.__dict__.update(target)
        if sim is not None:
            d = self.data
            d.qpos[:], d.qvel[:], d.ctrl[:], d.act[:], d.time = sim
            mujoco.mj_forward(self.model, d)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
