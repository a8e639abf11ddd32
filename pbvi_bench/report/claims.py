"""The paper's claims, checked against the leaderboard rows: structured verdicts, no text.

Each function returns `ClaimVerdict`s; `sentences` turns them into the report's sentences.

- Table 1, "the bound always holds": held when every `bvi` row on a nominal env with the paper's
  bound has λ times its validation NLL at or below the bound (`paper_bound_holds`; the bound
  carries λ).
- Table 2, "ours beats DNN on the modified task": on each modified env, the paired difference of
  returns (bvi − dnn, `pbvi_bench.paired.paired_difference`: seed s with seed s, episode i with
  episode i, which share their resets) with its two-level bootstrap interval, judged against the
  paper's difference by `effect_verdict`: reproduced, contradicted (in direction or in effect
  size, said which) or inconclusive. The headline is bvi `HEADLINE_CONFIG`; the other configs are
  judged the same way beside it (`parts`), never mixed into it. Each policy's retained fraction
  (modified / nominal return) comes with it, the expert's as the reference.
- Table 3, "C1 fails to learn, C2 and C3 learn": per task, held when the mean normalized score
  of C1 is below `FAILS_BELOW` and those of C2 and C3 above `LEARNS_ABOVE`.

A claim without the rows to check it is "not tested". The same rules check Tables 2 and 3's
claims on the DeepMind Control Suite family (`dmc_modified_envs`, `dmc_nominal_tasks`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from pbvi_bench.paired import PairedEstimate, paired_difference, retained_fraction
from pbvi_bench.report import paper
from pbvi_bench.report.frames import DMC, configs, family_of, nominal, select
from pbvi_bench.report.stats import BOOTSTRAP_SEED, Estimate, estimate
from pbvi_bench.stats import untrained_deterministic
from pbvi_bench.tasks import all_tasks, shifts_of

__all__ = [
    "BEATS_DNN",
    "BOUND_HOLDS",
    "EMPHASIS",
    "FAILS_BELOW",
    "HEADLINE_CONFIG",
    "LEARNS_ABOVE",
    "ClaimVerdict",
    "Evidence",
    "Scope",
    "Verdict",
    "beats_dnn",
    "beats_dnn_everywhere",
    "bound_always_holds",
    "dmc_modified_envs",
    "dmc_nominal_tasks",
    "emphasis_learns",
    "effect_verdict",
    "judged",
    "on_common_seeds",
    "emphasis_learns_everywhere",
    "returns_matrix",
]

Verdict = Literal["held", "did not hold", "reproduced", "contradicted", "inconclusive", "not tested"]
BOUND_HOLDS = "The bound always holds"
BEATS_DNN = "Ours beats DNN on the modified task"
EMPHASIS = "C1 fails to learn, C2 and C3 learn"
LEARNS_ABOVE = 50.0
"""Normalized score above which a config counts as having learned (Table 3's claim)."""
FAILS_BELOW = 20.0
"""Normalized score below which a config counts as having failed to learn."""
HEADLINE_CONFIG = "C3"
"""The bvi config of Table 2's headline: λ = 10¹², the original code's default (`-elec 12`) and
the emphasis its supplementary figures name; C1 and C2 are judged beside it."""
COMPARED_WITH = ("dnn", "default")
"""The (policy, config) Table 2 compares ours with."""


@dataclass(frozen=True)
class Scope:
    """Where a verdict was checked.

    Attributes:
        task: the nominal task; None for every task.
        env: the env evaluated on; None for each task's nominal env.
        configs: the `bvi` configs the verdict speaks of.
    """

    task: str | None = None
    env: str | None = None
    configs: tuple[str, ...] = ()


@dataclass(frozen=True)
class Evidence:
    """One measurement a verdict rests on, from the rows of one (policy, config).

    Attributes:
        policy: the rows' policy.
        config: the rows' config.
        column: the leaderboard column measured.
        estimate: the column's mean across seeds with its interval (None for a per-row check, or
            where no row has the column).
        rows: for a per-row check (a boolean column such as `paper_bound_holds`): the rows checked.
        failed: for a per-row check: the rows where it is false.
    """

    policy: str
    config: str
    column: str
    estimate: Estimate | None = None
    rows: int = 0
    failed: int = 0


@dataclass(frozen=True)
class ClaimVerdict:
    """A claim of the paper and whether it held here.

    Attributes:
        claim: the claim, e.g. `BOUND_HOLDS`.
        table: the paper's table that makes it (1, 2 or 3).
        scope: where it was checked.
        verdict: what the rows say.
        evidence: the measurements it rests on.
        parts: the finer verdicts it sums up (per task and config), or that stand beside it
            (Table 2: the other bvi configs).
        reason: one line saying why (Table 2's verdicts).
        difference: Table 2: the paired difference of returns, ours − dnn, on the modified env.
        paper_effect: Table 2: the paper's difference (None where the paper has none).
        retained: Table 2: (policy, config, modified / nominal return) of each policy compared
            and of the expert.
    """

    claim: str
    table: int
    scope: Scope
    verdict: Verdict
    evidence: tuple[Evidence, ...] = ()
    parts: tuple[ClaimVerdict, ...] = ()
    reason: str = ""
    difference: PairedEstimate | None = None
    paper_effect: float | None = None
    retained: tuple[tuple[str, str, PairedEstimate | None], ...] = ()


def bound_always_holds(frame: pd.DataFrame) -> ClaimVerdict:
    """Table 1's claim over the `bvi` rows on nominal envs, with one part per (task, config)."""
    bvi = select(nominal(frame), policy="bvi")
    checked = bvi[bvi["paper_bound_holds"].notna()]
    parts = []
    for (task, config), rows in checked.groupby(["task", "config"], sort=True):
        failed = int((~rows["paper_bound_holds"].astype(bool)).sum())
        evidence = Evidence("bvi", config, "paper_bound_holds", rows=len(rows), failed=failed)
        verdict: Verdict = "held" if failed == 0 else "did not hold"
        parts.append(ClaimVerdict(BOUND_HOLDS, 1, Scope(task, task, (config,)), verdict, (evidence,)))
    if not parts:
        verdict = "not tested"
    else:
        verdict = "held" if all(part.verdict == "held" for part in parts) else "did not hold"
    scope = Scope(configs=tuple(sorted(set(checked["config"]))))
    return ClaimVerdict(BOUND_HOLDS, 1, scope, verdict, parts=tuple(parts))


def _signed(value: float) -> str:
    return f"{value:+.3g}" if abs(value) < 1000 else f"{value:+.0f}"


def effect_verdict(low: float, high: float, paper_effect: float | None) -> tuple[Verdict, str]:
    """Judge an interval [low, high] of our difference against the paper's difference.

    - contradicted (direction): the interval lies wholly on the other side of 0;
    - contradicted (effect size): it lies on the paper's side of 0 or covers 0, but wholly short
      of the paper's effect (an effect as large as the paper's is excluded);
    - reproduced: it lies wholly on the paper's side of 0 and does not exclude the paper's effect;
    - inconclusive: it covers 0 and the paper's effect.

    Without a paper effect (`None`: a family the paper did not run) only the direction of
    `paper_effect`'s sign cannot be known either: then "reproduced" means wholly above 0
    (ours better), "contradicted" wholly below.

    Returns:
        The verdict and a one-line reason.
    """
    interval = f"[{_signed(low)}, {_signed(high)}]"
    if paper_effect is None or paper_effect == 0:
        if low > 0:
            return "reproduced", f"{interval} lies above 0 (no effect size of the paper's to test)"
        if high < 0:
            return "contradicted", f"{interval} lies below 0 (direction; no effect size of the paper's)"
        return "inconclusive", f"{interval} covers 0"
    sign = 1.0 if paper_effect > 0 else -1.0
    near, far = sorted((sign * low, sign * high))  # in the paper's direction
    effect = sign * paper_effect
    if far < 0:
        return (
            "contradicted",
            f"direction: {interval} lies on the other side of 0 from the paper's {_signed(paper_effect)}",
        )
    if far < effect:
        side = "on the paper's side of 0" if near > 0 else "covering 0"
        return (
            "contradicted",
            f"effect size: {interval}, {side}, excludes the paper's {_signed(paper_effect)}",
        )
    if near > 0:
        return (
            "reproduced",
            f"{interval} lies on the paper's side of 0 and admits its {_signed(paper_effect)}",
        )
    return "inconclusive", f"{interval} covers both 0 and the paper's {_signed(paper_effect)}"


def returns_matrix(rows: pd.DataFrame) -> tuple[list[int], np.ndarray] | None:
    """Per-episode returns of rows of one (policy, config, env, protocol): (seeds, (S, E) array).

    One row per seed (the first); an untrained deterministic policy's identical seeds count once.
    None without rows, when a row has no per-episode returns, or when the seeds' episode counts differ.
    """
    if rows.empty:
        return None
    first = rows.sort_values("seed", kind="mergesort").drop_duplicates("seed")
    texts = [str(text) for text in first["returns"]]
    if any(text in ("", "nan", "None") for text in texts):
        return None
    values = [np.array([float(v) for v in text.split(";")]) for text in texts]
    if len({v.size for v in values}) != 1 or not all(np.isfinite(v).all() for v in values):
        return None
    matrix = np.stack(values)
    seeds = [int(seed) for seed in first["seed"]]
    if len(seeds) > 1 and untrained_deterministic(first) and np.all(matrix == matrix[0]):
        return seeds[:1], matrix[:1]
    return seeds, matrix


def on_common_seeds(
    ours: tuple[list[int], np.ndarray] | None, theirs: tuple[list[int], np.ndarray] | None
) -> tuple[np.ndarray, np.ndarray] | None:
    """Two `returns_matrix` results cut to their common seeds, seed s beside seed s; None when
    either is None, they share no seed, or their episode counts differ."""
    if ours is None or theirs is None or ours[1].shape[1] != theirs[1].shape[1]:
        return None
    common = sorted(set(ours[0]) & set(theirs[0]))
    if not common:
        return None
    a, b = (found[1][[found[0].index(s) for s in common]] for found in (ours, theirs))
    return a, b


def _paired(ours: pd.DataFrame, theirs: pd.DataFrame) -> tuple[np.ndarray, np.ndarray] | None:
    """The two groups' returns on their common seeds under a common protocol (the first such, by hash)."""
    for protocol in sorted(set(ours["protocol_hash"]) & set(theirs["protocol_hash"])):
        pair = on_common_seeds(
            returns_matrix(ours[ours["protocol_hash"] == protocol]),
            returns_matrix(theirs[theirs["protocol_hash"] == protocol]),
        )
        if pair is not None:
            return pair
    return None


def retained(frame: pd.DataFrame, task: str, env: str, policy: str, config: str) -> PairedEstimate | None:
    """mean(return on `env`) / mean(return on the task's nominal env) of one (policy, config), per seed paired."""
    rows = select(frame, task=task, policy=policy, config=config)
    pair = _paired(rows[rows["env"] == task], rows[rows["env"] == env])
    if pair is None:
        return None
    return retained_fraction(pair[0], pair[1], seed=BOOTSTRAP_SEED)


def judged(
    frame: pd.DataFrame,
    task: str,
    env: str,
    config: str,
    paper_effect: float | None,
    against: tuple[str, str] = COMPARED_WITH,
) -> ClaimVerdict:
    """bvi `config` against `against` (a (policy, config), dnn by default) on `env`: the paired
    difference of returns, its verdict, and the retained fractions of both and of the expert.

    Args:
        frame: the rows to judge from (one protocol per (task, policy, config), or filtered to one
            variant of the experiment, `report.variants`).
        task: the nominal task.
        env: the modified env.
        config: the bvi config.
        paper_effect: the paper's difference on `env` (None: the paper has none).
        against: the (policy, config) bvi is set beside.
    """
    on_env = select(frame, task=task, env=env)
    ours, theirs = (
        select(on_env, policy="bvi", config=config),
        select(on_env, policy=against[0], config=against[1]),
    )
    scope = Scope(task, env, (config,))
    evidence = tuple(
        Evidence(policy, name, "return_mean", value)
        for policy, name, rows in (("bvi", config, ours), (*against, theirs))
        if (value := estimate(rows, "return_mean")) is not None
    )
    retained_fractions = tuple(
        (policy, name, retained(frame, task, env, policy, name))
        for policy, name in (("bvi", config), against, ("expert", "default"))
    )
    pair = _paired(ours, theirs)
    if pair is None:
        reason = f"no per-episode returns of bvi and {against[0]} under one protocol on this env"
        return ClaimVerdict(
            BEATS_DNN, 2, scope, "not tested", evidence, reason=reason, paper_effect=paper_effect
        )
    difference = paired_difference(pair[0], pair[1], seed=BOOTSTRAP_SEED)
    verdict, reason = effect_verdict(difference.low, difference.high, paper_effect)
    if difference.seeds < 2:
        verdict, reason = "inconclusive", f"one seed only; {reason}"
    return ClaimVerdict(
        BEATS_DNN, 2, scope, verdict, evidence, reason=reason, difference=difference,
        paper_effect=paper_effect, retained=retained_fractions,
    )  # fmt: skip


def beats_dnn(frame: pd.DataFrame, task: str, env: str) -> ClaimVerdict:
    """Table 2's claim on one modified env: bvi `HEADLINE_CONFIG` against dnn, the other configs beside it.

    Args:
        frame: leaderboard rows, one protocol per (task, policy, config) (`frames.one_protocol`).
        task: the nominal task, e.g. `pbvi/Swimmer-v0`.
        env: the modified env, e.g. `pbvi/SwimmerHeavy-v0`.

    Returns:
        The headline verdict (its `difference`, `reason`, `retained`), with one part per other bvi
        config that has rows on `env`, judged the same way.
    """
    effect = paper.table2_effect(task)
    headline = judged(frame, task, env, HEADLINE_CONFIG, effect)
    others = [c for c in configs(select(frame, task=task, env=env), "bvi") if c != HEADLINE_CONFIG]
    parts = tuple(judged(frame, task, env, config, effect) for config in others)
    return dataclasses.replace(headline, parts=parts)


def beats_dnn_everywhere(frame: pd.DataFrame) -> list[ClaimVerdict]:
    """`beats_dnn` on every modified env of the paper's Table 2, in its order."""
    return [
        beats_dnn(frame, row.task, modified.env) for row in paper.TABLE2 for modified in row.modified_envs
    ]


def emphasis_learns(frame: pd.DataFrame, task: str) -> ClaimVerdict:
    """Table 3's claim on one task: the normalized scores of `bvi` C1, C2, C3 on its nominal env.

    The evidence is one normalized-score estimate per config of `paper.EMPHASIS_CONFIGS`, in that
    order (None where the config has no score); any None leaves the claim not tested.
    """
    rows = select(nominal(frame), policy="bvi", task=task)
    evidence = tuple(
        Evidence("bvi", config, "normalized_score", estimate(select(rows, config=config), "normalized_score"))
        for config in paper.EMPHASIS_CONFIGS
    )
    means = [item.estimate.mean for item in evidence if item.estimate is not None]
    if len(means) < len(evidence):
        verdict: Verdict = "not tested"
    else:
        learned = means[0] < FAILS_BELOW and min(means[1:]) > LEARNS_ABOVE
        verdict = "held" if learned else "did not hold"
    return ClaimVerdict(EMPHASIS, 3, Scope(task, task, paper.EMPHASIS_CONFIGS), verdict, evidence)


def emphasis_learns_everywhere(frame: pd.DataFrame) -> list[ClaimVerdict]:
    """`emphasis_learns` on every task of the paper's Table 3, in its order."""
    return [emphasis_learns(frame, row.task) for row in paper.TABLE3]


def dmc_nominal_tasks() -> list[str]:
    """The nominal DeepMind Control Suite tasks of the registry, sorted."""
    return sorted(t.id for t in all_tasks().values() if t.role == "nominal" and family_of(t.id) == DMC)


def dmc_modified_envs() -> list[tuple[str, str]]:
    """(nominal task, paper-analog modified env) of the DMC family: Table 2's pairs on its bodies."""
    return [
        (task, env.id) for task in dmc_nominal_tasks() for env in shifts_of(task) if env.role == "paper-shift"
    ]
