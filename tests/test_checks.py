"""Argument checks: the converted values and the one-line messages."""

import math
import re

import numpy as np
import pytest

from pbvi_bench.checks import (
    check_choice,
    check_flag,
    check_integer,
    check_number,
    check_probability,
    check_seeds,
    finite_array,
)
from pbvi_bench.errors import PbviError


def test_good_values_come_back_converted():
    assert check_integer("n", np.int64(3), minimum=1) == 3 and type(check_integer("n", 3, minimum=1)) is int
    assert check_number("x", np.float32(0.5), minimum=0.0) == 0.5
    assert check_number("kl", math.inf, minimum=0.0, finite=False) == math.inf
    assert check_probability("q", 1) == 1.0 and check_probability("delta", 0.05, open_interval=True) == 0.05
    assert check_flag("flag", False) is False
    assert check_choice("over", "tasks", ("shifts", "tasks")) == "tasks"
    assert finite_array("x", [1, 2], ndim=1).dtype == np.float64
    assert check_seeds("seeds", [np.int64(2), 0]) == (2, 0) and type(check_seeds("seeds", (1,))[0]) is int


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: check_integer("epochs", 0, minimum=1), "epochs must be an integer >= 1, got 0"),
        (lambda: check_integer("epochs", True, minimum=1), "epochs must be an integer >= 1, got True"),
        (lambda: check_integer("seed", np.int64(-1), minimum=0), "seed must be an integer >= 0, got -1"),
        (
            lambda: check_number("q", "0.2", minimum=0, maximum=1),
            "q must be a real number in [0, 1], got '0.2' (str)",
        ),
        (lambda: check_number("m", True, above=0), "m must be a real number > 0, got True (bool)"),
        (lambda: check_number("x", None), "x must be a real number, got None (NoneType)"),
        (lambda: check_number("s", math.inf), "s must be finite (no NaN or inf), got inf"),
        (lambda: check_number("c", math.nan, finite=False), "c must not be NaN, got nan"),
        (lambda: check_number("lr", 0, above=0), "lr must be > 0, got 0"),
        (lambda: check_number("c", -0.1, minimum=0), "c must be >= 0, got -0.1"),
        (lambda: check_number("x", 2.0, maximum=1), "x must be <= 1, got 2.0"),
        (lambda: check_number("x", 1.0, below=1), "x must be < 1, got 1.0"),
        (lambda: check_number("p", 1.0, minimum=0, below=1), "p must be in [0, 1), got 1.0"),
        (lambda: check_number("p", 0.0, above=0, maximum=1), "p must be in (0, 1], got 0.0"),
        (lambda: check_probability("risk", 1.5), "risk must be in [0, 1], got 1.5"),
        (lambda: check_probability("delta", 1.0, open_interval=True), "delta must be in (0, 1), got 1.0"),
        (lambda: check_flag("deterministic", "no"), "deterministic must be true or false, got 'no'"),
        (
            lambda: check_choice("over", "envs", ["shifts", "tasks"]),
            "over must be one of ['shifts', 'tasks'], got 'envs'",
        ),
        (
            lambda: check_seeds("seeds", []),
            "seeds must be a non-empty list of distinct integers >= 0, got []",
        ),
        (lambda: check_seeds("seeds", 3), "seeds must be a non-empty list of distinct integers >= 0, got 3"),
        (
            lambda: check_seeds("seeds", [0, -1]),
            "seeds must be a non-empty list of distinct integers >= 0, got [0, -1] (-1 is not an integer >= 0)",
        ),
        (
            lambda: check_seeds("seeds", [True]),
            "seeds must be a non-empty list of distinct integers >= 0, got [True] (True is not an integer >= 0)",
        ),
        (
            lambda: check_seeds("seeds", [1, 0, 1, 0]),
            "seeds must be a non-empty list of distinct integers >= 0, got [1, 0, 1, 0] (repeated: [0, 1])",
        ),
        (lambda: finite_array("x", [1.0, 2.0], ndim=0), "x must be a single number, got shape (2,)"),
        (
            lambda: finite_array("x", [[1.0]], ndim=1),
            "x must be 1-D with at least 1 value(s), got shape (1, 1)",
        ),
        (
            lambda: finite_array("x", [1.0], ndim=1, min_length=2),
            "x must be 1-D with at least 2 value(s), got shape (1,)",
        ),
        (lambda: finite_array("r", None), "r must be finite (no NaN or inf), got None"),
        (
            lambda: finite_array("v", [1.0, math.nan, math.inf]),
            "v must be finite (no NaN or inf), got nan at index 1 of an array of shape (3,) "
            "(2 of 3 entries are NaN or inf)",
        ),
    ],
)
def test_bad_values_raise_one_line_naming_the_value_and_what_is_allowed(call, message):
    with pytest.raises(PbviError, match=f"^{re.escape(message)}$"):
        call()


def test_two_bounds_on_one_side_are_a_programming_error():
    with pytest.raises(TypeError, match="at most one lower bound"):
        check_number("x", 1.0, minimum=0, above=0)
