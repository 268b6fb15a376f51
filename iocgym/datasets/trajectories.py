"""The data model: aligned demonstrations (:class:`Trajectories`) and raw pen data (:class:`Character`)."""

from __future__ import annotations

import numbers
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from iocgym.core.checks import integer
from iocgym.datasets._home import save_npz_atomic

_PER_SAMPLE = ("actions", "images", "frames")


def _finite_array(name: str, value: Any, ndim: int | None = None) -> np.ndarray:
    if value is None:
        raise ValueError(f"{name} is required (an array), got None")
    arr = np.array(value, dtype=np.float64)  # a copy: the caller's array stays theirs
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name} contains {bad} NaN or infinite value(s); only finite values are allowed")
    return arr


@dataclass
class Trajectories:
    """N aligned demonstrations of T steps in a d-dimensional state space.

    Attributes:
        states: ``(N, T, d)`` float64.
        phase: ``(T,)`` non-decreasing in [0, 1] (the phase variable of eq. 3.9); default
            ``linspace(0, 1, T)``.
        actions: optional ``(N, T, m)`` or ``(N, T - 1, m)``.
        images: optional ``(N, H, W)`` (the 28x28 images of chapter 5).
        frames: optional ``(N, M, 4, 4)`` homogeneous task frames (eq. 2.23).
        labels: per-demonstration metadata (character, writer, mode, ...), each an ``(N,)``
            array. Learners must not be given labels unless a benchmark says so (the modes of
            chapter 4 are latent).
        extras: other per-demonstration arrays with leading dimension N (velocities, times).
        dt: the time step in seconds, if known.
    """

    states: np.ndarray
    phase: np.ndarray | None = None
    actions: np.ndarray | None = None
    images: np.ndarray | None = None
    frames: np.ndarray | None = None
    labels: dict[str, np.ndarray] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    dt: float | None = None

    def __post_init__(self) -> None:
        self.states = _finite_array("states", self.states)
        if self.states.ndim != 3:
            raise ValueError(f"states must have shape (N, T, d), got {self.states.shape}")
        n, t, _ = self.states.shape
        if n < 1 or t < 1:
            raise ValueError(f"states needs at least one demonstration of one step, got shape {self.states.shape}")
        if self.phase is None:
            self.phase = np.linspace(0.0, 1.0, t) if t > 1 else np.zeros(1)
        self.phase = _finite_array("phase", self.phase, ndim=1)
        if self.phase.shape != (t,):
            raise ValueError(f"phase must have shape ({t},), got {self.phase.shape}")
        if np.any(np.diff(self.phase) < 0) or self.phase.min() < 0 or self.phase.max() > 1:
            raise ValueError("phase must be non-decreasing within [0, 1]")
        if self.actions is not None:
            self.actions = _finite_array("actions", self.actions, ndim=3)
            if self.actions.shape[0] != n or self.actions.shape[1] not in (t, t - 1):
                raise ValueError(f"actions must have shape ({n}, {t} or {t - 1}, m), got {self.actions.shape}")
        if self.images is not None:
            self.images = _finite_array("images", self.images, ndim=3)
            if self.images.shape[0] != n:
                raise ValueError(f"images must have {n} entries, got shape {self.images.shape}")
        if self.frames is not None:
            self.frames = _finite_array("frames", self.frames, ndim=4)
            if self.frames.shape[0] != n or self.frames.shape[2:] != (4, 4):
                raise ValueError(f"frames must have shape ({n}, M, 4, 4), got {self.frames.shape}")
        self.labels = {k: np.array(v) for k, v in self.labels.items()}
        self.extras = {k: np.array(v) for k, v in self.extras.items()}
        for kind, mapping in (("labels", self.labels), ("extras", self.extras)):
            for key, value in mapping.items():
                if value.ndim == 0 or value.shape[0] != n:
                    raise ValueError(f"{kind}[{key!r}] must have leading dimension {n}, got shape {value.shape}")
        if self.dt is not None:
            if isinstance(self.dt, (str, bytes)) or np.ndim(self.dt) != 0 or np.asarray(self.dt).dtype.kind not in "iuf":
                raise ValueError(f"dt must be a positive finite number (s) or None, got {self.dt!r}")
            if not (np.isfinite(self.dt) and self.dt > 0):
                raise ValueError(f"dt must be a positive finite number, got {self.dt}")
            self.dt = float(self.dt)

    @property
    def n(self) -> int:
        """Number of demonstrations N."""
        return self.states.shape[0]

    @property
    def horizon(self) -> int:
        """Number of time steps T."""
        return self.states.shape[1]

    @property
    def dim(self) -> int:
        """State dimension d."""
        return self.states.shape[2]

    def __len__(self) -> int:
        return self.n

    def subset(self, index: np.ndarray | list[int] | slice) -> "Trajectories":
        """The demonstrations selected by ``index`` (an index array, mask or slice)."""
        if not isinstance(index, slice):
            mask = np.asarray(index)
            if mask.dtype == bool and mask.shape != (self.n,):
                raise ValueError(f"a boolean mask must have shape ({self.n},), got {mask.shape}")
        try:
            idx = np.arange(self.n)[index]
        except IndexError as exc:
            raise ValueError(f"index out of range for {self.n} demonstrations: {exc}") from None
        pick = lambda a: None if a is None else a[idx]  # noqa: E731
        return Trajectories(
            states=self.states[idx], phase=self.phase.copy(), actions=pick(self.actions),
            images=pick(self.images), frames=pick(self.frames),
            labels={k: v[idx] for k, v in self.labels.items()},
            extras={k: v[idx] for k, v in self.extras.items()}, dt=self.dt,
        )

    def split(
        self, n_train: int | float, rng: np.random.Generator | int | None = None, shuffle: bool = True
    ) -> tuple["Trajectories", "Trajectories"]:
        """Split into (train, test): ``n_train`` demonstrations, or that fraction if a float in (0, 1)."""
        if isinstance(n_train, (bool, np.bool_)) or not isinstance(n_train, numbers.Real):
            raise ValueError(f"n_train must be a number of demonstrations or a fraction in (0, 1), got {n_train!r}")
        if not isinstance(n_train, numbers.Integral):
            if not 0.0 < n_train < 1.0:
                raise ValueError(f"a fractional n_train must lie in (0, 1), got {n_train}")
            n_train = int(round(n_train * self.n))
        if not 0 < int(n_train) < self.n:
            raise ValueError(f"n_train must be between 1 and {self.n - 1}, got {n_train}")
        order = np.random.default_rng(rng).permutation(self.n) if shuffle else np.arange(self.n)
        return self.subset(order[: int(n_train)]), self.subset(order[int(n_train):])

    def transitions(self) -> tuple[np.ndarray, np.ndarray]:
        """All ``(x_t, x_{t+1})`` pairs as two ``(N (T - 1), d)`` arrays, demonstration-major."""
        if self.horizon < 2:
            raise ValueError("transitions need at least two time steps")
        return (self.states[:, :-1].reshape(-1, self.dim).copy(), self.states[:, 1:].reshape(-1, self.dim).copy())

    def resample(self, horizon: int, by: str = "phase") -> "Trajectories":
        """Resample every demonstration to ``horizon`` steps by cubic-spline curve fitting.

        ``by="phase"`` fits each coordinate as a function of the phase (time alignment, as the
        thesis aligns letters to one horizon); ``by="arclength"`` re-parameterizes each
        demonstration by its cumulative arc length, so the new points are equally spaced along
        the curve. Actions and per-step extras (shape ``(N, T, ...)``, the rule of
        :func:`~iocgym.datasets.episodes.to_episodes`) are dropped (they are not resampled);
        labels, images, frames and the other extras are kept. ``by="phase"`` needs a phase that
        spans [0, 1] (first value 0, last 1), so the new grid is not extrapolated.
        """
        horizon = integer("horizon", horizon, 2, allow_float=False)
        if by not in ("phase", "arclength"):
            raise ValueError(f"by must be 'phase' or 'arclength', got {by!r}")
        if by == "phase":
            if self.horizon < 2 or self.phase[-1] <= self.phase[0]:
                raise ValueError(f"resampling by phase needs at least two distinct phase values, got "
                                 f"T={self.horizon} with phase in [{self.phase[0]}, {self.phase[-1]}]")
            if abs(self.phase[0]) > 1e-9 or abs(self.phase[-1] - 1.0) > 1e-9:
                raise ValueError(f"the phase must span [0, 1] for resampling (it runs from {self.phase[0]} to "
                                 f"{self.phase[-1]}; the new grid would be extrapolated)")
        new_phase = np.linspace(0.0, 1.0, horizon)
        if by == "phase":
            keep = np.concatenate([[True], np.diff(self.phase) > 0])
            spline = CubicSpline(self.phase[keep], self.states[:, keep], axis=1)
            states = spline(new_phase)
        else:
            states = np.stack([resample_curve(s, horizon) for s in self.states])
        dt = None if self.dt is None else self.dt * (self.horizon - 1) / (horizon - 1)
        t = self.horizon
        extras = {k: v for k, v in self.extras.items() if not (v.ndim >= 2 and v.shape[1] == t)}
        return Trajectories(
            states=states, phase=new_phase, images=self.images, frames=self.frames,
            labels=dict(self.labels), extras=extras, dt=dt,
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write to ``.npz`` atomically (temporary file, then rename); returns the path written.

        As :func:`numpy.savez`, ``.npz`` is appended to a name that does not end in ``.npz``
        (``"demo"`` -> ``demo.npz``, ``"demo.v1"`` -> ``demo.v1.npz``).
        """
        path = Path(path)
        if not path.name.endswith(".npz"):
            path = path.with_name(path.name + ".npz")
        arrays: dict[str, np.ndarray] = {"states": self.states, "phase": self.phase}
        for name in _PER_SAMPLE:
            value = getattr(self, name)
            if value is not None:
                arrays[name] = value
        for kind, mapping in (("labels", self.labels), ("extras", self.extras)):
            for key, value in mapping.items():
                if np.asarray(value).dtype.hasobject:
                    raise ValueError(f"{kind}[{key!r}] is an object array, which {type(self).__name__}.load cannot "
                                     "read back (no pickles); use a numeric, bool or string array")
        arrays.update({f"label__{k}": v for k, v in self.labels.items()})
        arrays.update({f"extra__{k}": v for k, v in self.extras.items()})
        if self.dt is not None:
            arrays["dt"] = np.asarray(self.dt)
        return save_npz_atomic(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Trajectories":
        """Read a file written by :meth:`save`; a ValueError names a corrupt or foreign file.

        A name without ``.npz`` that does not exist is looked up with ``.npz`` appended, the
        file :meth:`save` writes for that name.
        """
        path = Path(path)
        if not path.name.endswith(".npz") and not path.exists() and path.with_name(path.name + ".npz").is_file():
            path = path.with_name(path.name + ".npz")
        try:
            with np.load(path, allow_pickle=False) as data:
                content = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, EOFError, OSError ...
            raise ValueError(f"{path}: not a readable Trajectories .npz file ({exc})") from exc
        if "states" not in content:
            raise ValueError(f"{path}: no 'states' array; not a Trajectories file")
        return cls(
            states=content["states"], phase=content.get("phase"),
            **{name: content.get(name) for name in _PER_SAMPLE},
            labels={k[len("label__"):]: v for k, v in content.items() if k.startswith("label__")},
            extras={k[len("extra__"):]: v for k, v in content.items() if k.startswith("extra__")},
            dt=float(content["dt"]) if "dt" in content else None,
        )


def resample_curve(points: np.ndarray, n: int) -> np.ndarray:
    """Resample a polyline ``(m, d)`` to ``n`` points equally spaced in arc length.

    A cubic spline through the points parameterized by cumulative chord length; repeated
    points are merged first. A single (or fully repeated) point is repeated ``n`` times.
    """
    points = _finite_array("points", points, ndim=2)
    n = integer("n", n, 2, allow_float=False)
    if len(points) == 0:
        raise ValueError("points must hold at least one point, got shape (0, d)")
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    pts = points[keep]
    if len(pts) == 1:
        return np.repeat(pts, n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    grid = np.linspace(0.0, s[-1], n)
    if len(pts) < 4:
        return np.stack([np.interp(grid, s, pts[:, j]) for j in range(pts.shape[1])], axis=1)
    return CubicSpline(s, pts, axis=0)(grid)


@dataclass
class Character:
    """One handwritten character as raw pen strokes (UJI Pen Characters).

    Attributes:
        label: the character, e.g. ``"a"``.
        writer: writer id, e.g. ``"w01"`` (v1) or ``"UJI_W01"`` (v2).
        session: recording session (1 or 2).
        strokes: list of ``(n_i, 2)`` float64 arrays, pen-down point sequences, y pointing up.
        split: ``"trn"``/``"tst"`` for v2 samples, ``""`` for v1.
    """

    label: str
    writer: str
    session: int
    strokes: list[np.ndarray]
    split: str = ""

    def __post_init__(self) -> None:
        if not self.strokes:
            raise ValueError(f"character {self.label!r} of {self.writer} has no strokes")
        self.strokes = [_finite_array(f"stroke {i} of {self.label!r}", s, ndim=2) for i, s in enumerate(self.strokes)]
        for i, s in enumerate(self.strokes):
            if s.shape[1] != 2 or len(s) == 0:
                raise ValueError(f"stroke {i} of {self.label!r} must have shape (n >= 1, 2), got {s.shape}")

    @property
    def n_strokes(self) -> int:
        return len(self.strokes)

    @property
    def points(self) -> np.ndarray:
        """All points of all strokes, concatenated ``(sum n_i, 2)``."""
        return np.concatenate(self.strokes, axis=0)
