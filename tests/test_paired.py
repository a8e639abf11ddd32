"""Paired statistics and Table 2's verdict rule, against synthetic cases with known answers.

The broken rules of the old report (two intervals overlap or not; the sign alone; an unpaired
bootstrap) are written out here as mutants, and each gives a wrong verdict on data made for it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pbvi_bench.errors import PbviError
from pbvi_bench.paired import paired_difference, retained_fraction, two_level_indices
from pbvi_bench.report import claims
from pbvi_bench.stats import bootstrap_ci


def _starts(seed: int, seeds: int = 5, episodes: int = 100, spread: float = 100.0) -> np.ndarray:
    """A start-state effect per episode, shared by every policy (the same resets)."""
    return np.random.default_rng(seed).normal(0.0, spread, episodes)[None, :].repeat(seeds, axis=0)


def _noise(seed: int, scale: float, shape=(5, 100)) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, scale, shape)


# -- the estimators -----------------------------------------------------------------------------


def test_a_constant_difference_is_its_own_interval():
    theirs = _starts(0) + _noise(1, 30.0)
    estimate = paired_difference(theirs + 5.0, theirs)
    assert estimate.value == pytest.approx(5.0)
    assert estimate.low == pytest.approx(5.0) and estimate.high == pytest.approx(5.0)
    assert (estimate.seeds, estimate.episodes) == (5, 100)


def test_the_difference_is_the_difference_of_means_and_its_interval_brackets_it():
    ours, theirs = 50.0 + _noise(2, 20.0), _noise(3, 20.0)
    estimate = paired_difference(ours, theirs)
    assert estimate.value == pytest.approx(ours.mean() - theirs.mean())
    assert estimate.low < estimate.value < estimate.high
    assert paired_difference(ours, theirs) == estimate  # the same seed, the same interval
    assert paired_difference(ours, theirs, seed=1) != estimate


def test_the_two_level_bootstrap_resamples_seeds_then_episodes_within_them():
    rows, columns = two_level_indices(3, 4, reps=1000, seed=0)
    assert rows.shape == (1000, 3, 1) and columns.shape == (1000, 3, 4)
    assert rows.max() == 2 and columns.max() == 3
    # a seed's episodes are drawn anew for each drawn seed: not the same columns for every row
    assert (columns[:, 0] != columns[:, 1]).any()


def test_the_seed_level_carries_the_between_seed_spread():
    # every episode of a seed returns the same value: only the seeds vary, so the interval must be
    # the seed-level bootstrap's, and not collapse as it would if only episodes were resampled
    per_seed = np.array([0.0, 100.0, 30.0, 70.0, 50.0])
    ours = per_seed[:, None].repeat(100, axis=1)
    estimate = paired_difference(ours, np.zeros_like(ours))
    low, high = bootstrap_ci(per_seed)
    assert estimate.high - estimate.low > 0.6 * (high - low)


def test_the_episode_level_carries_the_within_seed_spread():
    # five identical seeds: only the episodes vary, so resampling seeds alone would give a point
    episodes = _noise(22, 50.0, shape=(1, 100))
    ours = episodes.repeat(5, axis=0)
    estimate = paired_difference(ours, np.zeros_like(ours))
    low, high = bootstrap_ci(episodes[0])
    assert estimate.high - estimate.low > 0.3 * (high - low)


def test_a_retained_fraction_of_half_the_return_is_half():
    nominal = 300.0 + _noise(4, 10.0)
    estimate = retained_fraction(nominal, 0.5 * nominal)
    assert estimate.value == pytest.approx(0.5)
    assert estimate.low == pytest.approx(0.5) and estimate.high == pytest.approx(0.5)
    assert retained_fraction(-nominal, nominal) is None  # no share of a non-positive return


def test_unpaired_arrays_are_refused_with_their_shapes():
    with pytest.raises(PbviError, match=r"shapes \(5, 100\) and \(5, 10\)"):
        paired_difference(np.zeros((5, 100)), np.zeros((5, 10)))
    with pytest.raises(PbviError, match="finite"):
        paired_difference(np.full((2, 2), np.nan), np.zeros((2, 2)))


# -- the verdict rule ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("low", "high", "paper", "verdict", "reason"),
    [
        (20.0, 100.0, 71.0, "reproduced", "admits its +71"),
        (-10.0, 100.0, 71.0, "inconclusive", "covers both 0 and the paper's +71"),
        (-62.0, 44.0, 71.0, "contradicted", "effect size"),
        (10.0, 40.0, 71.0, "contradicted", "effect size: [+10, +40], on the paper's side of 0"),
        (-100.0, -10.0, 71.0, "contradicted", "direction"),
        (-1321.0, 746.0, 2634.0, "contradicted", "excludes the paper's +2634"),
        (-100.0, -20.0, -71.0, "reproduced", "admits its -71"),
        (-40.0, -10.0, -71.0, "contradicted", "effect size"),
        (5.0, 10.0, None, "reproduced", "lies above 0"),
        (-10.0, -5.0, None, "contradicted", "lies below 0"),
        (-1.0, 1.0, None, "inconclusive", "covers 0"),
    ],
)
def test_the_verdict_rule_on_hand_cases(low, high, paper, verdict, reason):
    found, why = claims.effect_verdict(low, high, paper)
    assert found == verdict and reason in why


def _overlap_rule(ours: np.ndarray, theirs: np.ndarray) -> str:
    """The old rule: each policy's mean over seeds with its own interval; a verdict only when they separate."""
    a, b = (bootstrap_ci(values.mean(axis=1)) for values in (ours, theirs))
    if a[0] <= b[1] and b[0] <= a[1]:
        return "inconclusive"
    return "reproduced" if ours.mean() > theirs.mean() else "contradicted"


