"""`pbvi-bench leaderboard`, `compare` and `report`: reading the leaderboard folders back."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

from pbvi_bench.cli.common import _cell, _print_lines, _print_table, fail
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD

FORMATS = ("table", "markdown", "csv")

AGGREGATE_REPS = 50_000
"""Bootstrap resamples of the CLI's aggregate intervals (`aggregates.REPS`, rliable's default)."""


def _number(value: float) -> str:
    """A score for the terminal: one decimal from 10 up, else three significant digits."""
    return f"{value:.1f}" if abs(value) >= 10 else f"{value:.3g}"


def _interval_cell(value: float, low: float, high: float) -> str:
    return f"{_number(value)} [{_number(low)}, {_number(high)}]"


def _score_matrix_for(frame: object, over: str, tasks: list[str], metric: str) -> object:
    """rliable's score matrix of (already filtered) rows: the shifts of the one task, or the tasks."""
    from pbvi_bench.aggregates import OVER, score_matrix
    from pbvi_bench.checks import check_choice

    check_choice("over", over, OVER)
    if over == "shifts":
        if len(tasks) != 1:
            known = ", ".join(sorted(set(frame["task"])))
            raise PbviError(
                f"aggregating over shifts needs exactly one --task, got {len(tasks)}; tasks here: {known}"
            )
        return score_matrix(frame, metric=metric, over="shifts", task=tasks[0])
    return score_matrix(frame, metric=metric, over="tasks")


def _columns_text(scores: object) -> str:
    names = ", ".join(env.split("/", 1)[-1] for env in scores.columns)
    if scores.over == "shifts":
        return f"the {len(scores.columns)} shifts of {scores.task} ({names})"
    return f"the nominal envs of {len(scores.columns)} tasks ({names})"


def _print_aggregates(
    frame: object, over: str, tasks: list[str], metric: str, format_: str, *, reps: int = AGGREGATE_REPS
) -> None:
    """`leaderboard --aggregate`: per method, rliable's aggregates with their intervals."""
    from pbvi_bench import leaderboard as board
    from pbvi_bench.aggregates import summary

    scores = _score_matrix_for(frame, over, tasks, metric)
    table = summary(scores, gamma=100.0 if metric == "normalized_score" else None, reps=reps, seed=0)
    caption = (
        f"{metric} over {_columns_text(scores)}, across runs (seeds) x envs; 95% stratified-bootstrap "
        f"intervals ({reps} resamples, seed 0) as rliable computes them"
    )
    if format_ == "csv":
        typer.echo(table.to_csv(index=False), nl=False)
    elif format_ == "markdown":
        typer.echo(board.markdown_table(table))
    else:
        titles = {
            "iqm": "IQM",
            "mean": "mean",
            "median": "median",
            "optimality_gap": "optimality gap (γ=100)",
        }
        names = [name for name in titles if name in table]
        rows = [
            [
                str(r["method"]),
                str(r["runs"]),
                *(_interval_cell(r[n], r[f"{n}_low"], r[f"{n}_high"]) for n in names),
            ]
            for r in table.to_dict("records")
        ]
        _print_table(f"aggregate: {metric}", ["method", "runs", *(titles[n] for n in names)], rows)
    _print_lines([caption, *(f"note: {note}" for note in scores.notes)], stderr=format_ != "table")


def _improvement_reading(a: str, b: str, p: float, low: float, high: float, *, unit: str, metric: str) -> str:
    """One line saying what P(A > B) and its interval mean."""
    from pbvi_bench.leaderboard import LOWER_IS_BETTER

    lower_is_better = metric in LOWER_IS_BETTER
    said = f"on a random {unit}, a random seed of {a} scores higher than one of {b} with probability {p:.2f}"
    if low <= 0.5 <= high:
        return f"reading: {said}; the 95% interval contains 0.5, so neither is reliably better"
    higher = a if low > 0.5 else b
    better = (b if higher == a else a) if lower_is_better else higher
    side = "above" if low > 0.5 else "below"
    why = f" (lower {metric} is better)" if lower_is_better else ""
    return f"reading: {said}; the 95% interval lies {side} 0.5, so {better} is reliably better{why}"


