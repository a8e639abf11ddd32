"""Aggregates of one score matrix (runs, tasks), and of two for the probability of improvement.

As rliable 1.2.0 defines them (`rliable/metrics.py`): `iqm` over all runs x tasks; `mean` and
`median` of the per-task means; `optimality_gap` below `gamma`; `probability_of_improvement` of
one method over another; `performance_profile`, the fraction of scores above each threshold.
Each also has a stack form, computed on (R, runs, tasks) resamples at once, that
`pbvi_bench.aggregates.intervals` bootstraps (`stack_of`, `improvement_stack`, `profile_stack`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping

import numpy as np
import scipy.stats
from numpy.typing import ArrayLike

from pbvi_bench.checks import finite_array
from pbvi_bench.errors import PbviError

__all__ = [
    "AGGREGATES",
    "iqm",
    "mean",
    "median",
    "optimality_gap",
    "performance_profile",
    "probability_of_improvement",
]


def check_matrix(name: str, scores: ArrayLike) -> np.ndarray:
    """`scores` as a finite (runs, tasks) float64 array with at least one run and one task."""
    array = finite_array(name, scores)
    if array.ndim != 2 or 0 in array.shape:
        raise PbviError(
            f"{name} must be a (runs, tasks) matrix with at least one of each, got shape {array.shape}"
        )
    return array


def iqm(scores: ArrayLike) -> float:
    """Interquartile mean over all runs x tasks: `scipy.stats.trim_mean(scores, 0.25, axis=None)`.

    Args:
        scores: (runs, tasks) float.

    Returns:
        The mean of the middle 50% of the runs x tasks scores (rliable's `aggregate_iqm`).

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix.
    """
    return float(scipy.stats.trim_mean(check_matrix("scores", scores), proportiontocut=0.25, axis=None))


def mean(scores: ArrayLike) -> float:
    """The mean over tasks of each task's mean over runs (rliable's `aggregate_mean`).

    Args:
        scores: (runs, tasks) float.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix.
    """
    return float(np.mean(np.mean(check_matrix("scores", scores), axis=0)))


def median(scores: ArrayLike) -> float:
    """The median over tasks of each task's mean over runs (rliable's `aggregate_median`).

    Not the median of all runs x tasks: a task's runs are averaged first.

    Args:
        scores: (runs, tasks) float.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix.
    """
    return float(np.median(np.mean(check_matrix("scores", scores), axis=0)))


def optimality_gap(scores: ArrayLike, gamma: float = 100.0) -> float:
    """How far scores fall short of `gamma`: `gamma - mean(minimum(scores, gamma))` over all runs x tasks.

    rliable's `aggregate_optimality_gap`; lower is better, and scores above `gamma` earn nothing
    more. `gamma=100` is the expert's normalized score.

    Args:
        scores: (runs, tasks) float.
        gamma: the target score, finite.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix, or a non-finite gamma.
    """
    gamma = check_gamma(gamma)
    return float(gamma - np.mean(np.minimum(check_matrix("scores", scores), gamma)))


def check_gamma(gamma: float) -> float:
    """`gamma` as a float, unless it is not a finite number (a bool is not one)."""
    if isinstance(gamma, bool) or not isinstance(gamma, int | float | np.integer | np.floating):
        raise PbviError(f"gamma must be a finite number, got {gamma!r}")
    if not math.isfinite(float(gamma)):
        raise PbviError(f"gamma must be a finite number, got {gamma!r}")
    return float(gamma)


AGGREGATES: Mapping[str, Callable[[ArrayLike], float]] = {
    "iqm": iqm,
    "mean": mean,
    "median": median,
    "optimality_gap": optimality_gap,
}
"""The aggregates `summary` reports, by column name (the optimality gap at gamma = 100)."""


# Each takes a stack (R, runs, tasks) of resampled matrices and returns (R,): the aggregate of each,
# computed as the function it stands for computes it on one matrix.
def _iqm_stack(stack: np.ndarray) -> np.ndarray:
    return scipy.stats.trim_mean(stack.reshape(len(stack), -1), proportiontocut=0.25, axis=1)


def _mean_stack(stack: np.ndarray) -> np.ndarray:
    return np.mean(np.mean(stack, axis=1), axis=1)


def _median_stack(stack: np.ndarray) -> np.ndarray:
    return np.median(np.mean(stack, axis=1), axis=1)


def _optimality_gap_stack(stack: np.ndarray, gamma: float = 100.0) -> np.ndarray:
    gamma = check_gamma(gamma)
    return gamma - np.mean(np.minimum(stack, gamma).reshape(len(stack), -1), axis=1)


_STACKED: dict[Callable[..., float], Callable[..., np.ndarray]] = {
    iqm: _iqm_stack,
    mean: _mean_stack,
    median: _median_stack,
    optimality_gap: _optimality_gap_stack,
}


def stack_of(aggregate_fn: Callable[..., float]) -> Callable[[np.ndarray], np.ndarray] | None:
    """The stack version of one of this module's aggregates (or a keyword partial of one), else None."""
    if isinstance(aggregate_fn, functools.partial) and not aggregate_fn.args:
        base = _STACKED.get(aggregate_fn.func)
        return None if base is None else functools.partial(base, **aggregate_fn.keywords)
    try:
        return _STACKED.get(aggregate_fn)
    except TypeError:  # an unhashable callable
        return None


