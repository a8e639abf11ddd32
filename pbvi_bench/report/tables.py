"""The report's tables: the paper's Tables 1-3 beside ours, the DMC claims, a leaderboard per task
(the certificate tables are `certificates`).

Rendering only: the numbers come from `stats.estimate` (or `pbvi_bench.stats.aggregate`), the verdicts
from `claims`, their sentences from `sentences`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

from pbvi_bench.report import paper, sentences
from pbvi_bench.report.claims import BEATS_DNN, EMPHASIS, FAILS_BELOW, LEARNS_ABOVE, ClaimVerdict
from pbvi_bench.report.frames import action_dims, configs, nominal, original_or, paper_shifts, select
from pbvi_bench.report.stats import BOOTSTRAP_SEED, estimate, from_aggregate
from pbvi_bench.report.text import (
    DASH,
    count,
    format_estimate,
    format_number,
    format_paper,
    markdown,
    short,
    true_of_set,
)  # fmt: skip
from pbvi_bench.stats import GROUP_KEYS, aggregate

__all__ = ["dmc_section", "leaderboard_section", "table1", "table2", "table3"]

_OTHER_POLICIES = ("expert", "mcdropout", "ensemble")
_BETA = f"{paper.LIKELIHOOD_VARIANCE:g}"
_CONSTANT_COLUMN = f"d·½ln(2π·{_BETA})"


_SUPERSCRIPTS = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _format_weight(value: float) -> str:
    """λ as the paper writes it: `1`, `10⁶`, `10¹²`; other values as `format_number` does."""
    exponent = round(math.log10(value)) if value > 0 else 0
    if exponent and value == 10.0**exponent:
        return "10" + str(exponent).translate(_SUPERSCRIPTS)
    return format_number(value)


def _weights(rows: pd.DataFrame, config: str) -> str:
    """λ of a config's rows (`paper_bound_lambda`), else of the named config; `–` if neither knows it."""
    values = sorted({float(v) for v in rows["paper_bound_lambda"].dropna()}) if not rows.empty else []
    if not values:
        weight = paper.likelihood_weight(config)
        values = [weight] if weight is not None else []
    return " / ".join(_format_weight(v) for v in values) or DASH


def _paper_margin(printed: paper.PrintedBound | None, config: str) -> float | None:
    """(bound − l_X)/λ from the paper's printed values, where they have the digits for it."""
    weight = paper.likelihood_weight(config)
    if printed is None or weight is None or config not in paper.MARGIN_CONFIGS:
        return None
    return (printed.bound - printed.risk) / weight


def _table1_records(frame: pd.DataFrame, row: paper.BoundRow) -> list[dict[str, object]]:
    """One record per config: the paper's C1-C3 (dashes for ours without rows), then our other bvi configs."""
    rows = select(nominal(frame), policy="bvi", task=row.task)
    dims = action_dims(frame, row.task)
    base = {
        "task": row.row,
        "d": dims if dims is not None else DASH,
        _CONSTANT_COLUMN: format_number(dims * paper.NLL_CONSTANT_PER_DIM) if dims is not None else DASH,
    }
    ours = configs(rows, "bvi")
    names = [*paper.EMPHASIS_CONFIGS, *(c for c in ours if c not in paper.EMPHASIS_CONFIGS)]
    records = []
    for config in names:
        group = select(rows, config=config)
        printed = row.printed(config)
        record = {
            **base,
            "config": config,
            "λ": _weights(group, config),
            "paper λ·NLL": format_paper(printed.risk if printed else None),
            "paper bound": format_paper(printed.bound if printed else None),
            "paper margin": format_number(_paper_margin(printed, config)),
        }
        if group.empty:
            record.update(dict.fromkeys(("seeds", "our NLL", "our bound", "our margin", "bound holds"), DASH))
        else:
            record.update(
                {
                    "seeds": int(group["seed"].nunique()),
                    "our NLL": format_estimate(estimate(group, "nll_paper_units")),
                    "our bound": format_estimate(estimate(group, "paper_bound")),
                    "our margin": format_estimate(estimate(group, "paper_bound_margin")),
                    "bound holds": true_of_set(group, "paper_bound_holds"),
                }
            )
        records.append(record)
    return records


_TABLE1_COLUMNS = [
    "task", "config", "λ", "paper λ·NLL", "paper bound", "paper margin", "seeds", "our NLL", "our bound",
    "our margin", "bound holds", "d", _CONSTANT_COLUMN,
]  # fmt: skip


