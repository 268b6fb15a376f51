"""Letter preprocessing shared by chapters 3-5: normalization, smoothing, resampling, images.

:func:`render_image` is the image pipeline of 5.6.1: strokes drawn as white ink on black,
cropped to their bounding box, padded to a square, then area-resized to 28x28.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw
from scipy.ndimage import gaussian_filter1d

from iocgym.core.checks import finite_float, integer
from iocgym.datasets.trajectories import _finite_array, resample_curve

Strokes = Sequence[np.ndarray]


def _check_strokes(strokes: Strokes) -> list[np.ndarray]:
    if len(strokes) == 0:
        raise ValueError("a character needs at least one stroke")
    out = [_finite_array(f"stroke {i}", s, ndim=2) for i, s in enumerate(strokes)]
    for i, s in enumerate(out):
        if s.shape[1] != 2 or len(s) == 0:
            raise ValueError(f"stroke {i} must have shape (n >= 1, 2), got {s.shape}")
    return out


def normalize_character(strokes: Strokes, size: float = 1.0, keep_aspect: bool = True) -> list[np.ndarray]:
    """Centre a character on its bounding-box centre and scale its height to ``size``.

    With ``keep_aspect`` (default) both axes share one scale, chosen from the larger of the
    width and height so the character fits a ``size`` x ``size`` box; otherwise each axis is
    scaled to ``size`` independently. A character without extent (a dot) is only centred.
    ``size`` must be a finite number > 0.
    """
    if isinstance(size, (str, bytes, bool, np.bool_)) or np.ndim(size) != 0 \
            or np.asarray(size).dtype.kind not in "iuf" or not (np.isfinite(size) and size > 0):
        raise ValueError(f"size must be a finite number > 0, got {size!r}")
    strokes = _check_strokes(strokes)
    pts = np.concatenate(strokes)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, extent = (lo + hi) / 2.0, hi - lo
    if keep_aspect:
        scale = np.full(2, size / extent.max()) if extent.max() > 0 else np.ones(2)
    else:
        scale = np.where(extent > 0, size / np.where(extent > 0, extent, 1.0), 1.0)
    return [(s - centre) * scale for s in strokes]


def smooth_strokes(strokes: Strokes, sigma: float = 1.0) -> list[np.ndarray]:
    """Gaussian smoothing of every stroke along its samples (``sigma`` in samples; 0 = copy)."""
    sigma = finite_float("sigma", sigma, 0.0)
    strokes = _check_strokes(strokes)
    if sigma == 0:
        return [s.copy() for s in strokes]
    return [gaussian_filter1d(s, sigma, axis=0, mode="nearest") if len(s) > 1 else s.copy() for s in strokes]


def resample_stroke(stroke: np.ndarray, n: int) -> np.ndarray:
    """Resample one stroke to ``n`` points equally spaced along its arc length (cubic spline)."""
    return resample_curve(stroke, n)


def resample_strokes(strokes: Strokes, n: int) -> list[np.ndarray]:
    """Resample every stroke to ``n`` points (per-stroke, arc-length)."""
    return [resample_curve(s, n) for s in _check_strokes(strokes)]


def render_image(
    strokes: Strokes,
    size: int = 28,
    line_width: float = 2.0,
    margin: int = 2,
    supersample: int = 8,
) -> np.ndarray:
    """Render strokes to a ``(size, size)`` float image in [0, 1] (white ink on black).

    The pipeline of 5.6.1: the strokes' bounding box is padded to a square (the character is
    centred in it), drawn with a pen ``line_width`` output pixels wide at ``supersample``
    times the resolution, and area-resized (box filter) to ``size`` x ``size``; ``margin``
    output pixels are left free of ink on each side (the pen's half width included, so the
    stroke centre lines span ``size - 2 margin - line_width`` pixels). y points up in the strokes and the image's top
    row is the highest y.
    """
    strokes = _check_strokes(strokes)
    size, margin = integer("size", size, 4), integer("margin", margin, 0)
    if 2 * margin >= size:
        raise ValueError(f"need size >= 4 and 0 <= margin < size / 2, got size={size}, margin={margin}")
    line_width = finite_float("line_width", line_width, 0.0, strict=True)
    supersample = integer("supersample", supersample, 1)
    pts = np.concatenate(strokes)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2.0
    extent = float((hi - lo).max())
    big = size * supersample
    inner = (size - 2 * margin - line_width) * supersample
    if inner <= 0:
        raise ValueError(f"line_width {line_width} leaves no room inside size {size} with margin {margin}")
    scale = inner / extent if extent > 0 else 1.0
    canvas = Image.new("L", (big, big), 0)
    draw = ImageDraw.Draw(canvas)
    width = max(1, int(round(line_width * supersample)))
    radius = width / 2.0
    for s in strokes:
        xy = (s - centre) * scale
        # PIL addresses pixel centres at integers: shift by half a pixel so that the
        # continuous square [0, big)^2 maps onto the canvas without bias.
        px = xy[:, 0] + big / 2.0 - 0.5
        py = big / 2.0 - xy[:, 1] - 0.5
        seq = list(zip(px.tolist(), py.tolist()))
        if len(seq) > 1:
            draw.line(seq, fill=255, width=width, joint="curve")
        for x, y in (seq[0], seq[-1]):  # round caps (PIL lines have square ends)
            draw.ellipse([x - radius, y - radius, x + radius, y + radius], fill=255)
    small = canvas.resize((size, size), resample=Image.BOX)
    return np.asarray(small, dtype=np.float64) / 255.0
