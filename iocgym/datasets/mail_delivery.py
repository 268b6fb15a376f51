"""Mail delivery (thesis 4.7.3.2): task layouts and a kinesthetic-like demonstrator (pure numpy).

The scene of Fig. 4.19-4.20 in the Baxter ``base`` frame (x forward, y left, z up; metres):
a table whose top is at ``z = TABLE_Z``, a mail location, a cyan and an orange via area and
three mailboxes, each carrying an AR tag. The three task modes (Fig. 4.19) are

    mode 0: mail -> cyan area -> box 0;  mode 1: mail -> orange area -> box 1;
    mode 2: mail -> orange area -> box 2.

Layouts (:func:`sample_layout`). Each object gets a position on the table drawn uniformly in its
rectangle of :data:`REGIONS` and a yaw uniform in ``+-YAW_RANGE``; draws are rejected until every
pair of objects of a group is at least ``MIN_SEPARATION`` apart in the plane (the groups are
{mail, cyan, orange} and {box 0, box 1, box 2}). The regions were chosen inside the reach of
Baxter's left arm with the suction cup pointing down (``tests/test_baxter_env.py`` checks this by
inverse kinematics over many seeds).

Demonstrator (:func:`demonstrate`). A human-like kinesthetic demonstration of one mode: the hand
moves from the start through key points

    start -> above mail -> mail (grasp, dwell) -> lift -> above via -> via ("stamp" dip) ->
    above via -> above box -> release point (release, dwell)

Each of the two motions (reach the mail; carry it) follows a C2 cubic spline through its key
points (chord-length knots) traversed with a minimum-jerk time law
``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (Flash & Hogan), so speed is bell shaped and zero at
the grasp and at the release. Variability (documented, overridable): segment durations are drawn
uniformly in ``reach_time`` / ``carry_time``, dwell times in ``dwell_time``, and every key point is
jittered (``jitter`` m in the plane, ``height_jitter`` m in height); the via dip stays inside the
via area. The dip into the via area is what "passing the area" means (stamping, 4.7.3.2): the
environment counts an area as visited when the carried mail is within ``VIA_RADIUS`` of its centre
in the plane and below ``VIA_HEIGHT`` above the table.

:func:`mail_delivery_demonstrations` returns the 12 demonstrations of 4.7.3.2 (4 per mode, a new
layout each) as :class:`~iocgym.datasets.Trajectories` (hand positions resampled to a common
phase grid, task frames of the 6 AR tags, the mode as a label).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy.interpolate import CubicSpline

from iocgym.core.checks import integer
from iocgym.core.frames import yaw_frames
from iocgym.datasets.trajectories import Trajectories

__all__ = [
    "OBJECTS", "MODE_VIA", "MODE_BOX", "TABLE_Z", "REGIONS", "HOME_EE", "Layout", "sample_layout",
    "layout_from_options", "Demonstration", "demonstrate", "minimum_jerk", "mail_delivery_demonstrations",
    "MAIL_THICKNESS", "BOX_SIZE", "VIA_RADIUS", "VIA_HEIGHT", "visited_areas",
]

OBJECTS = ("mail", "cyan", "orange", "box0", "box1", "box2")
"""The AR-tagged objects, in the order of every frame array (M = 6)."""
MODE_VIA = (1, 2, 2)
"""Index in :data:`OBJECTS` of the via area of modes 0, 1, 2 (cyan, orange, orange)."""
MODE_BOX = (3, 4, 5)
"""Index in :data:`OBJECTS` of the target box of modes 0, 1, 2."""

TABLE_Z = -0.18
"""Table top height in the base frame (0.75 m above the floor)."""
MAIL_THICKNESS = 0.01
"""Mail (a flat envelope) thickness; the suction cup grasps it at ``TABLE_Z + MAIL_THICKNESS``."""
BOX_SIZE = (0.12, 0.12, 0.08)
"""Mailbox outer size (x, y, height); the opening is the top, 0.10 x 0.10 inside the walls."""
BOX_OPENING = 0.05
"""Half side of a box opening: mail released with its centre within this of the box centre
(in the box frame) falls into the box."""
VIA_RADIUS = 0.06
"""Radius of a via area (a coloured disc on the table)."""
VIA_HEIGHT = 0.09
"""An area is visited when the carried mail is below this height above the table over it. The
demonstrations carry the mail at ``LIFT`` (>= 0.11 m) everywhere else, so crossing the other area
never counts; 0.09 m leaves the dip room for a smoothed reproduction (a TP-GMM flattens the short
dip to 0.04-0.085 m on training layouts)."""

REGIONS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "mail": ((0.50, 0.62), (0.50, 0.64)),
    "cyan": ((0.50, 0.70), (0.28, 0.44)),
    "orange": ((0.50, 0.70), (0.12, 0.28)),
    "box0": ((0.47, 0.67), (-0.02, 0.08)),
    "box1": ((0.47, 0.67), (-0.18, -0.08)),
    "box2": ((0.46, 0.58), (-0.33, -0.24)),
}
"""Sampling rectangles ((x_min, x_max), (y_min, y_max)) of each object centre."""
YAW_RANGE = 0.5
"""Object yaw is uniform in [-YAW_RANGE, YAW_RANGE] rad."""
MIN_SEPARATION = 0.14
"""Minimum planar distance within {mail, cyan, orange} and within {box 0, box 1, box 2}."""
_GROUPS = ((0, 1, 2), (3, 4, 5))

HOME_EE = np.array([0.60, 0.30, 0.05])
"""Start position of the hand's end-effector site (suction cup tip) above the table."""

