"""Features of the classifier two-sample test of ``handwriting-synthesis`` (kinematics, shape, image).

A character is given as its strokes in the normalized frame (unit size, y up) and the sample
times of every stroke. The features are fixed-length so one gradient-boosting classifier sees
every label: counts and durations, speed / acceleration / jerk statistics (the kinematics a
lognormal model should get right), turning-angle (curvature) statistics, the pen path resampled
by arc length, stroke start/end points, and a 14x14 image of the character.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from iocgym.datasets.letters import normalize_character, render_image
from iocgym.datasets.trajectories import resample_curve

MAX_STROKES = 3
N_SHAPE = 24


def _stats(x: np.ndarray) -> list[float]:
    if len(x) == 0:
        return [0.0] * 6
    q = np.quantile(x, [0.1, 0.5, 0.9])
    return [float(x.mean()), float(x.std()), float(x.max()), *map(float, q)]


def kinematic_features(strokes: Sequence[np.ndarray], times: Sequence[np.ndarray]) -> np.ndarray:
    """Counts, durations, speed/acceleration/jerk and curvature statistics (all strokes pooled)."""
    sp, acc, jerk, turn, peaks = [], [], [], [], 0
    per_stroke = np.zeros((MAX_STROKES, 7))
    dur_total = 0.0
    for i, (s, t) in enumerate(zip(strokes, times)):
        dur = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        dur_total += dur
        if len(s) >= 3:
            v = np.gradient(s, t, axis=0)
            a = np.gradient(v, t, axis=0)
            j = np.gradient(a, t, axis=0)
            speed = np.linalg.norm(v, axis=1)
            sp.append(speed)
            acc.append(np.linalg.norm(a, axis=1))
            jerk.append(np.linalg.norm(j, axis=1))
            d = np.diff(s, axis=0)
            ang = np.arctan2(d[:, 1], d[:, 0])
            move = np.linalg.norm(d, axis=1) > 1e-9
            da = np.angle(np.exp(1j * np.diff(ang[move]))) if move.sum() > 1 else np.zeros(0)
            turn.append(np.abs(da))
            # a local maximum by more than round-off: floating-point ripples of a constant speed
            # (relative 1e-16) had counted as peaks
            tol = 1e-9 * float(speed.max())
            peaks += int(np.sum((speed[1:-1] > speed[:-2] + tol) & (speed[1:-1] >= speed[2:] - tol)))
        if i < MAX_STROKES:
            length = float(np.sum(np.linalg.norm(np.diff(s, axis=0), axis=1)))
            per_stroke[i] = [s[0, 0], s[0, 1], s[-1, 0], s[-1, 1], length, dur, len(s)]
    cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0)  # noqa: E731
    S, A, J, Tn = cat(sp), cat(acc), cat(jerk), cat(turn)
    mean_speed = max(S.mean(), 1e-9) if len(S) else 1e-9
    dur_total = max(dur_total, 1e-9)
    pts = np.concatenate(list(strokes))
    ext = pts.max(0) - pts.min(0)
    out = [
        len(strokes), sum(len(s) for s in strokes), dur_total, ext[0], ext[1], ext[0] / max(ext[1], 1e-9),
        peaks / dur_total, float(Tn.sum()) if len(Tn) else 0.0,
        *_stats(S / mean_speed), *_stats(A / mean_speed), *_stats(np.log1p(J / mean_speed)), *_stats(Tn),
    ]
    return np.concatenate([np.array(out, dtype=np.float64), per_stroke.ravel()])


def shape_features(strokes: Sequence[np.ndarray]) -> np.ndarray:
    """The pen path (strokes joined in writing order) resampled to ``N_SHAPE`` points by arc length."""
    path = np.concatenate(list(strokes))
    return resample_curve(path, N_SHAPE).ravel() if len(path) > 1 else np.repeat(path, N_SHAPE, 0).ravel()


def image_features(strokes: Sequence[np.ndarray], size: int = 14) -> np.ndarray:
    """The character rendered to a ``size x size`` image (flattened)."""
    return render_image(list(strokes), size=size, line_width=1.5).ravel()


def character_features(strokes: Sequence[np.ndarray], times: Sequence[np.ndarray]) -> np.ndarray:
    """All features of one character (kinematics, shape, image); strokes are renormalized first."""
    strokes = normalize_character(list(strokes))
    return np.concatenate([kinematic_features(strokes, times), shape_features(strokes), image_features(strokes)])


def features(chars: Sequence[tuple[Sequence[np.ndarray], Sequence[np.ndarray]]]) -> np.ndarray:
    """``(n, F)`` features of ``(strokes, times)`` pairs."""
    return np.stack([character_features(s, t) for s, t in chars])
