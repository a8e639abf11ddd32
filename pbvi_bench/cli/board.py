"""`pbvi-bench leaderboard`, `compare` and `report`: reading the leaderboard folders back."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

from pbvi_bench.cli.common import _cell, _print_lines, _print_table, fail, leaderboard_help
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD, REFERENCE_LEADERBOARD

FORMATS = ("table", "markdown", "csv")

AGGREGATE_REPS = 50_000
"""Bootstrap resamples of the CLI's aggregate intervals (`aggregates.REPS`, rliable's default)."""


def _number(value: float) -> str:
    """A score for the terminal: one decimal from 10 up, else three significant digits."""
    return f"{value:.1f}" if abs(value) >= 10 else f"{value:.3g}"


def _interval_cell(value: float, low: float, high: float) -> str:
    """`value [low, high]`; `value (1 run)` without an interval."""
    if math.isnan(low) or math.isnan(high):
        return f"{_number(value)} (1 run)"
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


def resolve_method(scores: object, name: str) -> str:
    """The score matrix's label that `name` means: itself, or the one label it names without its folder suffix.

    With rows of several folders the labels carry the folder (`"dnn default (reference:leaderboard)"`);
    `"dnn default"` (or `"dnn"` for its `default` config) resolves to that label when exactly one
    folder has such a method.

    Raises:
        PbviError: a name that several labels share (the error lists them exactly), one that was
            left out of the matrix (saying why), or an unknown one (with close names).
    """
    from pbvi_bench.errors import unknown_name

    if name in scores:
        return name
    bare = {label: label.split(" (", 1)[0] for label in scores}
    matches = [label for label, short in bare.items() if short == name or short == f"{name} default"]
    if len(matches) == 1:
        return matches[0]
    if matches:
        listed = ", ".join(repr(label) for label in matches)
        raise PbviError(f"method {name!r} is ambiguous: it names {listed}; pass one of them exactly")
    left_out = [note for note in scores.notes if note.split(": left out", 1)[0].split(" (", 1)[0] == name]
    left_out = [note for note in left_out if ": left out" in note]
    if left_out:
        raise PbviError(f"method {name!r} is {left_out[0].split(': ', 1)[1]}")
    raise unknown_name("method", name, [*scores, *sorted(set(bare.values()))])


def _protocol_text(frame: object, protocol_hash: str) -> str:
    rows = frame[frame["protocol_hash"].astype(str) == protocol_hash]
    return str(rows["protocol"].iloc[0]) if len(rows) else protocol_hash


def _protocol_lines(frame: object, scores: object, a: str, b: str) -> list[str]:
    """Each method's protocol per task, and a warning naming what differs where A's and B's differ."""
    from pbvi_bench.protocol import differences

    lines = []
    for task in sorted(scores.protocols[a]):
        ours, theirs = scores.protocols[a][task][1], scores.protocols[b].get(task, ("", ""))[1]
        short = task.split("/", 1)[-1]
        if ours == theirs:
            lines.append(f"protocol on {short}: {ours} for both ({_protocol_text(frame, ours)})")
            continue
        parts = differences(_protocol_text(frame, ours), _protocol_text(frame, theirs))
        what = ", ".join(f"{x or 'no ' + n} vs {y or 'no ' + n}" for n, x, y in parts) or "the evaluated envs"
        lines.append(
            f"warning: on {short} {a} is scored under protocol {ours} and {b} under {theirs} ({what}); "
            "P compares rows of different protocols"
        )
    return lines


def _write_compare_csv(path: Path, record: dict[str, object]) -> None:
    import csv

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(record), lineterminator="\n")
        writer.writeheader()
        writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in record.items()})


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


NARROW_RANKING_COLUMNS = ("source", "env", "policy", "config", "n", "mean", "95% CI", "rank")
"""The columns of the `leaderboard` table by default (they fit 80 columns); `--wide` shows every one."""


def short_sources(sources: Sequence[str]) -> dict[str, str]:
    """Each `source` as the narrow table shows it: `yours` and `reference` when there is one of each kind."""
    mine = [s for s in sources if not s.startswith("reference:")]
    references = [s for s in sources if s.startswith("reference:")]
    names = {s: s for s in sources}
    if len(mine) == 1:
        names[mine[0]] = "yours"
    if len(references) == 1:
        names[references[0]] = "reference"
    return names


def _ranking_rows(group: object, wide: bool, sources: dict[str, str]) -> tuple[list[str], list[list[str]]]:
    """The columns and cells of one protocol's table: the narrow set, or every column of `aggregate`."""
    if wide:
        table = group.drop(columns=["protocol"])
        return list(table.columns), [[_cell(v) for v in record] for record in table.itertuples(index=False)]
    columns = [c for c in NARROW_RANKING_COLUMNS if c != "source" or "source" in group]
    rows = []
    for record in group.to_dict("records"):
        interval = (
            "-"
            if pd_isna(record["ci_low"])
            else f"[{_number(record['ci_low'])}, {_number(record['ci_high'])}]"
        )
        cells = {
            "source": sources.get(str(record.get("source", "")), str(record.get("source", ""))),
            "env": str(record["env"]).split("/", 1)[-1],
            "policy": str(record["policy"]),
            "config": str(record["config"]),
            "n": str(record["n"]) if record["n"] == record["seeds"] else f"{record['n']}/{record['seeds']}",
            "mean": _number(record["mean"]),
            "95% CI": interval,
            "rank": "-" if pd_isna(record["rank"]) else str(record["rank"]),
        }
        rows.append([cells[c] for c in columns])
    return columns, rows


