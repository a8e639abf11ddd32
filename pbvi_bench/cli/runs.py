"""`pbvi-bench run` (one policy on one task, scored and recorded) and `pbvi-bench sweep` (a grid of runs)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TimeElapsedColumn,
)
from rich.text import Text

from pbvi_bench.cli.common import (
    THREADS_HELP,
    _cell,
    _parse_seeds,
    _parse_sets,
    _pin_threads,
    _print_table,
    console,
    fail,
    leaderboard_help,
)
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD
from pbvi_bench.protocol import DEFAULT_EPISODES, Protocol, differences

if TYPE_CHECKING:
    from pbvi_bench.harness.spec import RunSpec

SUMMARY_COLUMNS = (
    ("env", "env"), ("seed", "seed"), ("return", "return_mean"), ("failed", "failed_episodes"),
    ("score", "normalized_score"), ("NLL gibbs", "nll_gibbs"), ("NLL expert", "nll_expert"),
    ("cov90", "coverage90"), ("paper bound", "paper_bound"), ("holds", "paper_bound_holds"),
    ("cert bound", "cert_bound"), ("val risk", "cert_risk_val"), ("holds", "cert_bound_holds"),
)  # fmt: skip
"""Every column of the run summary (`run --wide`): (title, `ScoreResult` field)."""
NARROW_SUMMARY_COLUMNS = ("env", "seed", "return", "failed", "score", "NLL gibbs", "cert bound")
"""The titles of the columns `run` shows by default: they fit an 80-column terminal."""


def reference_protocol(task: str) -> Protocol:
    """The reference protocol of a run on `task`: what its rows must have been made under to rank with the reference.

    That is every `Protocol` default: `protocol.DEFAULT_EPISODES` episodes per env, the task's
    default shifts (its nominal env and every shift of its family, as `--shifts default`), no
    `--quick`, no `--set` training values (a built-in learner's named config as committed; a
    plug-in built without keyword arguments), the default bounded loss, δ and posterior samples,
    deterministic actions, no `--demos`, recomputed inertias, and no extra certificate.
    """
    from pbvi_bench.harness.spec import default_envs

    return Protocol(envs=tuple(env.id for env in default_envs(task)))


def protocol_note(task: str, description: str, protocol_hash: str) -> str | None:
    """One line naming how a run's protocol differs from `reference_protocol(task)`; None when it does not."""
    reference = reference_protocol(task)
    if protocol_hash == reference.hash:
        return None
    parts = [
        f"{ours or 'no ' + name} (reference: {theirs or 'no ' + name})"
        for name, ours, theirs in differences(description, reference.describe())
    ]
    what = ", ".join(parts) or f"the evaluated envs (reference: {len(reference.envs)} of the task's family)"
    return (
        f"note: not the reference protocol ({reference.hash}): {what}; these rows pool and rank only "
        "with rows of the same protocol"
    )


@contextmanager
def _run_errors(leaderboard: Path) -> Iterator[None]:
    """A run's exits: interrupted 130 (saying whether rows were kept), failed 1, refused 2."""
    from pbvi_bench.harness import RunFailed, RunInterrupted

    try:
        yield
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


def _summary_cell(title: str, value: object) -> str:
    if title == "env" and isinstance(value, str):
        return value.split("/", 1)[-1]  # the title names the task; `pbvi/` would only take room
    return _cell(value)


def _print_run_summary(
    results: Sequence[object],
    task: str,
    out: Path,
    leaderboard: Path,
    warnings: Sequence[str] = (),
    *,
    wide: bool = False,
) -> None:
    """The scored rows of a run, where they went, its protocol (and how it differs from the reference
    protocol, `reference_protocol`), what its bounds assume, its failed episodes and `warnings`.

    The table shows `NARROW_SUMMARY_COLUMNS` (80 columns wide), every column with `wide`.
    """
    from pbvi_bench.harness import failures_of

    shown = [(t, c) for t, c in SUMMARY_COLUMNS if wide or t in NARROW_SUMMARY_COLUMNS]
    rows = [[_summary_cell(title, getattr(r, column)) for title, column in shown] for r in results]
    first = results[0]
    _print_table(
        f"{first.policy} ({first.config}) on {task} (run {first.run_id})",
        [title for title, _ in shown],
        rows,
        numeric=[title for title, _ in shown if title != "env"],
    )
    console.print(f"protocol {first.protocol_hash}: {first.protocol}", highlight=False, markup=False)
    note = protocol_note(task, str(first.protocol), str(first.protocol_hash))
    if note is not None:
        console.print(note, highlight=False, markup=False, soft_wrap=True)
    console.print(f"rows appended to {leaderboard}; artefacts in {out / first.run_id}")
    if first.paper_bound is not None:
        console.print(
            "paper bound: the paper's equation 8 with a guessed s² = β + λ; a heuristic, not a certificate"
        )
    if first.cert_assumption:
        console.print(f"certified bound assumes: {first.cert_assumption}", highlight=False, markup=False)
    if first.cert_valid is False:
        console.print(
            f"certificate not valid (holds left empty): {first.cert_invalid_reason}",
            highlight=False,
            markup=False,
        )
    for line in [*warnings, *failures_of(results)]:
        Console(stderr=True).print(
            f"[bold yellow]warning:[/] {escape(line)}", highlight=False, soft_wrap=True
        )


