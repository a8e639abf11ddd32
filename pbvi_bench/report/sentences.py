"""The report's prose: its header and the sentences that state each claim's verdict."""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from pbvi_bench.report import paper
from pbvi_bench.report.claims import EMPHASIS, ClaimVerdict
from pbvi_bench.report.frames import LeftOut
from pbvi_bench.report.stats import BOOTSTRAP_SEED
from pbvi_bench.report.text import DASH, count, format_fraction, format_paired, markdown, short

__all__ = [
    "beats_dnn",
    "bound_always_holds",
    "claims_section",
    "emphasis_learns",
    "first_screen",
    "provenance",
    "retained_cells",
    "retained_line",
]


def _left_out(item: LeftOut) -> str:
    label = f"`{item.overrides}`" if item.overrides else "the config's own values"
    if item.same_overrides:
        label += f" under protocol `{item.protocol}`"
    return f"{short(item.task)} {item.policy} {item.config} with {label} ({count(item.seeds, 'seed')})"


def provenance(frame: pd.DataFrame, left_out: Sequence[LeftOut] = ()) -> list[str]:
    """The report's last section: what it reads and how it counts, the protocols of its rows, the commits."""
    files = ", ".join(
        f"`{short(task)}.csv` ({len(rows)} rows)" for task, rows in frame.groupby("task", sort=True)
    )
    versions = sorted({str(v) for v in frame["pbvi_bench_version"].dropna()})
    commits = sorted({str(v) for v in frame["git_commit"].dropna()})
    lines = [
        "",
        "## Provenance",
        "",
        "A reproduction of Thakur et al., *Unifying Variational Inference and PAC-Bayes for Supervised "
        "Learning that Scales* (CoRL 2019), read from the leaderboard CSVs of this folder: "
        f"{files}. Our numbers are the mean across seeds with a 95% percentile-bootstrap interval of the mean "
        "(one value per seed; the exact bootstrap distribution up to 6 seeds, else 10,000 resamples with seed "
        f"{BOOTSTRAP_SEED}), written `mean [low, high]`; a single value has no interval; `–` marks a cell "
        "without data. "
        "The paper's numbers are copied from its tables.",
    ]
    runs = frame.drop_duplicates("run_id")
    counts = runs["overrides"].value_counts().sort_index()  # `frames.load` filled missing overrides with ""
    protocols = "; ".join(
        f"{number} with `{value}`" if value else f"{number} with the config's own values"
        for value, number in counts.items()
    )
    lines += [
        "",
        f"Protocol: of {len(runs)} runs, {protocols}. A reduced protocol (fewer epochs than the paper's "
        f"{paper.EPOCHS}) is not the paper's; compare its rows with the paper's numbers with that in mind.",
    ]
    if left_out:
        lines += [
            "",
            "Every cell below pools one protocol: per (task, policy, config) one that is not a variant and "
            "scores the paper's shift, the reference protocol's where it has rows, else the one with the most "
            "seeds (on a tie, the config's own values). Left out here (they stay in the CSVs and in "
            "`pbvi-bench leaderboard`): " + "; ".join(map(_left_out, left_out)) + ".",
        ]
    if versions or commits:
        lines += [
            "",
            f"Rows written by pbvi-bench {', '.join(versions) or DASH} (commits {', '.join(commits) or DASH}).",
        ]
    if "machine" in runs:
        machines = runs["machine"].fillna("").astype(str)
        named = machines[machines != ""].value_counts().sort_index()
        unrecorded = int((machines == "").sum())
        if len(named):
            lines += [
                "",
                "Machines (the CPU and torch threads of each run; another CPU can round apart): "
                + "; ".join(f"{count(number, 'run')} on `{name}`" for name, number in named.items())
                + (
                    f"; {count(unrecorded, 'run')} made before rows recorded their machine."
                    if unrecorded
                    else "."
                ),
            ]
    return lines