def table1(frame: pd.DataFrame, verdict: ClaimVerdict) -> list[str]:
    """Table 1 (validation NLL and the paper's bound, per config) beside ours, and its claim's verdict."""
    records = [record for row in paper.TABLE1 for record in _table1_records(frame, row)]
    beta = paper.LIKELIHOOD_VARIANCE
    above = [
        f"{row.row} {config}"
        for row in paper.TABLE1
        for config in paper.MARGIN_CONFIGS
        if (margin := _paper_margin(row.printed(config), config)) is not None and margin < 0
    ]
    own = (
        f" In the paper's own tables λ·NLL exceeds the bound for {', '.join(above)} (a negative paper margin)."
        if above
        else ""
    )
    line = (
        f'The claim "the bound always holds": {sentences.bound_always_holds(verdict)}. It is uninformative: '
        f"with the fixed likelihood variance {_BETA} the NLL is nearly the constant d·½·ln(2π·{_BETA}) = "
        f"{paper.NLL_CONSTANT_PER_DIM:.4f}·d nats (last column; the errors (a − f(x))²/{2 * beta:g} add little), "
        f"and the bound is λ times the training NLL plus s²/2 = ({_BETA} + λ)/2 plus (KL + ln(1/δ))/N, so its "
        f"margin is the training NLL minus the validation NLL plus ½ + {beta / 2:g}/λ + (KL + ln(1/δ))/(λN) "
        f"nats: over {beta / 2:g} at λ = 1 and about ½ for large λ, for almost any network whose errors are "
        f"small against a standard deviation of {math.sqrt(beta):g} z-score units."
    )
    return [
        "",
        "## Table 1: validation NLL and the paper's bound",
        "",
        "The paper's bound (equation 8, computed on the training split) for `bvi` on each nominal task, per "
        "config, as the paper prints it: it carries the likelihood weight λ (λ·NLL_train + (β + λ)/2 + "
        "(KL + ln(1/δ))/N), so the paper sets it beside λ times the validation NLL (`paper λ·NLL`: Table 1 "
        "for C1, the supplementary material's tables for C2 and C3). `our NLL` is the validation NLL per "
        "step (z-scored actions, the paper's units), `our bound` the bound as printed, `bound holds` counts "
        "rows with λ·NLL ≤ bound, and each margin is (bound − λ·NLL)/λ, nats per step: the bound's room "
        "above the NLL in the NLL's own units (at λ = 1, bound − NLL). The paper's C3 values have too few "
        "digits for a margin (`–`)." + own,
        "",
        markdown(records, _TABLE1_COLUMNS),
        "",
        line,
    ]


def _table2_records(frame: pd.DataFrame, row: paper.ShiftRow, modified: paper.ModifiedEnv) -> list[dict]:
    """bvi's configs and dnn's beside the paper's numbers (a dash config without rows), then other policies."""
    task, env = row.task, modified.env
    relevant = original_or(frame, task, env)
    pairs = set(zip(relevant["policy"], relevant["config"], strict=True))
    others = sorted(
        (pair for pair in pairs if pair[0] not in ("bvi", "dnn")),
        key=lambda pair: (pair[0] not in _OTHER_POLICIES, pair),
    )
    entries: list[tuple[str, str | None, float | None, float | None]] = []
    entries += [("bvi", c, row.ours_original, row.ours_modified) for c in configs(relevant, "bvi") or [None]]
    entries += [("dnn", c, row.dnn_original, row.dnn_modified) for c in configs(relevant, "dnn") or [None]]
    entries += [(p, c, None, None) for p, c in others]
    records = []
    for policy, config, paper_original, paper_modified in entries:
        cells = {e: select(frame, task=task, env=e, policy=policy, config=config) for e in (task, env)}
        original = estimate(cells[task], "return_mean") if config is not None else None
        shifted = estimate(cells[env], "return_mean") if config is not None else None
        records.append(
            {
                "task": row.row,
                "modified task": f"{short(env)} ({modified.label})",
                "policy": "ours (bvi)" if policy == "bvi" else policy,
                "config": config or DASH,
                "paper original": format_paper(paper_original),
                "ours original": format_estimate(original),
                "paper modified": format_paper(paper_modified),
                "ours modified": format_estimate(shifted),
            }
        )
    return records


