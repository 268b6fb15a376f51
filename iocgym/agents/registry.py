"""The agent registry: names -> factories, with third-party agents from entry points.

Register an agent in code::

    from iocgym.agents import register
    register("my-ioc", MyIOC, protocols=("CostToGoLearner",), description="...")

or from your own package, in its ``setup.cfg``::

    [options.entry_points]
    iocgym.agents =
        my-ioc = my_package:register_agents

where ``register_agents()`` calls :func:`register`. Entry points are loaded the first time the
registry is read, so ``iocgym agents`` and ``iocgym bench NAME`` list them beside ours. A plug-in
that fails to import or to register is skipped with a :class:`PluginLoadWarning` (see
:func:`plugin_errors`); the other agents stay available.
"""

from __future__ import annotations

import inspect
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import import_module, metadata
from typing import Any, Callable

from iocgym.agents.protocols import PROTOCOLS

ENTRY_POINT_GROUP = "iocgym.agents"
#: what an agent name may look like: no spaces, commas or colons (``--agents a,b`` splits at commas)
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


class AgentImportError(ImportError, ValueError):
    """A registered factory (``"module:attr"``) cannot be imported."""


class PluginLoadWarning(UserWarning):
    """An ``iocgym.agents`` entry point failed to load; its agents are skipped."""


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
        source: who registered it: ``"iocgym"``, the distribution a plug-in names, or by default
            the top-level package of the factory (``"__main__"`` for a class defined in a script).
    """

    name: str
    factory: Callable[..., Any] | str
    protocols: tuple[str, ...]
    description: str = ""
    defaults: dict[str, Any] = field(default_factory=dict)
    source: str = "iocgym"
    quick_defaults: dict[str, Any] = field(default_factory=dict)

    def resolve(self) -> Callable[..., Any]:
        """The factory itself, importing a ``"module:attr"`` string.

        Raises:
            AgentImportError: the module cannot be imported (also an ``ImportError``).
            ValueError: the module has no such attribute, or it is not callable.
        """
        if callable(self.factory):
            return self.factory
        module, _, attr = self.factory.partition(":")
        where = f"agent {self.name!r} (factory {self.factory!r}, registered by {self.source})"
        try:
            mod = import_module(module)
        except ImportError as exc:
            raise AgentImportError(f"{where} cannot be imported: {type(exc).__name__}: {exc}",
                                   name=exc.name, path=exc.path) from exc
        try:
            obj = getattr(mod, attr)
        except AttributeError:
            raise ValueError(f"{where}: module {module!r} has no attribute {attr!r}") from None
        if not callable(obj):
            raise ValueError(f"{where}: {self.factory!r} is a {type(obj).__name__}, not a class or callable")
        return obj


_REGISTRY: dict[str, AgentSpec] = {}
_entry_points_loaded = False
_loading_plugin: str | None = None  # the distribution whose entry-point hook is running
#: names registered (or replaced) by entry-point hooks -> the spec they replaced (None: new)
_plugin_added: dict[str, AgentSpec | None] = {}
#: entry point ("name = value (dist)") -> why it failed to load
_plugin_errors: dict[str, str] = {}


def _check_name(name: Any) -> str:
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise ValueError(f"agent name must be a non-empty string of letters, digits and '-', '_', '.', '+' "
                         f"starting with a letter or digit (e.g. 'my-ioc'), got {name!r}")
    return name


def _check_kwargs(what: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ValueError(f"{what} must be a dict of keyword arguments (str keys) or None, got {value!r}")
    return dict(value)


def register(
    name: str,
    factory: Callable[..., Any] | str,
    protocols: tuple[str, ...] | list[str] = (),
    description: str = "",
    defaults: dict[str, Any] | None = None,
    source: str | None = None,
    overwrite: bool = False,
    quick_defaults: dict[str, Any] | None = None,
) -> AgentSpec:
    """Add an agent to the registry and return its spec.

    ``source`` (shown by ``iocgym agents`` and in error messages) defaults to the distribution of
    the entry-point plug-in whose hook is registering, else to the top-level package of the
    factory: ``"iocgym"`` for the built-in agents, ``"my_pkg"`` for ``"my_pkg.agents:MyIOC"`` or a
    class of ``my_pkg``, ``"__main__"`` for a class defined in the running script.

    Raises:
        ValueError: the name is taken (unless ``overwrite``) or malformed, a protocol is unknown,
            the factory is neither callable nor a ``"module:attr"`` string, or an argument has
            the wrong type.
    """
    _check_name(name)
    if isinstance(factory, str):
        module, sep, attr = factory.partition(":")
        if not (sep and module and attr):
            raise ValueError(f"factory string must be 'module:attr' (e.g. 'my_package.agents:MyIOC'), got {factory!r}")
    elif not callable(factory):
        raise ValueError(f"factory must be a class, a callable or a 'module:attr' string, got {factory!r}")
    if isinstance(protocols, str) or not isinstance(protocols, (tuple, list, set, frozenset)):
        raise ValueError(f"protocols must be a tuple or list of protocol names (e.g. ('Policy',)), got {protocols!r}")
    unknown = [p for p in protocols if not isinstance(p, str) or p not in PROTOCOLS]
    if unknown:
        raise ValueError(f"unknown protocol(s) {unknown}; allowed: {sorted(PROTOCOLS)}")
    if source is None:
        source = _loading_plugin or _factory_package(factory)
    for what, value in (("description", description), ("source", source)):
        if not isinstance(value, str):
            raise ValueError(f"{what} must be a string, got {value!r}")
    defaults = _check_kwargs("defaults", defaults)
    quick_defaults = _check_kwargs("quick_defaults", quick_defaults)
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"agent {name!r} is already registered (by {_REGISTRY[name].source}); "
                         "pick another name or pass overwrite=True")
    spec = AgentSpec(name, factory, tuple(protocols), description, defaults, source, quick_defaults)
    _REGISTRY[name] = spec
    return spec


def _factory_package(factory: Callable[..., Any] | str) -> str:
    """The top-level package a factory comes from (its ``"module:attr"`` string or its ``__module__``;
    a :func:`functools.partial`'s function's)."""
    factory = getattr(factory, "func", factory) if not isinstance(factory, str) else factory
    module = factory.partition(":")[0] if isinstance(factory, str) else getattr(factory, "__module__", None)
    return module.split(".")[0] if isinstance(module, str) and module else "unknown"


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    try:
        eps = list(metadata.entry_points(group=ENTRY_POINT_GROUP))
    except Exception as exc:  # unreadable metadata of some installed distribution
        _plugin_failed(f"{ENTRY_POINT_GROUP} entry points", exc)
        return
    for ep in eps:
        dist = getattr(getattr(ep, "dist", None), "name", None)
        label = f"{ep.name} = {ep.value}" + (f" (from {dist})" if dist else "")
        before = dict(_REGISTRY)
        global _loading_plugin
        _loading_plugin = dist or ep.name  # the default source of what this plug-in registers
        try:
            hook = ep.load()
            if callable(hook):
                hook()
        except Exception as exc:  # one broken plug-in must not take the registry down
            _roll_back(before, ep.value.partition(":")[0].split(".")[0])
            _plugin_failed(label, exc)
        finally:
            _loading_plugin = None
            for name, spec in _REGISTRY.items():
                if before.get(name) is not spec:
                    _plugin_added.setdefault(name, before.get(name))


def _roll_back(before: dict[str, AgentSpec], package: str) -> None:
    """Undo what a failed plug-in hook registered from its own ``package`` (so it loads whole or not
    at all): its new names are dropped and the specs it overwrote restored. Agents that modules of
    other packages registered meanwhile (imported by the hook) stay."""
    for name in list(_REGISTRY):
        spec = _REGISTRY[name]
        if before.get(name) is spec or _factory_package(spec.factory) != package:
            continue
        if name in before:
            _REGISTRY[name] = before[name]
        else:
            del _REGISTRY[name]


def _plugin_failed(label: str, exc: BaseException) -> None:
    message = f"{type(exc).__name__}: {exc}"
    _plugin_errors[label] = message
    warnings.warn(f"iocgym: agent plug-in {label} failed to load and is skipped (with every agent it had "
                  f"registered before the error): {message}",
                  PluginLoadWarning, stacklevel=3)


def load_entry_points(force: bool = False) -> None:
    """Load third-party agents from the ``iocgym.agents`` entry-point group.

    ``force`` reloads them: the agents the plug-ins registered are dropped first (and any spec
    they replaced restored), so their hooks may register the same names again.
    """
    global _entry_points_loaded
    if force:
        for name, previous in _plugin_added.items():
            if previous is None:
                _REGISTRY.pop(name, None)
            else:
                _REGISTRY[name] = previous
        _plugin_added.clear()
        _plugin_errors.clear()
        _entry_points_loaded = False
    _load_entry_points()


def plugin_errors() -> dict[str, str]:
    """Entry points that failed to load (``"name = module:attr (from dist)"`` -> the error)."""
    _load_entry_points()
    return dict(_plugin_errors)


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
    if not isinstance(name, str) or name not in _REGISTRY:
        failed = f"; plug-ins that failed to load: {', '.join(_plugin_errors)}" if _plugin_errors else ""
        raise ValueError(f"unknown agent {name!r}; registered: {', '.join(sorted(_REGISTRY))}{failed}")
    return _REGISTRY[name]


def make(name: str, quick: bool = False, **kwargs: Any) -> Any:
    """Build the agent ``name``: its defaults, then (if ``quick``) its quick defaults, then ``kwargs``.

    Raises:
        ValueError: unknown name, a factory that cannot be imported, or keyword arguments the
            factory does not take (the message lists those it does).
    """
    spec = get_spec(name)
    params = {**spec.defaults, **(spec.quick_defaults if quick else {}), **kwargs}
    factory = spec.resolve()
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # some builtins and C types have none
        signature = None
    if signature is not None:
        try:
            signature.bind(**params)
        except TypeError as exc:
            names = [p.name for p in signature.parameters.values()
                     if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
            raise ValueError(f"cannot make agent {name!r}: {exc}; its parameters: {', '.join(names) or 'none'}") from None
    try:
        return factory(**params)
    except Exception as exc:
        if hasattr(exc, "add_note"):  # Python >= 3.11
            exc.add_note(f"while making agent {name!r} (registered by {spec.source})")
        raise