def _method_scores(scores: object, label: str) -> object:
    from pbvi_bench.errors import unknown_name

    if label in scores:
        return scores[label]
    left_out = [note for note in scores.notes if note.startswith(f"{label}: left out")]
    if left_out:
        raise PbviError(f"method {label!r} is {left_out[0].split(': ', 1)[1]}")
    raise unknown_name("method", label, scores)


def _check_folders(folders: Sequence[Path]) -> None:
    """Refuse a leaderboard folder that does not exist, saying how one comes about."""
    for folder in folders:
        if not folder.is_dir():
            hint = " (run `pbvi-bench run ...` first, or pass --leaderboard leaderboard)"
            raise PbviError(f"leaderboard folder {str(folder)!r} does not exist{hint}")


def _keep_rows(frame: object, name: str, wanted: list[str] | None) -> object:
    """Rows whose `name` column (task or env) is in `wanted` (all rows without it); an unknown name fails."""
    from pbvi_bench import leaderboard as board

    if not wanted:
        return frame
    unknown = sorted(set(wanted) - set(frame[name]))
    if unknown:
        raise board.unknown_name(f"{name} in these leaderboards", unknown[0], set(frame[name]))
    return frame[frame[name].isin(wanted)]


def _migrate(folders: Sequence[Path]) -> None:
    from pbvi_bench import leaderboard as board

    for folder in folders:
        for path, version in board.migrate(folder):
            typer.echo(f"{path}: schema {version} -> {board.SCHEMA_VERSION}")


def _default_folders(against: list[Path] | None) -> list[Path]:
    """Your default folder; with `--against` only when it exists (ranking the reference alone is fine)."""
    default = Path(DEFAULT_LEADERBOARD)
    return [default] if default.is_dir() or not against else []


def _print_ranking(summary: object, metric: str, format_: str) -> None:
    """`leaderboard` without --aggregate: each method's across-seed aggregate as a table, markdown or CSV."""
    from pbvi_bench import leaderboard as board

    if format_ == "csv":
        typer.echo(summary.to_csv(index=False), nl=False)
    elif format_ == "markdown":
        typer.echo(board.markdown_table(summary))
    else:
        # the readable protocol is long: the terminal table names it by its hash (csv and markdown keep both)
        table = summary.drop(columns=["protocol"])
        rows = [[_cell(v) for v in record] for record in table.itertuples(index=False)]
        _print_table(f"leaderboard: {metric}", list(table.columns), rows)


def leaderboard_command(
    task: Annotated[list[str] | None, typer.Option(help="Task id(s) to show (default: all).")] = None,
    env: Annotated[list[str] | None, typer.Option(help="Evaluated env id(s) to show (default: all).")] = None,
    metric: Annotated[
        str | None,
        typer.Option(help="Column to aggregate (default return_mean; normalized_score with --aggregate)."),
    ] = None,
    format_: Annotated[str, typer.Option("--format", help="table | markdown | csv")] = "table",
    leaderboard: Annotated[
        list[Path] | None,
        typer.Option(help=f"Leaderboard folder(s) to rank (repeatable; default {DEFAULT_LEADERBOARD})."),
    ] = None,
    against: Annotated[
        list[Path] | None,
        typer.Option(
            help="Reference folder(s) ranked beside them, rows marked reference (e.g. leaderboard)."
        ),
    ] = None,
    migrate: Annotated[
        bool, typer.Option(help="Rewrite the folders' files of an older schema version in the current one.")
    ] = False,
    aggregate: Annotated[
        str | None,
        typer.Option(
            help="shifts (the shifted envs of one --task) | tasks (each task's nominal env): per method, IQM, "
            "mean, median and optimality gap across seeds x envs with 95% stratified-bootstrap CIs (rliable)."
        ),
    ] = None,
) -> None:
    """Aggregate a metric across seeds: mean, 95% bootstrap CI and rank (n >= 2), IQM (n >= 5).

    With --aggregate, across seeds and envs at once instead: rliable's aggregates of each method.
    """
    from pbvi_bench import leaderboard as board

    metric = metric or ("normalized_score" if aggregate is not None else "return_mean")
    folders = leaderboard or _default_folders(against)
    try:
        if format_ not in FORMATS:
            raise PbviError(f"--format must be one of table, markdown, csv; got {format_!r}")
        if migrate:
            _migrate([*folders, *(against or [])])
            return
        _check_folders([*folders, *(against or [])])
        frame = board.read_many(folders, references=against or [])
        frame = _keep_rows(_keep_rows(frame, "task", task), "env", env)
        if aggregate is not None:
            _print_aggregates(frame, aggregate, task or [], metric, format_)
            return
        summary = board.aggregate(frame, metric)
    except PbviError as error:
        raise fail(error) from None
    _print_ranking(summary, metric, format_)