def _sign_rule(low: float, high: float) -> str:
    """A rule that ignores the paper's effect size."""
    return "reproduced" if low > 0 else "contradicted" if high < 0 else "inconclusive"


def _unpaired_difference(ours: np.ndarray, theirs: np.ndarray, reps: int = 10_000) -> tuple[float, float]:
    """A two-level bootstrap that resamples each policy's episodes on their own (pairs broken)."""
    rng = np.random.default_rng(0)
    draws = []
    for values in (ours, theirs):
        rows = rng.integers(values.shape[0], size=(reps, values.shape[0], 1))
        columns = rng.integers(values.shape[1], size=(reps, *values.shape))
        draws.append(values[rows, columns].mean(axis=(1, 2)))
    low, high = np.quantile(draws[0] - draws[1], [0.025, 0.975])
    return float(low), float(high)


def test_pairing_resolves_what_start_states_hide_and_the_unpaired_rules_do_not():
    # starts differ by sd 300 and are the same for both policies; ours is better by 20 everywhere
    starts = _starts(5, spread=300.0)
    theirs = starts + _noise(6, 5.0)
    ours = starts + 20.0 + _noise(7, 5.0)
    paired = paired_difference(ours, theirs)
    assert claims.effect_verdict(paired.low, paired.high, 20.0)[0] == "reproduced"
    unpaired = _unpaired_difference(ours, theirs)
    assert claims.effect_verdict(*unpaired, 20.0)[0] == "inconclusive"


def test_a_difference_the_overlap_rule_calls_inconclusive_is_resolved():
    # seeds vary (training), episodes hardly: ours is 20 better on average, its seeds shuffled
    theirs = np.array([0.0, 10.0, 20.0, 30.0, 40.0])[:, None] + _noise(20, 1.0)
    ours = np.array([60.0, 20.0, 50.0, 30.0, 40.0])[:, None] + _noise(21, 1.0)
    estimate = paired_difference(ours, theirs)
    assert claims.effect_verdict(estimate.low, estimate.high, 20.0)[0] == "reproduced"
    assert _overlap_rule(ours, theirs) == "inconclusive"


def test_a_clear_miss_of_the_papers_effect_is_a_contradiction_that_the_sign_rule_misses():
    # no difference at all, measured well: the paper's +71 is excluded, the sign undecided
    theirs = _starts(8, spread=50.0) + _noise(9, 5.0)
    ours = theirs + _noise(10, 5.0)
    estimate = paired_difference(ours, theirs)
    assert claims.effect_verdict(estimate.low, estimate.high, 71.0)[0] == "contradicted"
    assert _sign_rule(estimate.low, estimate.high) == "inconclusive"


# -- Table 2's claim from leaderboard rows --------------------------------------------------------


def _rows(policy: str, config: str, env: str, returns: np.ndarray, *, trained: bool = True) -> list[dict]:
    return [
        {
            "task": "pbvi/Swimmer-v0",
            "env": env,
            "policy": policy,
            "config": config,
            "seed": seed,
            "protocol_hash": "p100",
            "protocol": "train[config];episodes=100;actions=deterministic;resets=paired:10000+i",
            "trained": trained,
            "episodes": returns.shape[1],
            "return_mean": float(values.mean()),
            "returns": ";".join(repr(float(v)) for v in values),
        }
        for seed, values in enumerate(returns)
    ]


def test_table2_judges_the_headline_config_paired_and_puts_the_others_beside_it():
    nominal, heavy = "pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0"
    starts = _starts(11, spread=40.0)
    dnn_heavy = 30.0 + starts + _noise(12, 3.0)
    rows = [
        *_rows("dnn", "default", nominal, 300.0 + _noise(13, 3.0)),
        *_rows("dnn", "default", heavy, dnn_heavy),
        *_rows("bvi", "C3", nominal, 300.0 + _noise(14, 3.0)),
        *_rows("bvi", "C3", heavy, dnn_heavy + 100.0),
        *_rows("bvi", "C1", heavy, dnn_heavy - 100.0),
        *_rows("expert", "default", nominal, np.full((5, 100), 350.0), trained=False),
        *_rows("expert", "default", heavy, np.full((5, 100), 140.0), trained=False),
    ]
    verdict = claims.beats_dnn(pd.DataFrame(rows), nominal, heavy)
    assert verdict.verdict == "reproduced" and verdict.scope.configs == ("C3",)
    assert verdict.difference.value == pytest.approx(100.0) and verdict.paper_effect == pytest.approx(71.0)
    assert [(part.scope.configs, part.verdict) for part in verdict.parts] == [(("C1",), "contradicted")]
    fractions = {(policy, config): value for policy, config, value in verdict.retained}
    expert = fractions[("expert", "default")]
    assert expert.value == pytest.approx(0.4) and expert.seeds == 1  # identical seeds count once
    assert fractions[("bvi", "C3")].value == pytest.approx((dnn_heavy + 100.0).mean() / 300.0, rel=1e-2)


def test_table2_without_per_episode_returns_is_not_tested_and_says_why():
    rows = pd.DataFrame(_rows("bvi", "C3", "pbvi/SwimmerHeavy-v0", np.ones((2, 3))))
    rows = pd.concat([rows, rows.assign(policy="dnn", config="default", returns=np.nan)])
    verdict = claims.beats_dnn(rows, "pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0")
    assert verdict.verdict == "not tested" and "per-episode returns" in verdict.reason
