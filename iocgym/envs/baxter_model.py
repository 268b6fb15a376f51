"""A hand-written MJCF model of the Rethink Baxter (torso + 7-DOF arms), reusable by every
Baxter environment (mail delivery, 4.7.3.2; image-to-motion writing, 5.6).

All numbers come from ``shared/robots.md`` section 3 (baxter_description URDF, "new" version):

* the torso frame ``base`` is the MuJoCo world frame (x forward, y left, z up); the floor is at
  ``z = -0.93`` (the Gazebo spawn height), the pedestal and torso are fixed bodies;
* the arm mounts (torso -> arm_mount, yaw +-pi/4) and the joint chain S0, S1, E0, E1, W0, W1, W2
  with the URDF xyz / rpy of robots.md 3.2 (MJCF quaternions as quoted there), joint ranges,
  damping 0.7 and the "new" torque limits (50, 100, 50, 50, 15, 15, 15) N m as motor actuators;
* the link masses, centres of mass and full inertia tensors of robots.md 3.4;
* capsule collision/visual geoms of radius 0.06 following the URDF collision cylinders (no
  meshes);
* ``gravcomp="1"`` on every arm link: the real Baxter runs a built-in gravity compensation (the
  new URDF switches gravity off per arm link for the same reason), so commanded torques are
  the controller's alone;
* joint armature 0.01 kg m^2 (a stand-in for reflected rotor inertia, not in the sources; it
  keeps the light wrist links stable at a 2-4 ms step under stiff operational-space control).

Tools (``tool=``): ``"suction"`` - a 0.025 m gripper base plus a 0.075 m suction cup along the
``hand`` z axis (end-effector site ``{side}_ee`` at 0.10 m beyond ``hand``); ``"pen"`` - the
0.12 m pen of robots.md 5.1 (site at ``hand`` + 0.12 z); ``"none"`` - site at ``hand``.
The tools are geometry only: the ``hand`` body carries the URDF hand's inertial (0.19 kg), and the
gripper base's 0.3 kg (robots.md 3), the cup and the pen are not added to it. Gravity is compensated
either way (``gravcomp``); what is missing is their inertia at the wrist. (Until 2026-12-25 the tool
geoms carried ``mass=`` attributes, which MuJoCo ignores on a body with an explicit ``<inertial>``;
adding the masses would change every Baxter rollout behind the committed mail-delivery and
image-to-motion numbers, so it waits for a model version bump.)
An arm may be ``"active"`` (7 hinge joints with motors) or ``"fixed"`` (the same bodies without
joints, frozen at a given posture, e.g. the right arm carrying the wrist camera of Fig. 4.20).

:func:`dh_forward_kinematics` is the standard-DH forward kinematics of robots.md 3.3 (pure
numpy), used to check the MJCF chain and usable by agents that need kappa(q); it and the joint
tables live in :mod:`iocgym.core.baxter_kinematics` (re-exported here).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from iocgym.envs._checks import is_finite_number
from iocgym.core.baxter_kinematics import (  # noqa: F401  (re-exported: the kinematics live in core)
    ARM_JOINTS,
    JOINT_RANGE,
    MOUNT_POS,
    MOUNT_YAW,
    S0_OFFSET,
    TORQUE_LIMIT,
    VELOCITY_LIMIT,
    dh_forward_kinematics,
    dls_ik,
    tool_pose_jacobian,
)

# (child body, joint pos in parent, MJCF quat (w, x, y, z), mass, com, (Ixx Iyy Izz Ixy Ixz Iyz))
_CHAIN = (
    ("upper_shoulder", S0_OFFSET, (1.0, 0.0, 0.0, 0.0), 5.70044, (0.01783, 0.00086, 0.19127),
     (0.04709, 0.03767, 0.03596, 0.00013, 0.00615, 0.00078)),
    ("lower_shoulder", (0.069, 0.0, 0.27035), (0.70710678, -0.70710678, 0.0, 0.0), 3.22698,
     (0.06845, 0.00269, -0.00529), (0.01175, 0.02789, 0.02079, -0.00030, 0.00208, -0.00019)),
    ("upper_elbow", (0.102, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5), 4.31272, (-0.00276, 0.00132, 0.18086),
     (0.02662, 0.02844, 0.01248, 0.00029, 0.00392, 0.00108)),
    ("lower_elbow", (0.069, 0.0, 0.26242), (0.5, -0.5, -0.5, -0.5), 2.07206, (0.02611, 0.00159, -0.01117),
     (0.00712, 0.01318, 0.00927, 0.00036, 0.00075, -0.00020)),
    ("upper_forearm", (0.10359, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5), 2.24665, (-0.00168, 0.0046, 0.13952),
     (0.01668, 0.01675, 0.00375, 0.00018, 0.00019, -0.00065)),
    ("lower_forearm", (0.01, 0.0, 0.2707), (0.5, -0.5, -0.5, -0.5), 1.60979, (0.06041, 0.00697, 0.006),
     (0.00388, 0.00701, 0.00553, -0.00044, -0.00021, 0.00015)),
    ("wrist", (0.115975, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5), 0.35093, (0.00198, 0.00125, 0.01855),
     (0.000253, 0.000269, 0.000307, 0.0, 0.0, 0.0)),
)
HAND_OFFSET = 0.11355
HAND_INERTIAL = (0.19125, (0.01093, 0.00042, -0.01532), (0.000176, 0.000212, 0.000237, 0.0, 0.000024, 0.0))

# Collision/visual capsules per link, in the link frame: (from, to) endpoints, radius 0.06
_LINK_CAPSULES = {
    "upper_shoulder": ((0, 0, 0.0), (0, 0, 0.2722)),
    "lower_shoulder": ((0, 0, -0.06), (0.069, 0, 0.0)),
    "upper_elbow": ((0, 0, -0.107), (0, 0, 0.20)),
    "lower_elbow": ((0, 0, -0.05), (0.05, 0, 0.0)),
    "upper_forearm": ((0, 0, -0.088), (0, 0, 0.20)),
    "lower_forearm": ((0, 0, -0.05), (0.01, 0, 0.0)),
    "wrist": ((0, 0, -0.02), (0, 0, 0.0825)),
}

TOOL_LENGTH = {"suction": 0.10, "pen": 0.12, "none": 0.0}
"""Distance (m) from the ``hand`` frame to the end-effector site along hand z, per tool."""

RIGHT_TUCK = np.array([-1.254, -1.254, 2.03, 2.043, 0.381, 1.04, 0.177])
"""Default joint posture of the fixed right arm: the hand at (0.45, -0.25, 0.45) in ``base`` with its
z axis (the wrist camera's view) aimed at the table centre (0.62, 0.2, -0.18) (Fig. 4.20; found by
damped-least-squares IK on the right arm, joint margin >= 0.44 rad)."""


def _fmt(values: Sequence[float]) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def arm_xml(side: str = "left", mode: str = "active", tool: str = "suction",
            posture: Sequence[float] | None = None, camera: bool = False, rgba: str = "0.75 0.1 0.1 1") -> str:
    """The MJCF ``<body>`` tree of one Baxter arm, to be placed inside the ``base`` body.

    Args:
        side: ``"left"`` or ``"right"`` (robots.md 3.1 mounts).
        mode: ``"active"`` (hinge joints ``{side}_s0`` ... ``{side}_w2``) or ``"fixed"`` (rigid
            bodies frozen at ``posture``).
        tool: ``"suction"``, ``"pen"`` or ``"none"`` (see the module docstring).
        posture: the 7 joint angles of a fixed arm (default :data:`RIGHT_TUCK`).
        camera: put a camera ``{side}_wrist_camera`` on the hand looking along hand z.
        rgba: link colour.
    """
    if side not in MOUNT_POS:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    if mode not in ("active", "fixed"):
        raise ValueError(f"mode must be 'active' or 'fixed', got {mode!r}")
    if tool not in TOOL_LENGTH:
        raise ValueError(f"tool must be one of {sorted(TOOL_LENGTH)}, got {tool!r}")
    q = np.zeros(7) if posture is None and mode == "active" else np.asarray(
        RIGHT_TUCK if posture is None else posture, dtype=float)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"posture must be 7 finite joint angles, got {posture!r}")
    lines = [f'<body name="{side}_arm_mount" pos="{_fmt(MOUNT_POS[side])}" quat="{_fmt(_yaw_quat(MOUNT_YAW[side]))}">']
    depth = 1
    for i, (link, pos, quat, mass, com, inertia) in enumerate(_CHAIN):
        quat = np.asarray(quat, dtype=float)
        if mode == "fixed":
            quat = quat_mul(quat, _yaw_quat(q[i]))
        grav = ' gravcomp="1"' if mode == "active" else ""
        lines.append("  " * depth + f'<body name="{side}_{link}" pos="{_fmt(pos)}" quat="{_fmt(quat)}"{grav}>')
        depth += 1
        ind = "  " * depth
        if mode == "active":
            lo, hi = JOINT_RANGE[i]
            lines.append(f'{ind}<joint name="{side}_{ARM_JOINTS[i]}" type="hinge" axis="0 0 1" range="{lo} {hi}" '
                         f'damping="0.7" armature="0.01"/>')
        lines.append(f'{ind}<inertial pos="{_fmt(com)}" mass="{mass}" fullinertia="{_fmt(inertia)}"/>')
        a, b = _LINK_CAPSULES[link]
        lines.append(f'{ind}<geom name="{side}_{link}_geom" type="capsule" fromto="{_fmt(a)} {_fmt(b)}" size="0.06" '
                     f'rgba="{rgba}" class="arm"/>')
    # hand (fixed to the wrist), tool and end-effector site
    ind = "  " * depth
    mass, com, inertia = HAND_INERTIAL
    grav = ' gravcomp="1"' if mode == "active" else ""
    lines.append(f'{ind}<body name="{side}_hand" pos="0 0 {HAND_OFFSET}"{grav}>')
    ind2 = ind + "  "
    lines.append(f'{ind2}<inertial pos="{_fmt(com)}" mass="{mass}" fullinertia="{_fmt(inertia)}"/>')
    lines.append(f'{ind2}<geom name="{side}_hand_geom" type="cylinder" fromto="0 0 -0.0464 0 0 0" size="0.04" '
                 f'rgba="0.2 0.2 0.2 1" class="arm"/>')
    length = TOOL_LENGTH[tool]
    if tool == "suction":
        lines.append(f'{ind2}<geom name="{side}_gripper_base" type="cylinder" fromto="0 0 0 0 0 0.025" size="0.03" '
                     f'rgba="0.3 0.3 0.3 1" class="arm"/>')
        lines.append(f'{ind2}<geom name="{side}_suction_cup" type="capsule" fromto="0 0 0.025 0 0 {length - 0.012}" '
                     f'size="0.012" rgba="0.1 0.1 0.1 1" class="tool"/>')
    elif tool == "pen":
        lines.append(f'{ind2}<geom name="{side}_pen" type="capsule" fromto="0 0 0 0 0 {length - 0.006}" size="0.006" '
                     f'rgba="0.1 0.1 0.6 1" class="tool"/>')
    lines.append(f'{ind2}<site name="{side}_ee" pos="0 0 {length}" size="0.008" rgba="1 1 0 1"/>')
    lines.append(f'{ind2}<site name="{side}_hand_site" pos="0 0 0" size="0.005" rgba="0 1 0 0"/>')
    if camera:
        # MuJoCo cameras look along their -z: flip so the camera looks along hand +z
        lines.append(f'{ind2}<camera name="{side}_wrist_camera" pos="0.03 0 0.02" quat="0 1 0 0" fovy="70"/>')
    lines.append(ind + "</body>")
    for _ in range(depth):
        depth -= 1
        lines.append("  " * depth + "</body>")
    return "\n".join(lines)


def baxter_xml(
    left: str = "active",
    right: str = "fixed",
    left_tool: str = "suction",
    right_tool: str = "none",
    right_posture: Sequence[float] | None = None,
    right_camera: bool = True,
    timestep: float = 0.002,
    assets: str = "",
    worldbody: str = "",
    extra: str = "",
    model_name: str = "baxter",
) -> str:
    """A complete MJCF document: floor, pedestal, torso, two arms, plus caller-supplied scene.

    Args:
        left, right: ``"active"`` or ``"fixed"`` per arm (see :func:`arm_xml`).
        left_tool, right_tool: tools per arm.
        right_posture: posture of a fixed right arm (default :data:`RIGHT_TUCK`).
        right_camera: add ``right_wrist_camera`` (the camera that reads the AR tags, Fig. 4.20).
        timestep: the MuJoCo step (s).
        assets, worldbody, extra: MJCF fragments inserted into ``<asset>``, ``<worldbody>`` and
            after it (``<equality>``, ``<sensor>`` ...). Actuators of the active arms are added here.
        model_name: the ``<mujoco model=...>`` name.
    """
    if not (is_finite_number(timestep) and 0 < timestep <= 0.01):
        raise ValueError(f"timestep must lie in (0, 0.01] s, got {timestep!r}")
    arms = []
    actuators = []
    for side, mode, tool in (("left", left, left_tool), ("right", right, right_tool)):
        posture = right_posture if side == "right" else None
        arms.append(arm_xml(side, mode, tool, posture=posture if mode == "fixed" else None,
                            camera=(side == "right" and right_camera),
                            rgba="0.75 0.1 0.1 1" if side == "left" else "0.55 0.12 0.12 1"))
        if mode == "active":
            for j, lim in zip(ARM_JOINTS, TORQUE_LIMIT):
                actuators.append(f'<motor name="{side}_{j}_motor" joint="{side}_{j}" ctrlrange="{-lim} {lim}" gear="1"/>')
    return f"""<mujoco model="{model_name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="1024"/></visual>
  <default>
    <default class="arm"><geom contype="0" conaffinity="0" density="0"/></default>
    <default class="tool"><geom contype="2" conaffinity="1" density="0" friction="0.5 0.005 0.0001"/></default>
    <default class="static"><geom contype="0" conaffinity="0" density="0"/></default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
{assets}
  </asset>
  <worldbody>
    <light name="top" pos="0.6 0 2.0" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light name="front" pos="2.0 0.2 1.2" dir="-0.8 0 -0.5" diffuse="0.4 0.4 0.4" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.93" size="3 3 0.05" material="grid" class="static"/>
    <camera name="overview" pos="2.1 0.2 0.9" xyaxes="-0.1 1 0 -0.45 -0.05 0.89" fovy="50"/>
    <body name="base" pos="0 0 0">
      <geom name="pedestal_box" type="box" pos="-0.04 0 -0.80" size="0.46 0.425 0.13" rgba="0.2 0.2 0.2 1" class="static"/>
      <geom name="pedestal_column" type="capsule" pos="0 0 -0.35" size="0.165 0.25" rgba="0.25 0.25 0.25 1" class="static"/>
      <geom name="torso" type="box" pos="-0.03 0 0.15" size="0.12 0.17 0.2" rgba="0.6 0.1 0.1 1" class="static"/>
      <geom name="head" type="sphere" pos="0.04 0 0.75" size="0.12" rgba="0.15 0.15 0.15 1" class="static"/>
{arms[0]}
{arms[1]}
    </body>
{worldbody}
  </worldbody>
  <actuator>
    {chr(10).join('    ' + a for a in actuators)}
  </actuator>
{extra}
</mujoco>
"""


def solve_ik(model, data, site: str, target_pos: np.ndarray, target_rot: np.ndarray | None = None,
             q0: np.ndarray | None = None, joint_names: Sequence[str] | None = None, iters: int = 200,
             tol: float = 1e-5, damping: float = 1e-3, rot_weight: float = 0.3) -> tuple[np.ndarray, float]:
    """Damped-least-squares inverse kinematics of a site on a MuJoCo model, joint limits enforced.

    Returns ``(q, error)`` with the 7 joint angles of ``joint_names`` (default: the left arm) and
    the final weighted pose error (m; orientation error in rad scaled by ``rot_weight``). The
    model's ``data`` is used as scratch (its qpos is left at the solution).
    """
    import mujoco

    names = joint_names or [f"left_{j}" for j in ARM_JOINTS]
    jids = [model.joint(nm).id for nm in names]
    qadr = np.array([model.jnt_qposadr[j] for j in jids])
    dadr = np.array([model.jnt_dofadr[j] for j in jids])
    lo, hi = model.jnt_range[jids, 0], model.jnt_range[jids, 1]
    sid = model.site(site).id
    if q0 is not None:
        data.qpos[qadr] = q0
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    err_norm = np.inf
    for _ in range(iters):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        e_pos = target_pos - data.site_xpos[sid]
        if target_rot is not None:
            R = data.site_xmat[sid].reshape(3, 3)
            e_rot = 0.5 * (np.cross(R[:, 0], target_rot[:, 0]) + np.cross(R[:, 1], target_rot[:, 1])
                           + np.cross(R[:, 2], target_rot[:, 2]))
            err = np.concatenate([e_pos, rot_weight * e_rot])
        else:
            err = e_pos
        err_norm = float(np.linalg.norm(err))
        if err_norm < tol:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, sid)
        J = jacp[:, dadr] if target_rot is None else np.vstack([jacp[:, dadr], rot_weight * jacr[:, dadr]])
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(J.shape[0]), err)
        data.qpos[qadr] = np.clip(data.qpos[qadr] + dq, lo, hi)
    return data.qpos[qadr].copy(), err_norm
