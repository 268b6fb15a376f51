"""Copying and closing the envs' renderers.

A live renderer holds an OpenGL context, which cannot be pickled or deep-copied; the envs that
copy their whole state (every one but those built on ``EzPickle``, whose copies are rebuilt from
the constructor arguments) leave it out, and the copy renders with a fresh one. gymnasium's
``MujocoRenderer.close`` closes its viewers but keeps them, so a later ``render`` drew black
frames with the closed context: :func:`close_mujoco_renderer` forgets them. And it makes its
viewer's context current only when it holds several viewers, so once another renderer (a closed
copy's, say) freed the current context, the env drew black: :func:`render_frame` makes it current
on every call.
"""

from __future__ import annotations

import copy
from typing import Any

__all__ = ["close_mujoco_renderer", "render_frame", "state_without_renderer"]


def _forget_viewers(renderer: Any) -> Any:
    renderer._viewers = {}
    renderer.viewer = None
    return renderer


def state_without_renderer(env: Any) -> dict[str, Any]:
    """``env.__dict__`` for ``__getstate__``, with ``_renderer`` None and ``mujoco_renderer`` viewer-free."""
    state = env.__dict__.copy()
    if state.get("_renderer") is not None:
        state["_renderer"] = None
    if state.get("mujoco_renderer") is not None:
        # a shallow copy keeps the model, data, camera and size settings
        state["mujoco_renderer"] = _forget_viewers(copy.copy(state["mujoco_renderer"]))
    return state


def close_mujoco_renderer(renderer: Any) -> None:
    """Close and forget a ``MujocoRenderer``'s viewers: the next ``render`` opens a new context."""
    if renderer is None:
        return
    renderer.close()
    _forget_viewers(renderer)


def render_frame(renderer: Any, render_mode: str) -> Any:
    """``renderer.render(render_mode)`` with the viewer's own GL context made current first."""
    viewer = renderer._viewers.get(render_mode)
    if viewer is not None:
        viewer.make_context_current()
    return renderer.render(render_mode)
