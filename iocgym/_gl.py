"""MuJoCo's rendering back-end default, set before ``mujoco`` is first imported."""

from __future__ import annotations

import os
import sys


def default_mujoco_gl() -> None:
    """On Linux, render offscreen with EGL unless ``MUJOCO_GL`` says otherwise (``osmesa`` for
    software rendering, ``glfw`` for a window). Elsewhere nothing is set: MuJoCo accepts ``egl``
    only on Linux (on macOS and Windows it refuses to import with it) and picks the platform's own
    back-end."""
    if sys.platform.startswith("linux"):
        os.environ.setdefault("MUJOCO_GL", "egl")
