"""Paired comparisons over seeds and episodes: the difference of two policies' returns, a retained fraction.

Under one protocol every policy's episode i on an env resets with the same seed (`protocol.EVAL_SEED`
+ i), so the returns of two policies form (seeds, episodes) arrays whose columns share their
starts. Both estimators here are means over seeds of means over episodes, and both intervals
come from one two-level (hierarchical) percentile bootstrap: seeds are resampled with
replacement, then, within each drawn seed, episodes with replacement. Resampling episodes by
column keeps the pairs together, so a start that is hard for both policies cancels out of the
difference instead of widening its interval.

- `paired_difference(ours, theirs)`: mean(ours - theirs), seed s of one paired with seed s of
  the other (independently trained, so the seed pairing costs nothing) and episode i with
  episode i.
- `retained_fraction(nominal, shifted)`: mean(shifted) / mean(nominal) of one policy, its seed's
  nominal and shifted episodes resampled together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pbvi_bench.checks import check_integer, check_probability, finite_array
from pbvi_bench.errors import PbviError

__all__ = ["BOOTSTRAP_REPS", "PairedEstimate", "paired_difference", "retained_fraction", "two_level_indices"]

BOOTSTRAP_REPS = 10_000
"""Resamples of the two-level bootstrap."""


@dataclass(frozen=True)
class PairedEstimate:
    """A statistic over (seeds, episodes) with its two-level percentile-bootstrap interval.

    Attributes:
        value: the statistic on the data.
        low: lower end of the interval.
        high: upper end of the interval.
        seeds: seeds it rests on.
        episodes: episodes per seed.
    """

    value: float
    low: float
    high: float
    seeds: int
    episodes: int


def _returns(name: str, values: ArrayLike) -> np.ndarray:
    array = finite_array(name, values, ndim=2)
    if array.shape[0] < 1 or array.shape[1] < 1:
        raise PbviError(f"{name} must have at least one seed and one episode, got shape {array.shape}")
    return array


def _pair(names: tuple[str, str], first: ArrayLike, second: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    a, b = _returns(names[0], first), _returns(names[1], second)
    if a.shape != b.shape:
        raise PbviError(
            f"{names[0]} and {names[1]} must pair seed by seed and episode by episode, got shapes "
            f"{a.shape} and {b.shape}"
        )
    return a, b


def two_level_indices(
    seeds: int, episodes: int, *, reps: int = BOOTSTRAP_REPS, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The resampled (seed, episode) cells of `reps` two-level bootstrap draws.

    Returns:
        rows: (reps, seeds, 1) int64, the seeds drawn with replacement.
        columns: (reps, seeds, episodes) int64, within each drawn seed the episodes drawn with
            replacement.
    """
    check_integer("reps", reps, minimum=1000)
    rng = np.random.default_rng(check_integer("seed", seed, minimum=0))
    rows = rng.integers(seeds, size=(reps, seeds, 1))
    columns = rng.integers(episodes, size=(reps, seeds, episodes))
    return rows, columns


def _interval(draws: np.ndarray, level: float) -> tuple[float, float]:
    alpha = (1.0 - check_probability("level", level, open_interval=True)) / 2.0
    low, high = np.quantile(draws, [alpha, 1.0 - alpha])
    return float(low), float(high)


def paired_difference(
    ours: ArrayLike, theirs: ArrayLike, *, level: float = 0.95, reps: int = BOOTSTRAP_REPS, seed: int = 0
) -> PairedEstimate:
    """mean(ours - theirs) over (seeds, episodes) with its two-level bootstrap interval.

    Args:
        ours: (S, E) returns, seed by episode, of one policy on an env.
        theirs: (S, E) returns of the other on the same env and protocol (same resets).
        level: confidence level of the interval.
        reps: bootstrap resamples.
        seed: seed of the resampling generator; the same seed gives the same interval.

    Raises:
        PbviError: arrays of other shapes, empty, or not finite.
    """
    a, b = _pair(("ours", "theirs"), ours, theirs)
    differences = a - b
    rows, columns = two_level_indices(*differences.shape, reps=reps, seed=seed)
    draws = differences[rows, columns].mean(axis=(1, 2))
    low, high = _interval(draws, level)
    return PairedEstimate(float(differences.mean()), low, high, *differences.shape)


def retained_fraction(
    nominal: ArrayLike,
    shifted: ArrayLike,
    *,
    level: float = 0.95,
    reps: int = BOOTSTRAP_REPS,
    seed: int = 0,
) -> PairedEstimate | None:
    """mean(shifted) / mean(nominal) of one policy with its two-level bootstrap interval.

    Args:
        nominal: (S, E) returns on the nominal env.
        shifted: (S, E) returns of the same seeds on a shifted env.

    Returns:
        The estimate, or None when the nominal mean is not positive (no share of it then).
    """
    a, b = _pair(("nominal", "shifted"), nominal, shifted)
    if a.mean() <= 0:
        return None
    rows, columns = two_level_indices(*a.shape, reps=reps, seed=seed)
    denominators = a[rows, columns].mean(axis=(1, 2))
    numerators = b[rows, columns].mean(axis=(1, 2))
    draws = numerators / np.where(denominators > 0, denominators, np.nan)
    low, high = _interval(draws[np.isfinite(draws)], level)
    return PairedEstimate(float(b.mean() / a.mean()), low, high, *a.shape)