def table2(frame: pd.DataFrame, verdicts: Sequence[ClaimVerdict]) -> list[str]:
    """Table 2 (reward on the original and the modified task) beside ours, and a verdict per modified env."""
    by_env = {(v.scope.task, v.scope.env): v for v in verdicts}
    records, lines_after = [], []
    for row in paper.TABLE2:
        for modified in row.modified_envs:
            records += _table2_records(frame, row, modified)
            verdict = sentences.beats_dnn(by_env[(row.task, modified.env)])
            lines_after.append(
                f"- {short(row.task)} → {short(modified.env)} ({modified.label}), "
                f'"ours beats DNN on the modified task": {verdict}.'
            )
    columns = ["task", "modified task", "policy", "config", "paper original", "ours original", "paper modified",
               "ours modified"]  # fmt: skip
    return [
        "",
        "## Table 2: reward on the original and the modified task",
        "",
        "Undiscounted episode return of `bvi` (the paper's technique, each config) and `dnn`, trained on the "
        "nominal task and evaluated on it (original) and on the modified task; other policies are extra rows. "
        "The paper reports one modified Swimmer; `SwimmerHeavy-v0` is the task of its supplementary table, "
        "`SwimmerLongTorso-v0` what its original code ran, so the paper's numbers stand beside both.",
        "",
        markdown(records, columns),
        "",
        *lines_after,
    ]


def table3(frame: pd.DataFrame, verdicts: Sequence[ClaimVerdict]) -> list[str]:
    """Table 3 (reward under the likelihood emphases) beside ours, and its claim's verdict."""
    by_task = {v.scope.task: v for v in verdicts}
    bvi = select(nominal(frame), policy="bvi")
    records = []
    for row in paper.TABLE3:
        record: dict[str, object] = {"task": row.row}
        for config, paper_value in zip(paper.EMPHASIS_CONFIGS, row.rewards, strict=True):
            ours = estimate(select(bvi, task=row.task, config=config), "return_mean")
            record[f"paper {config}"] = format_paper(paper_value)
            record[f"ours {config}"] = format_estimate(ours)
        scores = [item.estimate for item in by_task[row.task].evidence]
        record["normalized C1 / C2 / C3"] = " / ".join(format_number(s.mean if s else None) for s in scores)
        records.append(record)
    columns = [
        "task",
        *(f"{kind} {c}" for c in paper.EMPHASIS_CONFIGS for kind in ("paper", "ours")),
        "normalized C1 / C2 / C3",
    ]
    return [
        "",
        "## Table 3: reward under the likelihood emphases C1–C3",
        "",
        "Undiscounted episode return of `bvi` on each nominal task with likelihood weight λ = 1 (C1), 10⁶ (C2) "
        "and 10¹² (C3) (rows whose config is named C1, C2 or C3); the last column is our expert-normalized score "
        "(0 = random policy, 100 = expert).",
        "",
        markdown(records, columns),
        "",
        f'The claim "C1 fails to learn, C2 and C3 learn" (normalized score of C1 < {FAILS_BELOW:g}, of C2 and '
        f"C3 > {LEARNS_ABOVE:g}, by their means): {sentences.emphasis_learns(verdicts)}.",
    ]


def _family_verdict(verdicts: Sequence[ClaimVerdict]) -> str:
    """One verdict for a claim checked in several places: the common one, `mixed`, or `not tested`."""
    tested = {v.verdict for v in verdicts if v.verdict != "not tested"}
    if not tested:
        return "not tested"
    return tested.pop() if len(tested) == 1 else "mixed"


