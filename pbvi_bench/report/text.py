"""How the report writes numbers, estimates, names and tables."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

from pbvi_bench import leaderboard
from pbvi_bench.paired import PairedEstimate
from pbvi_bench.report.stats import Estimate

__all__ = [
    "DASH",
    "count",
    "format_estimate",
    "format_fraction",
    "format_number",
    "format_paired",
    "format_paper",
    "markdown",
    "short",
    "true_of_set",
]

DASH = "–"
"""A cell without data."""


def format_number(value: float | None) -> str:
    """A number as the report writes it: about 4 significant digits, `–` for None or NaN.

    Examples: 5905.3 -> `5905`, 25.987 -> `25.99`, 0.41234 -> `0.412`, 5e11 -> `5e+11`.
    """
    if value is None or not math.isfinite(float(value)):
        return DASH
    value = float(value)
    magnitude = abs(value)
    if magnitude >= 1e6:
        return f"{value:.3g}"
    if magnitude >= 1000:
        return f"{value:.0f}"
    if magnitude >= 1 or value == 0:
        return f"{value:.4g}"
    return f"{value:.3g}"


def format_estimate(estimate: Estimate | None) -> str:
    """`mean [low, high]`; `value (1 seed)` or `value (same for N seeds)` for a single value; `–` for None."""
    if estimate is None:
        return DASH
    if estimate.count == 1:
        seeds = "1 seed" if estimate.seeds <= 1 else f"same for {estimate.seeds} seeds"
        return f"{format_number(estimate.mean)} ({seeds})"
    return f"{format_number(estimate.mean)} [{format_number(estimate.low)}, {format_number(estimate.high)}]"


def format_paired(value: PairedEstimate | None, *, signed: bool = True) -> str:
    """A paired difference as `+12.3 [-4.5, +30]`; `–` for None."""
    if value is None:
        return DASH
    sign = (lambda v: ("+" if v > 0 else "") + format_number(v)) if signed else format_number
    return f"{sign(value.value)} [{sign(value.low)}, {sign(value.high)}]"


def format_fraction(value: PairedEstimate | None) -> str:
    """A retained fraction as a percentage with its interval, `41% [30%, 52%]`; `–` for None."""
    if value is None:
        return DASH
    return f"{value.value:.0%} [{value.low:.0%}, {value.high:.0%}]"


def format_paper(value: float | None) -> str:
    """A number of the paper as printed there (`70.7`, `-18`, `6943448`, `6.9e+12`); `–` for None."""
    if value is None:
        return DASH
    return str(value) if isinstance(value, int) else f"{value:g}"


def short(env_id: str) -> str:
    """`pbvi/SwimmerHeavy-v0` -> `SwimmerHeavy-v0`."""
    return env_id.split("/", 1)[-1]


def count(number: int, noun: str) -> str:
    """`1 seed`, `3 seeds`."""
    return f"{number} {noun}" if number == 1 else f"{number} {noun}s"


def markdown(records: Sequence[dict[str, object]], columns: Sequence[str]) -> str:
    """A Markdown table of `records` (one dict per row) with these columns, in this order."""
    return leaderboard.markdown_table(pd.DataFrame(list(records), columns=list(columns)))


def true_of_set(rows: pd.DataFrame, column: str) -> str:
    """`k/n`: rows where a boolean column is true, of those where it is set; `–` if none is."""
    values = rows[column].dropna()
    if values.empty:
        return DASH
    return f"{int(sum(bool(v) for v in values))}/{len(values)}"
