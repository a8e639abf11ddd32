"""The `pbvi-bench` command line: thin wrappers over the library, one subcommand group each."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD

app = typer.Typer(help="pbvi-bench: generalization and certified uncertainty of learned MuJoCo controllers.")
datasets_app = typer.Typer(help="Shipped expert demonstrations: list, verify, re-collect.")
experts_app = typer.Typer(help="Expert demonstrators: train and list.")
app.add_typer(datasets_app, name="datasets")
app.add_typer(experts_app, name="experts")
console = Console(width=None if sys.stdout.isatty() else 200)  # no wrapping when piped


def fail(error: Exception) -> typer.Exit:
    """Print a one-line error and return the exit to raise (status 2)."""
    Console(stderr=True).print(f"[bold red]error:[/] {escape(str(error))}", highlight=False, soft_wrap=True)
    return typer.Exit(code=2)


def _pin_threads(threads: int) -> None:
    """One torch intra-op thread per process by default: on a busy machine more threads run slower."""
    import torch

    if threads < 1:
        raise PbviError(f"--threads must be an integer >= 1, got {threads}")
    torch.set_num_threads(threads)


THREADS_HELP = "Torch intra-op threads of this process (1: fastest when other work shares the cores)."


def _print_table(title: str, columns: list[str], rows: list[list[str]]) -> None:
    table = Table(title=title)
    for column in columns:
        table.add_column(column, overflow="fold")
    for row in rows:
        table.add_row(*row)
    console.print(table)


def _changes_text(changes: dict[str, dict[str, float]]) -> str:
    parts = [
        f"{kind}: {', '.join(f'{b}={v:g}' for b, v in bodies.items())}"
        for kind, bodies in changes.items()
        if bodies
    ]
    return "; ".join(parts) or "none"


@app.command()
def tasks(
    show: Annotated[
        str | None, typer.Option(help="Print one task's compiled body masses and lengths.")
    ] = None,
) -> None:
    """List every registered pbvi task with its base env and body changes."""
    import gymnasium as gym

    from pbvi_bench.envs import describe_model
    from pbvi_bench.tasks import all_tasks, get_task

    try:
        if show is None:
            rows = [
                [t.id, t.base_env, t.role, _changes_text(t.changes), t.description]
                for t in all_tasks().values()
            ]
            _print_table("pbvi tasks", ["id", "base", "role", "body changes", "description"], rows)
            return
        spec = get_task(show)
        env = gym.make(spec.id)
        reports = describe_model(env.unwrapped.model)
        env.close()
    except PbviError as error:
        raise fail(error) from None
    console.print(f"[bold]{spec.id}[/] ({spec.base_env}): {spec.description}\nsource: {spec.source}")
    rows = [
        [r.name, f"{r.mass:.6f}", f"{r.segment_length:.6f}" if r.segment_length else "-"] for r in reports
    ]
    _print_table("compiled bodies", ["body", "mass (kg)", "segment length (m)"], rows)


@datasets_app.command("list")
def datasets_list() -> None:
    """Table of shipped splits: id, episodes, steps, expert return, size."""
    from pbvi_bench import datasets

    try:
        infos = datasets.list()
    except PbviError as error:
        raise fail(error) from None
    rows = [
        [
            i.dataset_id,
            i.task_id,
            i.split,
            str(i.num_episodes),
            str(i.num_steps),
            f"{i.return_mean:.1f}",
            f"{i.expert_return_mean:.1f}",
            f"{i.size_bytes / 1e6:.2f} MB",
        ]
        for i in infos
    ]
    _print_table(
        "pbvi datasets",
        ["id", "task", "split", "episodes", "steps", "data return", "expert return", "size"],
        rows,
    )


@datasets_app.command("path")
def datasets_path() -> None:
    """Print the data folder in use ($PBVI_DATA_DIR or the shipped one)."""
    from pbvi_bench import datasets

    typer.echo(str(datasets.data_dir()))


@datasets_app.command("verify")
def datasets_verify() -> None:
    """Check the SHA-256 of every shipped file against the manifest."""
    from pbvi_bench import datasets

    try:
        checked = datasets.verify()
    except PbviError as error:
        raise fail(error) from None
    for path, digest in checked:
        typer.echo(f"ok  {digest[:16]}  {path}")
    typer.echo(f"{len(checked)} files verified")


@datasets_app.command("collect")
def datasets_collect(
    task: Annotated[str, typer.Option(help="Task id, e.g. pbvi/Swimmer-v0.")],
    out: Annotated[
        Path | None, typer.Option(help="Folder to write to (default: the data folder in use).")
    ] = None,
) -> None:
    """Re-collect a task's splits from its committed expert (seeded, byte-identical on one machine)."""
    from pbvi_bench import datasets

    try:
        entry = datasets.collect(task, folder=out)
    except PbviError as error:
        raise fail(error) from None
    for split, file in entry["files"].items():
        typer.echo(f"{split}: {file['num_steps']} steps, sha256 {file['sha256']}")