def dmc_section(
    frame: pd.DataFrame,
    gymnasium: tuple[Sequence[ClaimVerdict], Sequence[ClaimVerdict]],
    dmc: tuple[Sequence[ClaimVerdict], Sequence[ClaimVerdict]],
) -> list[str]:
    """The paper's claims of Tables 2 and 3 on the DeepMind Control Suite family beside the Gymnasium family.

    Args:
        frame: the report's rows.
        gymnasium: the Gymnasium family's (Table 2, Table 3) verdicts.
        dmc: the DMC family's (modified-env, emphasis) verdicts, by the same rules.
    """
    records = []
    for claim, index in ((BEATS_DNN, 0), (EMPHASIS, 1)):
        records.append(
            {
                "claim": claim,
                "Gymnasium MuJoCo": _family_verdict(gymnasium[index]),
                "DeepMind Control Suite": _family_verdict(dmc[index]),
            }
        )
    lines = [
        "",
        "## The claims on the DeepMind Control Suite family",
        "",
        "The paper's modified bodies mapped onto DMC's cheetah-run and swimmer6 (see `tasks/dmc-*.toml`), with the "
        "suite's own rewards (per step in [0, 1], no termination), trained and scored under the same protocol and "
        "checked with the same verdict rules as Tables 2 and 3 (a claim checked in several places is `mixed` when "
        "its places disagree).",
        "",
        markdown(records, ["claim", "Gymnasium MuJoCo", "DeepMind Control Suite"]),
        "",
    ]
    for verdict in dmc[0]:
        lines.append(
            f"- {short(str(verdict.scope.task))} → {short(str(verdict.scope.env))}, "
            f'"ours beats DNN on the modified task": {sentences.beats_dnn(verdict)}.'
        )
    for verdict in dmc[1]:
        scores = [item.estimate for item in verdict.evidence]
        rewards = [estimate(select(nominal(frame), policy="bvi", task=verdict.scope.task, config=c), "return_mean")
                   for c in paper.EMPHASIS_CONFIGS]  # fmt: skip
        lines.append(
            f'- {short(str(verdict.scope.task))}, "{EMPHASIS}": {verdict.verdict} (return C1 / C2 / C3: '
            + " / ".join(format_estimate(r) for r in rewards)
            + "; normalized: "
            + " / ".join(format_number(s.mean if s else None) for s in scores)
            + ")."
        )
    return lines


def _leaderboard_records(group: pd.DataFrame) -> list[dict[str, object]]:
    records = []
    for row in group.itertuples(index=False):
        seeds = row.seeds_return if not pd.isna(row.seeds_return) else row.seeds_nll
        returns = from_aggregate(row.mean_return, row.ci_low_return, row.ci_high_return, row.n_return, seeds)
        nlls = from_aggregate(row.mean_nll, row.ci_low_nll, row.ci_high_nll, row.n_nll, row.seeds_nll)
        records.append(
            {
                "env": short(row.env),
                "policy": row.policy,
                "config": row.config,
                "overrides": row.overrides or DASH,
                "seeds": int(seeds),
                "return": format_estimate(returns),
                "return rank": DASH if pd.isna(row.rank_return) else int(row.rank_return),
                "validation NLL": format_estimate(nlls),
                "NLL rank": DASH if pd.isna(row.rank_nll) else int(row.rank_nll),
            }
        )
    return records


def _paper_envs(task: str) -> set[str]:
    """The task's nominal env and its paper shifts."""
    return {task, *paper_shifts(task)}


def leaderboard_section(frame: pd.DataFrame) -> list[str]:
    """Per task, return and validation NLL of every (policy, config) with their ranks on the nominal env
    and the paper's modified envs; the ladders' other envs are counted and left to `pbvi-bench leaderboard`
    and the site, where each has its table."""
    # the report's rows already carry their protocol (`frames.load` fills in schema-1 rows)
    shown = frame["env"].astype(str).isin(set().union(*map(_paper_envs, frame["task"].astype(str).unique())))
    others = frame.loc[~shown].groupby("task")["env"].nunique()
    frame = frame[shown]
    returns = aggregate(frame, "return_mean", seed=BOOTSTRAP_SEED)
    nlls = aggregate(frame, "nll_gibbs", seed=BOOTSTRAP_SEED)
    lines = [
        "",
        "## Leaderboard per task",
        "",
        "Per (env, policy, config) on each task's nominal env and the paper's modified envs: episode return and "
        "the validation Gibbs NLL (nats per step, action units), each `mean [95% CI]` with its rank within the "
        "env (1 = best). The ladders' other envs, counted under each task, are ranked by "
        "`pbvi-bench leaderboard --task ID --leaderboard leaderboard` and on the site's task and method pages.",
    ]
    keys = [*GROUP_KEYS, "overrides", "protocol"]
    merged = returns.merge(nlls, on=keys, how="outer", suffixes=("_return", "_nll"))
    merged["nominal_last"] = merged["env"] != merged["task"]
    merged = merged.sort_values(
        ["task", "nominal_last", "env", "rank_return", "policy", "config"], kind="mergesort"
    )
    for task, group in merged.groupby("task", sort=True):
        records = _leaderboard_records(group)
        lines += ["", f"### {short(task)}", "", markdown(records, list(records[0]))]
        if others.get(task, 0):
            lines += [
                "",
                f"The ladders' other {count(int(others[task]), 'env')}: `pbvi-bench leaderboard --task {task}`.",
            ]
    return lines