LIFT = 0.12
"""Height above the table of the lift/approach points around the mail and the via areas."""
VIA_DIP = 0.02
"""Height of the mail above the table at the bottom of the via dip."""
BOX_APPROACH = 0.10
"""Height above a box's top of the approach point; release is at ``RELEASE_HEIGHT`` above it."""
RELEASE_HEIGHT = 0.04


@dataclass(frozen=True)
class Layout:
    """One task configuration: object centres ``positions (6, 3)`` and ``yaw (6,)``.

    ``positions[:, 2]`` is the height of the AR tag (the table top for mail and areas, the box top
    for boxes).
    """

    positions: np.ndarray
    yaw: np.ndarray

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions, dtype=float)
        yaw = np.asarray(self.yaw, dtype=float)
        if pos.shape != (6, 3) or yaw.shape != (6,) or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(yaw))):
            raise ValueError(f"a layout needs finite positions (6, 3) and yaw (6,), got {pos.shape}, {yaw.shape}")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "yaw", yaw)

    def frames(self) -> np.ndarray:
        """The six AR-tag frames ``(6, 4, 4)`` (eq. 2.23's ``[T^m, b^m]``)."""
        return yaw_frames(self.positions, self.yaw)

    def as_dict(self) -> dict[str, list[float]]:
        """``{name: [x, y, yaw]}``, the form :func:`layout_from_options` accepts."""
        return {n: [float(p[0]), float(p[1]), float(a)] for n, p, a in zip(OBJECTS, self.positions, self.yaw)}

    def with_object(self, index: int, xy: np.ndarray, yaw: float | None = None) -> "Layout":
        """A copy with object ``index`` moved to ``xy`` (and turned to ``yaw``)."""
        pos = self.positions.copy()
        pos[index, :2] = xy
        yw = self.yaw.copy()
        if yaw is not None:
            yw[index] = yaw
        return Layout(pos, yw)


def _heights() -> np.ndarray:
    return np.array([TABLE_Z] * 3 + [TABLE_Z + BOX_SIZE[2]] * 3)


def _separated(xy: np.ndarray) -> bool:
    for group in _GROUPS:
        p = xy[list(group)]
        dist = np.linalg.norm(p[:, None] - p[None], axis=-1)
        if np.any(dist[np.triu_indices(len(group), 1)] < MIN_SEPARATION):
            return False
    return True


