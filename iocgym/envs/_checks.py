"""Argument checks shared by the iocgym environments (each raises a ``ValueError`` that names the
argument, what it got and what is allowed)."""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from numbers import Integral
from typing import Any

import numpy as np

from iocgym.core.checks import finite_float, integer

__all__ = ["check_action", "check_camera", "check_render_args", "finite_float", "has_display", "is_finite_number",
           "reset_options", "whole_number"]


def whole_number(name: str, value: Any, minimum: int | None = None, unit: str = "") -> int:
    """``int(value)`` if it is a whole number (``200`` or ``200.0``; ``>= minimum`` if given), else a
    ``ValueError`` such as ``"horizon must be a whole number >= 2, got 2.7"`` (``unit`` follows
    "a whole number" in the message)."""
    return integer(name, value, minimum, noun=f"a whole number{unit}")


def is_finite_number(value: Any) -> bool:
    """Whether ``value`` is one finite real number (a Python or numpy scalar, or a 0-d array); None, a
    string, a bool or a sequence is not (``np.isfinite`` raises a TypeError for None or a string,
    where the constructors' checks must raise their ValueError)."""
    if value is None or isinstance(value, (str, bytes, bool, np.bool_)):
        return False
    try:
        arr = np.asarray(value)
    except Exception:  # an object numpy cannot hold
        return False
    return arr.ndim == 0 and arr.dtype.kind in "iuf" and bool(np.isfinite(arr))


def has_display() -> bool:
    """Whether a window can be opened: always off Linux, else when ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_action(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as a float64 array of ``shape``; a wrong shape, or NaN / infinite entries, is a
    ``ValueError`` saying which."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be a numeric array of shape {shape}, got {action!r}") from None
    if a.shape != tuple(shape):
        raise ValueError(f"action must have shape {tuple(shape)}, got {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"action contains NaN or infinite values at index {bad.tolist()}: {a.tolist()}; "
                         "actions must be finite")
    return a


def reset_options(options: Any) -> dict[str, Any]:
    """A copy of ``reset``'s ``options`` (``None``: no options); anything but a dict is a ``ValueError``."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"options must be a dict (or None), got {type(options).__name__} {options!r}")
    return dict(options)


def check_render_args(render_mode: str | None, render_modes: Sequence[str], width: Any, height: Any,
                      height_name: str = "height") -> None:
    """``render_mode`` is None or one of ``render_modes``; the frame size is positive whole pixels;
    ``"human"`` (a GLFW window) needs a display: without one GLFW aborts the process in C, so this
    raises a ``RuntimeError`` first."""
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode must be one of {list(render_modes)} or None, got {render_mode!r}")
    if render_mode == "human" and not has_display():
        raise RuntimeError("render_mode='human' opens a window and needs a display (DISPLAY and WAYLAND_DISPLAY "
                           "are unset); render offscreen with render_mode='rgb_array'")
    if render_mode == "human" and sys.platform.startswith("linux") and not _glfw_can_start():
        raise RuntimeError(f"render_mode='human' opens a window, but GLFW cannot reach the display "
                           f"{os.environ.get('DISPLAY') or os.environ.get('WAYLAND_DISPLAY')!r} (a stale DISPLAY?); "
                           "render offscreen with render_mode='rgb_array'")
    for name, v in (("width", width), (height_name, height)):
        if isinstance(v, bool) or not isinstance(v, Integral) or v < 1:
            raise ValueError(f"{name} must be a whole number of pixels >= 1, got {v!r}")


def _glfw_can_start() -> bool:
    """Whether GLFW initializes (reaches the display server); without a server behind ``DISPLAY``
    it fails, where a later window would abort the process."""
    try:
        import glfw
    except ImportError:  # no GLFW: MuJoCo's viewer says so itself
        return True
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pyGLFW warns with the X11 error it then returns as False
        return bool(glfw.init())


def check_camera(model: Any, camera_name: str | None) -> None:
    """``camera_name`` is None (the free camera) or a camera of the MuJoCo ``model``. MuJoCo's
    renderers read an unknown name as the free camera without a word; this raises instead."""
    if camera_name is None:
        return
    import mujoco

    if not isinstance(camera_name, str) or mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name) < 0:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise ValueError(f"camera_name must be None (the free camera) or one of {names}, got {camera_name!r}")