@datasets_app.command("export-minari")
def datasets_export_minari(
    task: Annotated[str, typer.Option(help="Task id, e.g. pbvi/Swimmer-v0.")],
    out: Annotated[Path, typer.Option(help="Minari datasets folder (MINARI_DATASETS_PATH) to write to.")],
    split: Annotated[str, typer.Option(help="train | validation")] = "train",
    actions: Annotated[
        str,
        typer.Option(
            help="sampled (the expert's unclipped samples, what the harness scores NLL against) | "
            "executed (clipped to the action space, as the env ran them)"
        ),
    ] = "sampled",
) -> None:
    """Write a shipped split as a Minari dataset (needs pip install 'pbvi-bench[minari]')."""
    from pbvi_bench import datasets

    try:
        minari_id = datasets.export_minari(task, split, out, actions=actions)
    except PbviError as error:
        raise fail(error) from None
    typer.echo(
        f"wrote {minari_id} under {out}; read it with MINARI_DATASETS_PATH={out} minari.load_dataset({minari_id!r})"
    )


@experts_app.command("train")
def experts_train(
    task: Annotated[str, typer.Option(help="Task id, e.g. pbvi/SwimmerHeavy-v0.")],
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default: the shipped experts folder).")
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="Expert TOML (default: baselines/experts/<family>.toml).")
    ] = None,
    timesteps: Annotated[
        int | None, typer.Option(help="Override total_timesteps (short trial runs, or extending one).")
    ] = None,
    resume: Annotated[
        bool, typer.Option(help="Go on from the output folder's checkpoint/ when it has one.")
    ] = False,
    keep_checkpoint: Annotated[
        bool, typer.Option(help="Keep checkpoint/ after training, to extend the run later.")
    ] = False,
    threads: Annotated[int, typer.Option(help=THREADS_HELP)] = 1,
) -> None:
    """Train a task's expert (PPO or SAC) from its committed config, with a progress bar."""
    import dataclasses

    from pbvi_bench.experts import EXPERTS_DIR, ExpertConfig, config_path_for, expert_name, train_expert

    try:
        _pin_threads(threads)
        recipe = ExpertConfig.from_toml(config or config_path_for(task))
        if timesteps is not None:
            recipe = dataclasses.replace(
                recipe, total_timesteps=timesteps, eval_every=min(recipe.eval_every, timesteps)
            )
        record = train_expert(
            task,
            recipe,
            out or EXPERTS_DIR / expert_name(task),
            resume=resume,
            keep_checkpoint=keep_checkpoint,
        )
    except PbviError as error:
        raise fail(error) from None
    typer.echo(json.dumps({k: v for k, v in record.items() if k.startswith("return_")}, indent=2))


@experts_app.command("list")
def experts_list() -> None:
    """Table of committed experts with their evaluated returns."""
    from pbvi_bench.experts import EXPERTS_DIR

    rows = []
    for path in sorted(EXPERTS_DIR.glob("*/expert.json")):
        record = json.loads(path.read_text())
        rows.append(
            [
                record["task_id"],
                record["config"]["algorithm"],
                str(record["best_timesteps"]),
                f"{record['return_stochastic_mean']:.1f} ± {record['return_stochastic_std']:.1f}",
                f"{record['return_deterministic_mean']:.1f} ± {record['return_deterministic_std']:.1f}",
            ]
        )
    _print_table(
        "pbvi experts", ["task", "algorithm", "steps", "stochastic return", "deterministic return"], rows
    )


def _parse_sets(values: list[str]) -> dict[str, object]:
    """`key=value` pairs; a value is JSON where it parses (numbers, booleans, lists), else a string.

    Integers stay integers and `2.5` stays a float, so a config check refuses `epochs=2.5`
    instead of truncating it; a repeated key is an error.
    """
    parsed: dict[str, object] = {}
    for item in values:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise PbviError(f"--set expects key=value, got {item!r}")
        if key in parsed:
            raise PbviError(f"--set {key} is given twice ({parsed[key]!r} and {raw!r})")
        try:
            parsed[key] = json.loads(raw)
        except json.JSONDecodeError:
            parsed[key] = raw
    return parsed