def pd_isna(value: object) -> bool:
    """pandas' `isna` of one cell (imported lazily)."""
    import pandas as pd

    return bool(pd.isna(value))


def _print_ranking(summary: object, metric: str, format_: str, *, wide: bool = False) -> None:
    """`leaderboard` without --aggregate: each method's across-seed aggregate as tables, markdown or CSV.

    The terminal shows one table per (task, protocol): ranks never span protocols
    (`stats.aggregate`), and the protocol is named above its table. `n` is the number of
    independent values (`n/seeds` where identical seeds of a deterministic, untrained policy count once).
    """
    from pbvi_bench import leaderboard as board
    from pbvi_bench.stats import natural_key

    if format_ == "csv":
        typer.echo(summary.to_csv(index=False), nl=False)
        return
    if format_ == "markdown":
        typer.echo(board.markdown_table(summary))
        return
    summary = summary.assign(protocol_hash=summary["protocol_hash"].astype(object).fillna("-").astype(str))
    order: list[tuple[str, str]] = []
    for key in zip(summary["task"].astype(str), summary["protocol_hash"], strict=True):
        if key not in order:
            order.append(key)
    order.sort(key=lambda key: natural_key(key[0]))
    numeric = ("n", "mean", "95% CI", "rank", "seeds", "ci_low", "ci_high", "iqm")
    sources = short_sources(sorted(set(summary["source"].astype(str)))) if "source" in summary else {}
    if not wide and any(short != source for source, short in sources.items()):
        named = ", ".join(
            f"{short} = {source.removeprefix('reference:')}"
            for source, short in sources.items()
            if short != source
        )
        _print_lines([f"source: {named}"], stderr=False)
    for task, protocol_hash in order:
        group = summary[(summary["task"].astype(str) == task) & (summary["protocol_hash"] == protocol_hash)]
        columns, rows = _ranking_rows(group, wide, sources)
        _print_table(f"{metric} on {task}, protocol {protocol_hash}", columns, rows, numeric=numeric)
        _print_lines([f"protocol {protocol_hash}: {group['protocol'].iloc[0]}"], stderr=False)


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
        typer.Option(help=leaderboard_help("Leaderboard folder(s) to rank, repeatable")),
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
    wide: Annotated[
        bool, typer.Option(help="Show every column of the table (default: those that fit 80 columns).")
    ] = False,
) -> None:
    """Aggregate a metric across seeds: mean, 95% bootstrap CI and rank (n >= 2), IQM (n >= 5).

    Ranks are per protocol: rows of different protocols are ranked in separate tables, each
    naming its protocol. With --aggregate, across seeds and envs at once instead: rliable's
    aggregates of each method.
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
    _print_ranking(summary, metric, format_, wide=wide)


def compare(
    a: Annotated[
        str,
        typer.Argument(help='A method, "policy config" (e.g. "bvi C3"); its folder suffix may be left out.'),
    ],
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
        typer.Option(help=leaderboard_help("Leaderboard folder(s), repeatable")),
    ] = None,
    against: Annotated[
        list[Path] | None,
        typer.Option(
            help="Reference folder(s) read beside them, methods marked reference (e.g. leaderboard)."
        ),
    ] = None,
    reps: Annotated[int, typer.Option(help="Bootstrap resamples of the interval.")] = AGGREGATE_REPS,
    seed: Annotated[int, typer.Option(help="Seed of the bootstrap.")] = 0,
    csv: Annotated[
        Path | None, typer.Option("--csv", help="Also write the result as a one-row CSV here.")
    ] = None,
) -> None:
    """Probability of improvement P(A > B) across seeds and envs, with its 95% stratified-bootstrap CI (rliable).

    With --against, your folders' methods and the reference's are read together; a method name
    resolves without its folder suffix when only one folder has it. Each method's protocol is
    named, with a warning where A's and B's differ.
    """
    from pbvi_bench import leaderboard as board
    from pbvi_bench.aggregates import probability_of_improvement, probability_of_improvement_ci

    folders = leaderboard or (_default_folders(against) if against else [Path(DEFAULT_LEADERBOARD)])
    try:
        _check_folders([*folders, *(against or [])])
        frame = board.fill_legacy(board.read_many(folders, references=against or []))
        if over == "tasks":
            frame = _keep_rows(frame, "task", task)
        scores = _score_matrix_for(frame, over, task or [], metric)
        a, b = resolve_method(scores, a), resolve_method(scores, b)
        if a == b:
            raise PbviError(f"A and B must be two different methods, got {a!r} twice")
        x, y = scores[a], scores[b]
        p = probability_of_improvement(x, y)
        low, high = probability_of_improvement_ci(x, y, reps=reps, seed=seed)
        if csv is not None:
            _write_compare_csv(
                csv,
                {
                    "a": a, "b": b, "metric": metric, "over": over, "columns": ";".join(scores.columns),
                    "p": p, "p_low": low, "p_high": high, "a_runs": x.shape[0], "b_runs": y.shape[0],
                    "a_protocols": ";".join(h for _, h in scores.protocols[a].values()),
                    "b_protocols": ";".join(h for _, h in scores.protocols[b].values()),
                    "reps": reps, "seed": seed,
                },
            )  # fmt: skip
    except PbviError as error:
        raise fail(error) from None
    unit = "shift" if over == "shifts" else "task"
    notes = [
        n for n in scores.notes if any(n.startswith(f"{m}: ") or n.startswith(f"{m} on ") for m in (a, b))
    ]
    _print_lines(
        [
            f"P({a} > {b}) = {p:#.3g} [{low:#.3g}, {high:#.3g}]",
            f"{metric} over {_columns_text(scores)}; {a}: {x.shape[0]} runs, {b}: {y.shape[0]} runs; 95% "
            f"stratified-bootstrap interval ({reps} resamples, seed {seed}) as rliable computes it",
            _improvement_reading(a, b, p, low, high, unit=unit, metric=metric),
            *_protocol_lines(frame, scores, a, b),
            *(f"note: {note}" for note in notes),
            *([f"wrote {csv}"] if csv is not None else []),
        ],
        stderr=False,
    )


def _combined_folder(reference: Path, mine: Path, combined: Path) -> None:
    """The reference's CSVs, copied as they are, with your rows appended under `<policy> (<your folder>)`.

    Your rows keep every cell but the policy label, so the report's claims (judged on the
    reference's `bvi`, `dnn` and `expert` rows) never take them in, and its tables show them beside
    the reference's.
    """
    import shutil

    from pbvi_bench import leaderboard as board

    for path in sorted(reference.glob("*.csv")):
        shutil.copyfile(path, combined / path.name)
    rows = board.fill_legacy(board.read(mine))
    if rows.empty:
        raise PbviError(f"leaderboard folder {str(mine)!r} has no rows: expected <Task>-v<N>.csv files")
    label = str(mine).replace(",", " ")
    rows = rows.assign(policy=rows["policy"].astype(str) + f" ({label})")
    for task_id, task_rows in rows.groupby("task", sort=True):
        board.append_rows(combined, str(task_id), task_rows.to_dict("records"))


def _report_against(reference: Path, mine: Path) -> Path:
    """`report --against`: the reference's report with your rows beside it, written into your folder."""
    import shutil
    import tempfile

    from pbvi_bench.report import FIGURE_FILES, REPORT_FILE, write_report

    if reference.resolve() == mine.resolve():
        raise PbviError(
            f"--against {str(reference)!r} is the folder reported on; name your folder with --leaderboard"
        )
    with tempfile.TemporaryDirectory(prefix="pbvi-report-") as tmp:
        combined = Path(tmp)
        _combined_folder(reference, mine, combined)
        write_report(combined, traces_dir=reference / "traces")
        for name in FIGURE_FILES.values():
            if (combined / name).exists():
                shutil.copyfile(combined / name, mine / name)
            else:
                (mine / name).unlink(missing_ok=True)  # no stale figure from an earlier report
        shutil.copyfile(combined / REPORT_FILE, mine / REPORT_FILE)
    return mine / REPORT_FILE


