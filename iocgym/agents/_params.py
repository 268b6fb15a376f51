"""scikit-learn's parameter interface for estimators that list their constructor arguments."""

from __future__ import annotations

from typing import Any, TypeVar

_Estimator = TypeVar("_Estimator", bound="ParamsMixin")


class ParamsMixin:
    """``get_params`` / ``set_params`` over the constructor arguments named in ``_PARAMS``.

    The scikit-learn convention (hyperparameters stored unchanged by ``__init__``), so
    ``sklearn.base.clone`` and grid searches work on the estimator.
    """

    _PARAMS: tuple[str, ...] = ()

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor arguments (scikit-learn convention)."""
        return {k: getattr(self, k) for k in self._PARAMS}

    def set_params(self: _Estimator, **params: Any) -> _Estimator:
        """Set constructor arguments; an unknown name is a ValueError listing the allowed ones."""
        for k in params:
            if k not in self._PARAMS:
                raise ValueError(f"unknown parameter {k!r}; allowed: {', '.join(self._PARAMS)}")
        for k, v in params.items():
            setattr(self, k, v)
        return self
