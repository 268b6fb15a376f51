"""Argument checks shared by every layer of iocgym: each raises a ``ValueError`` that names the
argument, what it got and what is allowed."""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

__all__ = ["finite_float", "integer", "random_state"]


def finite_float(name: str, value: Any, minimum: float | None = None, strict: bool = False) -> float:
    """``float(value)`` if it is a finite number (``>= minimum``, or ``> minimum`` with ``strict``),
    else a ``ValueError`` such as ``"scale must be a finite number > 0, got None"``. A bool is
    refused (``True`` passed for a gain is a mistake, not 1.0)."""
    bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
    try:
        x = math.nan if isinstance(value, bool) else float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond the float range
        x = math.nan
    if not math.isfinite(x) or (minimum is not None and (x <= minimum if strict else x < minimum)):
        raise ValueError(f"{name} must be a finite number{bound}, got {value!r}")
    return x


def integer(name: str, value: Any, minimum: int | None = None, *, allow_float: bool = True,
            noun: str = "an integer") -> int:
    """``int(value)`` if it is an integer (``>= minimum`` if given), else a ``ValueError`` such as
    ``"horizon must be an integer >= 2, got 2.7"``.

    Python and numpy integers pass; so do integral floats (``200.0``, ``1e5``) unless
    ``allow_float=False``. Bools, strings, NaN and fractions do not. ``noun`` replaces "an integer"
    in the message (``"a whole number of control steps"``).
    """
    if hasattr(value, "ndim") and getattr(value, "ndim") == 0 and hasattr(value, "item"):
        value = value.item()  # a 0-d numpy array holds one number
    if isinstance(value, bool):  # numpy's bool_ is no numbers.Real: refused below
        ok = False
    elif isinstance(value, Integral):
        ok = True
    else:
        ok = allow_float and isinstance(value, Real) and math.isfinite(value) and value == int(value)
    if not ok or (minimum is not None and value < minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise ValueError(f"{name} must be {noun}{bound}, got {value!r}")
    return int(value)


def random_state(name: str, value: Any) -> Any:
    """``value`` if numpy can seed a Generator with it (``None``, an integer >= 0, a sequence of
    them, a ``SeedSequence`` or a ``Generator``), else a ``ValueError`` such as
    ``"random_state must be None, an integer >= 0 or a numpy Generator, got 'abc'"``."""
    import numpy as np

    if value is None or isinstance(value, (np.random.Generator, np.random.SeedSequence)):
        return value
    values = list(value) if isinstance(value, (list, tuple)) and value else [value]
    try:
        ok = all(integer(name, v, 0, allow_float=False) is not None for v in values)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{name} must be None, an integer >= 0 (or a list of them) or a numpy Generator, got {value!r}")
    return value
