"""The report's statistics: a column's mean across seeds with a 95% bootstrap interval, and a ratio of two.

Each seed counts once (`pbvi_bench.stats.seed_values`: the mean of that seed's rows) and the
interval is `pbvi_bench.stats.bootstrap_ci` of those values with the fixed seed `BOOTSTRAP_SEED`,
as in `pbvi_bench.stats.aggregate`; a ratio of two groups' means has `pbvi_bench.stats.ratio_ci`'s
interval (the two groups' seeds resampled independently).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pbvi_bench.stats import bootstrap_ci, ratio_ci, seed_values

__all__ = ["BOOTSTRAP_SEED", "Estimate", "estimate", "from_aggregate", "ratio_estimate"]

BOOTSTRAP_SEED = 0
"""Seed of every bootstrap interval in the report (the same as `pbvi_bench.stats.aggregate`'s)."""


@dataclass(frozen=True)
class Estimate:
    """A metric across seeds.

    Attributes:
        mean: mean of the values.
        low: lower end of the 95% percentile-bootstrap interval of the mean.
        high: upper end of that interval.
        count: number of values (one per seed; one for a deterministic untrained policy).
        seeds: number of distinct seeds among the rows.
    """

    mean: float
    low: float
    high: float
    count: int
    seeds: int

    def overlaps(self, other: Estimate) -> bool:
        """Whether the two intervals share a point; an estimate without an interval (n < 2) overlaps all."""
        if any(math.isnan(v) for v in (self.low, self.high, other.low, other.high)):
            return True
        return self.low <= other.high and other.low <= self.high


def _present_seed_values(rows: pd.DataFrame, column: str) -> tuple[np.ndarray, int] | None:
    """`seed_values` of the rows with a value in `column`; None when none has one."""
    present = rows[pd.to_numeric(rows[column], errors="coerce").notna()]
    return None if present.empty else seed_values(present, column)


def estimate(rows: pd.DataFrame, column: str) -> Estimate | None:
    """The mean and bootstrap interval of `column` over `rows`, one value per seed.

    Args:
        rows: leaderboard rows (of one policy and config under one protocol).
        column: a numeric leaderboard column.

    Returns:
        The estimate, or None when no row has a value.
    """
    present = _present_seed_values(rows, column)
    if present is None:
        return None
    values, seeds = present
    low, high = bootstrap_ci(values, seed=BOOTSTRAP_SEED)
    return Estimate(float(values.mean()), low, high, int(values.size), seeds)


def ratio_estimate(rows: pd.DataFrame, reference: pd.DataFrame, column: str) -> Estimate | None:
    """mean(`column` of `rows`) / mean(`column` of `reference`), one value per seed in each, with its interval.

    Returns:
        The estimate (its count and seeds are `rows`'), or None when either has no value or the
        reference has a value <= 0 (a ratio of means is then no measure of the share).
    """
    present, present_reference = _present_seed_values(rows, column), _present_seed_values(reference, column)
    if present is None or present_reference is None:
        return None
    (values, seeds), (reference_values, _) = present, present_reference
    if reference_values.min() <= 0.0:
        return None
    low, high = ratio_ci(values, reference_values, seed=BOOTSTRAP_SEED)
    return Estimate(float(values.mean() / reference_values.mean()), low, high, int(values.size), seeds)


def from_aggregate(mean: float, low: float, high: float, count: float, seeds: float) -> Estimate | None:
    """An estimate from the columns of a `pbvi_bench.stats.aggregate` row; None where its mean is empty."""
    if pd.isna(mean):
        return None
    return Estimate(float(mean), float(low), float(high), int(count), int(seeds))