def _parse_seeds(text: str) -> tuple[int, ...]:
    """`0,1,2` -> (0, 1, 2): non-negative integers written as such, each once."""
    parts = [part.strip() for part in text.split(",")]
    if not text.strip() or any(not part.isdigit() for part in parts):
        raise PbviError(f"--seeds expects comma-separated integers >= 0 like 0,1,2, got {text!r}")
    seeds = tuple(int(part) for part in parts)
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise PbviError(f"--seeds lists seed {repeated[0]} more than once ({text!r}); each seed runs once")
    return seeds


SUMMARY_COLUMNS = (
    ("env", "env"), ("seed", "seed"), ("return", "return_mean"), ("failed", "failed_episodes"),
    ("score", "normalized_score"), ("NLL gibbs", "nll_gibbs"), ("NLL expert", "nll_expert"),
    ("cov90", "coverage90"), ("paper bound", "paper_bound"), ("holds", "paper_bound_holds"),
    ("cert bound", "cert_bound"), ("val risk", "cert_risk_val"), ("holds", "cert_bound_holds"),
)  # fmt: skip


def _cell(value: object) -> str:
    if value is None or value is pd_na() or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def pd_na() -> object:
    """pandas' missing-value marker (imported lazily: pandas is slow to import)."""
    import pandas as pd

    return pd.NA


