"""The `pbvi-bench` command line: thin wrappers over the library, one subcommand group each."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from pbvi_bench.errors import PbviError

app = typer.Typer(help="pbvi-bench: generalization and certified uncertainty of learned MuJoCo controllers.")
datasets_app = typer.Typer(help="Shipped expert demonstrations: list, verify, re-collect.")
experts_app = typer.Typer(help="Expert demonstrators: train and list.")
app.add_typer(datasets_app, name="datasets")
app.add_typer(experts_app, name="experts")
console = Console()


def fail(error: Exception) -> typer.Exit:
    """Print a one-line error and return the exit to raise (status 2)."""
    Console(stderr=True).print(f"[bold red]error:[/] {error}", highlight=False, soft_wrap=True)
    return typer.Exit(code=2)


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
        int | None, typer.Option(help="Override total_timesteps (short trial runs).")
    ] = None,
) -> None:
    """Train a task's PPO expert from its committed config, with a progress bar."""
    import dataclasses

    from pbvi_bench.experts import EXPERTS_DIR, ExpertConfig, config_path_for, expert_name, train_expert

    try:
        recipe = ExpertConfig.from_toml(config or config_path_for(task))
        if timesteps is not None:
            recipe = dataclasses.replace(
                recipe, total_timesteps=timesteps, eval_every=min(recipe.eval_every, timesteps)
            )
        record = train_expert(task, recipe, out or EXPERTS_DIR / expert_name(task))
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


def main() -> None:
    """Console-script entry point."""
    app()
