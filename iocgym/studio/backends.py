"""Draw backends of the studio: drawn strokes -> motion -> executed drawing (thesis 5.6.4).

The Draw page sends the strokes a person drew (mouse or touch) and, when the eraser was used,
the erased regions. :func:`prepare_request` turns them into a :class:`DrawRequest`: the strokes
(y up), the 28x28 image of the dataset pipeline (:func:`iocgym.datasets.letters.render_image`,
5.6.1) and the occlusion mask of erased pixels. A backend maps the request to a
:class:`DrawResult`: the reference motion, the pen trace that was actually drawn, the frames of
an animation and notes saying what was executed.

Backends are registered by name (:func:`register_backend`) and chosen per request:

- ``"kuka"``: the drawn strokes become a smoothed, arc-length-resampled reference path with a
  minimum-jerk time law per stroke (:func:`reference_path`), scaled to the board, and executed
  by ``iocgym/KukaLetterWriting-v0`` through its Cartesian impedance action (reference point
  every 6 ms, stiffness ``diag(1000, 1000)`` N/m, 3 N pen force). The pen stays on the board
  (the environment's Cartesian action has no pen lift), so stroke joins are drawn too; they are
  marked as pen-up segments of the reference. The animation shows the simulated arm beside the
  ink it left on the board.
- ``"kinematic"``: the same reference path animated as a 2-D pen: **no robot simulation**. It
  is the fallback when the KUKA environment is not installed.

Chapter 5
---------
``"assoc-vae"`` (:mod:`iocgym.studio.baxter_backend`) is the thesis's pipeline (5.6.4, Fig. 5.8):
image -> AssocVAE -> 147 RBF coefficients of a 7-DOF Baxter joint trajectory (erased pixels:
the latent CEM of eq. 5.14) -> executed by ``iocgym/ImageToMotionWriting-v0``. It needs a
trained model (``iocgym serve --assoc-vae PATH``) and lists its own latent-space neighbours.
Any other backend is a class with ``name``, ``description`` and ``run(request) -> DrawResult``,
registered with::

    register_backend("my-robot", factory, description="...", available=lambda: (ok, reason))

and it then appears in the Draw page's backend menu; nothing in the studio changes.

Neighbours: unless the backend lists its own (:attr:`DrawResult.neighbours`), "looks like"
lists the nearest UJI v1 characters by Euclidean distance between 28x28 images
(:class:`ImageNeighbours`), and the page says so.
"""

from __future__ import annotations

import io
import os
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from PIL import Image, ImageDraw

from iocgym.core.checks import finite_float
from iocgym.datasets import cache_home
from iocgym.datasets._home import read_cache_npz, write_cache_npz
from iocgym.datasets.letters import normalize_character, render_image, smooth_strokes
from iocgym.datasets.trajectories import resample_curve

MAX_STROKES = 64
MAX_POINTS = 5000
MAX_COORD = 1e5
MAX_ERASED = 512
MIN_EXTENT = 1e-3
"""Drawings whose bounding box is smaller than this (canvas pixels) on both axes count as a dot:
scaling one to the 28x28 image would overflow (a 5e-324 extent gives an infinite scale)."""


