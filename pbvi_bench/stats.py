"""Across-seed statistics: intervals, robust means and correlations of per-seed values, pure functions.

The per-step scores of one run are `pbvi_bench.metrics`; this module combines the numbers of
several runs: `bootstrap_ci` (the percentile bootstrap interval of a mean), `iqm` and
`pearson_r` on 1-D arrays, and `seed_values` / `aggregate` on leaderboard rows (one value per
seed, then mean, interval, IQM and rank per group). It knows the columns it reads, not the CSV
schema: `pbvi_bench.leaderboard` imports it (and re-exports its names), never the reverse, and
`leaderboard.aggregate` checks the metric against the schema and gives schema-1 rows their
protocol (`leaderboard.fill_legacy`) before calling `aggregate` here.

Aggregates over whole score matrices, as rliable defines them, are `pbvi_bench.aggregates`.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from pbvi_bench.checks import check_integer, check_probability, finite_array
from pbvi_bench.errors import PbviError, unknown_name

__all__ = [
    "GROUP_KEYS",
    "HIGHER_IS_BETTER",
    "RANK_KEYS",
    "LOWER_IS_BETTER",
    "aggregate",
    "bootstrap_ci",
    "iqm",
    "natural_key",
    "pearson_r",
    "ratio_ci",
    "seed_values",
    "untrained_deterministic",
]

HIGHER_IS_BETTER = {"return_mean", "normalized_score", "cert_gap", "paper_bound_margin"}
"""Leaderboard metrics where a larger value ranks first."""
LOWER_IS_BETTER = {
    "nll_gibbs", "nll_predictive", "nll_expert", "action_rmse", "nll_paper_units", "paper_bound", "cert_bound",
    "cert_risk_val", "heldout_bound", "return_std",
}  # fmt: skip
"""Leaderboard metrics where a smaller value ranks first (`coverage90` ranks by its distance to 0.9)."""
GROUP_KEYS = ["task", "env", "policy", "config", "config_hash", "protocol_hash"]
"""What rows must share to be pooled across seeds: the same policy and config under one protocol."""

_EXACT_BOOTSTRAP_MAX_N = 6
"""Up to this many values `bootstrap_ci` enumerates the bootstrap distribution (462 multisets at 6)."""

_MIN_BOOTSTRAP_REPS = 10_000
"""The fewest resamples `bootstrap_ci` accepts for its Monte-Carlo branch."""


# ---------------------------------------------------------------------------------------------
# Statistics of 1-D values


@functools.cache
def _bootstrap_multisets(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every multiset of `n` draws with replacement from `range(n)`, and how many draws give each.

    Returns:
        (M, n) intp, one multiset per row as non-decreasing indices, and (M,) int64, its
        multinomial coefficient n! / prod_i k_i! (k_i: how often index i occurs), the number of
        the n^n ordered draws that give it; the coefficients sum to n^n. Both are read-only.
    """
    rows = np.array(list(itertools.combinations_with_replacement(range(n), n)), dtype=np.intp)
    occurrences = (rows[:, :, None] == np.arange(n)).sum(axis=1)  # (M, n): k_i of each row
    ways = np.array(
        [math.factorial(n) // math.prod(math.factorial(k) for k in row) for row in occurrences.tolist()],
        dtype=np.int64,
    )
    rows.setflags(write=False)
    ways.setflags(write=False)
    return rows, ways


def _percentile_interval(
    atoms: np.ndarray, ways: np.ndarray, total: int, level: float
) -> tuple[float, float]:
    """The percentile interval of a discrete distribution: `atoms` with `ways` of `total` equally likely draws.

    lower: the smallest atom m with P(X <= m) >= alpha; upper: the largest atom m with
    P(X >= m) >= alpha; alpha = (1 - level) / 2.
    """
    order = np.argsort(atoms, kind="stable")
    atoms, ways = atoms[order], ways[order]
    tail = (1.0 - level) / 2.0 * total  # tail mass alpha as a count of the draws
    at_most = np.cumsum(ways)  # draws whose atom is <= atoms[i]
    at_least = total - at_most + ways  # draws whose atom is >= atoms[i]
    lower = atoms[int(np.argmax(at_most >= tail))]
    upper = atoms[atoms.shape[0] - 1 - int(np.argmax(at_least[::-1] >= tail))]
    return float(lower), float(upper)


def _exact_bootstrap_ci(values: np.ndarray, level: float) -> tuple[float, float]:
    """The percentile interval of the exact bootstrap distribution of the mean of sorted `values`."""
    n = values.shape[0]
    rows, ways = _bootstrap_multisets(n)
    return _percentile_interval(values[rows].mean(axis=1), ways, n**n, level)


def _monte_carlo_percentile_ci(
    samples: tuple[np.ndarray, ...], statistic: Any, level: float, reps: int, seed: int
) -> tuple[float, float]:
    """`scipy.stats.bootstrap`'s percentile interval: `reps` resamples from `default_rng(seed)`, each sample on its own."""
    import scipy.stats  # slow to import (~0.8 s), and the CLI imports this module at start-up

    result = scipy.stats.bootstrap(
        samples,
        statistic,
        n_resamples=reps,
        method="percentile",
        confidence_level=level,
        rng=np.random.default_rng(seed),
        vectorized=True,
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def bootstrap_ci(
    values: ArrayLike, *, level: float = 0.95, reps: int = _MIN_BOOTSTRAP_REPS, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean, e.g. over one score per training seed.

    The values are sorted first, so that any order of the same values gives a bit-identical
    interval. With alpha = (1 - level)/2 and X the mean of n draws with replacement from the
    values:

    - n <= 6: the exact bootstrap distribution of X, by enumerating the multisets of n draws
      (each with probability multinomial(n; k) / n^n). The interval is [lower, upper] with
      lower the smallest atom m with P(X <= m) >= alpha (the inverse of the CDF) and upper the
      largest atom m with P(X >= m) >= alpha (the same rule from the top, so negated values
      give (-upper, -lower)). Both are resample means, not interpolations; `reps` and `seed`
      are unused.
    - n > 6: `scipy.stats.bootstrap` with `method="percentile"`, `reps` resamples from
      `np.random.default_rng(seed)` (quantiles by linear interpolation).

    Args:
        values: (N,) float64, e.g. one score per seed.
        level: confidence level, in (0, 1).
        reps: number of bootstrap resamples for n > 6, an integer >= 10_000 (checked for any n).
        seed: seed of the resampling generator for n > 6, an integer >= 0; the same seed gives
            the same interval.

    Returns:
        (lower, upper); (nan, nan) for a single value (no interval from one value), (v, v) when
        every value is v.

    Raises:
        PbviError: on empty or non-1-D values, NaN/inf, `level` outside (0, 1), `reps` < 10_000
            or a negative `seed`.
    """
    values = finite_array("values", values, ndim=1)
    level = check_probability("level", level, open_interval=True)
    reps = check_integer("reps", reps, minimum=_MIN_BOOTSTRAP_REPS)
    seed = check_integer("seed", seed, minimum=0)
    if values.shape[0] < 2:
        return math.nan, math.nan
    # + 0.0 turns -0.0 into 0.0: equal values must be identical bits for the sort to fix the order
    values = np.sort(values + 0.0)
    if values[0] == values[-1]:
        return float(values[0]), float(values[0])
    if values.shape[0] <= _EXACT_BOOTSTRAP_MAX_N:
        return _exact_bootstrap_ci(values, level)
    return _monte_carlo_percentile_ci((values,), np.mean, level, reps, seed)


def ratio_ci(
    numerator: ArrayLike,
    denominator: ArrayLike,
    *,
    level: float = 0.95,
    reps: int = _MIN_BOOTSTRAP_REPS,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of mean(numerator) / mean(denominator), two independent samples.

    E.g. one policy's return per seed over another's: each sample is resampled on its own (the
    seeds of the two are not paired). Each sample is sorted first, as in `bootstrap_ci`. With
    both samples of at most 6 values the bootstrap distribution is enumerated exactly (every
    pair of multisets, with the product of their probabilities) and the interval follows
    `bootstrap_ci`'s rule; otherwise `scipy.stats.bootstrap` (`method="percentile"`, `reps`
    resamples from `np.random.default_rng(seed)`), where a sample of one value stays fixed and
    the other is resampled alone.

    Args:
        numerator: (N,) float64, e.g. a policy's return per seed.
        denominator: (M,) float64, positive values, e.g. the reference policy's return per seed.
        level: confidence level, in (0, 1).
        reps: number of resamples of the Monte-Carlo branch, an integer >= 10_000.
        seed: seed of its generator, an integer >= 0.

    Returns:
        (lower, upper); (nan, nan) when both samples hold a single value.

    Raises:
        PbviError: on empty, non-1-D or non-finite samples, a denominator value <= 0 (a resampled
            mean could be 0 or change sign), or a bad `level`, `reps` or `seed`.
    """
    numerator = np.sort(finite_array("numerator", numerator, ndim=1) + 0.0)
    denominator = np.sort(finite_array("denominator", denominator, ndim=1) + 0.0)
    if denominator.min() <= 0.0:
        raise PbviError(
            f"denominator values must be > 0 for a ratio of means, got {float(denominator.min())!r}"
        )
    level = check_probability("level", level, open_interval=True)
    reps = check_integer("reps", reps, minimum=_MIN_BOOTSTRAP_REPS)
    seed = check_integer("seed", seed, minimum=0)
    if numerator.shape[0] < 2 and denominator.shape[0] < 2:
        return math.nan, math.nan
    n, m = numerator.shape[0], denominator.shape[0]
    if n <= _EXACT_BOOTSTRAP_MAX_N and m <= _EXACT_BOOTSTRAP_MAX_N:
        rows_n, ways_n = _bootstrap_multisets(n)
        rows_m, ways_m = _bootstrap_multisets(m)
        ratios = numerator[rows_n].mean(axis=1)[:, None] / denominator[rows_m].mean(axis=1)[None, :]
        ways = ways_n[:, None] * ways_m[None, :]
        return _percentile_interval(ratios.ravel(), ways.ravel(), n**n * m**m, level)
    # A single value does not vary under resampling (and scipy refuses a one-value sample): the
    # other sample alone is resampled.
    if n == 1:
        return _monte_carlo_percentile_ci(
            (denominator,), lambda b, axis=-1: numerator[0] / b.mean(axis=axis), level, reps, seed
        )
    if m == 1:
        return _monte_carlo_percentile_ci(
            (numerator,), lambda a, axis=-1: a.mean(axis=axis) / denominator[0], level, reps, seed
        )
    return _monte_carlo_percentile_ci(
        (numerator, denominator),
        lambda a, b, axis=-1: a.mean(axis=axis) / b.mean(axis=axis),
        level,
        reps,
        seed,
    )


def iqm(values: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50% (`scipy.stats.trim_mean(values, 0.25)`).

    Args:
        values: (N,) float64.

    Returns:
        The mean after trimming 25% of the values from each end.

    Raises:
        PbviError: on empty or non-1-D values, or NaN/inf.
    """
    import scipy.stats  # slow to import: see bootstrap_ci

    return float(scipy.stats.trim_mean(finite_array("values", values, ndim=1), 0.25))


def pearson_r(x: ArrayLike, y: ArrayLike) -> float:
    """Pearson correlation sum (x - x̄)(y - ȳ) / sqrt(sum (x - x̄)^2 sum (y - ȳ)^2).

    Args:
        x: (N,) float64, N >= 2.
        y: (N,) float64.

    Returns:
        r in [-1, 1], or nan when x or y is constant.

    Raises:
        PbviError: on mismatched or non-1-D shapes, fewer than 2 values, or NaN/inf.
    """
    x = finite_array("x", x, ndim=1, min_length=2)
    y = finite_array("y", y, ndim=1, min_length=2)
    if x.shape != y.shape:
        raise PbviError(f"x and y must have the same shape (N,), got shapes {x.shape} and {y.shape}")
    x_centered = x - x.mean()
    y_centered = y - y.mean()
    denominator = math.sqrt(float(np.sum(x_centered**2)) * float(np.sum(y_centered**2)))
    if denominator == 0.0:
        return math.nan
    return float(np.clip(np.sum(x_centered * y_centered) / denominator, -1.0, 1.0))


# ---------------------------------------------------------------------------------------------
# Across seeds, on leaderboard rows


def natural_key(text: str) -> tuple:
    """Sort key that orders the numbers inside a name by value (`Torso6` before `Torso10`)."""
    return tuple(
        (0, float(part), "") if index % 2 else (1, 0.0, part)
        for index, part in enumerate(re.split(r"(\d+(?:\.\d+)?)", str(text)))
    )


def untrained_deterministic(rows: pd.DataFrame) -> bool:
    """Whether rows come from a policy the harness does not train and that acts deterministically.

    That is every row's `trained` is false (the committed expert, an `sb3:` model, a plug-in
    without `fit`) and its protocol says `actions=deterministic`. Such a policy gives the same
    numbers for every seed, so its seeds are not independent runs. A trained policy (`trained`
    true, or unknown for old rows) is never one: identical seeds of a fitted learner are a
    coincidence worth its n seeds.
    """
    return bool(
        {"trained", "protocol"} <= set(rows.columns)
        and rows["trained"].eq(False).all()
        and rows["protocol"].astype(str).str.contains("actions=deterministic", regex=False).all()
    )


def seed_values(group: pd.DataFrame, metric: str) -> tuple[np.ndarray, int]:
    """One value per seed (the mean of that seed's rows), sorted by seed, and the number of seeds.

    A policy that is not trained and acts deterministically (`untrained_deterministic`: the
    committed expert, a deterministic plug-in without `fit`) gives the same numbers for every
    seed: its identical per-seed values count as one. A trained policy's identical values stay
    one per seed.

    Args:
        group: leaderboard rows of one group (`GROUP_KEYS`), with `seed` and `metric` columns.
        metric: the numeric column to take; empty or non-numeric cells are ignored.

    Returns:
        (values, seeds): (n,) float64, and the number of seeds with a value (n, or more when an
        untrained deterministic policy's identical values count once).
    """
    values = pd.to_numeric(group[metric], errors="coerce")
    per_seed = values.groupby(group["seed"]).mean().dropna().sort_index()
    result = per_seed.to_numpy(dtype=float)
    if result.size > 1 and untrained_deterministic(group) and np.all(result == result[0]):
        result = result[:1]
    return result, int(per_seed.size)


def _group_summary(
    keys: Sequence[str], key_values: Sequence[Hashable], group: pd.DataFrame, metric: str, seed: int
) -> dict[str, Any] | None:
    """One row of `aggregate`: a group's identifiers and statistics (rank still empty); None without values."""
    values, seeds = seed_values(group, metric)
    if values.size == 0:
        return None
    low, high = bootstrap_ci(values, seed=seed)
    named = dict(zip(keys, key_values, strict=True))
    return {
        **{key: named[key] for key in ("source", "task", "env", "policy", "config") if key in named},
        "overrides": group["overrides"].fillna("").iloc[0],
        "config_hash": named["config_hash"],
        "protocol_hash": named["protocol_hash"],
        "seeds": seeds,
        "n": int(values.size),
        "mean": float(values.mean()),
        "ci_low": low,
        "ci_high": high,
        "iqm": iqm(values) if values.size >= 5 else np.nan,
        "rank": pd.NA,
        "protocol": group["protocol"].iloc[0],
    }


RANK_KEYS = ["task", "env", "protocol_hash"]
"""What groups share to be ranked in one list: one env of one task under one protocol."""


def _key_text(column: pd.Series) -> pd.Series:
    """A grouping column as text, an empty cell as `""` (rows without a protocol form one group)."""
    return column.astype(object).where(column.notna(), "").astype(str)


def _ranks(result: pd.DataFrame, metric: str) -> pd.Series:
    """Rank (1 = best) of each group with n >= 2 within its (task, env, protocol); the direction follows the metric.

    Rows of different protocols (a reduced `epochs=300` grid, a two-episode run) are never
    ranked in one list: each protocol's groups get their own ranks 1, 2, ...
    """
    if metric == "coverage90":
        score = -(result["mean"] - 0.9).abs()
    else:
        score = result["mean"] if metric not in LOWER_IS_BETTER else -result["mean"]
    rankable = result["n"] >= 2
    ranks = (
        score[rankable]
        .groupby([_key_text(result[key][rankable]) for key in RANK_KEYS])
        .rank(ascending=False, method="min")
    )
    return ranks.astype(int)


def _display_order(result: pd.DataFrame) -> list[Hashable]:
    """The index of `aggregate`'s rows by task, env (numbers in names by value), protocol, then rank (empty last).

    Within a (task, env), the protocol with the most groups comes first (ties by hash), so each
    protocol's ranked list reads as one block.
    """
    size = result["n"].groupby([_key_text(result[key]) for key in RANK_KEYS]).transform("size")
    return sorted(
        result.index,
        key=lambda i: (
            natural_key(result.at[i, "task"]),
            natural_key(result.at[i, "env"]),
            -int(size.at[i]),
            "" if pd.isna(result.at[i, "protocol_hash"]) else str(result.at[i, "protocol_hash"]),
            pd.isna(result.at[i, "rank"]),
            0 if pd.isna(result.at[i, "rank"]) else int(result.at[i, "rank"]),
        ),
    )


def aggregate(frame: pd.DataFrame, metric: str, *, seed: int = 0) -> pd.DataFrame:
    """Aggregate a metric across seeds per (task, env, policy, config, config_hash, protocol_hash).

    Rows of different protocols never pool; with a `source` column (rows of several folders,
    `leaderboard.read_many`), neither do rows of different folders. Each seed counts once (its
    rows' mean, `seed_values`). The rows are taken as they are: schema-1 rows without a protocol
    form their own group, so leaderboard rows go through `leaderboard.aggregate`, which fills in
    their protocol first.

    Args:
        frame: leaderboard rows with the `GROUP_KEYS`, `seed`, `overrides`, `protocol` and
            `metric` columns (and `trained` for the untrained-deterministic rule).
        metric: the numeric column to aggregate.
        seed: seed of the bootstrap intervals (`bootstrap_ci`, used only for n > 6).

    Returns:
        One row per group: `seeds`, `n` (independent values: seeds, or 1 for an untrained
        deterministic policy), `mean`, `ci_low`, `ci_high` (95% percentile bootstrap of the mean,
        `bootstrap_ci`: exact for n <= 6; empty for n < 2), `iqm` (interquartile mean,
        n >= 5) and `rank` within (task, env, protocol_hash) among groups with n >= 2 (1 = best;
        rows of different protocols are never ranked in one list; the direction depends on the
        metric, coverage ranks by distance to 0.9; empty for n < 2). Sorted by task, env
        (numbers in names by value), protocol (the one with most groups first), rank.

    Raises:
        PbviError: a metric that is not a column of `frame`.
    """
    if metric not in frame.columns:
        raise unknown_name("metric", metric, [str(c) for c in frame.columns])
    keys = [*GROUP_KEYS, *(["source"] if "source" in frame else [])]
    rows = [
        _group_summary(keys, key_values, group, metric, seed)
        for key_values, group in frame.groupby(keys, sort=True, dropna=False)
    ]
    columns = [*(["source"] if "source" in keys else []), "task", "env", "policy", "config", "overrides"]
    columns += ["config_hash", "protocol_hash", "seeds", "n", "mean", "ci_low", "ci_high", "iqm", "rank"]
    result = pd.DataFrame([row for row in rows if row is not None], columns=[*columns, "protocol"])
    result["rank"] = result["rank"].astype("Int64")
    if result.empty:
        return result
    result.loc[result["n"] >= 2, "rank"] = _ranks(result, metric)
    return result.loc[_display_order(result)].reset_index(drop=True)
