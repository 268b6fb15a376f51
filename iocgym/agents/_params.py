"""scikit-learn's parameter interface (``get_params`` / ``set_params``) for iocgym's agents.

The convention every agent follows: the constructor stores each argument unchanged under its
own name (no validation, no conversion, no derived state), ``fit`` (or the first call that needs
them) validates the parameters, and learned attributes end in ``_``. Then
:class:`ParamsMixin` reads the parameter names off the ``__init__`` signature, as
``sklearn.base.BaseEstimator`` does, and ``sklearn.base.clone`` and grid searches work.

This module imports nothing heavy: scikit-learn is imported only when a "not fitted" error is
raised (:func:`not_fitted`).
"""

from __future__ import annotations

import inspect
from contextlib import contextmanager
from typing import Any, Iterator, TypeVar

_Estimator = TypeVar("_Estimator", bound="ParamsMixin")

_NAMES_CACHE = "_iocgym_param_names"
_RESOLVED_FOR = "_resolved_for"


class ParamsMixin:
    """``get_params`` / ``set_params`` over the ``__init__`` parameters (scikit-learn convention).

    The names are those of ``type(self).__init__``'s explicit parameters (``self`` left out);
    a constructor with ``*args`` or ``**kwargs`` is refused with a TypeError (its parameters
    cannot be listed). ``get_params(deep=True)`` also lists ``name__sub`` entries of parameters
    that have ``get_params`` themselves, and ``set_params`` accepts them, as scikit-learn's
    ``BaseEstimator`` does.
    """

    @classmethod
    def _get_param_names(cls) -> tuple[str, ...]:
        """The constructor's parameter names, in signature order (cached per class)."""
        cached = cls.__dict__.get(_NAMES_CACHE)
        if cached is not None:
            return cached
        init = cls.__init__
        if init is object.__init__:
            names: tuple[str, ...] = ()
        else:
            out = []
            for p in inspect.signature(init).parameters.values():
                if p.name == "self":
                    continue
                if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                    star = "*" if p.kind == p.VAR_POSITIONAL else "**"
                    raise TypeError(
                        f"{cls.__name__}.__init__ takes {star}{p.name}: get_params/set_params (and "
                        "sklearn.base.clone) need every constructor argument as an explicit parameter "
                        "stored under its own name"
                    )
                out.append(p.name)
            names = tuple(out)
        setattr(cls, _NAMES_CACHE, names)
        return names

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor arguments (scikit-learn convention); ``deep`` adds ``name__sub`` entries
        of arguments that are estimators themselves."""
        out: dict[str, Any] = {}
        for k in self._get_param_names():
            value = getattr(self, k)
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update((f"{k}__{sub}", v) for sub, v in value.get_params(deep=True).items())
            out[k] = value
        return out

    def set_params(self: _Estimator, **params: Any) -> _Estimator:
        """Set constructor arguments (``name__sub`` sets ``sub`` of the estimator ``name``); an unknown
        name is a ValueError listing the allowed ones. Nothing is set when a name is refused."""
        names = self._get_param_names()
        own: dict[str, Any] = {}
        nested: dict[str, dict[str, Any]] = {}
        for key, value in params.items():
            k, sep, sub = key.partition("__")
            if k not in names:
                raise ValueError(f"unknown parameter {k!r}; allowed: {', '.join(names)}")
            if sep:
                if not hasattr(getattr(self, k), "set_params"):
                    raise ValueError(f"parameter {k!r} is not an estimator, so {key!r} cannot be set")
                nested.setdefault(k, {})[sub] = value
            else:
                own[k] = value
        for k, v in own.items():
            setattr(self, k, v)
        for k, sub_params in nested.items():
            getattr(self, k).set_params(**sub_params)
        self._params_set()
        return self

    def _params_set(self) -> None:
        """Called by :meth:`set_params` after it set parameters: agents that resolve their parameters
        lazily drop what they resolved (even for a parameter set to the same, changed, object)."""
        self.__dict__.pop(_RESOLVED_FOR, None)

    # Lazily resolved parameters (ImpedancePolicy, ModeFilter): what was validated and derived is
    # kept until a parameter is replaced, which a cheap identity check tells on every call.
    def _mark_resolved(self, names: tuple[str, ...]) -> None:
        """Remember the parameter objects ``names`` were resolved from."""
        self.__dict__[_RESOLVED_FOR] = tuple(getattr(self, k) for k in names)

    def _resolved_for_current(self, names: tuple[str, ...]) -> bool:
        """Whether :meth:`_mark_resolved` saw these very objects (a replaced attribute or
        :meth:`set_params` since makes this False; an array changed in place does not)."""
        key = self.__dict__.get(_RESOLVED_FOR)
        if key is None:
            return False
        for seen, k in zip(key, names):
            if seen is not getattr(self, k):
                return False
        return True


@contextmanager
def keep_previous_fit(estimator: Any) -> Iterator[None]:
    """Run a ``fit`` so that, if it raises, the estimator's attributes are put back as they were:
    a refit that fails (a bad parameter found late, bad data) leaves the previous fit intact, and
    a first fit that fails leaves the estimator unfitted. Attributes the fit replaces are
    restored; ``fit`` must replace learned containers rather than change them in place. An
    interrupted fit (KeyboardInterrupt) is undone the same way."""
    saved = dict(estimator.__dict__)
    try:
        yield
    except BaseException:
        estimator.__dict__.clear()
        estimator.__dict__.update(saved)
        raise


def not_fitted(message: str, runtime: bool = False) -> Exception:
    """``sklearn.exceptions.NotFittedError(message)`` (a ValueError and an AttributeError, so that
    ``hasattr`` is False on a property that needs the fit); ``runtime=True``: a subclass that is
    also a RuntimeError, for the agents that raised RuntimeError before."""
    if runtime:
        from iocgym.agents._not_fitted import NotFittedRuntimeError

        return NotFittedRuntimeError(message)
    from sklearn.exceptions import NotFittedError

    return NotFittedError(message)
