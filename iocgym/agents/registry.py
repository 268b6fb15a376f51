"""The agent registry: names -> factories, with third-party agents from entry points.

Register an agent in code::

    from iocgym.agents import register
    register("my-ioc", MyIOC, protocols=("CostToGoLearner",), description="...")

or from your own package, in its ``setup.cfg``::

    [options.entry_points]
    iocgym.agents =
        my-ioc = my_package:register_agents

where ``register_agents()`` calls :func:`register`. Entry points are loaded the first time the
registry is read, so ``iocgym agents`` and ``iocgym bench NAME`` list them beside ours.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import import_module, metadata
from typing import Any, Callable

from iocgym.agents.protocols import PROTOCOLS

ENTRY_POINT_GROUP = "iocgym.agents"


@dataclass(frozen=True)
class AgentSpec:
    """One registered agent.

    Attributes:
        name: the registry key (lower-case, dashes).
        factory: a class or callable, or a ``"module:attr"`` string imported on first use.
        protocols: names from :data:`iocgym.agents.protocols.PROTOCOLS` the agent implements.
        description: one line shown by ``iocgym agents``.
        defaults: keyword arguments passed to the factory unless overridden.
        quick_defaults: keyword arguments added on top of ``defaults`` in ``--quick`` (CI) runs.
        source: ``"iocgym"`` or the distribution that registered it.
    """

    name: str
    factory: Callable[..., Any] | str
    protocols: tuple[str, ...]
    description: str = ""
    defaults: dict[str, Any] = field(default_factory=dict)
    source: str = "iocgym"
    quick_defaults: dict[str, Any] = field(default_factory=dict)

    def resolve(self) -> Callable[..., Any]:
        if callable(self.factory):
            return self.factory
        module, _, attr = self.factory.partition(":")
        return getattr(import_module(module), attr)


_REGISTRY: dict[str, AgentSpec] = {}
_entry_points_loaded = False


def register(
    name: str,
    factory: Callable[..., Any] | str,
    protocols: tuple[str, ...] | list[str] = (),
    description: str = "",
    defaults: dict[str, Any] | None = None,
    source: str = "iocgym",
    overwrite: bool = False,
    quick_defaults: dict[str, Any] | None = None,
) -> AgentSpec:
    """Add an agent to the registry and return its spec.

    Raises:
        ValueError: the name is taken (unless ``overwrite``) or a protocol is unknown.
    """
    unknown = [p for p in protocols if p not in PROTOCOLS]
    if unknown:
        raise ValueError(f"unknown protocol(s) {unknown}; allowed: {sorted(PROTOCOLS)}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"agent {name!r} is already registered (by {_REGISTRY[name].source})")
    spec = AgentSpec(
        name, factory, tuple(protocols), description, dict(defaults or {}), source, dict(quick_defaults or {})
    )
    _REGISTRY[name] = spec
    return spec


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        hook = ep.load()
        if callable(hook):
            hook()


def load_entry_points(force: bool = False) -> None:
    """Load third-party agents from the ``iocgym.agents`` entry-point group."""
    global _entry_points_loaded
    if force:
        _entry_points_loaded = False
    _load_entry_points()


def agent_specs(protocol: str | None = None) -> list[AgentSpec]:
    """All registered agents, optionally only those implementing ``protocol``."""
    _load_entry_points()
    if protocol is not None and protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; allowed: {sorted(PROTOCOLS)}")
    specs = list(_REGISTRY.values())
    return [s for s in specs if protocol is None or protocol in s.protocols]


def get_spec(name: str) -> AgentSpec:
    """The spec of ``name``; a ValueError lists the registered names otherwise."""
    _load_entry_points()
    if name not in _REGISTRY:
        raise ValueError(f"unknown agent {name!r}; registered: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


def make(name: str, quick: bool = False, **kwargs: Any) -> Any:
    """Build the agent ``name``: its defaults, then (if ``quick``) its quick defaults, then ``kwargs``."""
    spec = get_spec(name)
    params = {**spec.defaults, **(spec.quick_defaults if quick else {}), **kwargs}
    return spec.resolve()(**params)