def report(
    leaderboard: Annotated[
        Path | None,
        typer.Option(
            help=leaderboard_help(
                "Leaderboard folder to read and write REPORT.md into, with --against your folder",
                f"--leaderboard {REFERENCE_LEADERBOARD} regenerates the committed report.",
            )
        ),
    ] = None,
    against: Annotated[
        Path | None,
        typer.Option(
            help="Reference folder (e.g. leaderboard): its report, with your folder's rows beside it, "
            "written into your folder."
        ),
    ] = None,
) -> None:
    """Write REPORT.md (the paper's tables checked, certified bounds, figures) and the site/ from the CSVs.

    The folder is runs/leaderboard unless --leaderboard names another, as for every command; the
    committed report is regenerated with `pbvi-bench report --leaderboard leaderboard`.
    With --against, the reference folder's report with your rows beside it (labelled
    `<policy> (<your folder>)`): the claims stay the reference's; REPORT.md, its figures and the
    site go into your folder, the reference folder is left as it is.
    """
    from pbvi_bench.report import write_report
    from pbvi_bench.site import build_site

    try:
        folder = leaderboard or Path(DEFAULT_LEADERBOARD)
        if against is None:
            _check_folders([folder])
            path = write_report(folder)
            site = build_site(folder, folder / "site")
        else:
            _check_folders([folder, against])
            path = _report_against(against, folder)
            site = build_site(against, folder / "site", against=folder)
    except PbviError as error:
        raise fail(error) from None
    typer.echo(f"wrote {path} and {len(site.pages)} pages in {site.folder}")
