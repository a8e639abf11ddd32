"""The reproduction report: the paper's tables beside ours, the certified bound, and figures.

`write_report` reads a leaderboard folder (the per-task CSVs that `leaderboard.py` writes, and
the training traces the harness copies to `<folder>/traces/<run_id>-seed<seed>.csv`) and writes
`REPORT.md` with PNG figures beside it. It only reads those files: nothing is trained or rolled
out. The output is a function of the CSVs alone: no timestamps or paths of the machine, every
group sorted, bootstrap intervals from a fixed seed and PNGs saved without software metadata, so
regenerating from the same CSVs gives byte-identical files.

Our numbers are the mean across seeds with a 95% percentile-bootstrap interval of that mean
(`metrics.bootstrap_ci`, seed `BOOTSTRAP_SEED`), written `mean [low, high]`; a cell without data
is `–`. The paper's numbers are those of Thakur et al. (CoRL 2019), Tables 1-3.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from pbvi_bench import leaderboard
from pbvi_bench.errors import PbviError
from pbvi_bench.metrics import bootstrap_ci, pearson_r
from pbvi_bench.tasks import get_task

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "BOOTSTRAP_SEED",
    "FIGURE_FILES",
    "REPORT_FILE",
    "Estimate",
    "format_estimate",
    "format_number",
    "write_report",
]

REPORT_FILE = "REPORT.md"
"""Name of the Markdown report inside the leaderboard folder."""
FIGURE_FILES = MappingProxyType(
    {
        "trace": "report_elbo_bound.png",
        "generalization": "report_generalization.png",
        "certificate": "report_certificate.png",
        "profile": "report_profile.png",
    }
)
"""Figure name -> PNG file written beside the report."""
BOOTSTRAP_SEED = 0
"""Seed of every bootstrap interval in the report (the same as `leaderboard.aggregate`'s)."""
MAX_TRACES = 4
"""Most training traces drawn in the ELBO-against-bound figure."""
LIKELIHOOD_VARIANCE = 100.0
"""The paper's fixed likelihood variance beta (z-scored actions)."""
NLL_CONSTANT_PER_DIM = 0.5 * math.log(2.0 * math.pi * LIKELIHOOD_VARIANCE)
"""½·ln(2π·100) ≈ 3.2215 nats: the NLL per action dim of N(a | f(x), 100) at a = f(x)."""
ACTION_DIMS = MappingProxyType(
    {
        "pbvi/Swimmer-v0": 2,
        "pbvi/HalfCheetah-v0": 6,
        "pbvi/Hopper-v0": 3,
        "pbvi/Walker2d-v0": 6,
        "pbvi/Ant-v0": 8,
        "pbvi/Humanoid-v0": 17,
    }
)
"""Action dims d of the paper's tasks (used where no row records `nll_gibbs_per_dim`)."""
DASH = "–"
_TRACE_NAME = re.compile(r"^(?P<run_id>.+)-seed(?P<seed>\d+)\.csv$")
_OTHER_POLICIES = ("expert", "mcdropout", "ensemble")


# ---------------------------------------------------------------------------------------------
# The paper's numbers


@dataclass(frozen=True)
class _PaperBound:
    """Table 1 of the paper: validation NLL and the bound (equation 9) per task."""

    task: str
    nll: float
    bound: float


@dataclass(frozen=True)
class _PaperShift:
    """Table 2 of the paper: reward of ours and of a DNN on the original and the modified task."""

    task: str
    modified_envs: tuple[tuple[str, str], ...]  # (env id, label)
    ours_original: float
    ours_modified: float
    dnn_original: float
    dnn_modified: float


@dataclass(frozen=True)
class _PaperEmphasis:
    """Table 3 of the paper: reward under the likelihood emphases C1, C2, C3."""

    task: str
    rewards: tuple[float, float, float]


PAPER_TABLE1 = (
    _PaperBound("pbvi/Ant-v0", 25.99, 78.79),
    _PaperBound("pbvi/HalfCheetah-v0", 19.35, 70.51),
    _PaperBound("pbvi/Swimmer-v0", 6.46, 57.54),
    _PaperBound("pbvi/Humanoid-v0", 55.02, 111.91),
    _PaperBound("pbvi/Hopper-v0", 9.71, 61.05),
    _PaperBound("pbvi/Walker2d-v0", 19.39, 70.7),
)
PAPER_TABLE2 = (
    _PaperShift(
        "pbvi/Swimmer-v0",
        (
            ("pbvi/SwimmerHeavy-v0", "the paper's modified task"),
            ("pbvi/SwimmerLongTorso-v0", "what the original code ran"),
        ),
        322,
        133,
        327,
        62,
    ),
    _PaperShift(
        "pbvi/HalfCheetah-v0",
        (("pbvi/HalfCheetahLight-v0", "the paper's modified task"),),
        5905,
        2616,
        5833,
        -18,
    ),
)
PAPER_TABLE3 = (
    _PaperEmphasis("pbvi/Swimmer-v0", (20, 333, 324)),
    _PaperEmphasis("pbvi/HalfCheetah-v0", (31, 4607, 5554)),
    _PaperEmphasis("pbvi/Ant-v0", (777, 6389, 5976)),
    _PaperEmphasis("pbvi/Humanoid-v0", (167, 926, 1938)),
    _PaperEmphasis("pbvi/Hopper-v0", (63, 3485, 3438)),
    _PaperEmphasis("pbvi/Walker2d-v0", (-29, 6057, 6054)),
)
EMPHASIS_CONFIGS = ("C1", "C2", "C3")
LEARNS_ABOVE = 50.0
"""Normalized score above which a config counts as having learned (Table 3's claim)."""
FAILS_BELOW = 20.0
"""Normalized score below which a config counts as having failed to learn."""


# ---------------------------------------------------------------------------------------------
# Estimates and formatting


@dataclass(frozen=True)
class Estimate:
    """A metric across seeds.

    Attributes:
        mean: mean of the values.
        low: lower end of the 95% percentile-bootstrap interval of the mean.
        high: upper end of that interval.
        count: number of values (rows).
        seeds: number of distinct seeds among those rows.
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


def _estimate(rows: pd.DataFrame, column: str) -> Estimate | None:
    """The mean and bootstrap interval of `column` over `rows` (one value per seed), or None without values."""
    present = rows[pd.to_numeric(rows[column], errors="coerce").notna()]
    if present.empty:
        return None
    values, seeds = leaderboard.seed_values(present, column)
    low, high = bootstrap_ci(values, seed=BOOTSTRAP_SEED)
    return Estimate(float(values.mean()), low, high, int(values.size), seeds)


def format_number(value: float | None) -> str:
    """A number as the report writes it: about 4 significant digits, `–` for None or NaN.

    Examples: 5905.3 -> `5905`, 25.987 -> `25.99`, 0.41234 -> `0.412`, 5e11 -> `5e+11`.
    """
    if value is None or not math.isfinite(float(value)):
        return DASH
    value = float(value)
    magnitude = abs(value)
    if magnitude >= 1e6:
        return f"{value:.3g}"
    if magnitude >= 1000:
        return f"{value:.0f}"
    if magnitude >= 1 or value == 0:
        return f"{value:.4g}"
    return f"{value:.3g}"


def format_estimate(estimate: Estimate | None) -> str:
    """`mean [low, high]`; `value (1 seed)` or `value (same for N seeds)` for a single value; `–` for None."""
    if estimate is None:
        return DASH
    if estimate.count == 1:
        seeds = "1 seed" if estimate.seeds <= 1 else f"same for {estimate.seeds} seeds"
        return f"{format_number(estimate.mean)} ({seeds})"
    return f"{format_number(estimate.mean)} [{format_number(estimate.low)}, {format_number(estimate.high)}]"


def _paper(value: float | None) -> str:
    return DASH if value is None else f"{value:g}"


def _short(env_id: str) -> str:
    """`pbvi/SwimmerHeavy-v0` -> `SwimmerHeavy-v0`."""
    return env_id.split("/", 1)[-1]


def _paper_name(task_id: str) -> str:
    """`pbvi/HalfCheetah-v0` -> `HalfCheetah`, the name in the paper's tables."""
    return _short(task_id).rsplit("-v", 1)[0]


def _fraction(rows: pd.DataFrame, column: str) -> str:
    """`k/n`: rows where a boolean column is true, of those where it is set; `–` if none is."""
    values = rows[column].dropna()
    if values.empty:
        return DASH
    return f"{int(sum(bool(v) for v in values))}/{len(values)}"


def _table(records: Sequence[dict[str, object]], columns: Sequence[str]) -> str:
    return leaderboard.markdown_table(pd.DataFrame(list(records), columns=list(columns)))


# ---------------------------------------------------------------------------------------------
# Reading


def _load(folder: Path) -> pd.DataFrame:
    if not folder.is_dir():
        raise PbviError(
            f"leaderboard folder {str(folder)!r} does not exist (run `pbvi-bench run` to fill it)"
        )
    frame = leaderboard.fill_legacy(leaderboard.read(folder))
    if frame.empty:
        raise PbviError(
            f"leaderboard folder {str(folder)!r} has no rows: expected <Task>-v<N>.csv files written by `pbvi-bench run`"
        )
    frame = frame.copy()
    frame["config"] = frame["config"].fillna("default").astype(str)
    frame["env_role"] = frame["env_role"].fillna("").astype(str)
    frame["overrides"] = frame["overrides"].fillna("").astype(str)
    return frame.sort_values(
        ["task", "env", "policy", "config", "seed", "run_id"], kind="mergesort"
    ).reset_index(drop=True)


def _count(number: int, noun: str) -> str:
    return f"{number} {noun}" if number == 1 else f"{number} {noun}s"


def _one_protocol(frame: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """Keep one protocol (config hash and protocol hash) per (task, policy, config), so no cell pools two.

    The protocol with the most seeds is kept; on a tie, the one without overrides (the config's
    own values). Returns the kept rows and a line per (task, policy, config, protocol) left out.
    """
    kept, left_out = [], []
    for (task, policy, config), rows in frame.groupby(["task", "policy", "config"], sort=True):
        protocols = sorted(
            rows.groupby(["config_hash", "protocol_hash"], sort=True, dropna=False),
            key=lambda item: (
                -item[1]["seed"].nunique(),
                item[1]["overrides"].iloc[0] != "",
                item[1]["overrides"].iloc[0],
                str(item[0]),
            ),
        )
        kept.append(protocols[0][1])
        for _, dropped in protocols[1:]:
            overrides = dropped["overrides"].iloc[0]
            label = f"`{overrides}`" if overrides else "the config's own values"
            if overrides == protocols[0][1]["overrides"].iloc[0]:
                label += f" under protocol `{dropped['protocol'].iloc[0]}`"
            left_out.append(
                f"{_short(task)} {policy} {config} with {label} ({_count(dropped['seed'].nunique(), 'seed')})"
            )
    return pd.concat(kept).sort_index(), left_out


def _select(frame: pd.DataFrame, **equal: object) -> pd.DataFrame:
    mask = np.ones(len(frame), dtype=bool)
    for column, value in equal.items():
        mask &= (frame[column] == value).to_numpy()
    return frame[mask]


def _nominal(frame: pd.DataFrame) -> pd.DataFrame:
    return frame[frame["env"] == frame["task"]]


def _action_dims(frame: pd.DataFrame, task: str) -> int | None:
    """The action dims of a task: the most common length of its rows' `nll_gibbs_per_dim`."""
    lengths = Counter(
        len(str(text).split(";")) for text in _select(frame, task=task)["nll_gibbs_per_dim"].dropna()
    )
    if lengths:
        return sorted(lengths.items(), key=lambda item: (-item[1], item[0]))[0][0]
    return ACTION_DIMS.get(task)


# ---------------------------------------------------------------------------------------------
# Sections


def _header(frame: pd.DataFrame, left_out: Sequence[str] = ()) -> list[str]:
    files = ", ".join(
        f"`{_short(task)}.csv` ({len(rows)} rows)" for task, rows in frame.groupby("task", sort=True)
    )
    versions = sorted({str(v) for v in frame["pbvi_bench_version"].dropna()})
    commits = sorted({str(v) for v in frame["git_commit"].dropna()})
    lines = [
        "# pbvi-bench report",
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
    counts = runs["overrides"].value_counts().sort_index()  # `_load` filled missing overrides with ""
    protocols = "; ".join(
        f"{count} with `{value}`" if value else f"{count} with the config's own values"
        for value, count in counts.items()
    )
    lines += [
        "",
        f"Protocol: of {len(runs)} runs, {protocols}. A reduced protocol (fewer epochs than the paper's "
        "5000) is not the paper's; compare its rows with the paper's numbers with that in mind.",
    ]
    if left_out:
        lines += [
            "",
            "Every cell below pools one protocol: per (task, policy, config) the one with the most seeds "
            "(on a tie, the config's own values). Left out here (they stay in the CSVs and in "
            "`pbvi-bench leaderboard`): " + "; ".join(left_out) + ".",
        ]
    if versions or commits:
        lines += [
            "",
            f"Rows written by pbvi-bench {', '.join(versions) or DASH} (commits {', '.join(commits) or DASH}).",
        ]
    return lines


def _claims(claims: Sequence[tuple[str, str]]) -> list[str]:
    lines = ["", "## Claims of the paper, checked here", ""]
    lines += [f"- {claim}: {verdict}" for claim, verdict in claims]
    return lines


def _table1(frame: pd.DataFrame) -> tuple[list[str], tuple[str, str]]:
    bvi = _select(_nominal(frame), policy="bvi")
    records = []
    for paper in PAPER_TABLE1:
        rows = _select(bvi, task=paper.task)
        dims = _action_dims(frame, paper.task)
        base = {
            "task": _paper_name(paper.task),
            "paper NLL": _paper(paper.nll),
            "paper bound": _paper(paper.bound),
            "d": dims if dims is not None else DASH,
            "d·½ln(2π·100)": format_number(dims * NLL_CONSTANT_PER_DIM) if dims is not None else DASH,
        }
        configs = sorted(rows["config"].unique())
        if not configs:
            records.append(
                {
                    **base,
                    "config": DASH,
                    "seeds": DASH,
                    "our NLL": DASH,
                    "our bound": DASH,
                    "bound holds": DASH,
                }
            )
        for config in configs:
            group = _select(rows, config=config)
            records.append(
                {
                    **base,
                    "config": config,
                    "seeds": int(group["seed"].nunique()),
                    "our NLL": format_estimate(_estimate(group, "nll_paper_units")),
                    "our bound": format_estimate(_estimate(group, "paper_bound")),
                    "bound holds": _fraction(group, "paper_bound_holds"),
                }
            )
    columns = ["task", "paper NLL", "paper bound", "config", "seeds", "our NLL", "our bound", "bound holds", "d",
               "d·½ln(2π·100)"]  # fmt: skip

    checked = bvi[bvi["paper_bound_holds"].notna()]
    if checked.empty:
        verdict = "not tested here (no `bvi` rows with the paper's bound on a nominal env)"
    else:
        failed = checked[~checked["paper_bound_holds"].astype(bool)]
        if failed.empty:
            verdict = f"held here, in all {len(checked)} `bvi` rows on nominal envs"
        else:
            where = sorted(
                {f"{_short(t)} {c}" for t, c in zip(failed["task"], failed["config"], strict=True)}
            )
            verdict = (
                f"did not hold here: the NLL exceeds the bound in {len(failed)} of {len(checked)} `bvi` rows "
                f"({', '.join(where)})"
            )
    line = (
        f'The claim "the bound always holds": {verdict}. It is uninformative: with the fixed likelihood '
        f"variance 100 the NLL is nearly the constant d·½·ln(2π·100) = {NLL_CONSTANT_PER_DIM:.4f}·d nats (last "
        "column; the errors (a − f(x))²/200 add little), and the bound adds s²/2 = (100 + λ)/2 ≥ 50 nats to λ "
        "times the training NLL, so it holds for almost any network whose errors are small against a standard "
        "deviation of 10 z-score units."
    )
    lines = [
        "",
        "## Table 1: validation NLL and the paper's bound",
        "",
        "Validation NLL per step (z-scored actions, the paper's units) and the paper's bound (equation 9, "
        "computed on the training split) for `bvi` on each nominal task, per config; `bound holds` counts "
        "rows with NLL ≤ bound.",
        "",
        _table(records, columns),
        "",
        line,
    ]
    return lines, ('"The bound always holds" (Table 1)', verdict)


def _reward_cell(
    frame: pd.DataFrame, task: str, env: str, policy: str, config: str | None
) -> Estimate | None:
    rows = _select(frame, task=task, env=env, policy=policy)
    if config is not None:
        rows = _select(rows, config=config)
    return _estimate(rows, "return_mean")


def _table2(frame: pd.DataFrame) -> tuple[list[str], list[tuple[str, str]]]:
    records = []
    lines_after: list[str] = []
    claims = []
    for paper in PAPER_TABLE2:
        task = paper.task
        for env, label in paper.modified_envs:
            relevant = frame[(frame["task"] == task) & frame["env"].isin([task, env])]
            bvi_configs = sorted(_select(relevant, policy="bvi")["config"].unique())
            dnn_configs = sorted(_select(relevant, policy="dnn")["config"].unique())
            pairs = set(zip(relevant["policy"], relevant["config"], strict=True))
            others = sorted(
                (pair for pair in pairs if pair[0] not in ("bvi", "dnn")),
                key=lambda pair: (pair[0] not in _OTHER_POLICIES, pair),
            )
            entries: list[tuple[str, str | None, float | None, float | None]] = []
            entries += [("bvi", c, paper.ours_original, paper.ours_modified) for c in bvi_configs or [None]]
            entries += [("dnn", c, paper.dnn_original, paper.dnn_modified) for c in dnn_configs or [None]]
            entries += [(p, c, None, None) for p, c in others]
            for policy, config, paper_original, paper_modified in entries:
                original = _reward_cell(frame, task, task, policy, config) if config is not None else None
                modified = _reward_cell(frame, task, env, policy, config) if config is not None else None
                records.append(
                    {
                        "task": _paper_name(task),
                        "modified task": f"{_short(env)} ({label})",
                        "policy": "ours (bvi)" if policy == "bvi" else policy,
                        "config": config or DASH,
                        "paper original": _paper(paper_original),
                        "ours original": format_estimate(original),
                        "paper modified": _paper(paper_modified),
                        "ours modified": format_estimate(modified),
                    }
                )
            verdict = _beats_dnn(frame, task, env, bvi_configs, dnn_configs)
            lines_after.append(
                f'- {_short(task)} → {_short(env)} ({label}), "ours beats DNN on the modified task": {verdict}.'
            )
            claims.append((f'"Ours beats DNN on the modified task", {_short(env)} (Table 2)', verdict))
    columns = ["task", "modified task", "policy", "config", "paper original", "ours original", "paper modified",
               "ours modified"]  # fmt: skip
    lines = [
        "",
        "## Table 2: reward on the original and the modified task",
        "",
        "Undiscounted episode return of `bvi` (the paper's technique, each config) and `dnn`, trained on the "
        "nominal task and evaluated on it (original) and on the modified task; other policies are extra rows. "
        "The paper reports one modified Swimmer; `SwimmerHeavy-v0` is the task of its supplementary table, "
        "`SwimmerLongTorso-v0` what its original code ran, so the paper's numbers stand beside both.",
        "",
        _table(records, columns),
        "",
        *lines_after,
    ]
    return lines, claims


def _beats_dnn(
    frame: pd.DataFrame, task: str, env: str, bvi_configs: list[str], dnn_configs: list[str]
) -> str:
    dnn = [(c, _reward_cell(frame, task, env, "dnn", c)) for c in dnn_configs]
    dnn = [(c, e) for c, e in dnn if e is not None]
    bvi = [(c, _reward_cell(frame, task, env, "bvi", c)) for c in bvi_configs]
    bvi = [(c, e) for c, e in bvi if e is not None]
    if not dnn or not bvi:
        missing = " and ".join(name for name, found in (("bvi", bvi), ("dnn", dnn)) if not found)
        return f"not tested here (no {missing} rows on {_short(env)})"
    parts = []
    verdicts = []
    for dnn_config, dnn_estimate in dnn:
        dnn_name = "dnn" if len(dnn) == 1 else f"dnn {dnn_config}"
        for config, estimate in bvi:
            # A win or a loss needs separated intervals; overlapping ones decide nothing.
            if estimate.overlaps(dnn_estimate):
                higher = "higher" if estimate.mean > dnn_estimate.mean else "lower"
                verdict, why = "not resolved", f"the intervals overlap; bvi's mean is {higher}"
            elif estimate.mean > dnn_estimate.mean:
                verdict, why = "held", "the intervals do not overlap"
            else:
                verdict, why = "did not hold", "the intervals do not overlap"
            verdicts.append(verdict)
            parts.append(
                f"bvi {config} {format_estimate(estimate)} vs {dnn_name} {format_estimate(dnn_estimate)}: "
                f"{verdict} ({why})"
            )
    summary = verdicts[0] if len(set(verdicts)) == 1 else "mixed across configs"
    return f"{summary}: " + "; ".join(parts)


def _table3(frame: pd.DataFrame) -> tuple[list[str], tuple[str, str]]:
    bvi = _select(_nominal(frame), policy="bvi")
    records = []
    held, failed, untested = [], [], []
    for paper in PAPER_TABLE3:
        rows = _select(bvi, task=paper.task)
        record: dict[str, object] = {"task": _paper_name(paper.task)}
        scores: list[Estimate | None] = []
        for config, paper_value in zip(EMPHASIS_CONFIGS, paper.rewards, strict=True):
            group = _select(rows, config=config)
            record[f"paper {config}"] = _paper(paper_value)
            record[f"ours {config}"] = format_estimate(_estimate(group, "return_mean"))
            scores.append(_estimate(group, "normalized_score"))
        record["normalized C1 / C2 / C3"] = " / ".join(format_number(s.mean if s else None) for s in scores)
        records.append(record)
        name = _short(paper.task)
        if any(s is None for s in scores):
            untested.append(name)
        elif scores[0].mean < FAILS_BELOW and min(scores[1].mean, scores[2].mean) > LEARNS_ABOVE:
            held.append(name)
        else:
            failed.append(name)
    parts = []
    if held:
        parts.append(f"held on {', '.join(held)}")
    if failed:
        parts.append(f"did not hold on {', '.join(failed)}")
    if untested:
        parts.append(f"not tested on {', '.join(untested)} (no C1, C2 and C3 rows with a normalized score)")
    verdict = "; ".join(parts)
    columns = [
        "task",
        *(f"{kind} {c}" for c in EMPHASIS_CONFIGS for kind in ("paper", "ours")),
        "normalized C1 / C2 / C3",
    ]
    lines = [
        "",
        "## Table 3: reward under the likelihood emphases C1–C3",
        "",
        "Undiscounted episode return of `bvi` on each nominal task with likelihood weight λ = 1 (C1), 10⁶ (C2) "
        "and 10¹² (C3) (rows whose config is named C1, C2 or C3); the last column is our expert-normalized score "
        "(0 = random policy, 100 = expert).",
        "",
        _table(records, columns),
        "",
        f'The claim "C1 fails to learn, C2 and C3 learn" (normalized score of C1 < {FAILS_BELOW:g}, of C2 and '
        f"C3 > {LEARNS_ABOVE:g}, by their means): {verdict}.",
    ]
    return lines, ('"C1 fails to learn, C2 and C3 learn" (Table 3)', verdict)


_CERT_COLUMNS = (
    "cert_bound",
    "cert_bound_episodes",
    "cert_risk_val",
    "paper_bound",
    "nll_paper_units",
    "heldout_bound",
)


def _certificate_section(frame: pd.DataFrame) -> list[str]:
    has_bound = frame[list(_CERT_COLUMNS)].notna().any(axis=1)
    envs = set(zip(frame.loc[has_bound, "task"], frame.loc[has_bound, "env"], strict=True))
    lines = ["", "## The certified bound beside the paper's heuristic bound", ""]
    if not envs:
        return [*lines, "No rows have a bound or a validation NLL: nothing to show."]
    records = []
    for (task, env, policy, config), group in frame.groupby(["task", "env", "policy", "config"], sort=True):
        if (task, env) not in envs:
            continue
        has_cert = group["cert_bound"].notna().any()
        records.append(
            {
                "task": _short(task),
                "env": _short(env),
                "policy": policy,
                "config": config,
                "seeds": int(group["seed"].nunique()),
                "cert bound (steps)": format_estimate(_estimate(group, "cert_bound")),
                "cert bound (episodes)": format_estimate(_estimate(group, "cert_bound_episodes")),
                "held-out risk": format_estimate(_estimate(group, "cert_risk_val")),
                "gap": format_estimate(_estimate(group, "cert_gap")),
                "cert holds": _fraction(group, "cert_bound_holds"),
                "held-out test-set bound": format_estimate(_estimate(group, "heldout_bound")),
                "paper bound": format_estimate(_estimate(group, "paper_bound")),
                "NLL (paper units)": format_estimate(_estimate(group, "nll_paper_units")),
                "within the assumption": DASH
                if not has_cert
                else "yes"
                if env == task
                else "no (shifted env)",
            }
        )
    assumptions = sorted({str(a) for a in frame["cert_assumption"].dropna()})
    if assumptions:
        first = _nominal(frame)["cert_assumption"].dropna()
        quoted = str(first.iloc[0]) if not first.empty else assumptions[0]
        varies = " (the numbers of steps and samples differ between runs)" if len(assumptions) > 1 else ""
        assumption = f'The certificate assumes{varies}: "{quoted}".'
    else:
        assumption = "No row has a certified bound."
    lines += [
        "The certified bound (Maurer/Seeger kl⁻¹ bound with a Monte-Carlo estimate of the posterior's risk, "
        "confidence 1 − δ) bounds the expected bounded NLL, a loss in [0, 1]; `held-out risk` is the same loss "
        "on the held-out episodes, `gap` = bound − held-out risk, `cert holds` counts rows with held-out risk ≤ "
        "bound. The `episodes` variant counts each training episode's mean loss as one draw. Beside it: the "
        "held-out test-set bound (kl⁻¹ on the validation loss, any policy with a predictive) and the paper's "
        "heuristic bound with the validation NLL in its units. Policies without a posterior (a point "
        "estimate or dropout) have no finite KL to the prior and get no certificate (`–`).",
        "",
        assumption,
        "",
        "Rows on a shifted env (env ≠ task) are outside that assumption: their held-out data come from a "
        "different body, hence a different distribution than the training data, and the certificate says "
        "nothing about them (`within the assumption` = no).",
        "",
        _table(records, list(records[0])),
    ]
    return lines


def _leaderboard_section(frame: pd.DataFrame) -> list[str]:
    returns = leaderboard.aggregate(frame, "return_mean", seed=BOOTSTRAP_SEED)
    nlls = leaderboard.aggregate(frame, "nll_gibbs", seed=BOOTSTRAP_SEED)
    lines = [
        "",
        "## Leaderboard per task",
        "",
        "Per (env, policy, config): episode return and the validation Gibbs NLL (nats per step, action units), "
        "each `mean [95% CI]` with its rank within the env (1 = best).",
    ]
    keys = [*leaderboard.GROUP_KEYS, "overrides", "protocol"]
    merged = returns.merge(nlls, on=keys, how="outer", suffixes=("_return", "_nll"))
    merged["nominal_last"] = merged["env"] != merged["task"]
    merged = merged.sort_values(
        ["task", "nominal_last", "env", "rank_return", "policy", "config"], kind="mergesort"
    )
    for task, group in merged.groupby("task", sort=True):
        records = []
        for row in group.itertuples(index=False):
            seeds = row.seeds_return if not pd.isna(row.seeds_return) else row.seeds_nll
            records.append(
                {
                    "env": _short(row.env),
                    "policy": row.policy,
                    "config": row.config,
                    "overrides": row.overrides or DASH,
                    "seeds": int(seeds),
                    "return": _aggregate_cell(
                        row.mean_return, row.ci_low_return, row.ci_high_return, row.n_return, seeds
                    ),
                    "return rank": DASH if pd.isna(row.rank_return) else int(row.rank_return),
                    "validation NLL": _aggregate_cell(
                        row.mean_nll, row.ci_low_nll, row.ci_high_nll, row.n_nll, row.seeds_nll
                    ),
                    "NLL rank": DASH if pd.isna(row.rank_nll) else int(row.rank_nll),
                }
            )
        lines += ["", f"### {_short(task)}", "", _table(records, list(records[0]))]
    return lines


def _aggregate_cell(mean: float, low: float, high: float, count: float, seeds: float) -> str:
    if pd.isna(mean):
        return DASH
    return format_estimate(Estimate(float(mean), float(low), float(high), int(count), int(seeds)))


# ---------------------------------------------------------------------------------------------
# Figures


def _save(fig: Figure, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100, metadata={"Software": None})


def _figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _colors(count: int) -> list[tuple[float, float, float, float]]:
    from matplotlib import colormaps

    palette = colormaps["tab10"]
    return [palette(i % 10) for i in range(count)]


@dataclass(frozen=True, eq=False)
class _Trace:
    name: str
    run_id: str
    seed: int
    label: str
    frame: pd.DataFrame


def _read_traces(traces_dir: Path, frame: pd.DataFrame) -> tuple[list[_Trace], int]:
    """Traces with an ELBO and the paper's bound, sorted; and the number of trace files found."""
    runs = frame.drop_duplicates("run_id").set_index("run_id")
    found = 0
    traces = []
    for path in sorted(traces_dir.glob("*.csv")):
        match = _TRACE_NAME.match(path.name)
        if not match:
            continue
        found += 1
        try:
            data = pd.read_csv(path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
            raise PbviError(f"trace {str(path)!r} is not a readable CSV ({error})") from None
        if "epoch" not in data:
            raise PbviError(
                f"trace {str(path)!r} has no 'epoch' column (columns: {', '.join(map(str, data.columns))})"
            )
        if "elbo" not in data or "paper_bound" not in data:
            continue
        run_id, seed = match["run_id"], int(match["seed"])
        if run_id in runs.index:
            info = runs.loc[run_id]
            label = f"{_short(str(info['task']))} {info['policy']} {info['config']} seed {seed}"
            key = (0, str(info["task"]), str(info["policy"]), str(info["config"]))
        else:
            label = f"{run_id} seed {seed}"
            key = (1, "", "", "")
        data = data.sort_values("epoch", kind="mergesort").reset_index(drop=True)
        traces.append((key, run_id, seed, _Trace(path.name, run_id, seed, label, data)))
    traces.sort(key=lambda item: (item[0], item[1], item[2]))
    chosen, rest, groups = [], [], set()
    for key, _, _, trace in traces:
        (rest if key in groups and key[0] == 0 else chosen).append(trace)
        groups.add(key)
    return (chosen + rest)[:MAX_TRACES], found


def _trace_r(data: pd.DataFrame) -> float:
    pairs = data[["elbo", "paper_bound"]].apply(pd.to_numeric, errors="coerce").dropna()
    pairs = pairs[np.isfinite(pairs).all(axis=1)]
    if len(pairs) < 2:
        return math.nan
    return pearson_r(-pairs["elbo"].to_numpy(dtype=float), pairs["paper_bound"].to_numpy(dtype=float))


def _set_scale(axis: Axes, values: np.ndarray) -> None:
    finite = values[np.isfinite(values)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        axis.set_yscale("log")


def _trace_figure(frame: pd.DataFrame, folder: Path, traces_dir: Path, path: Path) -> list[str]:
    heading = ["", "### ELBO against the bound over training", ""]
    shown = _relative(traces_dir, folder)
    if not traces_dir.is_dir():
        return [*heading, f"No traces folder `{shown}`: figure omitted."]
    traces, found = _read_traces(traces_dir, frame)
    if not traces:
        return [
            *heading,
            f"No trace in `{shown}` ({found} trace files) has an ELBO and the paper's bound: figure omitted.",
        ]
    with_cert = [bool("cert_bound" in t.frame and t.frame["cert_bound"].notna().any()) for t in traces]
    rows = 2 if any(with_cert) else 1
    fig = _figure(4.2 * len(traces), 3.2 * rows)
    axes = fig.subplots(rows, len(traces), squeeze=False)
    correlations = []
    for column, trace in enumerate(traces):
        data = trace.frame
        epoch = data["epoch"].to_numpy(dtype=float)
        r = _trace_r(data)
        r_text = f"{r:.3f}" if math.isfinite(r) else "n/a"
        correlations.append(f"r = {r_text} for {trace.label}")
        top = axes[0][column]
        negative_elbo = -data["elbo"].to_numpy(dtype=float)
        top.plot(epoch, negative_elbo, color="tab:blue", label="−ELBO")
        _set_scale(top, negative_elbo)
        top.set_xlabel("epoch")
        top.set_ylabel("−ELBO (nats, summed over steps)", color="tab:blue")
        right = top.twinx()
        bound = data["paper_bound"].to_numpy(dtype=float)
        right.plot(epoch, bound, color="tab:orange", linestyle="--", label="paper bound")
        _set_scale(right, bound)
        right.set_ylabel("paper bound (eq. 9, nats per step)", color="tab:orange")
        top.set_title(f"{trace.label}\nPearson r(−ELBO, paper bound) = {r_text}", fontsize=9)
        if rows == 2:
            bottom = axes[1][column]
            if with_cert[column]:
                points = data[["epoch", "cert_bound"]].dropna()
                bottom.plot(points["epoch"], points["cert_bound"], "o-", color="tab:green", markersize=3)
                bottom.set_ylim(0, 1)
                bottom.set_xlabel("epoch")
                bottom.set_ylabel("certified bound (bounded NLL)", color="tab:green")
            else:
                bottom.set_axis_off()
                bottom.text(0.5, 0.5, "no certified bound in this trace", ha="center", va="center")
    _save(fig, path)
    return [
        *heading,
        f"![−ELBO and the paper's bound against epoch]({path.name})",
        "",
        "−ELBO (left axis) and the paper's bound (right axis) over training"
        + (", with the certified bound (in [0, 1]) below" if any(with_cert) else "")
        + f"; {len(traces)} of {found} trace files, one per (task, policy, config) first. The paper reports "
        "r = 1 for every task; here " + "; ".join(correlations) + ". With λ = 1 the trace's paper bound is "
        "−ELBO/N plus a constant, so r = 1 there by construction. With λ > 1 the bound weighs the training NLL "
        "λ times while the ELBO (plotted unweighted) weighs it once against the KL, so the two move together "
        "only while N times the fall of the NLL outweighs the growth of the KL; r < 0 means it did not.",
    ]


def _relative(path: Path, folder: Path) -> str:
    try:
        return str(path.resolve().relative_to(folder.resolve()))
    except ValueError:
        return str(path)


def _axis_of(env: str, task: str) -> str | None:
    """The shift axis of an env (None for the nominal env or an env unknown to the registry)."""
    if env == task:
        return None
    try:
        return get_task(env).shift_axis or None
    except PbviError:
        return None


def _shift_value(rows: pd.DataFrame, env: str, task: str) -> float:
    """The rows' shift value; else the registered task's; else 1 (the nominal value)."""
    values = rows["shift_value"].dropna()
    if not values.empty:
        return float(values.iloc[0])
    if env != task:
        try:
            return float(get_task(env).shift_value)
        except PbviError:
            pass
    return 1.0


def _generalization_figure(frame: pd.DataFrame, path: Path) -> list[str]:
    heading = ["", "### Generalization: reward against the shift", ""]
    frame = frame[frame["return_mean"].notna()]
    panels: list[tuple[str, str]] = sorted(
        {
            (t, a)
            for t, e in zip(frame["task"], frame["env"], strict=True)
            if (a := _axis_of(e, t)) is not None
        }
    )
    if not panels:
        return [*heading, "No rows on a shifted env with a known shift axis: figure omitted."]
    series = sorted(set(zip(frame["policy"], frame["config"], strict=True)))
    colors = dict(zip(series, _colors(len(series)), strict=True))
    fig = _figure(5.5 * len(panels), 4.0)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    markers = ("s", "D", "^", "v", "P", "X")
    from matplotlib.lines import Line2D

    for axis, (task, shift_axis) in zip(axes, panels, strict=True):
        in_panel = [
            t == task and (e == t or _axis_of(e, t) == shift_axis)
            for t, e in zip(frame["task"], frame["env"], strict=True)
        ]
        rows = frame[np.array(in_panel, dtype=bool)]
        special = sorted(rows.loc[rows["env_role"] == "paper-shift", "env"].unique())
        handles = []
        for key in series:
            group = _select(rows, policy=key[0], config=key[1])
            if group.empty:
                continue
            line_points, special_points = [], []
            for env, env_rows in group.groupby("env", sort=True):
                estimate = _estimate(env_rows, "return_mean")
                x = _shift_value(env_rows, env, task)
                point = (x, estimate.mean, estimate.mean - estimate.low, estimate.high - estimate.mean, env)
                (special_points if env in special else line_points).append(point)
            line_points.sort()
            if line_points:
                xs, ys, below, above, _ = zip(*line_points, strict=True)
                axis.errorbar(
                    xs, ys, yerr=[below, above], fmt="o-", color=colors[key], capsize=3, markersize=4
                )
            for x, y, below, above, env in special_points:
                axis.errorbar([x], [y], yerr=[[below], [above]], fmt=markers[special.index(env) % len(markers)],
                              color=colors[key], capsize=3, markersize=6, fillstyle="none")  # fmt: skip
            handles.append(Line2D([], [], color=colors[key], marker="o", label=f"{key[0]} {key[1]}"))
        for index, env in enumerate(special):
            handles.append(Line2D([], [], color="grey", marker=markers[index % len(markers)], linestyle="none",
                                  fillstyle="none", label=_short(env)))  # fmt: skip
        axis.axvline(1.0, color="grey", linestyle=":", linewidth=1)
        axis.set_xlabel(f"{shift_axis} (nominal = 1)")
        axis.set_ylabel("return (mean, 95% CI)")
        axis.set_title(f"{_short(task)}: {shift_axis}", fontsize=10)
        axis.legend(handles=handles, fontsize=7)
    _save(fig, path)
    return [
        *heading,
        f"![Return against the shift value]({path.name})",
        "",
        "Return (mean and 95% CI across seeds) of each policy and config against the shift's value, one panel "
        "per (task, shift axis); the nominal env sits at 1 (dotted line), ladder envs are joined by lines and "
        "the paper's modified tasks are the hollow markers.",
    ]


def _profile_figure(frame: pd.DataFrame, path: Path) -> list[str]:
    from pbvi_bench.aggregates import PROFILE_REPS, performance_profile, performance_profile_ci, score_matrix

    heading = ["", "### Performance profiles over the shifts", ""]
    panels = []
    for task in sorted(set(frame["task"]), key=leaderboard.natural_key):
        try:
            panels.append((task, score_matrix(frame, metric="normalized_score", over="shifts", task=task)))
        except PbviError:
            continue  # no normalized score on a shifted env of this task
    if not panels:
        return [*heading, "No task has normalized scores on a shifted env: figure omitted."]
    series = sorted({label for _, scores in panels for label in scores}, key=leaderboard.natural_key)
    colors = dict(zip(series, _colors(len(series)), strict=True))
    fig = _figure(5.5 * len(panels), 4.0)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for axis, (task, scores) in zip(axes, panels, strict=True):
        values = np.concatenate([matrix.ravel() for matrix in scores.values()])
        taus = np.linspace(math.floor(values.min()), math.ceil(values.max()), 101)
        for label, matrix in scores.items():
            low, high = performance_profile_ci(matrix, taus, seed=BOOTSTRAP_SEED)
            axis.fill_between(taus, low, high, color=colors[label], alpha=0.2, linewidth=0)
            axis.plot(taus, performance_profile(matrix, taus), color=colors[label],
                      label=f"{label} ({_count(matrix.shape[0], 'run')})")  # fmt: skip
        axis.set_ylim(0, 1.02)
        axis.set_xlabel("normalized score τ (random = 0, expert = 100)")
        axis.set_ylabel("fraction of seeds × shifts with score > τ")
        axis.set_title(f"{_short(task)}: {_count(len(scores.columns), 'shift')}", fontsize=10)
        axis.legend(fontsize=7)
    _save(fig, path)
    return [
        *heading,
        f"![Performance profiles of normalized score over the shifts]({path.name})",
        "",
        "Per task, the fraction of each policy's (seed, shifted env) scores above each normalized score τ "
        "(rliable's performance profile, `aggregates.performance_profile`), shaded: its 95% stratified-bootstrap "
        f"band ({PROFILE_REPS:,} resamples); a curve above another scores higher across the shifts.",
    ]


def _certificate_figure(frame: pd.DataFrame, path: Path) -> list[str]:
    heading = ["", "### Certified bound against held-out risk", ""]
    rows = frame[frame["cert_bound"].notna() & frame["cert_risk_val"].notna()]
    if rows.empty:
        return [*heading, "No row has both a certified bound and a held-out risk: figure omitted."]
    from matplotlib.lines import Line2D

    series = sorted(set(zip(rows["task"], rows["policy"], rows["config"], strict=True)))
    colors = dict(zip(series, _colors(len(series)), strict=True))
    fig = _figure(5.5, 4.5)
    axis = fig.subplots()
    values = np.concatenate(
        [rows["cert_bound"].to_numpy(dtype=float), rows["cert_risk_val"].to_numpy(dtype=float)]
    )
    pad = 0.05 * max(float(values.max() - values.min()), 0.05)
    low, high = max(0.0, float(values.min()) - pad), min(1.0, float(values.max()) + pad)
    axis.plot([low, high], [low, high], color="black", linewidth=1, label="y = x")
    handles = [Line2D([], [], color="black", linewidth=1, label="y = x (above: the bound held)")]
    for key in series:
        group = _select(rows, task=key[0], policy=key[1], config=key[2])
        for nominal in (True, False):
            part = group[(group["env"] == group["task"]) == nominal]
            if part.empty:
                continue
            axis.scatter(
                part["cert_risk_val"].to_numpy(dtype=float),
                part["cert_bound"].to_numpy(dtype=float),
                s=22,
                color=colors[key] if nominal else "none",
                edgecolors=colors[key],
            )
        handles.append(
            Line2D(
                [],
                [],
                color=colors[key],
                marker="o",
                linestyle="none",
                label=f"{_short(key[0])} {key[1]} {key[2]}",
            )
        )
    if (rows["env"] != rows["task"]).any():
        handles.append(Line2D([], [], color="grey", marker="o", fillstyle="none", linestyle="none",
                              label="shifted env (outside the assumption)"))  # fmt: skip
    axis.set_xlim(low, high)
    axis.set_ylim(low, high)
    axis.set_xlabel("held-out bounded risk (cert_risk_val)")
    axis.set_ylabel("certified bound (cert_bound)")
    axis.set_title("Certified bound against held-out risk", fontsize=10)
    axis.legend(handles=handles, fontsize=7)
    _save(fig, path)
    return [
        *heading,
        f"![Certified bound against held-out risk]({path.name})",
        "",
        "One point per leaderboard row (run, seed, env); filled: the nominal env, hollow: a shifted env, outside "
        "the certificate's assumption. Points above the line are rows where the bound held.",
    ]


# ---------------------------------------------------------------------------------------------
# The report


def write_report(leaderboard_dir: str | Path, *, traces_dir: str | Path | None = None) -> Path:
    """Write `REPORT.md` and its PNG figures into a leaderboard folder.

    Sections: the claims checked; the paper's Tables 1-3 beside ours; the certified bound beside the
    paper's heuristic bound; a leaderboard per task; figures (ELBO against the bound over training,
    reward against the shift, performance profiles over the shifts, certified bound against held-out
    risk). A figure without data is replaced by a one-line note and its old PNG, if any, is removed.
    Only CSVs are read.

    Args:
        leaderboard_dir: the leaderboard folder (`<Task>-v<N>.csv` files); the report goes there.
        traces_dir: folder of training traces `<run_id>-seed<seed>.csv` (columns `epoch`, `loss`,
            `elbo`, `kl`, `nll_train`, `paper_bound`, optionally `cert_bound`); defaults to
            `<leaderboard_dir>/traces`. A missing folder omits the trace figure.

    Returns:
        The path of `REPORT.md`.

    Raises:
        PbviError: a missing folder, a folder without rows, a malformed leaderboard file or an
            unreadable trace file.
    """
    folder = Path(leaderboard_dir)
    everything = _load(folder)
    frame, left_out = _one_protocol(everything)
    traces = Path(traces_dir) if traces_dir is not None else folder / "traces"

    table1, claim1 = _table1(frame)
    table2, claims2 = _table2(frame)
    table3, claim3 = _table3(frame)
    figures = ["", "## Figures"]
    for name, draw in (
        ("trace", lambda p: _trace_figure(frame, folder, traces, p)),
        ("generalization", lambda p: _generalization_figure(frame, p)),
        ("profile", lambda p: _profile_figure(frame, p)),
        ("certificate", lambda p: _certificate_figure(frame, p)),
    ):
        figure_path = folder / FIGURE_FILES[name]
        drawn = draw(figure_path)
        if f"]({figure_path.name})" not in "\n".join(drawn):
            figure_path.unlink(missing_ok=True)  # skipped: no stale figure from an earlier report
        figures += drawn
    lines = [
        *_header(everything, left_out),
        *_claims([claim1, *claims2, claim3]),
        *table1,
        *table2,
        *table3,
        *_certificate_section(frame),
        *_leaderboard_section(frame),
        *figures,
    ]
    path = folder / REPORT_FILE
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
