"""Agents: thesis methods, baselines, their protocols and the registry.

Built-in agents are registered in :mod:`iocgym.agents._builtin` by import path, so importing
this package stays cheap; each agent module is imported only when the agent is made.
"""

from iocgym.agents.protocols import (
    PROTOCOLS,
    CostLearner,
    CostToGoLearner,
    ImageToMotion,
    PassiveDynamics,
    Policy,
    TrajectoryLearner,
    TrajectoryPredictor,
)
from iocgym.agents.registry import (
    AgentImportError,
    AgentSpec,
    PluginLoadWarning,
    agent_specs,
    get_spec,
    load_entry_points,
    make,
    plugin_errors,
    register,
)
from iocgym.agents import _builtin  # noqa: F401  (registers the built-in agents)

__all__ = [
    "PROTOCOLS",
    "AgentImportError",
    "AgentSpec",
    "CostLearner",
    "CostToGoLearner",
    "ImageToMotion",
    "PassiveDynamics",
    "Policy",
    "PluginLoadWarning",
    "TrajectoryLearner",
    "TrajectoryPredictor",
    "agent_specs",
    "get_spec",
    "load_entry_points",
    "make",
    "plugin_errors",
    "register",
    "CEMTrajectoryOptimizer",
]


def __getattr__(name: str):
    # lazily, so that importing the package stays cheap
    if name == "CEMTrajectoryOptimizer":
        from iocgym.agents.cem_trajectory_optimizer import CEMTrajectoryOptimizer

        return CEMTrajectoryOptimizer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
