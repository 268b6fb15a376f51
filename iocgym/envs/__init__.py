"""Gymnasium environments of iocgym (one environment per module).

Each entry of :data:`ENV_SPECS` is registered under the ``iocgym/`` namespace by
:func:`register_envs`, which ``import iocgym`` calls. Entry points are strings, so nothing
heavy is imported until ``gymnasium.make``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium


@dataclass(frozen=True)
class EnvSpec:
    """What :func:`register_envs` needs to register one environment."""

    id: str
    entry_point: str
    description: str
    thesis_section: str
    max_episode_steps: int | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)


ENV_SPECS: list[EnvSpec] = [
    # One line per environment; keep sorted by thesis section.
    EnvSpec("iocgym/AllegroPenWriting-v0", "iocgym.envs.allegro_pen_writing:AllegroPenWritingEnv", "16-DOF Allegro hand writes with a pen held by thumb, index and middle finger (virtual-frame grasp)", "3.6.2"),
]


def register_envs() -> None:
    """Register every :data:`ENV_SPECS` entry with gymnasium (idempotent)."""
    for spec in ENV_SPECS:
        if spec.id in gymnasium.registry:
            continue
        gymnasium.register(
            id=spec.id,
            entry_point=spec.entry_point,
            max_episode_steps=spec.max_episode_steps,
            kwargs=dict(spec.kwargs),
        )


def env_ids() -> list[str]:
    """The ids of all iocgym environments, in registration order."""
    return [spec.id for spec in ENV_SPECS]
