"""Stratified-bootstrap intervals of the aggregates, as rliable's `get_interval_estimates` gives them.

Each resample draws, independently for every task, that task's runs with replacement (the tasks
are kept; the two matrices of a probability of improvement are resampled independently of each
other); the interval is `np.percentile` (linear interpolation) at 100 (1 - c)/2 and
100 (1 + c)/2, arch's `percentile` method. Draws come from `np.random.RandomState(seed)` in the
order rliable draws them from NumPy's global generator, so `seed=s` gives exactly rliable's
interval after `np.random.seed(s)`; every interval starts from its own generator. `summary`
tabulates every aggregate with its interval for several methods.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from pbvi_bench.aggregates.estimators import (
    AGGREGATES,
    check_gamma,
    check_matrix,
    check_pair,
    check_taus,
    improvement_stack,
    optimality_gap,
    profile_stack,
    stack_of,
)
from pbvi_bench.errors import PbviError

__all__ = [
    "PROFILE_REPS",
    "REPS",
    "performance_profile_ci",
    "probability_of_improvement_ci",
    "stratified_bootstrap_ci",
    "summary",
]

REPS = 50_000
"""Bootstrap resamples of an interval by default (rliable's `get_interval_estimates`)."""
PROFILE_REPS = 2_000
"""Bootstrap resamples of a performance profile's band by default (rliable's `create_performance_profile`)."""
_CHUNK_CELLS = 4_000_000
"""Most array cells one batch of resamples holds (the batch size never changes the numbers)."""


def _check_bootstrap(reps: int, confidence: float, seed: int) -> None:
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < 1:
        raise PbviError(f"reps must be an integer >= 1, got {reps!r}")
    if not isinstance(confidence, int | float | np.floating) or not 0.0 < float(confidence) < 1.0:
        raise PbviError(f"confidence must be a number in (0, 1), got {confidence!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**32:
        raise PbviError(f"seed must be an integer in [0, 2**32), got {seed!r}")


def _chunks(reps: int, cells_per_rep: int) -> Iterator[int]:
    """Batch sizes adding up to `reps`, each batch holding at most about `_CHUNK_CELLS` cells."""
    size = max(1, _CHUNK_CELLS // max(1, cells_per_rep))
    for start in range(0, reps, size):
        yield min(size, reps - start)


def _resample(rng: np.random.RandomState, scores: np.ndarray, count: int) -> np.ndarray:
    """`count` stratified resamples, (count, runs, tasks): each task's runs drawn with replacement.

    Drawn as rliable's `StratifiedBootstrap.update_indices` draws them, one (runs, tasks) index
    matrix per resample; one call for the whole batch gives the same stream.
    """
    runs, tasks = scores.shape
    rows = rng.choice(runs, size=(count, runs, tasks), replace=True)
    return scores[rows, np.arange(tasks)]


def _interval(statistics: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """arch's percentile interval of bootstrap statistics (R, K): (lower (K,), upper (K,))."""
    alpha = (1.0 - confidence) / 2
    lower, upper = np.percentile(statistics, [100 * alpha, 100 * (1.0 - alpha)], axis=0)
    return lower, upper


def _bootstrap(
    scores: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], reps: int, seed: int, width: int
) -> np.ndarray:
    """(reps, width) statistics of stratified resamples; `statistic` maps a stack to (R,) or (R, width)."""
    rng = np.random.RandomState(seed)
    results = []
    for count in _chunks(reps, scores.size * width):
        results.append(
            np.asarray(statistic(_resample(rng, scores, count)), dtype=np.float64).reshape(count, width)
        )
    return np.concatenate(results)


def stratified_bootstrap_ci(
    scores: ArrayLike,
    aggregate_fn: Callable[[np.ndarray], float],
    *,
    reps: int = REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Stratified-bootstrap percentile interval of an aggregate of one score matrix.

    Each of `reps` resamples draws, for every task (column) independently, that task's runs
    with replacement; the interval is the (1 - c)/2 and (1 + c)/2 percentiles of the aggregate
    over the resamples (rliable's `get_interval_estimates` with `method="percentile"`). This
    module's aggregates (and `functools.partial(optimality_gap, gamma=...)`) are computed on all
    resamples at once; any other `aggregate_fn` is called once per resample.

    Args:
        scores: (runs, tasks) float.
        aggregate_fn: maps a (runs, tasks) matrix to a number, e.g. `iqm`.
        reps: number of resamples, an integer >= 1.
        confidence: coverage of the interval, in (0, 1).
        seed: seed of `np.random.RandomState`, an integer in [0, 2**32); the same seed gives the
            same interval, the interval rliable gives after `np.random.seed(seed)`.

    Returns:
        (lower, upper). With one run per task every resample is the matrix itself, so both are
        the aggregate of `scores`.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix; a bad `reps`,
            `confidence` or `seed`; or an `aggregate_fn` that does not return one number.
    """
    scores = check_matrix("scores", scores)
    _check_bootstrap(reps, confidence, seed)
    stacked = stack_of(aggregate_fn)
    if stacked is None:

        def stacked(stack: np.ndarray) -> np.ndarray:
            values = [np.asarray(aggregate_fn(matrix), dtype=np.float64) for matrix in stack]
            if any(value.size != 1 for value in values):
                raise PbviError(f"aggregate_fn must return one number, got shape {values[0].shape}")
            return np.array([value.item() for value in values])

    statistics = _bootstrap(scores, stacked, int(reps), int(seed), 1)
    lower, upper = _interval(statistics, float(confidence))
    return float(lower[0]), float(upper[0])


# ---------------------------------------------------------------------------------------------
# Probability of improvement and performance profiles


def probability_of_improvement_ci(
    x: ArrayLike, y: ArrayLike, *, reps: int = REPS, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Stratified-bootstrap percentile interval of `probability_of_improvement(x, y)`.

    Each resample draws, per task, the runs of x and, independently, the runs of y with
    replacement (rliable's `StratifiedIndependentBootstrap`).

    Args:
        x: (nx, tasks) float.
        y: (ny, tasks) float.
        reps: number of resamples, an integer >= 1.
        confidence: coverage of the interval, in (0, 1).
        seed: seed of `np.random.RandomState`, an integer in [0, 2**32); the interval rliable
            gives for the pair `(x, y)` after `np.random.seed(seed)`.

    Returns:
        (lower, upper).

    Raises:
        PbviError: bad inputs (as `probability_of_improvement`), `reps`, `confidence` or `seed`.
    """
    x, y = check_pair(x, y)
    _check_bootstrap(reps, confidence, seed)
    rng = np.random.RandomState(int(seed))
    (nx, tasks), ny = x.shape, y.shape[0]
    statistics = []
    for count in _chunks(int(reps), nx * ny * tasks):
        if nx == ny:
            # per resample: the x indices, then the y indices, all of one bound: one call draws them
            rows = rng.choice(nx, size=(count, 2, nx, tasks), replace=True)
            rows_x, rows_y = rows[:, 0], rows[:, 1]
        else:
            draws = [
                (rng.choice(nx, size=(nx, tasks)), rng.choice(ny, size=(ny, tasks))) for _ in range(count)
            ]
            rows_x, rows_y = np.array([d[0] for d in draws]), np.array([d[1] for d in draws])
        columns = np.arange(tasks)
        statistics.append(improvement_stack(x[rows_x, columns], y[rows_y, columns]))
    lower, upper = _interval(np.concatenate(statistics)[:, None], float(confidence))
    return float(lower[0]), float(upper[0])


def performance_profile_ci(
    scores: ArrayLike, taus: ArrayLike, *, reps: int = PROFILE_REPS, confidence: float = 0.95, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Stratified-bootstrap percentile band of `performance_profile(scores, taus)`, tau by tau.

    Args:
        scores: (runs, tasks) float.
        taus: (K,) float thresholds.
        reps: number of resamples, an integer >= 1 (default rliable's 2,000 for profiles).
        confidence: coverage of each tau's interval, in (0, 1).
        seed: seed of `np.random.RandomState`, an integer in [0, 2**32).

    Returns:
        (lower, upper), each (K,) float64.

    Raises:
        PbviError: bad scores or taus (as `performance_profile`), `reps`, `confidence` or `seed`.
    """
    scores, taus = check_matrix("scores", scores), check_taus(taus)
    _check_bootstrap(reps, confidence, seed)
    statistics = _bootstrap(scores, lambda stack: profile_stack(stack, taus), int(reps), int(seed), taus.size)
    return _interval(statistics, float(confidence))


# ---------------------------------------------------------------------------------------------
# Several methods


def summary(
    scores: Mapping[str, ArrayLike],
    *,
    gamma: float | None = 100.0,
    reps: int = REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> pd.DataFrame:
    """IQM, mean, median and optimality gap of each method, each with its stratified-bootstrap interval.

    Args:
        scores: `{method: (runs, tasks)}`, e.g. a `ScoreMatrix`.
        gamma: the optimality gap's target (100: the expert's normalized score); `None` leaves
            the optimality gap out (for a metric without a natural target).
        reps: resamples of each interval.
        confidence: coverage of each interval, in (0, 1).
        seed: every interval's generator seed (each interval starts afresh from it).

    Returns:
        One row per method, in the mapping's order: `method`, `runs`, `tasks`, then per
        aggregate `<name>`, `<name>_low`, `<name>_high`. A method with a single run (e.g. the
        identical seeds of a deterministic, untrained policy, counted once) has no interval
        (NaN bounds): resampling its one run would only give it back.

    Raises:
        PbviError: a bad matrix (naming its method), `gamma`, `reps`, `confidence` or `seed`.
    """
    aggregates: dict[str, Callable[[ArrayLike], float]] = {
        name: fn for name, fn in AGGREGATES.items() if name != "optimality_gap"
    }
    if gamma is not None:
        aggregates["optimality_gap"] = functools.partial(optimality_gap, gamma=check_gamma(gamma))
    records = []
    for label, value in scores.items():
        matrix = check_matrix(f"scores[{label!r}]", value)
        record: dict[str, Any] = {"method": label, "runs": matrix.shape[0], "tasks": matrix.shape[1]}
        for name, fn in aggregates.items():
            low, high = (
                stratified_bootstrap_ci(matrix, fn, reps=reps, confidence=confidence, seed=seed)
                if matrix.shape[0] > 1
                else (np.nan, np.nan)  # resampling one run gives it back: no interval, not a zero-width one
            )
            record.update({name: fn(matrix), f"{name}_low": low, f"{name}_high": high})
        records.append(record)
    columns = ["method", "runs", "tasks", *(f"{n}{s}" for n in aggregates for s in ("", "_low", "_high"))]
    return pd.DataFrame(records, columns=columns)