def run(
    task: Annotated[str, typer.Option(help="Nominal task to train on, e.g. pbvi/Swimmer-v0.")],
    policy: Annotated[
        str | None,
        typer.Option(
            help="bvi | dnn | mcdropout | ensemble | pbb | expert | module:Class | file.py:Class | sb3:model.zip "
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
    episodes: Annotated[
        int,
        typer.Option(
            help="Reward rollouts per evaluated env (the reference protocol's 100; every policy gets the same resets)."
        ),
    ] = DEFAULT_EPISODES,
    shifts: Annotated[str, typer.Option(help="default | none | comma-separated task ids.")] = "default",
    checkpoint: Annotated[
        Path | None, typer.Option(help="Evaluate a saved policy folder instead of training.")
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for run artefacts.")] = Path("runs"),
    leaderboard: Annotated[
        Path, typer.Option(help=leaderboard_help("Leaderboard folder the rows are appended to"))
    ] = Path(DEFAULT_LEADERBOARD),
    quick: Annotated[bool, typer.Option(help="A small real run: few epochs, few rollouts.")] = False,
    strict: Annotated[
        bool, typer.Option(help="Fail (exit 1, no rows written) when any episode fails.")
    ] = False,
    certify_episodes: Annotated[
        int,
        typer.Option(
            help="Also bound the policy's bounded loss on this many fresh episodes of the task's certify split "
            "(collect it with `pbvi-bench datasets collect --split certify`); 0: no."
        ),
    ] = 0,
    certify_step: Annotated[
        str,
        typer.Option(
            help="The fresh-episode certificate's bound over the episodes' losses: kl (the test-set bound) | "
            "bernstein (empirical Bernstein, tighter when the episode losses hardly vary)."
        ),
    ] = "kl",
    loss: Annotated[
        str,
        typer.Option(
            help="The bounded loss the certificates speak of (and pbb trains on): default | expert-calibrated "
            "(sigma range from the experts' training splits) | calibrated-apart (from fresh expert episodes "
            "no learner trains, selects or certifies on)."
        ),
    ] = "default",
    monte_carlo: Annotated[
        str,
        typer.Option(
            help="The certificates' Monte-Carlo step over posterior samples: kl (kl-inverse) | bernstein "
            "(empirical Bernstein, tighter when the sampled risks hardly vary)."
        ),
    ] = "kl",
    perturbed_certificate: Annotated[
        int,
        typer.Option(
            help="Also certify the Gaussian-perturbed policy around a point network (dnn, mcdropout, ensemble, "
            "a plug-in with point_networks) with this many networks, against a prior refitted on half the "
            "training episodes; 0: no."
        ),
    ] = 0,
    demos: Annotated[
        int, typer.Option(help="Train on the first K episodes of the training split; 0: all of them.")
    ] = 0,
    inertia: Annotated[
        str,
        typer.Option(
            help="Physics of the shifted bodies: recomputed (inertias from the edited bodies) | kept (the "
            "original code's: masses set at run time, inertias of the unedited body)."
        ),
    ] = "recomputed",
    candidates: Annotated[
        Path | None,
        typer.Option(
            help="pbb: the candidate file its certificate was chosen from and pays ln K for (default: the task's "
            "committed baselines/candidates/<task>.toml; see `pbvi-bench certify select`)."
        ),
    ] = None,
    threads: Annotated[int, typer.Option(help=THREADS_HELP)] = 1,
    wide: Annotated[
        bool, typer.Option(help="Show every column of the summary (default: those that fit 80 columns).")
    ] = False,
) -> None:
    """Train a policy on a task's demonstrations, score it on the task and its shifts, record rows."""
    from pbvi_bench.bounded_loss import loss_by_name
    from pbvi_bench.harness import RunSpec, identify
    from pbvi_bench.harness import run as run_harness

    with _run_errors(leaderboard):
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
            certify_episodes=certify_episodes,
            certify_step=certify_step,
            perturbed_certificate=perturbed_certificate,
            loss=loss_by_name(loss),
            monte_carlo=monte_carlo,
            demos=demos,
            inertia=inertia,
            candidates=str(candidates) if candidates else None,
        )
        results = run_harness(spec)
    _print_run_summary(results, task, out, leaderboard, identify(spec).warnings, wide=wide)


def _advance(progress: Progress, bar: TaskID, spec: RunSpec) -> None:
    """Count one finished run; off a terminal (a `nohup` log), also write it as a line.

    rich draws the live bar only on a terminal; a log would otherwise stay silent until the end.
    """
    progress.advance(bar)
    if console.is_terminal:
        return
    task = progress.tasks[bar]
    seeds = ",".join(str(seed) for seed in spec.seeds)
    console.print(
        f"[{task.completed:.0f}/{task.total:.0f}] {spec.task_id} {spec.policy} {spec.config or '-'}"
        f" seed {seeds} done; elapsed {_clock(task.elapsed or 0.0)}, remaining {_time_left(task)}",
        highlight=False,
        markup=False,
    )


def _remaining(elapsed: float, done: float, total: float | None) -> float | None:
    """Seconds left at the mean pace so far (elapsed per finished run); None before the first.

    rich's own estimate averages over the last 30 s only, so with runs minutes apart it has none.
    """
    if not done or total is None:
        return None
    return elapsed / done * max(total - done, 0.0)


def _time_left(task: Task) -> str:
    """A sweep task's time left as h:mm:ss, from `_remaining` ("-:--:--" before the first run ends)."""
    remaining = _remaining(task.elapsed or 0.0, task.completed, task.total)
    return "-:--:--" if remaining is None else _clock(remaining)


class _RemainingColumn(ProgressColumn):
    """The sweep bar's time left (`_time_left`)."""

    def render(self, task: Task) -> Text:
        return Text(_time_left(task), style="progress.remaining")


def _clock(seconds: float) -> str:
    minutes, seconds = divmod(round(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{seconds:02d}"


def _print_grid_progress(specs: list[RunSpec]) -> None:
    """The grid's (task, policy, config, variant) cells: seeds done of all, and the seeds to run."""
    from pbvi_bench.sweep import grid_progress

    rows = [
        [cell.task_id, cell.policy, cell.config, cell.variant, f"{len(cell.done)} of {len(cell.seeds)}",
         ",".join(str(seed) for seed in cell.seeds if seed not in cell.done) or "-"]
        for cell in grid_progress(specs)
    ]  # fmt: skip
    _print_table("grid", ["task", "policy", "config", "variant", "seeds done", "to run"], rows,
                 numeric=("seeds done",))  # fmt: skip


def sweep(
    grid: Annotated[Path, typer.Argument(help="Grid TOML, e.g. baselines/paper.toml.")],
    executor: Annotated[str, typer.Option(help="local (process pool) | ray")] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: a local Ray instance).")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Local worker processes, >= 1 (default: the machine's cores).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for run artefacts.")] = Path("runs"),
    leaderboard: Annotated[
        Path,
        typer.Option(
            help=leaderboard_help(
                "Leaderboard folder the rows are appended to; runs it already has are skipped"
            )
        ),
    ] = Path(DEFAULT_LEADERBOARD),
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Print per (task, policy, config, variant) the seeds done and to run; run nothing.",
        ),
    ] = False,
) -> None:
    """Run a grid of (task × policy × config × seed); runs already in the leaderboard are skipped."""
    from pbvi_bench.checks import check_integer
    from pbvi_bench.sweep import load_grid, pending, run_sweep

    try:
        if workers is not None:
            check_integer("--workers", workers, minimum=1)
        specs = load_grid(grid, out_dir=str(out), leaderboard_dir=str(leaderboard))
        todo = len(pending(specs))
        console.print(
            f"{len(specs)} runs in the grid, {len(specs) - todo} already in the leaderboard, {todo} to run"
        )
        if dry_run:
            _print_grid_progress(specs)
            return
        columns = (
            "{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            _RemainingColumn(),
        )
        with Progress(*columns, console=console) as progress:
            bar = progress.add_task("sweep", total=todo)
            run_sweep(
                specs,
                executor=executor,
                address=address,
                workers=workers,
                on_result=lambda spec, rows: _advance(progress, bar, spec),
            )
    except PbviError as error:
        raise fail(error) from None
