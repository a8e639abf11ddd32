"""Argument checks: one set of validators, each raising `PbviError` with a one-line message.

Every message names the argument, the value it got and what is allowed, e.g.
`delta must be in (0, 1), got 1.0` or `epochs must be an integer >= 1, got 0`. Each check returns
the value converted (an `int`, a `float`, a float64 array), so a caller checks and converts in
one line: `n = check_integer("n", n, minimum=1)`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike

from pbvi_bench.errors import PbviError

__all__ = [
    "check_choice",
    "check_flag",
    "check_folder",
    "check_integer",
    "check_number",
    "check_probability",
    "check_seeds",
    "finite_array",
]

T = TypeVar("T")


def _shown(value: object) -> str:
    """`repr(value)`, with numpy scalars shown as the Python number they hold (`5`, not `np.int64(5)`)."""
    return repr(value.item()) if isinstance(value, np.generic) else repr(value)


def _short_repr(value: object, limit: int = 80) -> str:
    """`repr(value)` on one line, cut to about `limit` characters."""
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_integer(name: str, value: object, *, minimum: int) -> int:
    """`value` as an `int`, unless it is not an integer >= `minimum`.

    Args:
        name: the argument's name, as the message shows it.
        value: what the caller passed; a Python or numpy integer (bools are refused).
        minimum: the smallest allowed value.

    Returns:
        `int(value)`.

    Raises:
        PbviError: e.g. `epochs must be an integer >= 1, got 0` (also for 2.5, "3" or True).
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise PbviError(f"{name} must be an integer >= {minimum}, got {_shown(value)}")
    return int(value)


def _allowed_range(
    minimum: float | None, maximum: float | None, above: float | None, below: float | None
) -> str:
    """The allowed range in words: `in [0, 1]`, `in (0, 1)`, `> 0`, `<= 5`, or "" for any number."""
    lower = ("[", minimum) if minimum is not None else ("(", above) if above is not None else None
    upper = ("]", maximum) if maximum is not None else (")", below) if below is not None else None
    if lower and upper:
        return f"in {lower[0]}{lower[1]:g}, {upper[1]:g}{upper[0]}"
    if lower:
        return f"{'>=' if minimum is not None else '>'} {lower[1]:g}"
    if upper:
        return f"{'<=' if maximum is not None else '<'} {upper[1]:g}"
    return ""


def check_number(
    name: str,
    value: object,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    above: float | None = None,
    below: float | None = None,
    finite: bool = True,
) -> float:
    """`value` as a `float`, unless it is not a real number in the allowed range.

    Args:
        name: the argument's name, as the message shows it.
        value: what the caller passed; a Python or numpy int or float (bools are refused).
        minimum: the smallest allowed value, or None.
        maximum: the largest allowed value, or None.
        above: a lower bound the value must exceed, or None (not with `minimum`).
        below: an upper bound the value must stay under, or None (not with `maximum`).
        finite: refuse inf and -inf; NaN is refused either way.

    Returns:
        `float(value)`.

    Raises:
        PbviError: one of `q must be a real number in [0, 1], got '0.2' (str)`,
            `sigma_max must be finite (no NaN or inf), got inf` (with `finite=False`:
            `c must not be NaN, got nan`) and `delta must be in (0, 1), got 1.0`.
        TypeError: when both bounds of one side are given.
    """
    if (minimum is not None and above is not None) or (maximum is not None and below is not None):
        raise TypeError("pass at most one lower bound (minimum, above) and one upper (maximum, below)")
    allowed = _allowed_range(minimum, maximum, above, below)
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        number = f"a real number {allowed}" if allowed else "a real number"
        raise PbviError(f"{name} must be {number}, got {_shown(value)} ({type(value).__name__})")
    number = float(value)
    if finite and not math.isfinite(number):
        raise PbviError(f"{name} must be finite (no NaN or inf), got {number!r}")
    if math.isnan(number):
        raise PbviError(f"{name} must not be NaN, got {number!r}")
    if (
        (minimum is not None and number < minimum)
        or (above is not None and number <= above)
        or (maximum is not None and number > maximum)
        or (below is not None and number >= below)
    ):
        raise PbviError(f"{name} must be {allowed}, got {_shown(value)}")
    return number


def check_probability(name: str, value: object, *, open_interval: bool = False) -> float:
    """`value` as a `float`, unless it is not a number in [0, 1] (in (0, 1) with `open_interval`).

    Args:
        name: the argument's name, as the message shows it.
        value: what the caller passed.
        open_interval: refuse 0 and 1 too (a confidence level or a delta).

    Returns:
        `float(value)`.

    Raises:
        PbviError: e.g. `empirical_risk must be in [0, 1], got 1.5`, `delta must be in (0, 1), got 1.0`.
    """
    if open_interval:
        return check_number(name, value, above=0.0, below=1.0)
    return check_number(name, value, minimum=0.0, maximum=1.0)