def _is_number(v: Any) -> bool:
    """A JSON number: int or float, not a boolean (nor a string that looks like one)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _numeric_rows(rows: list, width: int, what: str) -> np.ndarray:
    """``rows`` (lists of ``width`` JSON numbers, each within ``MAX_COORD``) as a float array.

    Checked before any conversion: a 400-digit integer would overflow float64, and strings or
    booleans would be converted silently by numpy.
    """
    for j, row in enumerate(rows):
        if not isinstance(row, (list, tuple)) or len(row) != width or not all(_is_number(v) for v in row):
            shape = "[x, y]" if width == 2 else "[x, y, radius]"
            raise ValueError(f"{what} must hold {shape} lists of JSON numbers; entry {j} is {_short(row)}")
        # comparisons, not float(): exact for huge integers, False for NaN and infinities
        if not all(-MAX_COORD <= v <= MAX_COORD for v in row):
            raise ValueError(f"{what} has non-finite or out-of-range coordinates (|x|, |y| < {MAX_COORD:g})")
    return np.array(rows, dtype=np.float64).reshape(len(rows), width)


def _short(v: Any, n: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= n else text[: n - 3] + "..."


@dataclass
class DrawRequest:
    """What a backend gets: strokes (y up, any units), the 28x28 image and the erased pixels."""

    strokes: list[np.ndarray]
    image: np.ndarray
    occlusion: np.ndarray
    seed: int = 0


@dataclass
class DrawResult:
    """What a backend returns.

    Attributes:
        backend: the backend's name.
        kind: one line saying what was executed (shown on the page).
        reference: ``(T, 2)`` reference path, y up, in ``units``.
        reference_pen_down: ``(T,)`` whether the reference is a stroke (True) or a pen-up move.
        trace: ``(M, 2)`` what the pen tip did, same units.
        trace_pen_down: ``(M,)`` whether the trace sample belongs to a stroke of the reference.
        dt: seconds between trace samples.
        frames: RGB ``(H, W, 3)`` uint8 frames of the animation.
        fps: frames per second of the animation.
        units: ``"m"`` (board metres) or ``"unit"`` (unit-height character).
        notes: remarks (e.g. an episode that ended early).
        metrics: numbers (tracking error, duration ...).
        images: ``(caption, (28, 28) image in [0, 1])`` pairs the page shows beside the input
            (e.g. a model's reconstruction).
        neighbours: the backend's own "looks like" list (``[{label, distance, sample}]``), or
            None for the studio's pixel-distance neighbours; ``neighbours_note`` says what it is.
    """

    backend: str
    kind: str
    reference: np.ndarray
    reference_pen_down: np.ndarray
    trace: np.ndarray
    trace_pen_down: np.ndarray
    dt: float
    frames: list[np.ndarray]
    fps: float
    units: str = "unit"
    notes: list[str] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)
    images: list[tuple[str, np.ndarray]] = field(default_factory=list)
    neighbours: list[dict[str, Any]] | None = None
    neighbours_note: str = ""

    def drawn_strokes(self) -> list[np.ndarray]:
        """The pen-down runs of the trace as strokes."""
        down = np.asarray(self.trace_pen_down, dtype=bool)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(int), [0]])))
        return [self.trace[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= 1]


# --------------------------------------------------------------------------------------------
# Input
# --------------------------------------------------------------------------------------------


def prepare_request(body: Any, seed: int = 0) -> DrawRequest:
    """Validate a Draw request body and build the :class:`DrawRequest`.

    ``body = {"strokes": [[[x, y], ...], ...], "erased": [[x, y, r], ...] (optional)}`` in canvas
    pixels (y down). Coordinates are JSON numbers (not strings or booleans). Limits:
    1..``MAX_STROKES`` strokes, ``MAX_POINTS`` points in all, finite coordinates of magnitude
    below ``MAX_COORD``, a bounding box of at least ``MIN_EXTENT`` on one axis, at most
    ``MAX_ERASED`` erased discs.
    """
    if not isinstance(body, dict):
        raise ValueError("the request body must be a JSON object with 'strokes'")
    unknown = sorted(set(body) - {"strokes", "erased", "backend"})
    if unknown:
        raise ValueError(f"unknown fields {unknown}; allowed: strokes, erased, backend")
    raw = body.get("strokes")
    if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_STROKES:
        raise ValueError(f"strokes must be a list of 1..{MAX_STROKES} strokes, each a list of [x, y] points")
    strokes = []
    total = 0
    for i, s in enumerate(raw):
        if not isinstance(s, list) or not s:
            raise ValueError(f"stroke {i} must be a non-empty list of [x, y] points")
        total += len(s)
        if total > MAX_POINTS:
            raise ValueError(f"too many points: at most {MAX_POINTS} in all")
        arr = _numeric_rows(s, 2, f"stroke {i}")
        strokes.append(arr * np.array([1.0, -1.0]))  # canvas y down -> y up
    pts = np.concatenate(strokes)
    if not float(np.ptp(pts, axis=0).max()) >= MIN_EXTENT:
        raise ValueError(f"the drawing has no extent (a single dot, or smaller than {MIN_EXTENT:g} canvas pixels); draw a symbol")
    erased = body.get("erased")
    erased = [] if erased is None else erased
    if not isinstance(erased, list) or len(erased) > MAX_ERASED:
        raise ValueError(f"erased must be a list of at most {MAX_ERASED} [x, y, radius] discs")
    discs = np.zeros((0, 3))
    if erased:
        discs = _numeric_rows(erased, 3, "erased")
        if np.any(discs[:, 2] <= 0):
            raise ValueError("erased must hold finite [x, y, radius > 0] triples")
        discs = discs * np.array([1.0, -1.0, 1.0])
    image = render_image(strokes)
    return DrawRequest(strokes=strokes, image=image, occlusion=occlusion_mask(strokes, discs, image.shape[0]), seed=seed)


def occlusion_mask(strokes: Sequence[np.ndarray], discs: np.ndarray, size: int = 28) -> np.ndarray:
    """``(size, size)`` bool mask of the pixels covered by erased discs, in the image frame of
    :func:`render_image` (the same bounding-box square, margin and pen width)."""
    mask = np.zeros((size, size), dtype=bool)
    if len(discs) == 0:
        return mask
    pts = np.concatenate(strokes)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, extent = (lo + hi) / 2.0, float((hi - lo).max())
    margin, line_width = 2, 2.0
    scale = (size - 2 * margin - line_width) / extent
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    px = (discs[:, 0] - centre[0]) * scale + size / 2.0
    py = size / 2.0 - (discs[:, 1] - centre[1]) * scale
    r = discs[:, 2] * scale
    d2 = (xx[None] - px[:, None, None]) ** 2 + (yy[None] - py[:, None, None]) ** 2
    return np.any(d2 <= (r[:, None, None] + 0.5) ** 2, axis=0)


# --------------------------------------------------------------------------------------------
# Reference path
# --------------------------------------------------------------------------------------------


def _minimum_jerk(tau: np.ndarray) -> np.ndarray:
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def _segment(points: np.ndarray, dt: float, speed: float, min_duration: float) -> np.ndarray:
    """Points of a polyline traversed rest to rest with a minimum-jerk law along its arc length."""
    length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))) if len(points) > 1 else 0.0
    # a minimum-jerk profile peaks at 1.875 x its mean speed: size the duration on the mean
    n = max(2, int(np.ceil(max(min_duration, length / speed) / dt)) + 1)
    if length <= 0:
        return np.repeat(points[:1], n, axis=0)
    dense = resample_curve(points, max(64, 4 * len(points)))
    s = _minimum_jerk(np.linspace(0.0, 1.0, n)) * (len(dense) - 1)
    return np.column_stack([np.interp(s, np.arange(len(dense)), dense[:, k]) for k in range(2)])


def reference_path(strokes: Sequence[np.ndarray], size: float = 1.0, dt: float = 0.006, speed: float = 1.5,
                   pen_up_speed: float = 2.0, smooth_sigma: float = 2.0, min_stroke_s: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """Drawn strokes -> a time-uniform reference path ``(T, 2)`` and its pen-down flags ``(T,)``.

    The character is normalized (larger side ``size``, centred), every stroke resampled by arc
    length (one point per 1% of ``size``, at least 8) and Gaussian-smoothed (``smooth_sigma``
    samples), then traversed rest to rest with a minimum-jerk time law at mean ``speed``
    (``size`` per second); pen-up moves join the strokes in straight lines at ``pen_up_speed``.
    """
    if dt <= 0 or speed <= 0 or pen_up_speed <= 0 or size <= 0 or min_stroke_s < 0:
        raise ValueError("dt, speed, pen_up_speed and size must be > 0 and min_stroke_s >= 0")
    norm = normalize_character(strokes, size=size)
    clean = []
    for s in norm:
        length = float(np.sum(np.linalg.norm(np.diff(s, axis=0), axis=1))) if len(s) > 1 else 0.0
        n = max(8, int(np.ceil(length / (0.01 * size))))
        clean.append(resample_curve(s, n) if length > 0 else np.repeat(s[:1], 2, axis=0))
    clean = smooth_strokes(clean, smooth_sigma) if smooth_sigma > 0 else clean
    parts, flags = [], []
    for i, s in enumerate(clean):
        if i > 0:
            move = _segment(np.stack([clean[i - 1][-1], s[0]]), dt, pen_up_speed, 0.05)
            parts.append(move[1:-1])
            flags.append(np.zeros(len(move) - 2, dtype=bool))
        seg = _segment(s, dt, speed, min_stroke_s)
        parts.append(seg)
        flags.append(np.ones(len(seg), dtype=bool))
    return np.concatenate(parts), np.concatenate(flags)


# --------------------------------------------------------------------------------------------
# Animation
# --------------------------------------------------------------------------------------------


def ink_panel(trace: np.ndarray, pen_down: np.ndarray, upto: int, lo: np.ndarray, hi: np.ndarray, size: int = 240,
              reference: np.ndarray | None = None, title: str = "") -> Image.Image:
    """A white panel with the first ``upto`` trace samples drawn as ink (pen-up moves dashed grey)."""
    img = Image.new("RGB", (size, size), (250, 250, 247))
    draw = ImageDraw.Draw(img)
    extent = float(np.max(hi - lo)) or 1.0
    scale = 0.8 * size / extent
    centre = (lo + hi) / 2.0

    def px(p: np.ndarray) -> list[tuple[float, float]]:
        q = (p - centre) * scale
        return list(zip((q[:, 0] + size / 2).tolist(), (size / 2 - q[:, 1]).tolist()))

    if reference is not None:
        draw.line(px(reference), fill=(215, 222, 235), width=1)
    seg = trace[: max(upto, 1)]
    down = np.asarray(pen_down[: max(upto, 1)], dtype=bool)
    # a segment is ink when both ends are pen-down; draw each run of equal state as one polyline
    ink = down[1:] & down[:-1]
    if len(ink):
        cuts = np.flatnonzero(np.diff(ink.astype(int))) + 1
        for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(ink)]])):
            colour, width = ((20, 40, 90), 3) if ink[a] else ((185, 185, 185), 1)
            draw.line(px(seg[a : b + 1]), fill=colour, width=width, joint="curve" if ink[a] else None)
    x, y = px(seg[-1:])[0]
    draw.ellipse([x - 4, y - 4, x + 4, y + 4], outline=(200, 60, 40), width=2)
    if title:
        draw.text((6, 4), title, fill=(90, 90, 90))
    return img


def encode_gif(frames: Sequence[np.ndarray], fps: float, colors: int = 128) -> bytes:
    """Frames as a looping GIF; the last frame is held for 1 s.

    One palette (fast octree quantization of the first and last frames together) maps every
    frame without dithering, which is ~10x faster than a per-frame adaptive palette and keeps
    colours stable between frames.
    """
    if not frames:
        raise ValueError("no frames to encode")
    first = Image.fromarray(np.asarray(frames[0], dtype=np.uint8))
    last = Image.fromarray(np.asarray(frames[-1], dtype=np.uint8))
    both = Image.new("RGB", (first.width, first.height + last.height))
    both.paste(first, (0, 0))
    both.paste(last, (0, first.height))
    palette = both.quantize(colors=colors, method=Image.Quantize.FASTOCTREE)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    duration = [int(round(1000.0 / fps))] * len(images)
    duration[-1] = 1000
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0, optimize=False)
    return buf.getvalue()


# --------------------------------------------------------------------------------------------
# Backends
# --------------------------------------------------------------------------------------------


class KinematicBackend:
    """The reference path animated as a 2-D pen, without any robot: what the motion *should* be."""

    name = "kinematic"
    description = "kinematic 2-D pen animation of the smoothed reference path (no robot simulation)"

    def __init__(self, n_frames: int = 40, frame_size: int = 240, dt: float = 0.01) -> None:
        self.n_frames = int(n_frames)
        self.frame_size = int(frame_size)
        self.dt = float(dt)

    def run(self, request: DrawRequest) -> DrawResult:
        ref, down = reference_path(request.strokes, size=1.0, dt=self.dt)
        lo, hi = ref.min(axis=0), ref.max(axis=0)
        idx = np.unique(np.linspace(1, len(ref), self.n_frames).round().astype(int))
        frames = [np.asarray(ink_panel(ref, down, k, lo, hi, self.frame_size, title="kinematic (no robot)")) for k in idx]
        duration = (len(ref) - 1) * self.dt
        return DrawResult(
            backend=self.name, kind="kinematic pen animation of the reference path: no robot was simulated",
            reference=ref, reference_pen_down=down, trace=ref.copy(), trace_pen_down=down.copy(), dt=self.dt,
            frames=frames, fps=len(idx) / max(duration, 1e-6), units="unit",
            metrics={"duration_s": duration, "tracking_rmse": 0.0},
        )


def kuka_available() -> tuple[bool, str]:
    """Whether ``iocgym/KukaLetterWriting-v0`` can be imported (MuJoCo and the env module)."""
    try:
        import importlib.util

        if importlib.util.find_spec("iocgym.envs.kuka_letter_writing") is None:
            return False, "iocgym.envs.kuka_letter_writing is not installed"
    except (ImportError, ValueError) as exc:
        return False, str(exc)
    return True, ""


class RenderThread:
    """Runs calls on one dedicated worker thread, one at a time.

    An OpenGL context (EGL or OSMesa) is bound to the thread that made it current, while the
    server answers requests on many threads: rendered from another thread, MuJoCo frames come
    back black (or EGL refuses with ``EGL_BAD_ACCESS``). A backend that renders therefore
    builds, renders and closes its environment only through :meth:`call`.
    """

    def __init__(self, name: str) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"iocgym-{name}")

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` on the worker thread; its exception is raised here."""
        return self._pool.submit(fn, *args).result()

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class SimulatedBackend:
    """Base of the backends that own a MuJoCo environment: it is built, rendered and closed on the
    backend's :class:`RenderThread`, one request at a time. Subclasses implement ``_run``."""

    name = "simulated"

    def __init__(self) -> None:
        self._env: Any = None
        self._thread = RenderThread(self.name)

    def run(self, request: DrawRequest) -> DrawResult:
        return self._thread.call(self._run, request)

    def _run(self, request: DrawRequest) -> DrawResult:
        raise NotImplementedError

    def close(self) -> None:
        self._thread.call(self._close_env)
        self._thread.close()

    def _close_env(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


class KukaBackend(SimulatedBackend):
    """Executes the reference path with ``iocgym/KukaLetterWriting-v0`` (Cartesian impedance action).

    One environment is built lazily and reused (its MuJoCo model takes ~2 s to compile); requests
    run one at a time on the backend's :class:`RenderThread`. The reference is the drawn character scaled to ``scale`` metres
    on the board (larger side), written at a mean speed of ``speed`` m/s and sampled at the
    environment's control period, preceded by an ``approach_s`` move on the board from the
    reset pose to its first point (drawn grey: not part of the symbol).

    ``normal_stiffness`` is the impedance along the board normal (the env's
    ``cartesian_normal_stiffness``, whose default 300 N/m suits its letters): at 300 N/m the
    arm's slow normal mode let the pen jump off the board at the corners and the fast start of
    hand-drawn paths, and 5 of 8 simple drawings (Z, V, N, S, a horizontal line; a circle, an L
    and a pair of vertical lines completed) ended early by the env's 0.5 s pen-lift timeout; at
    1000 N/m all 8 are written to the end.
    """

    name = "kuka"
    description = "KUKA iiwa 14 writes the drawn path in MuJoCo (KukaLetterWriting-v0, Cartesian impedance)"

    def __init__(self, scale: float = 0.10, speed: float = 0.15, frame_size: int = 240, n_frames: int = 40,
                 robot: str = "iiwa14", approach_s: float = 0.4, normal_stiffness: float = 1000.0) -> None:
        if not 0 < scale <= 0.18:
            raise ValueError(f"scale must be in (0, 0.18] m (the board's writing area), got {scale}")
        self.normal_stiffness = finite_float("normal_stiffness", normal_stiffness, 0.0, strict=True)  # N/m
        self.scale = float(scale)
        self.speed = float(speed)
        self.frame_size = int(frame_size)
        self.n_frames = int(n_frames)
        self.robot = robot
        self.approach_s = float(approach_s)
        super().__init__()

    def _make_env(self, duration: float):
        from iocgym._gl import default_mujoco_gl
        default_mujoco_gl()
        from iocgym.envs.kuka_letter_writing import KukaLetterWritingEnv

        return KukaLetterWritingEnv(
            robot=self.robot, action_type="cartesian", cartesian_normal_stiffness=self.normal_stiffness,
            duration=duration, render_mode="rgb_array",
            width=self.frame_size, height=self.frame_size, camera_name=None, letter="GShape", source="lasa",
            default_camera_config={"trackbodyid": -1, "distance": 1.1, "azimuth": 135.0, "elevation": -35.0,
                                   "lookat": np.array([0.55, 0.0, 0.25])},
        )

    def _run(self, request: DrawRequest) -> DrawResult:
        if self._env is None:
            self._env = self._make_env(duration=4.0)
        dt = float(self._env.unwrapped.dt)
        ref, down = reference_path(request.strokes, size=self.scale, dt=dt, speed=self.speed, pen_up_speed=1.5 * self.speed)
        # the env's episode length is fixed at construction: rebuild for a longer path
        approach_steps = max(2, int(round(self.approach_s / dt)))
        n_needed = approach_steps + len(ref)
        if self._env.unwrapped.n_steps < n_needed:
            self._env.close()
            self._env = self._make_env(duration=(n_needed + 2) * dt)
        env = self._env.unwrapped
        half = env.workspace_half_size
        _, info = env.reset(seed=request.seed)
        start = np.asarray(info["target_path"][0], dtype=np.float64)
        approach = start + (ref[0] - start) * _minimum_jerk(np.linspace(0.0, 1.0, approach_steps))[:, None]
        full = np.concatenate([approach, ref])
        full_down = np.concatenate([np.zeros(approach_steps, dtype=bool), down])
        lo = np.minimum(ref.min(axis=0), ref.min(axis=0))
        hi = ref.max(axis=0)
        every = max(1, int(np.ceil(len(full) / self.n_frames)))
        tips, frames, notes = [], [], []
        lo_all, hi_all = lo - 0.01, hi + 0.01
        for k in range(len(full)):
            obs, _, terminated, truncated, step_info = env.step(np.clip(full[k] / half, -1.0, 1.0))
            tips.append(step_info["tip"][:2].copy())
            if k % every == 0 or k == len(full) - 1 or terminated:
                arm = env.render()
                trace_so_far = np.asarray(tips)
                panel = ink_panel(trace_so_far, full_down[: len(tips)], len(tips), lo_all, hi_all, self.frame_size,
                                  reference=ref, title="ink on the board")
                frames.append(np.concatenate([arm, np.asarray(panel)], axis=1))
            if terminated or truncated:
                if k < len(full) - 1:
                    notes.append(f"the episode ended at step {k + 1} of {len(full)} (pen off the board for {step_info['pen_lift_time']:.2f} s)")
                break
        trace = np.asarray(tips)
        trace_down = full_down[: len(trace)]
        err = np.linalg.norm(trace - full[: len(trace)], axis=1)
        return DrawResult(
            backend=self.name, kind=f"simulated KUKA {self.robot} (MuJoCo) writing the drawn path with Cartesian impedance control",
            reference=full, reference_pen_down=full_down, trace=trace, trace_pen_down=trace_down, dt=dt,
            frames=frames, fps=len(frames) / max(len(trace) * dt, 1e-6), units="m", notes=notes,
            metrics={"duration_s": len(trace) * dt, "tracking_rmse": float(np.sqrt(np.mean(err[trace_down] ** 2))) if trace_down.any() else float("nan"),
                     "completed": float(len(trace) == len(full))},
        )


@dataclass
class BackendSpec:
    """A registered backend: its factory, a description and an availability check."""

    name: str
    factory: Callable[[], Any]
    description: str
    available: Callable[[], tuple[bool, str]]


BACKENDS: dict[str, BackendSpec] = {}


def register_backend(name: str, factory: Callable[[], Any], description: str,
                     available: Callable[[], tuple[bool, str]] | None = None) -> None:
    """Add a Draw backend (a later registration under the same name replaces the earlier one)."""
    if not isinstance(name, str) or not name or not name.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"backend names are non-empty [A-Za-z0-9_-] strings, got {name!r}")
    BACKENDS[name] = BackendSpec(name, factory, description, available or (lambda: (True, "")))


def backend_status(specs: dict[str, BackendSpec] | None = None) -> list[dict[str, Any]]:
    """``[{name, description, available, reason}]`` for every backend of ``specs`` (default: the registry)."""
    out = []
    for spec in (BACKENDS if specs is None else specs).values():
        ok, reason = spec.available()
        out.append({"name": spec.name, "description": spec.description, "available": bool(ok), "reason": reason})
    return out


def default_backend(specs: dict[str, BackendSpec] | None = None) -> str:
    """``"kuka"`` when available, else ``"kinematic"``."""
    specs = BACKENDS if specs is None else specs
    ok, _ = specs["kuka"].available() if "kuka" in specs else (False, "")
    return "kuka" if ok else "kinematic"


register_backend("kinematic", KinematicBackend, KinematicBackend.description)
register_backend("kuka", KukaBackend, KukaBackend.description, kuka_available)


# --------------------------------------------------------------------------------------------
# Neighbours
# --------------------------------------------------------------------------------------------


class ImageNeighbours:
    """Nearest UJI v1 characters to a 28x28 image by Euclidean pixel distance.

    The neighbours of backends without a model of their own (the ``"assoc-vae"`` backend uses its
    latent space instead, 5.6): the 1364 UJI v1 samples are rendered
    once with :func:`render_image` and cached in ``<cache home>/studio/uji_v1_images.npz``.
    """

    def __init__(self, cache: str | os.PathLike | None = None) -> None:
        self.cache = cache_home() / "studio" / "uji_v1_images.npz" if cache is None else cache
        self._lock = threading.Lock()
        self.images_: np.ndarray | None = None
        self.labels_: np.ndarray | None = None
        self.writers_: np.ndarray | None = None

    def load(self) -> "ImageNeighbours":
        with self._lock:
            if self.images_ is not None:
                return self
            cached = read_cache_npz(self.cache, ("images", "labels", "writers"))
            if cached is not None:
                images, labels, writers = cached
            else:
                from iocgym.datasets import load_uji

                chars = load_uji(1)
                images = np.stack([render_image(c.strokes) for c in chars]).astype(np.float32)
                labels = np.array([c.label for c in chars])
                writers = np.array([f"{c.writer}/s{c.session}" for c in chars])
                write_cache_npz(self.cache, images=images, labels=labels, writers=writers)
            self.images_, self.labels_, self.writers_ = images.reshape(len(images), -1), labels, writers
        return self

    def query(self, image: np.ndarray, k: int = 3) -> list[dict[str, Any]]:
        """The ``k`` nearest distinct labels: ``[{label, distance, sample}]`` (closest first)."""
        self.load()
        d = np.linalg.norm(self.images_ - np.asarray(image, dtype=np.float32).reshape(1, -1), axis=1)
        order = np.argsort(d, kind="stable")
        out, seen = [], set()
        for i in order:
            lab = str(self.labels_[i])
            if lab in seen:
                continue
            seen.add(lab)
            out.append({"label": lab, "distance": round(float(d[i]), 3), "sample": str(self.writers_[i])})
            if len(out) == k:
                break
        return out
