"""The paper's claims, checked against the leaderboard rows: structured verdicts, no text.

Each function returns `ClaimVerdict`s; `sentences` turns them into the report's sentences.

- Table 1, "the bound always holds": held when every `bvi` row on a nominal env with the paper's
  bound has λ times its validation NLL at or below the bound (`paper_bound_holds`; the bound
  carries λ).
- Table 2, "ours beats DNN on the modified task": per (bvi config, dnn config), held when bvi's
  interval of the return lies above dnn's, did not hold when below, not resolved when the two
  intervals overlap; mixed when the configs disagree.
- Table 3, "C1 fails to learn, C2 and C3 learn": per task, held when the mean normalized score
  of C1 is below `FAILS_BELOW` and those of C2 and C3 above `LEARNS_ABOVE`.

A claim without the rows to check it is "not tested". The same rules check Tables 2 and 3's
claims on the DeepMind Control Suite family (`dmc_modified_envs`, `dmc_nominal_tasks`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pandas as pd

from pbvi_bench.report import paper
from pbvi_bench.report.frames import DMC, configs, family_of, nominal, original_or, select
from pbvi_bench.report.stats import Estimate, estimate
from pbvi_bench.tasks import all_tasks, shifts_of

__all__ = [
    "BEATS_DNN",
    "BOUND_HOLDS",
    "EMPHASIS",
    "FAILS_BELOW",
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
    "emphasis_learns_everywhere",
]

Verdict = Literal["held", "did not hold", "not resolved", "mixed", "not tested"]
BOUND_HOLDS = "The bound always holds"
BEATS_DNN = "Ours beats DNN on the modified task"
EMPHASIS = "C1 fails to learn, C2 and C3 learn"
LEARNS_ABOVE = 50.0
"""Normalized score above which a config counts as having learned (Table 3's claim)."""
FAILS_BELOW = 20.0
"""Normalized score below which a config counts as having failed to learn."""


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
        parts: the finer verdicts it sums up (per task and config, or per pair of configs).
    """

    claim: str
    table: int
    scope: Scope
    verdict: Verdict
    evidence: tuple[Evidence, ...] = ()
    parts: tuple[ClaimVerdict, ...] = ()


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


def _rewards(frame: pd.DataFrame, task: str, env: str, policy: str, names: list[str]) -> list[Evidence]:
    """The return on `env` of each config of `policy` that has one."""
    found = []
    for config in names:
        value = estimate(select(frame, task=task, env=env, policy=policy, config=config), "return_mean")
        if value is not None:
            found.append(Evidence(policy, config, "return_mean", value))
    return found


def _compare(task: str, env: str, ours: Evidence, theirs: Evidence) -> ClaimVerdict:
    """One bvi config's return against one dnn config's (both from `_rewards`, so both estimated)."""
    bvi, dnn = ours.estimate, theirs.estimate
    # A win or a loss needs separated intervals; overlapping ones decide nothing.
    if bvi is None or dnn is None or bvi.overlaps(dnn):
        verdict: Verdict = "not resolved"
    else:
        verdict = "held" if bvi.mean > dnn.mean else "did not hold"
    return ClaimVerdict(BEATS_DNN, 2, Scope(task, env, (ours.config,)), verdict, (ours, theirs))


def beats_dnn(frame: pd.DataFrame, task: str, env: str) -> ClaimVerdict:
    """Table 2's claim on one modified env: each `bvi` config against each `dnn` config.

    Args:
        frame: leaderboard rows.
        task: the nominal task, e.g. `pbvi/Swimmer-v0`.
        env: the modified env, e.g. `pbvi/SwimmerHeavy-v0`.

    Returns:
        The verdict with one part per (dnn config, bvi config) pair, dnn's configs outermost; its
        evidence is the return of every config that has rows on `env` (bvi's, then dnn's).
    """
    relevant = original_or(frame, task, env)
    bvi_configs = configs(relevant, "bvi")
    bvi = _rewards(frame, task, env, "bvi", bvi_configs)
    dnn = _rewards(frame, task, env, "dnn", configs(relevant, "dnn"))
    scope = Scope(task, env, tuple(bvi_configs))
    if not bvi or not dnn:
        return ClaimVerdict(BEATS_DNN, 2, scope, "not tested", tuple(bvi + dnn))
    parts = tuple(_compare(task, env, ours, theirs) for theirs in dnn for ours in bvi)
    verdicts = {part.verdict for part in parts}
    verdict: Verdict = parts[0].verdict if len(verdicts) == 1 else "mixed"
    return ClaimVerdict(BEATS_DNN, 2, scope, verdict, tuple(bvi + dnn), parts)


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
