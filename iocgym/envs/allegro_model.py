"""The Wonik Allegro hand (right, v3/v4 geometry) with a tripod-held pen above a sheet of paper.

The model is written by this module from the numbers in ``../shared/robots.md`` section 4
(palm placement, finger chains, limits, masses, 0.012 m fingertip spheres) and saved as
``envs/assets/allegro_pen.xml`` (``python -m iocgym.envs.allegro_model`` regenerates it; a
test checks the file is up to date). The same numbers drive :func:`fingertip_positions`, a
batched numpy forward kinematics, and :func:`pen_tip` = kappa(q), the map from finger joints
to the pen tip of 3.6.2 that the chapter 3 decoder needs (Fig. 3.11).

Names in the model:

- joints ``ff_j0..3`` (index), ``mf_j0..3`` (middle), ``rf_j0..3`` (ring), ``th_j0..3``
  (thumb; robots.md joints 12-15), position servos ``ff_a0`` ... ``th_a3``;
- sites ``ff_tip``, ``mf_tip``, ``rf_tip``, ``th_tip`` at the tip-sphere centres;
- free body ``pen`` (origin on the pen axis at the grasp centre, pen axis = body +z,
  tip sphere ``pen_tip_geom`` and site ``pen_tip`` at ``PEN_TIP_OFFSET`` along +z);
- geom ``paper`` (the writing surface is the world plane z = 0), camera ``paper_cam``.

Choices where robots.md leaves room (documented here, constants overridable):

- The palm is fixed in the world with the orientation that points the pen axis of the
  reference grasp (robots.md 5.3) straight down, and the position that puts the pen tip
  ``HOVER`` above the paper in that grasp.
- Only the pen tip collides (with the paper; friction 0.2, a pen on paper); finger, palm and pen-body geoms are visual. The
  thesis's kappa ignores finger collisions too.
- COMs at mid-link with the inertia of a thin rod (robots.md 4.4: the xacro inertias are tiny
  and at the link origins); servos kp = ``KP`` N m/rad (3x menagerie's 10, so that the paper's friction load while
  writing deflects the joints by < 0.005 rad; the torque limit still caps them), joint damping ``DAMPING``, torque limit
  ``TAU_MAX`` (the real hand is below ~0.7 N m; robots.md 6).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass
from pathlib import Path

import numpy as np

ASSET_DIR = Path(__file__).resolve().parent / "assets"
MODEL_FILE = ASSET_DIR / "allegro_pen.xml"

FINGERS = ("ff", "mf", "rf", "th")
TRIPOD = ("th", "ff", "mf")  # thumb, index, middle: the pen grasp of 3.6.2
TIP_RADIUS = 0.012
PEN_RADIUS = 0.0075
PEN_LENGTH = 0.14
PEN_MASS = 0.02
PEN_TIP_RADIUS = 0.0015
PEN_AXIAL_INERTIA = 1e-5  # raised from m r^2 / 2 = 5.6e-7 so the 1 ms grasp loop stays stable (see the env)
PEN_TIP_OFFSET = 0.08  # pen tip beyond the grasp centre along the pen axis (robots.md 5.3: 0.06-0.10)
HOVER = 0.004  # pen tip height above the paper in the reference grasp
KP = 30.0
DAMPING = 0.05
TAU_MAX = 0.7
TIMESTEP = 0.001

# robots.md 5.3: a tripod grasp found by FK search (all three tip spacings 0.034 m).
REFERENCE_GRASP = {
    "ff": (-0.124, 1.61, 0.335, 1.348),
    "mf": (0.038, 1.188, 0.861, 1.17),
    "th": (1.372, 0.485, 0.806, -0.161),
    "rf": (0.0, 1.4, 1.4, 1.2),  # not in the grasp: curled out of the way
}


@dataclass(frozen=True)
class FingerSpec:
    """One finger: base placement in the palm frame, then four joints and the tip offset."""

    base_pos: tuple[float, float, float]
    base_quat: tuple[float, float, float, float]  # (w, x, y, z)
    offsets: tuple[tuple[float, float, float], ...]  # joint k origin in joint k-1 frame (k = 1..3), then tip
    axes: tuple[tuple[float, float, float], ...]
    ranges: tuple[tuple[float, float], ...]
    masses: tuple[float, ...]  # links after joints 0..3, then the tip sphere


_FINGER_OFFSETS = ((0.0, 0.0, 0.0164), (0.0, 0.0, 0.054), (0.0, 0.0, 0.0384), (0.0, 0.0, 0.0267))
_FINGER_AXES = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0))
_FINGER_RANGES = ((-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618))
_FINGER_MASSES = (0.0119, 0.065, 0.0355, 0.0096, 0.0168)

FINGER_SPECS: dict[str, FingerSpec] = {
    "ff": FingerSpec((0.0, 0.0435, -0.001542), (0.999048, -0.0436194, 0.0, 0.0),
                     _FINGER_OFFSETS, _FINGER_AXES, _FINGER_RANGES, _FINGER_MASSES),
    "mf": FingerSpec((0.0, 0.0, 0.0007), (1.0, 0.0, 0.0, 0.0),
                     _FINGER_OFFSETS, _FINGER_AXES, _FINGER_RANGES, _FINGER_MASSES),
    "rf": FingerSpec((0.0, -0.0435, -0.001542), (0.999048, 0.0436194, 0.0, 0.0),
                     _FINGER_OFFSETS, _FINGER_AXES, _FINGER_RANGES, _FINGER_MASSES),
    "th": FingerSpec(
        (-0.0182, 0.019333, -0.045987), (0.477714, -0.521334, -0.521334, -0.477714),
        ((-0.027, 0.005, 0.0399), (0.0, 0.0, 0.0177), (0.0, 0.0, 0.0514), (0.0, 0.0, 0.0423)),
        ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0)),
        ((0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719)),
        (0.0176, 0.0119, 0.038, 0.0388, 0.0168),
    ),
}

JOINT_NAMES = tuple(f"{f}_j{k}" for f in FINGERS for k in range(4))
JOINT_RANGES = np.array([FINGER_SPECS[f].ranges[k] for f in FINGERS for k in range(4)])


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of (..., 4) unit quaternions (w, x, y, z)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """A unit quaternion (w, x, y, z) of one rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Batched Rodrigues rotation (n, 3, 3) about a fixed unit ``axis`` by ``angle`` (n,)."""
    k = np.asarray(axis, dtype=np.float64)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def _as_joint_batch(q: np.ndarray, width: int) -> tuple[np.ndarray, bool]:
    q = np.asarray(q, dtype=np.float64)
    single = q.ndim == 1
    q = np.atleast_2d(q)
    if q.shape[-1] != width:
        raise ValueError(f"expected joint vectors of length {width}, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("joint angles contain NaN or infinite values")
    return q, single


@functools.lru_cache(maxsize=None)
def _finger_chain(finger: str) -> tuple:
    """The constant parts of a finger's chain: base rotation and position, link offsets and, per
    joint, the cross-product matrix ``K`` of its axis and ``K @ K`` (as :func:`_axis_angle` builds them)."""
    spec = FINGER_SPECS[finger]
    axes = []
    for axis in spec.axes:
        k = np.asarray(axis, dtype=np.float64)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        axes.append((K, K @ K))
    return (quat_to_mat(np.array(spec.base_quat)), np.array(spec.base_pos),
            tuple(np.array(o) for o in spec.offsets), tuple(axes))


def finger_tip(finger: str, q: np.ndarray) -> np.ndarray:
    """Tip-sphere centre of ``finger`` in the palm frame for (n, 4) or (4,) joint angles."""
    if finger not in FINGER_SPECS:
        raise ValueError(f"unknown finger {finger!r}; allowed: {', '.join(FINGER_SPECS)}")
    q, single = _as_joint_batch(q, 4)
    n = len(q)
    R0, p0, offsets, axes = _finger_chain(finger)
    R = np.broadcast_to(R0, (n, 3, 3))
    p = np.broadcast_to(p0, (n, 3))
    eye = np.eye(3)
    for k in range(4):
        if k > 0:
            p = p + R @ offsets[k - 1]
        K, K2 = axes[k]
        s, c = np.sin(q[:, k])[:, None, None], np.cos(q[:, k])[:, None, None]
        R = R @ (eye + s * K + (1 - c) * K2)  # Rodrigues, as _axis_angle
    p = p + R @ offsets[3]
    return p[0] if single else p


def fingertip_positions(q: np.ndarray, fingers: tuple[str, ...] = FINGERS) -> dict[str, np.ndarray]:
    """Tip-sphere centres of ``fingers`` (default all four; palm frame) for (n, 16) or (16,) joint angles."""
    q, single = _as_joint_batch(q, 16)
    out = {f: finger_tip(f, q[:, 4 * FINGERS.index(f):4 * FINGERS.index(f) + 4]) for f in fingers}
    return {f: v[0] for f, v in out.items()} if single else out


def virtual_frame(p_thumb: np.ndarray, p_index: np.ndarray, p_middle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The virtual object frame of three fingertips (3.6.2, Fig. 3.11; robots.md 5.3).

    origin ``o = (p_t + p_i + p_m) / 3``; ``x = (p_i - p_t) / |p_i - p_t|``;
    ``z = (p_i - p_t) x (p_m - p_t)`` normalized (the fingertip-plane normal);
    ``y = z x x``. Inputs are (n, 3) or (3,); returns ``(origin, R)`` with ``R[..., :, j]`` the
    j-th axis, a right-handed orthonormal frame.

    Raises:
        ValueError: for a degenerate (coincident or collinear) fingertip triple.
    """
    pt, pi, pm = (np.atleast_2d(np.asarray(p, dtype=np.float64)) for p in (p_thumb, p_index, p_middle))
    single = np.ndim(p_thumb) == 1
    a, b = pi - pt, pm - pt
    normal = np.cross(a, b)
    la, ln = np.linalg.norm(a, axis=-1), np.linalg.norm(normal, axis=-1)
    scale = np.maximum(la * np.linalg.norm(b, axis=-1), 1e-300)
    bad = (la < 1e-9) | (ln / scale < 1e-6)
    if np.any(bad):
        raise ValueError(
            f"degenerate fingertip triple at index {int(np.flatnonzero(bad)[0])}: the three tips are "
            "coincident or collinear, so the virtual frame is undefined"
        )
    x = a / la[:, None]
    z = normal / ln[:, None]
    y = np.cross(z, x)
    origin = (pt + pi + pm) / 3.0
    R = np.stack([x, y, z], axis=-1)
    return (origin[0], R[0]) if single else (origin, R)