def sample_layout(rng: np.random.Generator | int | None = None, max_tries: int = 10_000) -> Layout:
    """A random layout in the documented ranges (:data:`REGIONS`, :data:`YAW_RANGE`, rejection on
    :data:`MIN_SEPARATION`)."""
    rng = np.random.default_rng(rng)
    lo = np.array([[REGIONS[n][0][0], REGIONS[n][1][0]] for n in OBJECTS])
    hi = np.array([[REGIONS[n][0][1], REGIONS[n][1][1]] for n in OBJECTS])
    for _ in range(max_tries):
        xy = rng.uniform(lo, hi)
        if _separated(xy):
            yaw = rng.uniform(-YAW_RANGE, YAW_RANGE, size=6)
            return Layout(np.column_stack([xy, _heights()]), yaw)
    raise RuntimeError("could not draw a layout satisfying the separation constraints")


def layout_from_options(spec: Any, rng: np.random.Generator | int | None = None) -> Layout:
    """A layout from a reset option: a :class:`Layout`, an array ``(6, 2)`` (x, y) or ``(6, 3)``
    (x, y, yaw), or a dict ``{name: [x, y] or [x, y, yaw]}`` fixing some objects (the others are
    drawn as in :func:`sample_layout`, separation not enforced against fixed ones)."""
    if isinstance(spec, Layout):
        return spec
    if isinstance(spec, Mapping):
        unknown = set(spec) - set(OBJECTS)
        if unknown:
            raise ValueError(f"unknown layout object(s) {sorted(unknown)}; allowed: {list(OBJECTS)}")
        base = sample_layout(rng)
        pos, yaw = base.positions.copy(), base.yaw.copy()
        for name, value in spec.items():
            v = np.asarray(value, dtype=float)
            if v.shape not in ((2,), (3,)) or not np.all(np.isfinite(v)):
                raise ValueError(f"layout[{name!r}] must be [x, y] or [x, y, yaw], got {value!r}")
            i = OBJECTS.index(name)
            pos[i, :2] = v[:2]
            if v.shape == (3,):
                yaw[i] = v[2]
        return Layout(pos, yaw)
    arr = np.asarray(spec, dtype=float)
    if arr.shape not in ((6, 2), (6, 3)) or not np.all(np.isfinite(arr)):
        raise ValueError(f"layout must be a Layout, a dict, or a finite (6, 2) / (6, 3) array, got shape {arr.shape}")
    yaw = arr[:, 2] if arr.shape[1] == 3 else np.zeros(6)
    return Layout(np.column_stack([arr[:, :2], _heights()]), yaw)


