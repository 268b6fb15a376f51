"""Target letters for the writing environments, in board coordinates (metres).

A letter is a time-indexed 2-D path ``(n, 2)`` centred on the writing-area centre with its
larger bounding-box side equal to ``scale`` (3.6.1: "all letter coordinates are within a
comparable range"). Two sources:

- ``"lasa"``: a LASA handwriting shape (``"G"`` = ``GShape``, ``"N"``, ``"W"``, ``"heee"`` ...).
  The 7 demonstrations are phase-aligned by resampling each to ``n`` samples uniformly in its
  own time (3.6.1 "aligned to the same time horizon by ... subsampling"); the target is their
  mean. :func:`lasa_board_demos` returns the transformed demonstrations themselves, so a
  learner fitted on them and the environment's target share one frame.
- ``"uji"``: the first sample (writers sorted) of a UJI Pen Characters v1 label; strokes are
  joined in writing order (the pen stays down between strokes, so multi-stroke characters get a
  connecting line) and traversed along arc length with a minimum-jerk time law (rest to rest).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from iocgym.core.checks import finite_float, integer
from iocgym.datasets import data_home, lasa_names, load_lasa, load_uji, resample_curve
from iocgym.datasets.letters import normalize_character

SOURCES = ("lasa", "uji")


def _lasa_canonical(letter: str) -> str:
    names = lasa_names()
    lookup = {n.lower(): n for n in names}
    key = str(letter).lower()
    if key not in lookup and f"{key}shape" in lookup:
        key = f"{key}shape"
    if key not in lookup:
        raise ValueError(f"unknown LASA letter {letter!r}; available: {', '.join(names)} (or a shape's first letter, e.g. 'G')")
    return lookup[key]


def available_letters(source: str = "lasa") -> list[str]:
    """The letter names ``source`` offers (LASA shape names, or the UJI v1 labels)."""
    if source == "lasa":
        return lasa_names()
    if source == "uji":
        return sorted({c.label for c in _uji_characters(str(data_home()))})
    raise ValueError(f"unknown letter source {source!r}; allowed: {SOURCES}")


@lru_cache(maxsize=4)
def _uji_characters(home: str):
    """UJI v1 of the data home ``home`` (a key, so that a changed ``IOCGYM_DATA`` is read anew)."""
    return tuple(load_uji(1))


def _time_resample(path: np.ndarray, n: int) -> np.ndarray:
    """Resample a uniformly time-sampled path ``(m, 2)`` to ``n`` samples (linear)."""
    src = np.linspace(0.0, 1.0, len(path))
    dst = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, path[:, k]) for k in range(path.shape[1])], axis=1)


def _board_transform(points: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0:
        raise ValueError("the letter has no extent")
    return (lo + hi) / 2.0, scale / extent


@lru_cache(maxsize=64)
def _lasa_demos_cached(name: str, scale: float, n: int) -> np.ndarray:
    demos = load_lasa(name).states  # (7, 1000, 2)
    aligned = np.stack([_time_resample(d, n) for d in demos])
    centre, factor = _board_transform(aligned.mean(axis=0), scale)
    out = (aligned - centre) * factor
    out.setflags(write=False)
    return out


def _check(scale: float, n: int) -> None:
    finite_float("scale (the letter size in metres)", scale, 0.0, strict=True)
    integer("n", n, 2)


def lasa_board_demos(letter: str, scale: float = 0.12, n: int = 201) -> np.ndarray:
    """The 7 LASA demonstrations of ``letter`` in board coordinates, ``(7, n, 2)`` metres.

    Phase-aligned (each resampled to ``n`` samples in its own time), translated and scaled by
    one transform so that their mean fits a ``scale`` box centred at the origin.
    """
    _check(scale, n)
    return np.array(_lasa_demos_cached(_lasa_canonical(letter), float(scale), int(n)))


def _minimum_jerk(tau: np.ndarray) -> np.ndarray:
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def letter_path(letter: str, source: str = "lasa", scale: float = 0.12, n: int = 201) -> np.ndarray:
    """The target path of ``letter`` in board coordinates, ``(n, 2)`` metres, uniform in time.

    Raises:
        ValueError: unknown source or letter (the message lists the available ones), bad
            scale or n.
    """
    _check(scale, n)
    if source == "lasa":
        return lasa_board_demos(letter, scale, n).mean(axis=0)
    if source == "uji":
        chars = [c for c in _uji_characters(str(data_home())) if c.label == str(letter)]
        if not chars:
            raise ValueError(f"unknown UJI letter {letter!r}; available: {', '.join(available_letters('uji'))}")
        char = sorted(chars, key=lambda c: (c.writer, c.session))[0]
        pts = np.concatenate(normalize_character(char.strokes, size=1.0))
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError(f"UJI letter {letter!r} has fewer than two distinct points")
        dense = resample_curve(pts, 2000)  # uniform in arc length
        s = _minimum_jerk(np.linspace(0.0, 1.0, n))
        idx = s * (len(dense) - 1)  # minimum-jerk progress along the arc
        path = np.stack([np.interp(idx, np.arange(len(dense)), dense[:, k]) for k in range(2)], axis=1)
        centre, factor = _board_transform(path, scale)
        return (path - centre) * factor
    raise ValueError(f"unknown letter source {source!r}; allowed: {SOURCES}")