def _pen_down_rotation() -> np.ndarray:
    """Palm orientation in the world that points the reference grasp's pen axis along -z."""
    tips = fingertip_positions(reference_qpos())
    _, R = virtual_frame(tips["th"], tips["ff"], tips["mf"])
    z_palm = R[:, 2]
    target = np.array([0.0, 0.0, -1.0])
    v = np.cross(z_palm, target)
    s, c = np.linalg.norm(v), float(z_palm @ target)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K * ((1 - c) / s**2)


def reference_qpos() -> np.ndarray:
    """The 16 joint angles of the reference tripod grasp (robots.md 5.3), model joint order."""
    return np.concatenate([REFERENCE_GRASP[f] for f in FINGERS]).astype(np.float64)


PALM_ROT = _pen_down_rotation()


def _palm_pos() -> np.ndarray:
    tips = fingertip_positions(reference_qpos())
    o, R = virtual_frame(tips["th"], tips["ff"], tips["mf"])
    tip_palm = o + PEN_TIP_OFFSET * R[:, 2]
    return np.array([0.0, 0.0, HOVER + PEN_TIP_RADIUS]) - PALM_ROT @ tip_palm


PALM_POS = _palm_pos()


def pen_pose(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World pose ``(origin, R)`` of the pen frame (= the tripod's virtual frame) for (n, 16) joints."""
    tips = fingertip_positions(q, TRIPOD)
    o, R = virtual_frame(tips["th"], tips["ff"], tips["mf"])
    return PALM_POS + o @ PALM_ROT.T, PALM_ROT @ R


def pen_tip(q: np.ndarray, offset: float = PEN_TIP_OFFSET) -> np.ndarray:
    """kappa(q): the pen-tip centre in the paper (world) frame for (n, 16) or (16,) joints.

    The tip sits ``offset`` along the virtual frame's z axis (the pen axis) from its origin;
    with the palm orientation of this model that axis points toward the paper. The paper
    surface is z = 0, so a tip sphere touching it has ``z = PEN_TIP_RADIUS``.
    """
    o, R = pen_pose(q)
    return o + offset * R[..., :, 2]


# --------------------------------------------------------------------------------------- MJCF


def _v(x) -> str:
    return " ".join(f"{float(a):.9g}" for a in np.ravel(x))


def _rod_inertia(mass: float, length: float) -> str:
    transverse = max(mass * length**2 / 12.0, 1e-7)
    return _v([transverse, transverse, max(mass * 0.008**2 / 2, 1e-8)])


def _finger_xml(name: str, spec: FingerSpec) -> str:
    lines = [f'<body name="{name}_base" pos="{_v(spec.base_pos)}" quat="{_v(spec.base_quat)}">']
    depth = 1
    for k in range(4):
        if k > 0:
            lines.append(f'<body name="{name}_link{k}" pos="{_v(spec.offsets[k - 1])}">')
            depth += 1
        length = float(np.linalg.norm(spec.offsets[k]))
        mid = np.array(spec.offsets[k]) / 2
        lines.append(f'<inertial pos="{_v(mid)}" mass="{spec.masses[k]}" diaginertia="{_rod_inertia(spec.masses[k], length)}"/>')
        lo, hi = spec.ranges[k]
        lines.append(f'<joint name="{name}_j{k}" axis="{_v(spec.axes[k])}" range="{lo} {hi}"/>')
        if length > 1e-6:
            lines.append(f'<geom type="capsule" fromto="0 0 0 {_v(spec.offsets[k])}" size="0.0098" class="visual"/>')
    tip = spec.offsets[3]
    lines.append(f'<body name="{name}_tip" pos="{_v(tip)}">')
    lines.append(f'<inertial pos="0 0 0" mass="{spec.masses[4]}" diaginertia="{_v([2e-6] * 3)}"/>')
    lines.append(f'<geom type="sphere" size="{TIP_RADIUS}" class="visual" rgba="0.9 0.9 0.9 1"/>')
    lines.append(f'<site name="{name}_tip" size="0.002"/>')
    lines.append("</body>")
    lines.extend(["</body>"] * depth)
    return "\n".join(lines)


def build_mjcf() -> str:
    """The MJCF text of the hand, pen and paper (deterministic; saved as ``assets/allegro_pen.xml``)."""
    fingers = "\n".join(_finger_xml(f, FINGER_SPECS[f]) for f in FINGERS)
    pen_o, pen_R = pen_pose(reference_qpos())
    actuators = "\n".join(
        f'<position name="{f}_a{k}" joint="{f}_j{k}" kp="{KP}" ctrlrange="{lo} {hi}" forcerange="-{TAU_MAX} {TAU_MAX}"/>'
        for f in FINGERS for k, (lo, hi) in enumerate(FINGER_SPECS[f].ranges)
    )
    return f"""<mujoco model="allegro_pen">
  <!-- Written by iocgym.envs.allegro_model from shared/robots.md; do not edit by hand. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual><quality shadowsize="0"/><global offwidth="640" offheight="480"/></visual>
  <default>
    <joint damping="{DAMPING}" armature="0.0005"/>
    <default class="visual"><geom contype="0" conaffinity="0" density="0" rgba="0.2 0.2 0.2 1"/></default>
  </default>
  <worldbody>
    <light pos="0 0 1" dir="0 0 -1" castshadow="false"/>
    <camera name="paper_cam" pos="0.22 -0.30 0.24" mode="targetbody" target="pen"/>
    <geom name="paper" type="box" pos="0 0 -0.002" size="0.12 0.12 0.002" rgba="1 1 1 1"
          contype="2" conaffinity="2" friction="0.2 0.005 0.0001" solref="0.004 1"/>
    <body name="palm" pos="{_v(PALM_POS)}" quat="{_v(mat_to_quat(PALM_ROT))}">
      <inertial pos="-0.0093 0 -0.0475" mass="0.4154" diaginertia="0.0005 0.0004 0.0002"/>
      <geom type="box" pos="-0.0093 0 -0.0475" size="0.0204 0.0565 0.0475" class="visual" rgba="0.15 0.15 0.15 1"/>
{fingers}
    </body>
    <body name="pen" pos="{_v(pen_o)}" quat="{_v(mat_to_quat(pen_R))}">
      <freejoint name="pen_free"/>
      <inertial pos="0 0 0" mass="{PEN_MASS}" diaginertia="{_v([PEN_MASS * PEN_LENGTH**2 / 12] * 2 + [PEN_AXIAL_INERTIA])}"/>
      <geom type="capsule" fromto="0 0 {PEN_TIP_OFFSET - PEN_LENGTH:.6f} 0 0 {PEN_TIP_OFFSET - 0.012:.6f}" size="{PEN_RADIUS}" class="visual" rgba="0.1 0.3 0.8 1"/>
      <geom type="cylinder" fromto="0 0 {PEN_TIP_OFFSET - 0.012:.6f} 0 0 {PEN_TIP_OFFSET:.6f}" size="0.002" class="visual" rgba="0.1 0.1 0.1 1"/>
      <geom name="pen_tip_geom" type="sphere" pos="0 0 {PEN_TIP_OFFSET}" size="{PEN_TIP_RADIUS}" contype="2" conaffinity="2"
            friction="0.2 0.005 0.0001" solref="0.004 1" rgba="0 0 0 1"/>
      <site name="pen_tip" pos="0 0 {PEN_TIP_OFFSET}" size="0.001"/>
    </body>
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def write_model(path: Path = MODEL_FILE) -> Path:
    """Write :func:`build_mjcf` to ``path`` (default ``assets/allegro_pen.xml``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(build_mjcf())
    return path


if __name__ == "__main__":
    print(f"wrote {write_model()}")