def check_flag(name: str, value: object) -> bool:
    """`value`, unless it is not a bool.

    Raises:
        PbviError: e.g. `closed_form_kl must be true or false, got 'yes'`.
    """
    if not isinstance(value, bool):
        raise PbviError(f"{name} must be true or false, got {_shown(value)}")
    return value


def check_seeds(name: str, seeds: object) -> tuple[int, ...]:
    """`seeds` as a tuple of ints, unless it is not a non-empty list (any iterable but a string) of distinct integers ≥ 0.

    Raises:
        PbviError: e.g. `seeds must be a non-empty list of distinct integers >= 0, got [0, 1, 0]
            (repeated: [0])`.
    """
    if not isinstance(seeds, str | bytes) and isinstance(seeds, Iterable):
        seeds = list(seeds)
    problem = f"{name} must be a non-empty list of distinct integers >= 0, got {_short_repr(seeds)}"
    if not isinstance(seeds, list) or not seeds:
        raise PbviError(problem)
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise PbviError(f"{problem} ({_short_repr(seed)} is not an integer >= 0)")
    repeated = sorted({int(seed) for seed in seeds if seeds.count(seed) > 1})
    if repeated:
        raise PbviError(f"{problem} (repeated: {repeated})")
    return tuple(int(seed) for seed in seeds)


def check_choice(name: str, value: T, allowed: Iterable[object]) -> T:
    """`value`, unless it is not one of `allowed`.

    For names a user types (task ids, policies), `pbvi_bench.errors.unknown_name` also suggests
    the closest allowed one.

    Raises:
        PbviError: e.g. `actions must be one of ['sampled', 'executed'], got 'mean'`.
    """
    allowed = list(allowed)
    if value not in allowed:
        raise PbviError(f"{name} must be one of {allowed!r}, got {value!r}")
    return value


def finite_array(name: str, value: ArrayLike, *, ndim: int | None = None, min_length: int = 1) -> np.ndarray:
    """`value` as a float64 array, unless it is not numeric, not finite or not of `ndim` dimensions.

    Args:
        name: the argument's name, as the message shows it.
        value: anything `np.asarray` turns into numbers.
        ndim: the required number of dimensions (0 for a single number), or None for any.
        min_length: with `ndim` >= 1, the fewest entries along the first axis.

    Returns:
        The float64 array.

    Raises:
        PbviError: `means must be an array of numbers, got ...`; for a non-finite entry, one
            naming it, its index, the array's shape and how many entries are bad, e.g.
            `values must be finite (no NaN or inf), got -inf at index 2 of an array of shape (3,)
            (1 of 3 entries are NaN or inf)`; `x must be a single number, got shape (2,)`;
            `x must be 1-D with at least 2 value(s), got shape (1,)`.
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as error:
        raise PbviError(f"{name} must be an array of numbers, got {_short_repr(value)}") from error
    bad = ~np.isfinite(array)
    if bad.any():
        if array.ndim == 0:
            # None and strings such as "nan" convert silently; name what the caller passed
            shown = repr(float(array)) if isinstance(value, float | int | np.number) else _short_repr(value)
            raise PbviError(f"{name} must be finite (no NaN or inf), got {shown}")
        index = np.unravel_index(int(np.argmax(bad)), array.shape)
        where = int(index[0]) if array.ndim == 1 else tuple(int(i) for i in index)
        raise PbviError(
            f"{name} must be finite (no NaN or inf), got {float(array[index])!r} at index {where} of an "
            f"array of shape {array.shape} ({int(bad.sum())} of {array.size} entries are NaN or inf)"
        )
    if ndim == 0 and array.ndim != 0:
        raise PbviError(f"{name} must be a single number, got shape {array.shape}")
    if ndim and (array.ndim != ndim or array.shape[0] < min_length):
        raise PbviError(
            f"{name} must be {ndim}-D with at least {min_length} value(s), got shape {array.shape}"
        )
    return array


def check_folder(name: str, path: str | Path) -> Path:
    """`path` as a `Path`, unless it could never be a folder: it is a file, or lies under a file.

    A folder that does not exist yet is allowed (it is created when written to).

    Raises:
        PbviError: e.g. `--out 'runs.txt' is a file; it must be a folder (an existing one or one
            that can be created)`, or `... lies under the file 'runs.txt'; ...`.
    """
    path = Path(path)
    for candidate in (path, *path.parents):
        if candidate.exists() and not candidate.is_dir():
            where = "is a file" if candidate == path else f"lies under the file {str(candidate)!r}"
            raise PbviError(
                f"{name} {str(path)!r} {where}; it must be a folder (an existing one or one that can be created)"
            )
    return path