@app.command()
def run(
    task: Annotated[str, typer.Option(help="Nominal task to train on, e.g. pbvi/Swimmer-v0.")],
    policy: Annotated[
        str | None,
        typer.Option(
            help="bvi | dnn | mcdropout | ensemble | expert | module:Class | file.py:Class | sb3:model.zip "
            "(with --checkpoint: the checkpoint's own)"
        ),
    ] = None,
    config: Annotated[
        str | None, typer.Option(help="Named config (e.g. C3) or a TOML file of overrides.")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Config override key=value (repeatable).")
    ] = None,
    seeds: Annotated[str, typer.Option(help="Comma-separated training seeds.")] = "0",
    episodes: Annotated[int, typer.Option(help="Reward rollouts per evaluated env.")] = 10,
    shifts: Annotated[str, typer.Option(help="default | none | comma-separated task ids.")] = "default",
    checkpoint: Annotated[
        Path | None, typer.Option(help="Evaluate a saved policy folder instead of training.")
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for run artefacts.")] = Path("runs"),
    leaderboard: Annotated[
        Path, typer.Option(help="Leaderboard folder the rows are appended to (the reference: leaderboard).")
    ] = Path(DEFAULT_LEADERBOARD),
    quick: Annotated[bool, typer.Option(help="A small real run: few epochs, few rollouts.")] = False,
    strict: Annotated[
        bool, typer.Option(help="Fail (exit 1, no rows written) when any episode fails.")
    ] = False,
    threads: Annotated[int, typer.Option(help=THREADS_HELP)] = 1,
) -> None:
    """Train a policy on a task's demonstrations, score it on the task and its shifts, record rows."""
    from pbvi_bench.harness import RunFailed, RunInterrupted, RunSpec, failures_of
    from pbvi_bench.harness import run as run_harness

    try:
        _pin_threads(threads)
        spec = RunSpec(
            task_id=task,
            policy=policy,
            config=config,
            overrides=_parse_sets(set_ or []),
            seeds=_parse_seeds(seeds),
            episodes=episodes,
            shifts=shifts if shifts in ("default", "none") else tuple(s for s in shifts.split(",") if s),
            checkpoint=str(checkpoint) if checkpoint else None,
            out_dir=str(out),
            leaderboard_dir=str(leaderboard),
            quick=quick,
            strict=strict,
        )
        results = run_harness(spec)
    except RunInterrupted as interrupted:
        where = f" in {leaderboard}" if interrupted.kept else ""
        Console(stderr=True).print(
            f"[bold yellow]{escape(str(interrupted))}[/]{where}", highlight=False, soft_wrap=True
        )
        raise typer.Exit(code=130) from None
    except RunFailed as error:
        Console(stderr=True).print(
            f"[bold red]failed:[/] {escape(str(error))}", highlight=False, soft_wrap=True
        )
        raise typer.Exit(code=1) from None
    except PbviError as error:
        raise fail(error) from None
    rows = [[_cell(getattr(r, column)) for _, column in SUMMARY_COLUMNS] for r in results]
    first = results[0]
    _print_table(
        f"{first.policy} ({first.config}) on {task} (run {first.run_id})",
        [title for title, _ in SUMMARY_COLUMNS],
        rows,
    )
    console.print(f"protocol {first.protocol_hash}: {first.protocol}", highlight=False, markup=False)
    console.print(f"rows appended to {leaderboard}; artefacts in {out / first.run_id}")
    if first.paper_bound is not None:
        console.print(
            "paper bound: the paper's equation 9 with a guessed s² = β + λ; a heuristic, not a certificate"
        )
    if first.cert_assumption:
        console.print(f"certified bound assumes: {first.cert_assumption}", highlight=False, markup=False)
    for line in failures_of(results):
        Console(stderr=True).print(
            f"[bold yellow]warning:[/] {escape(line)}", highlight=False, soft_wrap=True
        )


@app.command("leaderboard")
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
    folders = leaderboard or ([] if against else [Path(DEFAULT_LEADERBOARD)])
    try:
        if format_ not in ("table", "markdown", "csv"):
            raise PbviError(f"--format must be one of table, markdown, csv; got {format_!r}")
        if migrate:
            for folder in [*folders, *(against or [])]:
                for path, version in board.migrate(folder):
                    typer.echo(f"{path}: schema {version} -> {board.SCHEMA_VERSION}")
            return
        for folder in [*folders, *(against or [])]:
            if not folder.is_dir():
                hint = " (run `pbvi-bench run ...` first, or pass --leaderboard leaderboard)"
                raise PbviError(f"leaderboard folder {str(folder)!r} does not exist{hint}")
        frame = board.read_many(folders, references=against or [])
        for name, wanted in (("task", task), ("env", env)):
            if wanted:
                unknown = sorted(set(wanted) - set(frame[name]))
                if unknown:
                    raise board.unknown_name(f"{name} in these leaderboards", unknown[0], set(frame[name]))
                frame = frame[frame[name].isin(wanted)]
        if aggregate is not None:
            _print_aggregates(frame, aggregate, task or [], metric, format_)
            return
        summary = board.aggregate(frame, metric)
    except PbviError as error:
        raise fail(error) from None
    if format_ == "csv":
        typer.echo(summary.to_csv(index=False), nl=False)
    elif format_ == "markdown":
        typer.echo(board.markdown_table(summary))
    else:
        rows = [[_cell(v) for v in record] for record in summary.itertuples(index=False)]
        _print_table(f"leaderboard: {metric}", list(summary.columns), rows)


@app.command()
def sweep(
    grid: Annotated[Path, typer.Argument(help="Grid TOML, e.g. baselines/paper.toml.")],
    executor: Annotated[str, typer.Option(help="local (process pool) | ray")] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: a local Ray instance).")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Local worker processes (default: the machine's cores).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for run artefacts.")] = Path("runs"),
    leaderboard: Annotated[
        Path, typer.Option(help="Leaderboard folder (the reference: leaderboard).")
    ] = Path(DEFAULT_LEADERBOARD),
) -> None:
    """Run a grid of (task × policy × config × seed); runs already in the leaderboard are skipped."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

    from pbvi_bench.sweep import load_grid, pending, run_sweep

    try:
        specs = load_grid(grid, out_dir=str(out), leaderboard_dir=str(leaderboard))
        todo = len(pending(specs))
        console.print(
            f"{len(specs)} runs in the grid, {len(specs) - todo} already in the leaderboard, {todo} to run"
        )
        columns = (
            "{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        )
        with Progress(*columns, console=console) as progress:
            bar = progress.add_task("sweep", total=todo)
            run_sweep(
                specs,
                executor=executor,
                address=address,
                workers=workers,
                on_result=lambda spec, rows: progress.advance(bar),
            )
    except PbviError as error:
        raise fail(error) from None


@app.command()
def report(
    leaderboard: Annotated[
        Path, typer.Option(help="Leaderboard folder to read and write REPORT.md into.")
    ] = Path("leaderboard"),
) -> None:
    """Write REPORT.md (the paper's tables checked, certified bounds, figures) from the CSVs."""
    from pbvi_bench.report import write_report

    try:
        path = write_report(leaderboard)
    except PbviError as error:
        raise fail(error) from None
    typer.echo(f"wrote {path}")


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


def _print_lines(lines: list[str], *, stderr: bool) -> None:
    out = Console(stderr=True, width=200) if stderr else console
    for line in lines:
        out.print(line, highlight=False, markup=False, soft_wrap=True)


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


@app.command()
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
        for folder in folders:
            if not folder.is_dir():
                hint = " (run `pbvi-bench run ...` first, or pass --leaderboard leaderboard)"
                raise PbviError(f"leaderboard folder {str(folder)!r} does not exist{hint}")
        if a == b:
            raise PbviError(f"A and B must be two different methods, got {a!r} twice")
        frame = board.read_many(folders)
        if task and over == "tasks":
            unknown = sorted(set(task) - set(frame["task"]))
            if unknown:
                raise board.unknown_name("task in these leaderboards", unknown[0], set(frame["task"]))
            frame = frame[frame["task"].isin(task)]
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


def main() -> None:
    """Console-script entry point."""
    app()
