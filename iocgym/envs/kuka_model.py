"""MJCF models of the KUKA LBR iiwa 14 R820 and the KUKA LWR4+ with a pen and a writing board.

The models are written by this module from the numbers in ``../shared/robots.md`` (capsules,
spheres and boxes, no meshes) and saved as ``envs/assets/kuka_iiwa14.xml`` and
``envs/assets/kuka_lwr4.xml`` (``python -m iocgym.envs.kuka_model`` regenerates them; a test
checks the files are up to date). Both models share the same names, so one environment drives
either robot:

- joints ``joint1`` ... ``joint7`` (hinges with the tabulated ranges and viscous damping),
  motors ``motor1`` ... ``motor7`` (``ctrlrange`` = +/- the tabulated torque limit, gear 1);
- site ``flange`` (DH frame 7 of robots.md 1.2 / 2.2) and site ``pen_tip`` (the tool centre
  point, 0.12 m beyond the flange along flange +z, robots.md 5.1); geom ``pen_tip_geom`` is the
  only arm geom that collides (a sphere whose surface touches the ``pen_tip`` site), with a
  soft contact (``solref = PEN_TIP_SOLREF``, direct stiffness/damping) that models a compliant tip;
- mocap body ``board`` carrying geom ``board_geom`` (the writing surface lies in the body's
  x-y plane at z = 0, the box below it) and camera ``board_cam`` looking down the board normal;
  world camera ``writing_cam`` looks at the board from the side (shadows are off);
- every arm body has ``gravcomp="1"`` (MuJoCo applies gravity compensation as a passive force);
- mocap bodies ``impedance_frame`` / ``orientation_frame`` with sites ``impedance_ref`` /
  ``orientation_ref`` and the Cartesian impedance actuators ``imp_x`` ... ``imp_rz`` of
  :func:`impedance_actuators_xml` (used by
  :class:`iocgym.envs.controllers.MujocoCartesianImpedance`); touch sensor ``pen_touch``.

Choices where robots.md leaves room (documented, overridable by editing the constants):

- iiwa 14: Drake masses (30.6 kg in total) and principal inertias as tabulated (small moment of
  links 2, 4, 6 on local y, as in the menagerie model); joint damping 0.5 N m s/rad (Drake).
- LWR4+: the latest xacro masses; inertias of solid cylinders of radius 0.06 spanning each link
  with the COM at mid-link (robots.md 2.3 suggests this because the xacro boxes and COMs are
  inconsistent); joint damping 0.5 N m s/rad (the Gazebo placeholder 1.0 halved to match iiwa).
- arm geoms are visual only (no self-collision, no collision with the board), for speed.
- armature 0.01 kg m^2 on every joint (reflected rotor inertia is not tabulated; a small value
  keeps the light wrist links numerically well conditioned at the 2 ms time step).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

ASSET_DIR = Path(__file__).resolve().parent / "assets"
PEN_LENGTH = 0.12
PEN_RADIUS = 0.006
PEN_TIP_RADIUS = 0.004
PEN_MASS = 0.02
PEN_TIP_SOLREF = "-5000 -150"
JOINT_DAMPING = 0.5
ARMATURE = 0.01
TIMESTEP = 0.002


@dataclass(frozen=True)
class LinkSpec:
    """One moving link: the pose of its joint frame in the parent frame, joint data, mass data."""

    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] | None
    axis: tuple[float, float, float]
    range: float
    vmax: float
    tau_max: float
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]
    radius: float
    tip: tuple[float, float, float]  # the next joint origin in this link's frame (for the capsule)


@dataclass(frozen=True)
class RobotSpec:
    """A 7-DOF arm: base geometry, seven links, the flange offset in link-7 axes and DH table."""

    name: str
    base_mass: float
    base_com: tuple[float, float, float]
    base_inertia: tuple[float, float, float]
    base_height: float
    links: tuple[LinkSpec, ...]
    flange_offset: float
    dh: tuple[tuple[float, float, float, float], ...]  # (a, alpha, d, theta_offset) per joint
    home: tuple[float, ...]


_D2R = np.pi / 180.0

IIWA14 = RobotSpec(
    name="iiwa14",
    base_mass=5.0,
    base_com=(-0.1, 0.0, 0.07),
    base_inertia=(0.05, 0.06, 0.03),
    base_height=0.1575,
    links=(
        LinkSpec((0, 0, 0.1575), None, (0, 0, 1), 170 * _D2R, 1.4835, 320, 5.76, (0, -0.03, 0.12), (0.0333, 0.033, 0.0123), 0.07, (0, 0, 0.2025)),
        LinkSpec((0, 0, 0.2025), (0, 0, 1, 1), (0, 0, 1), 120 * _D2R, 1.4835, 320, 6.35, (0.0003, 0.059, 0.042), (0.0305, 0.011, 0.0304), 0.07, (0, 0.2045, 0)),
        LinkSpec((0, 0.2045, 0), (0, 0, 1, 1), (0, 0, 1), 170 * _D2R, 1.7453, 176, 3.5, (0, 0.03, 0.13), (0.025, 0.0238, 0.0076), 0.07, (0, 0, 0.2155)),
        LinkSpec((0, 0, 0.2155), (1, 1, 0, 0), (0, 0, 1), 120 * _D2R, 1.3090, 176, 3.5, (0, 0.067, 0.034), (0.017, 0.006, 0.0164), 0.07, (0, 0.1845, 0)),
        LinkSpec((0, 0.1845, 0), (0, 0, 1, 1), (0, 0, 1), 170 * _D2R, 2.2689, 110, 3.5, (0.0001, 0.021, 0.076), (0.01, 0.0087, 0.00449), 0.06, (0, 0, 0.2155)),
        LinkSpec((0, 0, 0.2155), (1, 1, 0, 0), (0, 0, 1), 120 * _D2R, 2.3562, 40, 1.8, (0, 0.0006, 0.0004), (0.0049, 0.0036, 0.0047), 0.06, (0, 0.081, 0)),
        LinkSpec((0, 0.081, 0), (0, 0, 1, 1), (0, 0, 1), 175 * _D2R, 2.3562, 40, 1.2, (0, 0, 0.02), (0.001, 0.001, 0.001), 0.06, (0, 0, 0.045)),
    ),
    flange_offset=0.045,
    dh=(
        (0, -np.pi / 2, 0.360, 0),
        (0, np.pi / 2, 0, 0),
        (0, np.pi / 2, 0.420, 0),
        (0, -np.pi / 2, 0, 0),
        (0, -np.pi / 2, 0.400, 0),
        (0, np.pi / 2, 0, 0),
        (0, 0, 0.126, 0),
    ),
    home=(0.0, 0.83, 0.0, -1.40, 0.0, 0.91, 0.0),
)


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    """Principal moments of a solid cylinder along local z (robots.md 2.3)."""
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    return (ixx, ixx, mass * radius**2 / 2.0)


def _lwr_link(offset_next: float, axis: tuple[float, float, float], pos_z: float, vmax: float, tau: float, mass: float) -> LinkSpec:
    length = max(offset_next, 0.05)
    return LinkSpec(
        (0, 0, pos_z), None, axis, (170 if axis[2] else 120) * _D2R, vmax, tau, mass,
        (0, 0, offset_next / 2.0), _cylinder_inertia(mass, 0.06, length), 0.06 if mass > 1 else 0.045, (0, 0, offset_next),
    )


_LWR_OFFSETS = (0.11, 0.2005, 0.20, 0.20, 0.20, 0.19, 0.078)
_LWR_AXES = ((0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1))
_LWR_VMAX = (1.9199, 1.9199, 2.2340, 2.2340, 3.5605, 3.2114, 3.2114)
_LWR_TAU = (176, 176, 100, 100, 100, 38, 38)
_LWR_MASS = (2.35, 2.35, 2.35, 2.35, 2.35, 1.1, 0.25)

LWR4 = RobotSpec(
    name="lwr4",
    base_mass=2.0,
    base_com=(0, 0, 0.055),
    base_inertia=_cylinder_inertia(2.0, 0.06, 0.11),
    base_height=0.11,
    links=tuple(
        _lwr_link(_LWR_OFFSETS[i + 1] if i < 6 else 0.0, _LWR_AXES[i], _LWR_OFFSETS[i], _LWR_VMAX[i], _LWR_TAU[i], _LWR_MASS[i])
        for i in range(7)
    ),
    flange_offset=0.0,
    dh=(
        (0, np.pi / 2, 0.3105, 0),
        (0, -np.pi / 2, 0, 0),
        (0, -np.pi / 2, 0.40, 0),
        (0, np.pi / 2, 0, 0),
        (0, np.pi / 2, 0.39, 0),
        (0, -np.pi / 2, 0, 0),
        (0, 0, 0.078, 0),
    ),
    home=(0.0, -0.76, 0.0, 1.51, 0.0, -0.87, 0.0),
)

ROBOTS: dict[str, RobotSpec] = {"iiwa14": IIWA14, "lwr4": LWR4}


def _f(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def build_mjcf(robot: str = "iiwa14") -> str:
    """The MJCF text of ``robot`` (``"iiwa14"`` or ``"lwr4"``) with pen and mocap writing board.

    Raises:
        ValueError: unknown robot name.
    """
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; available: {sorted(ROBOTS)}")
    spec = ROBOTS[robot]
    lines = [
        f'<mujoco model="kuka_{spec.name}_writing">',
        "  <!-- Generated by iocgym.envs.kuka_model from ../shared/robots.md; do not edit by hand. -->",
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="pyramidal" iterations="20" ls_iterations="10"/>',
        '  <visual><quality shadowsize="0"/><global offwidth="640" offheight="480"/></visual>',
        "  <default>",
        f'    <joint damping="{JOINT_DAMPING}" armature="{ARMATURE}"/>',
        '    <geom contype="0" conaffinity="0" rgba="0.85 0.45 0.1 1"/>',
        "  </default>",
        "  <worldbody>",
        '    <light directional="true" pos="0 0 3" dir="0 0 -1" castshadow="false"/>',
        '    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.8 0.8 0.8 1"/>',
        '    <camera name="writing_cam" pos="1.05 -0.75 0.75" mode="targetbody" target="board" fovy="40"/>',
        '    <body name="link0" pos="0 0 0">',
        f'      <inertial pos="{_f(spec.base_com)}" mass="{spec.base_mass}" diaginertia="{_f(spec.base_inertia)}"/>',
        f'      <geom type="cylinder" size="0.1 {spec.base_height / 2:.6g}" pos="0 0 {spec.base_height / 2:.6g}" rgba="0.3 0.3 0.3 1"/>',
    ]
    indent = "      "
    for i, link in enumerate(spec.links, start=1):
        quat = f' quat="{_f(link.quat)}"' if link.quat is not None else ""
        lines.append(f'{indent}<body name="link{i}" pos="{_f(link.pos)}"{quat} gravcomp="1">')
        indent += "  "
        lines.append(f'{indent}<inertial pos="{_f(link.com)}" mass="{link.mass}" diaginertia="{_f(link.inertia)}"/>')
        lines.append(
            f'{indent}<joint name="joint{i}" type="hinge" axis="{_f(link.axis)}" range="{-link.range:.9g} {link.range:.9g}"/>'
        )
        if np.linalg.norm(link.tip) > 1e-9:
            lines.append(
                f'{indent}<geom type="capsule" fromto="0 0 0 {_f(link.tip)}" size="{link.radius}"'
                + (' rgba="0.9 0.9 0.9 1"' if i % 2 else "")
                + "/>"
            )
        else:
            lines.append(f'{indent}<geom type="sphere" size="{link.radius}"/>')
    # flange, pen, tip
    fo = spec.flange_offset
    lines += [
        f'{indent}<site name="flange" pos="0 0 {fo:.9g}" size="0.01" rgba="0 0 1 1"/>',
        f'{indent}<body name="pen" pos="0 0 {fo:.9g}" gravcomp="1">',
        f'{indent}  <inertial pos="0 0 {PEN_LENGTH / 2}" mass="{PEN_MASS}" diaginertia="2.5e-5 2.5e-5 4e-7"/>',
        f'{indent}  <geom name="pen_body" type="capsule" fromto="0 0 0 0 0 {PEN_LENGTH - 2 * PEN_TIP_RADIUS - PEN_RADIUS:.6g}" size="{PEN_RADIUS}" rgba="0.1 0.2 0.8 1"/>',
        f'{indent}  <geom name="pen_tip_geom" type="sphere" pos="0 0 {PEN_LENGTH - PEN_TIP_RADIUS:.9g}" size="{PEN_TIP_RADIUS}"'
        f' contype="1" conaffinity="0" condim="3" friction="0.2 0.005 0.0001" solref="{PEN_TIP_SOLREF}"'
        f' solimp="0.9 0.95 0.002" rgba="0.05 0.05 0.05 1"/>',
        f'{indent}  <site name="pen_tip" pos="0 0 {PEN_LENGTH:.9g}" size="0.003" rgba="1 0 0 1"/>',
        f'{indent}  <site name="pen_touch" type="sphere" pos="0 0 {PEN_LENGTH - PEN_TIP_RADIUS:.9g}" size="{PEN_TIP_RADIUS + 0.002}" rgba="0 0 0 0"/>',
        f"{indent}</body>",
    ]
    for _ in spec.links:
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += [
        "    </body>",
        '    <body name="board" mocap="true" pos="0.625 0 0.15" quat="0.707106781 0 0 -0.707106781">',
        '      <geom name="board_geom" type="box" size="0.2 0.2 0.01" pos="0 0 -0.01" contype="0" conaffinity="1"'
        ' friction="0.2 0.005 0.0001" rgba="1 1 1 1"/>',
        '      <site name="board_frame" size="0.005" rgba="0 1 0 1"/>',
        '      <camera name="board_cam" pos="0 0 0.45" xyaxes="1 0 0 0 1 0" fovy="45"/>',
        "    </body>",
        '    <body name="impedance_frame" mocap="true" pos="0.625 0 0.15" quat="0.707106781 0 0 -0.707106781">',
        '      <site name="impedance_ref" size="0.004" rgba="1 0 1 0.5"/>',
        "    </body>",
        '    <body name="orientation_frame" mocap="true" pos="0.625 0 0.3" quat="0 1 0 0">',
        '      <site name="orientation_ref" size="0.004" rgba="0 1 1 0.5"/>',
        "    </body>",
        "  </worldbody>",
        "  <actuator>",
    ]
    for i, link in enumerate(spec.links, start=1):
        lines.append(f'    <motor name="motor{i}" joint="joint{i}" gear="1" ctrlrange="{-link.tau_max} {link.tau_max}"/>')
    lines += impedance_actuators_xml("pen_tip", "impedance_ref", "orientation_ref", prefix="imp")
    lines += ["  </actuator>", "  <sensor>", '    <touch name="pen_touch" site="pen_touch"/>', "  </sensor>", "</mujoco>", ""]
    return "\n".join(lines)


def impedance_actuators_xml(
    site: str, refsite: str, orientation_refsite: str | None = None, prefix: str = "imp", force_limit: float = 200.0,
    torque_limit: float = 30.0,
) -> list[str]:
    """MJCF lines of the Cartesian impedance actuators used by
    :class:`iocgym.envs.controllers.MujocoCartesianImpedance`.

    Three ``general`` actuators ``{prefix}_x/_y/_z`` with a site transmission from ``site`` to
    ``refsite`` (their length is the position of ``site`` in the ``refsite`` frame, MuJoCo's
    Cartesian site transmission) and, with ``orientation_refsite``, three ``{prefix}_rx/_ry/_rz``
    whose length is the rotation vector from ``orientation_refsite`` to ``site``. Gains are
    zero here; the controller writes ``gainprm``/``biasprm`` (an affine spring-damper
    ``k (ctrl - length) - d velocity``) every step, so MuJoCo evaluates the impedance law at
    every physics sub-step.
    """
    lines = []
    axes = ("x", "y", "z")
    for j, ax in enumerate(axes):
        gear = " ".join("1" if k == j else "0" for k in range(6))
        lines.append(
            f'    <general name="{prefix}_{ax}" site="{site}" refsite="{refsite}" gear="{gear}" gainprm="0" biastype="affine"'
            f' biasprm="0 0 0" ctrllimited="false" forcerange="{-force_limit} {force_limit}"/>'
        )
    if orientation_refsite is not None:
        for j, ax in enumerate(axes):
            gear = " ".join("1" if k == j + 3 else "0" for k in range(6))
            lines.append(
                f'    <general name="{prefix}_r{ax}" site="{site}" refsite="{orientation_refsite}" gear="{gear}" gainprm="0"'
                f' biastype="affine" biasprm="0 0 0" ctrllimited="false" forcerange="{-torque_limit} {torque_limit}"/>'
            )
    return lines


def asset_path(robot: str = "iiwa14") -> Path:
    """The path of the saved MJCF of ``robot`` (``kuka_iiwa14.xml`` or ``kuka_lwr4.xml``)."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; available: {sorted(ROBOTS)}")
    return ASSET_DIR / f"kuka_{robot}.xml"


def dh_forward_kinematics(robot: str, q: np.ndarray) -> np.ndarray:
    """The 4x4 flange pose of the standard DH table of robots.md (1.2 / 2.2) at joints ``q`` (7,).

    ``T_i = Rz(theta_i + off) Tz(d) Tx(a) Rx(alpha)``.
    """
    spec = ROBOTS[robot]
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (7,):
        raise ValueError(f"q must have shape (7,), got {q.shape}")
    T = np.eye(4)
    for (a, alpha, d, off), qi in zip(spec.dh, q):
        ct, st = np.cos(qi + off), np.sin(qi + off)
        ca, sa = np.cos(alpha), np.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]])
    return T


def write_assets() -> list[Path]:
    """Write the MJCF of every robot to ``envs/assets/`` and return the paths."""
    paths = []
    for name in ROBOTS:
        path = asset_path(name)
        path.write_text(build_mjcf(name))
        paths.append(path)
    return paths


if __name__ == "__main__":  # pragma: no cover
    for p in write_assets():
        print(f"wrote {p}")