def bound_always_holds(verdict: ClaimVerdict) -> str:
    """What the rows say of Table 1's claim, e.g. `held here, in all 18 `bvi` rows on nominal envs`."""
    if verdict.verdict == "not tested":
        return "not tested here (no `bvi` rows with the paper's bound on a nominal env)"
    checks = [item for part in verdict.parts for item in part.evidence]
    rows = sum(item.rows for item in checks)
    if verdict.verdict == "held":
        return f"held here, in all {rows} `bvi` rows on nominal envs"
    failed = sum(item.failed for item in checks)
    where = sorted(
        f"{short(str(part.scope.task))} {part.scope.configs[0]}"
        for part in verdict.parts
        if part.verdict == "did not hold"
    )
    return f"did not hold here: λ·NLL exceeds the bound in {failed} of {rows} `bvi` rows ({', '.join(where)})"


def _one_config(verdict: ClaimVerdict) -> str:
    """`bvi C3 − dnn: +12 [-4, +30] over 5 seeds × 100 paired episodes: inconclusive (reason)`."""
    config = verdict.scope.configs[0]
    if verdict.difference is None:
        return f"bvi {config} − dnn: {verdict.verdict} ({verdict.reason})"
    d = verdict.difference
    return (
        f"bvi {config} − dnn {format_paired(d)} over {count(d.seeds, 'seed')} × {d.episodes} paired episodes: "
        f"**{verdict.verdict}** ({verdict.reason})"
    )


def beats_dnn(verdict: ClaimVerdict) -> str:
    """What the rows say of Table 2's claim on one modified env: the headline, then the other configs beside it."""
    text = _one_config(verdict)
    if verdict.parts:
        text += "; beside it: " + "; ".join(_one_config(part) for part in verdict.parts)
    return text


def retained_cells(verdict: ClaimVerdict) -> str:
    """`bvi C3 8% [..], dnn 10% [..], expert –`: each policy's retained fraction, `–` where it has none."""
    return ", ".join(
        f"{policy}{'' if config == 'default' else ' ' + config} {format_fraction(value)}"
        for policy, config, value in verdict.retained
    )


def retained_line(verdict: ClaimVerdict) -> str:
    """`retained (modified / nominal return): bvi C3 8% [..], dnn 10% [..], expert 37% [..]`."""
    return "retained (modified / nominal return): " + retained_cells(verdict)


def emphasis_learns(verdicts: Sequence[ClaimVerdict]) -> str:
    """What the rows say of Table 3's claim: the tasks where it held, did not hold, was not tested."""
    tasks = {
        kind: ", ".join(short(str(v.scope.task)) for v in verdicts if v.verdict == kind)
        for kind in ("held", "did not hold", "not tested")
    }
    names = paper.EMPHASIS_CONFIGS
    parts = [f"{kind} on {tasks[kind]}" for kind in ("held", "did not hold") if tasks[kind]]
    if tasks["not tested"]:
        parts.append(
            f"not tested on {tasks['not tested']} (no {', '.join(names[:-1])} and {names[-1]} rows with a "
            "normalized score)"
        )
    return "; ".join(parts)


def claims_section(
    bound: ClaimVerdict, beats: Sequence[ClaimVerdict], emphasis: Sequence[ClaimVerdict]
) -> list[str]:
    """The list of the paper's claims, each with its verdict here."""
    lines = ["", "## Claims of the paper, checked here", ""]
    lines.append(f'- "{bound.claim}" (Table {bound.table}): {bound_always_holds(bound)}')
    lines += [f'- "{v.claim}", {short(str(v.scope.env))} (Table {v.table}): {beats_dnn(v)}' for v in beats]
    lines.append(f'- "{EMPHASIS}" (Table 3): {emphasis_learns(emphasis)}')
    return lines


def _percent(fraction: float) -> str:
    """`41%`; a share under 1% keeps a decimal (`-0.3%`), so it does not read as `-0%`."""
    return f"{fraction:.1%}" if abs(fraction) < 0.01 else f"{fraction:.0%}"


def _table2_paper(task: str) -> str:
    row = next(row for row in paper.TABLE2 if row.task == task)
    return (
        f"{row.effect:+g} (ours {row.ours_modified:g} vs DNN {row.dnn_modified:g}; retained "
        f"{_percent(row.retained('ours'))} vs {_percent(row.retained('dnn'))})"
    )


def _table2_ours(verdict: ClaimVerdict) -> str:
    d = verdict.difference
    if d is None:
        return DASH
    return f"{format_paired(d)} ({d.seeds} × {d.episodes})"


