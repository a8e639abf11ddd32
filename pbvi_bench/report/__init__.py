"""The reproduction report: the paper's tables beside ours, the claims checked, the certified bound, figures.

`write_report` reads a leaderboard folder (the per-task CSVs that `leaderboard.py` writes, and
the training traces the harness copies to `<folder>/traces/<run_id>-seed<seed>.csv`) and writes
`REPORT.md` with PNG figures beside it. Nothing is trained or rolled out. Besides those files it
reads only package data: the paper's numbers (`paper.toml`), the paper's likelihood variance and
epochs (the bvi config's defaults) and, for the generalization figure, each shifted env's shift
axis from the task registry (no CSV column holds it; its value, `shift_value`, and `env_role`
come from the rows). The output has no timestamps or paths of the machine, every group is
sorted, bootstrap intervals use a fixed seed and PNGs are saved without software metadata, so
regenerating from the same files gives byte-identical output.

Our numbers are the mean across seeds with a 95% percentile-bootstrap interval of that mean
(`stats.estimate`: `pbvi_bench.stats.seed_values` and `bootstrap_ci`, seed `BOOTSTRAP_SEED`),
written `mean [low, high]`; a cell without data is `–`.

Modules: `paper` (the paper's numbers), `stats` (the estimate), `frames` (the rows read),
`claims` (the verdicts), `variants` (the original code's ways), `sentences`, `summary`, `tables`,
`certificates` and `figures` (rendering), `text` (formatting), `traces` (trace files).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pbvi_bench.report import (
    certificates,
    claims,
    figures,
    frames,
    paper,
    sentences,
    summary,
    tables,
    variants,
)
from pbvi_bench.report.figures import FIGURE_FILES, plot_trace
from pbvi_bench.report.paper import NLL_CONSTANT_PER_DIM
from pbvi_bench.report.stats import BOOTSTRAP_SEED, Estimate
from pbvi_bench.report.text import format_estimate, format_number

__all__ = [
    "BOOTSTRAP_SEED",
    "FIGURE_FILES",
    "NLL_CONSTANT_PER_DIM",
    "REPORT_FILE",
    "Estimate",
    "claims",
    "format_estimate",
    "format_number",
    "frames",
    "paper",
    "plot_trace",
    "sentences",
    "write_report",
]

REPORT_FILE = "REPORT.md"
"""Name of the Markdown report inside the leaderboard folder."""


def _figures(frame: pd.DataFrame, everything: pd.DataFrame, folder: Path, traces: Path) -> list[str]:
    """Draw every figure into `folder`; one without data leaves a note and no stale PNG."""
    lines = ["", "## Figures"]
    for name, draw in (
        ("trace", lambda p: figures.trace_figure(frame, folder, traces, p)),
        (
            "generalization",
            lambda p: figures.generalization_figure(frames.in_family(frame, frames.GYMNASIUM), p),
        ),
        (
            "dmc_generalization",
            lambda p: figures.generalization_figure(
                frames.in_family(frame, frames.DMC), p, family=frames.DMC
            ),
        ),
        ("demos", lambda p: figures.demos_figure(everything, p)),
        ("profile", lambda p: figures.profile_figure(frame, p)),
        ("certificate", lambda p: figures.certificate_figure(frame, p)),
    ):
        path = folder / FIGURE_FILES[name]
        drawn = draw(path)
        if f"]({path.name})" not in "\n".join(drawn):
            path.unlink(missing_ok=True)  # skipped: no stale figure from an earlier report
        lines += drawn
    return lines


def write_report(leaderboard_dir: str | Path, *, traces_dir: str | Path | None = None) -> Path:
    """Write `REPORT.md` and its PNG figures into a leaderboard folder.

    Sections: the first screen (each claim, the paper's number, ours with its interval, the
    verdict and why); a compact table per task; Table 2 under the original code's ways; the deviations from the paper; the paper's Tables 1-3 beside ours; the claims of Tables 2 and 3
    on the DeepMind Control Suite family; the certified bound beside the
    paper's heuristic bound; a leaderboard per task; figures (ELBO against the bound over training,
    reward against the shift (per family), performance profiles over the shifts, certified bound against held-out
    risk); the provenance (what was read, protocols left out, commits). A figure without data is replaced by a one-line note and its old PNG, if any, is removed.

    Args:
        leaderboard_dir: the leaderboard folder (`<Task>-v<N>.csv` files); the report goes there.
        traces_dir: folder of training traces `<run_id>-seed<seed>.csv` (columns `epoch`, `loss`,
            `elbo`, `kl`, `nll_train`, `paper_bound`, optionally `cert_monitor`, or `cert_bound` in
            an older trace); defaults to `<leaderboard_dir>/traces`. A missing folder omits the
            trace figure.

    Returns:
        The path of `REPORT.md`.

    Raises:
        PbviError: a missing folder, a folder without rows, a malformed leaderboard file or an
            unreadable trace file.
    """
    folder = Path(leaderboard_dir)
    everything = frames.load(folder)
    frame, left_out = frames.one_protocol(everything)
    traces = Path(traces_dir) if traces_dir is not None else folder / "traces"
    bound = claims.bound_always_holds(frame)
    beats = claims.beats_dnn_everywhere(frame)
    emphasis = claims.emphasis_learns_everywhere(frame)
    dmc_beats = [claims.beats_dnn(frame, task, env) for task, env in claims.dmc_modified_envs()]
    dmc_emphasis = [claims.emphasis_learns(frame, task) for task in claims.dmc_nominal_tasks()]
    judged_ways = variants.judge_ways(everything)
    figure_lines = _figures(frame, everything, folder, traces)
    lines = [
        *sentences.first_screen(
            bound,
            beats,
            emphasis,
            dmc_beats,
            summary.ladder_lines(frame, [row.task for row in paper.TABLE2]),
            variants.variants_line(judged_ways),
            summary.certificate_line(everything),
            summary.certificate_table(everything),
        ),
        *summary.task_tables(frame),
        *variants.variants_section(judged_ways),
        *summary.deviations_section(everything),
        *tables.table1(frame, bound),
        *tables.table2(frame, beats),
        *tables.table3(frame, emphasis),
        *tables.dmc_section(frame, (beats, emphasis), (dmc_beats, dmc_emphasis)),
        *certificates.certificate_section(frame),
        *certificates.certificate_protocols_section(everything),
        *certificates.pbb_targets_section(frame),
        *tables.leaderboard_section(frame),
        *figure_lines,
        *sentences.provenance(everything, left_out),
    ]
    path = folder / REPORT_FILE
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