# ---------------------------------------------------------------------------------------------
# Probability of improvement


def check_pair(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Two score matrices (`check_matrix`) of the same tasks, for comparing two methods."""
    x, y = check_matrix("x", x), check_matrix("y", y)
    if x.shape[1] != y.shape[1]:
        raise PbviError(
            f"x and y must have the same number of tasks (columns), got {x.shape[1]} and {y.shape[1]}"
        )
    return x, y


def improvement_stack(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + 1/2 P(X = Y) averaged over tasks, for stacks x (R, nx, tasks) and y (R, ny, tasks)."""
    above = x[:, :, None, :] > y[:, None, :, :]
    ties = x[:, :, None, :] == y[:, None, :, :]
    per_task = (above.sum(axis=(1, 2)) + 0.5 * ties.sum(axis=(1, 2))) / (x.shape[1] * y.shape[1])
    return np.mean(per_task, axis=1)


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """Probability that method x beats method y on a random task: rliable's `probability_of_improvement`.

    The mean over tasks m of P(X_m > Y_m) + 1/2 P(X_m = Y_m), with X_m a random run of x and
    Y_m one of y on task m: the Mann-Whitney U statistic of the two columns over nx * ny.

    Args:
        x: (nx, tasks) float, the scores of method x.
        y: (ny, tasks) float, the scores of method y on the same tasks, in the same order.

    Returns:
        A probability in [0, 1]; 0.5 when the two are indistinguishable.

    Raises:
        PbviError: inputs that are not finite, non-empty 2-D matrices, or different task counts.
    """
    x, y = check_pair(x, y)
    return float(improvement_stack(x[None], y[None])[0])


# ---------------------------------------------------------------------------------------------
# Performance profiles


def check_taus(taus: ArrayLike) -> np.ndarray:
    """`taus` as a finite 1-D float64 array of at least one threshold."""
    array = finite_array("taus", taus)
    if array.ndim != 1 or array.size == 0:
        raise PbviError(f"taus must be 1-D with at least one threshold, got shape {array.shape}")
    return array


def profile_stack(stack: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The performance profile of each matrix of a stack (R, runs, tasks) at taus (K,): (R, K)."""
    flat = stack.reshape(len(stack), -1)
    return np.mean(flat[:, :, None] > taus, axis=1)


def performance_profile(scores: ArrayLike, taus: ArrayLike) -> np.ndarray:
    """Score distribution: for each tau, the fraction of all runs x tasks with a score > tau.

    rliable's `create_performance_profile` with `use_score_distribution=True`
    (`mean(scores > tau)`).

    Args:
        scores: (runs, tasks) float.
        taus: (K,) float thresholds.

    Returns:
        (K,) float64 in [0, 1], non-increasing where the taus increase.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix, or taus that are not a
            finite, non-empty 1-D array.
    """
    return profile_stack(check_matrix("scores", scores)[None], check_taus(taus))[0]