def minimum_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-jerk time law ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` and ``ds/dtau`` on [0, 1]."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2), 30 * tau**2 * (1 - tau) ** 2


@dataclass
class Demonstration:
    """One demonstrated motion: time ``t (n,)``, end-effector positions ``pos (n, 3)``, the suction
    command ``grasp (n,)`` (bool), the ``mode``, the ``layout`` and the event times (s)."""

    t: np.ndarray
    pos: np.ndarray
    grasp: np.ndarray
    mode: int
    layout: Layout
    events: dict[str, float] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, time: float) -> tuple[np.ndarray, bool]:
        """Reference position (linear interpolation) and suction command at ``time``."""
        i = int(np.clip(np.searchsorted(self.t, time, side="right") - 1, 0, len(self.t) - 1))
        pos = np.array([np.interp(time, self.t, self.pos[:, k]) for k in range(3)])
        return pos, bool(self.grasp[i])


def _spline_motion(points: np.ndarray, duration: float, t: np.ndarray) -> np.ndarray:
    chord = np.linalg.norm(np.diff(points, axis=0), axis=1)
    knots = np.concatenate([[0.0], np.cumsum(np.maximum(chord, 1e-6))])
    knots /= knots[-1]
    spline = CubicSpline(knots, points, axis=0, bc_type="natural")
    s, _ = minimum_jerk(t / duration)
    return spline(s)


def demonstrate(
    layout: Layout,
    mode: int,
    rng: np.random.Generator | int | None = None,
    start: np.ndarray | None = None,
    dt: float = 0.02,
    reach_time: tuple[float, float] = (1.6, 2.2),
    carry_time: tuple[float, float] = (3.4, 4.2),
    dwell_time: tuple[float, float] = (0.3, 0.45),
    jitter: float = 0.01,
    height_jitter: float = 0.01,
) -> Demonstration:
    """A kinesthetic-like demonstration of ``mode`` in ``layout`` (see the module docstring).

    Args:
        layout: the task configuration.
        mode: 0, 1 or 2.
        rng: randomness of timing and path.
        start: start position of the end-effector site (default :data:`HOME_EE`).
        dt: sampling step (s).
        reach_time, carry_time, dwell_time: uniform ranges (s) of the reach and carry motions and
            of the dwells at the grasp and at the release.
        jitter, height_jitter: key point perturbations (m), uniform in +-value.
    """
    if not isinstance(mode, numbers.Integral) or mode not in (0, 1, 2):
        raise ValueError(f"mode must be the integer 0, 1 or 2, got {mode!r}")
    for name, rngs in (("reach_time", reach_time), ("carry_time", carry_time), ("dwell_time", dwell_time)):
        if len(rngs) != 2 or not 0 < rngs[0] <= rngs[1]:
            raise ValueError(f"{name} must be a range (low, high) with 0 < low <= high, got {rngs!r}")
    if not (0 <= jitter <= 0.02 and 0 <= height_jitter <= 0.02):
        raise ValueError("jitter and height_jitter must lie in [0, 0.02] m (the via dip must stay inside its area)")
    if not 0 < dt <= 0.1:
        raise ValueError(f"dt must lie in (0, 0.1] s, got {dt}")
    rng = np.random.default_rng(rng)
    start = HOME_EE if start is None else np.asarray(start, dtype=float)
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start must be a finite 3-vector, got {start!r}")
    P = layout.positions
    mail, via, box = P[0], P[MODE_VIA[mode]], P[MODE_BOX[mode]]

    def jit(p: np.ndarray, dz: float = 0.0, planar: bool = True) -> np.ndarray:
        d = np.zeros(3)
        if planar:
            d[:2] = rng.uniform(-jitter, jitter, size=2)
        d[2] = dz + rng.uniform(-height_jitter, height_jitter)
        return p + d

    grasp_pt = mail + np.array([0.0, 0.0, MAIL_THICKNESS])
    lift_pt = jit(mail, LIFT)
    reach = np.stack([start, lift_pt, grasp_pt])
    dip = via + np.array([*rng.uniform(-jitter, jitter, size=2), VIA_DIP + MAIL_THICKNESS
                          + rng.uniform(0.0, height_jitter)])
    box_top = box + np.array([0.0, 0.0, 0.0])
    carry = np.stack([
        grasp_pt, jit(mail, LIFT), jit(via, LIFT), dip, jit(via, LIFT),
        jit(box_top, BOX_APPROACH), box_top + np.array([0.0, 0.0, RELEASE_HEIGHT]),
    ])
    T_reach, T_carry = rng.uniform(*reach_time), rng.uniform(*carry_time)
    d_grasp, d_release = rng.uniform(*dwell_time), rng.uniform(*dwell_time)
    n_reach = int(round(T_reach / dt))
    n_dwell1 = int(round(d_grasp / dt))
    n_carry = int(round(T_carry / dt))
    n_dwell2 = int(round(d_release / dt))
    t_r = np.arange(n_reach) * dt
    t_c = np.arange(n_carry + 1) * dt
    seg_reach = _spline_motion(reach, n_reach * dt, t_r)
    seg_dwell1 = np.repeat(grasp_pt[None], n_dwell1, axis=0)
    seg_carry = _spline_motion(carry, n_carry * dt, t_c)
    seg_dwell2 = np.repeat(seg_carry[-1:], n_dwell2, axis=0)
    pos = np.concatenate([seg_reach, seg_dwell1, seg_carry, seg_dwell2])
    n = len(pos)
    t = np.arange(n) * dt
    grasp = np.zeros(n, dtype=bool)
    i_grasp = n_reach + n_dwell1 // 2
    i_release = n_reach + n_dwell1 + n_carry
    grasp[i_grasp:i_release] = True
    events = {"grasp": float(t[i_grasp]), "lift": float(t[n_reach + n_dwell1]), "release": float(t[i_release])}
    return Demonstration(t=t, pos=pos, grasp=grasp, mode=int(mode), layout=layout, events=events)


def mail_delivery_demonstrations(
    n_per_mode: int = 4,
    seed: int | np.random.Generator | None = 0,
    horizon: int = 200,
    modes: tuple[int, ...] = (0, 1, 2),
    **demo_kwargs: Any,
) -> Trajectories:
    """The demonstration set of 4.7.3.2: ``n_per_mode`` demonstrations per mode, a new layout each.

    Returns :class:`~iocgym.datasets.Trajectories` with ``states (N, horizon, 3)`` the end-effector
    positions (base frame) on the common phase grid ``linspace(0, 1, horizon)`` (phase =
    time / duration of each demonstration), ``frames (N, 6, 4, 4)`` the AR-tag frames
    (:data:`OBJECTS` order), ``labels["mode"]`` (latent: not for learners), ``extras["grasp"]``
    ``(N, horizon)`` the suction command, ``extras["duration"]`` (s), ``extras["layout"]``
    ``(N, 6, 3)`` (x, y, yaw) and ``extras["events"]`` ``(N, 3)`` the grasp / lift / release
    phases. ``demo_kwargs`` go to :func:`demonstrate`.
    """
    n_per_mode = integer("n_per_mode", n_per_mode, 1)
    horizon = integer("horizon", horizon, 2)
    if not modes or any(isinstance(m, (bool, np.bool_)) or m not in (0, 1, 2) for m in modes):
        raise ValueError(f"modes must be a non-empty subset of (0, 1, 2), got {modes!r}")
    modes = [int(m) for m in modes]
    rng = np.random.default_rng(seed)
    phase = np.linspace(0.0, 1.0, horizon)
    states, frames, grasp, dur, lay, events, labels = [], [], [], [], [], [], []
    for mode in modes:
        for _ in range(int(n_per_mode)):
            layout = sample_layout(rng)
            demo = demonstrate(layout, mode, rng, **demo_kwargs)
            tq = phase * demo.duration
            states.append(np.column_stack([np.interp(tq, demo.t, demo.pos[:, k]) for k in range(3)]))
            g = np.interp(tq, demo.t, demo.grasp.astype(float)) >= 0.5
            grasp.append(g)
            frames.append(layout.frames())
            dur.append(demo.duration)
            lay.append(np.column_stack([layout.positions[:, :2], layout.yaw]))
            events.append([demo.events[k] / demo.duration for k in ("grasp", "lift", "release")])
            labels.append(mode)
    return Trajectories(
        states=np.array(states), phase=phase, frames=np.array(frames),
        labels={"mode": np.array(labels)},
        extras={"grasp": np.array(grasp), "duration": np.array(dur), "layout": np.array(lay),
                "events": np.array(events)},
    )


def visited_areas(mail_positions: np.ndarray, held: np.ndarray, layout: Layout) -> np.ndarray:
    """Which via areas (cyan, orange) the carried mail passed: ``(2,)`` bool.

    An area counts as visited at a step where the mail is held, its centre is within
    :data:`VIA_RADIUS` of the area centre in the plane and its bottom is below :data:`VIA_HEIGHT`
    above the table. ``mail_positions (n, 3)`` are mail bottom positions, ``held (n,)`` bool.
    """
    p = np.asarray(mail_positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"mail_positions must have shape (n, 3), got {p.shape}")
    held = np.asarray(held, dtype=bool).reshape(-1)
    if len(held) != len(p):
        raise ValueError(f"held has {len(held)} entries, mail_positions {len(p)}")
    centres = layout.positions[1:3]
    near = np.linalg.norm(p[:, None, :2] - centres[None, :, :2], axis=-1) < VIA_RADIUS
    low = (p[:, 2] - TABLE_Z) < VIA_HEIGHT
    return np.any(near & low[:, None] & held[:, None], axis=0)