def first_screen(
    bound: ClaimVerdict,
    beats: Sequence[ClaimVerdict],
    emphasis: Sequence[ClaimVerdict],
    dmc_beats: Sequence[ClaimVerdict] = (),
    ladders: Sequence[str] = (),
    ways: str = "",
    certificate: str = "",
    certificate_table: Sequence[str] = (),
) -> list[str]:
    """The report's first screen: each claim, the paper's number, ours with its interval, the verdict, why.

    Table 2's rows are the headline config's (`claims.HEADLINE_CONFIG`) paired difference bvi − dnn
    on each modified env; the retained fractions follow, then the aggregates over each family's
    shift ladder (`ladders`, lines of `summary.ladder_lines`), the line saying which of the original
    code's ways bring Table 2 back (`ways`, `variants.variants_line`), Tables 1 and 3, the headline
    certificate (`certificate`, `summary.certificate_line`) and its table per task and policy
    (`certificate_table`, `summary.certificate_table`), and last the other configs' Table 2
    verdicts, a table of their own.
    """
    records = []
    for verdict in beats:
        records.append(
            {
                "claim (table)": f"{verdict.claim} (2)",
                "where": short(str(verdict.scope.env)),
                "paper: ours − DNN": _table2_paper(str(verdict.scope.task)),
                f"here: bvi {verdict.scope.configs[0]} − dnn (seeds × episodes)": _table2_ours(verdict),
                "verdict": verdict.verdict,
                "why": verdict.reason,
            }
        )
    for verdict in dmc_beats:
        records.append(
            {
                "claim (table)": f"{verdict.claim} (2, DMC)",
                "where": short(str(verdict.scope.env)),
                "paper: ours − DNN": "not run by the paper",
                f"here: bvi {verdict.scope.configs[0]} − dnn (seeds × episodes)": _table2_ours(verdict),
                "verdict": verdict.verdict,
                "why": verdict.reason,
            }
        )
    columns = list(records[0]) if records else ["claim (table)", "where", "verdict", "why"]
    lines = [
        "# pbvi-bench report",
        "",
        "Does the Bayesian policy of Thakur et al. (CoRL 2019) hold up better than a DNN when the body changes? "
        "Each claim with the paper's number, ours with its 95% interval, the verdict and why. Differences are "
        "paired: every policy's episode i resets with the same seed, seed s of one policy is set beside seed s "
        "of the other, and the interval is a two-level bootstrap over seeds and episodes. A verdict is "
        "*reproduced* (the interval lies on the paper's side of 0 and admits its effect), *contradicted* (on "
        "the other side, or short of the paper's effect: said which) or *inconclusive*. How the rows were made "
        "and what differs from the paper: the end of this report.",
        "",
        markdown(records, columns),
        "",
    ]
    lines += [f"- {short(str(v.scope.env))}: {retained_line(v)}." for v in beats if v.retained]
    lines += list(ladders)
    if ways:
        lines.append(ways)
    lines += [
        f'- "{bound.claim}" (Table 1): {bound_always_holds(bound)}. With the paper\'s likelihood variance of '
        f"{paper.LIKELIHOOD_VARIANCE:g} the NLL is nearly the constant {paper.NLL_CONSTANT_PER_DIM:.3f} nats "
        f"per action dim and the bound adds s²/2 = (β + λ)/2, {(paper.LIKELIHOOD_VARIANCE + 1) / 2:g} at λ = 1, so "
        "holding says little; "
        "the certified bound below is the one that can fail.",
        f'- "{EMPHASIS}" (Table 3): {emphasis_learns(emphasis)}.',
    ]
    if certificate:
        lines.append(certificate)
    if certificate_table:
        lines += ["", *certificate_table]
    beside = [
        {
            "where": short(str(verdict.scope.env)),
            "here: bvi − dnn (seeds × episodes)": f"bvi {part.scope.configs[0]} − dnn: {_table2_ours(part)}",
            "verdict": part.verdict,
            "why": part.reason,
        }
        for verdict in beats
        for part in verdict.parts
    ]
    if beside:
        lines += [
            "",
            "Table 2's claim on the other bvi configs, beside the headline (not pooled into it):",
            "",
        ]
        lines.append(markdown(beside, list(beside[0])))
    return lines