def compare(
    a: Annotated[str, typer.Argument(help='A method, "policy config" (e.g. "bvi C3").')],
    b: Annotated[str, typer.Argument(help='The method it is compared with (e.g. "dnn default").')],
    task: Annotated[
        list[str] | None,
        typer.Option(
            help="Task id: with --over shifts, the one whose shifted envs are compared; with --over tasks, "
            "those whose nominal envs are (repeatable; default all)."
        ),
    ] = None,
    over: Annotated[str, typer.Option(help="shifts | tasks")] = "shifts",
    metric: Annotated[str, typer.Option(help="Leaderboard column compared.")] = "normalized_score",
    leaderboard: Annotated[
        list[Path] | None,
        typer.Option(help=f"Leaderboard folder(s) (repeatable; default {DEFAULT_LEADERBOARD})."),
    ] = None,
    reps: Annotated[int, typer.Option(help="Bootstrap resamples of the interval.")] = AGGREGATE_REPS,
    seed: Annotated[int, typer.Option(help="Seed of the bootstrap.")] = 0,
) -> None:
    """Probability of improvement P(A > B) across seeds and envs, with its 95% stratified-bootstrap CI (rliable)."""
    from pbvi_bench import leaderboard as board
    from pbvi_bench.aggregates import probability_of_improvement, probability_of_improvement_ci

    folders = leaderboard or [Path(DEFAULT_LEADERBOARD)]
    try:
        _check_folders(folders)
        if a == b:
            raise PbviError(f"A and B must be two different methods, got {a!r} twice")
        frame = board.read_many(folders)
        if over == "tasks":
            frame = _keep_rows(frame, "task", task)
        scores = _score_matrix_for(frame, over, task or [], metric)
        x, y = _method_scores(scores, a), _method_scores(scores, b)
        p = probability_of_improvement(x, y)
        low, high = probability_of_improvement_ci(x, y, reps=reps, seed=seed)
    except PbviError as error:
        raise fail(error) from None
    unit = "shift" if over == "shifts" else "task"
    notes = [
        n for n in scores.notes if any(n.startswith(f"{m}: ") or n.startswith(f"{m} on ") for m in (a, b))
    ]
    _print_lines(
        [
            f"P({a} > {b}) = {p:.2f} [{low:.2f}, {high:.2f}]",
            f"{metric} over {_columns_text(scores)}; {a}: {x.shape[0]} runs, {b}: {y.shape[0]} runs; 95% "
            f"stratified-bootstrap interval ({reps} resamples, seed {seed}) as rliable computes it",
            _improvement_reading(a, b, p, low, high, unit=unit, metric=metric),
            *(f"note: {note}" for note in notes),
        ],
        stderr=False,
    )


def report(
    leaderboard: Annotated[
        Path, typer.Option(help="Leaderboard folder to read and write REPORT.md into.")
    ] = Path("leaderboard"),
) -> None:
    """Write REPORT.md (the paper's tables checked, certified bounds, figures) and the site/ from the CSVs."""
    from pbvi_bench.report import write_report
    from pbvi_bench.site import build_site

    try:
        path = write_report(leaderboard)
        site = build_site(leaderboard, leaderboard / "site")
    except PbviError as error:
        raise fail(error) from None
    typer.echo(f"wrote {path} and {len(site.pages)} pages in {site.folder}")
