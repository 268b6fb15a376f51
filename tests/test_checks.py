"""iocgym.core.checks: the argument checks every layer shares (one ValueError naming the argument)."""

import numpy as np
import pytest

from iocgym.core.checks import finite_float, integer, random_state


def test_finite_float_and_integer_accept_numbers_and_refuse_the_rest():
    assert finite_float("x", "0.5") == 0.5 and finite_float("x", np.float32(2), 0.0, strict=True) == 2.0
    for bad in (None, True, "abc", float("nan"), float("inf"), 10**400):
        with pytest.raises(ValueError, match="x must be a finite number"):
            finite_float("x", bad)
    with pytest.raises(ValueError, match="x must be a finite number > 0, got 0"):
        finite_float("x", 0, 0.0, strict=True)
    assert integer("n", 200.0) == 200 and integer("n", np.array(3)) == 3 and integer("n", np.int64(0), 0) == 0
    for bad in (True, "3", 2.5, float("nan")):
        with pytest.raises(ValueError, match="n must be an integer"):
            integer("n", bad)
    with pytest.raises(ValueError, match="n must be an integer, got 200.0"):
        integer("n", 200.0, allow_float=False)


def test_random_state_accepts_what_numpy_seeds_with():
    gen, seq = np.random.default_rng(1), np.random.SeedSequence(2)
    for ok in (None, 0, 7, np.int64(3), [1, 2], (0, 5), gen, seq):
        assert random_state("random_state", ok) is ok
        np.random.default_rng(ok)  # and numpy agrees
    for bad in ("abc", -1, 1.5, True, [1, -2], [], [1.0], {"a": 1}):
        with pytest.raises(ValueError, match="random_state must be None, an integer >= 0"):
            random_state("random_state", bad)
