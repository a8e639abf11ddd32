"""`pbvi-bench datasets ...` and `pbvi-bench experts ...`: the shipped demonstrations and their experts."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from pbvi_bench.cli.common import THREADS_HELP, _pin_threads, _print_table, fail
from pbvi_bench.errors import PbviError

MINARI_INSTALL = "pip install 'pbvi-bench[minari]'"
"""The install hint of the Minari export; help texts are rich markup, so it is shown through `escape`."""

TRAINED_EXPERTS = Path("runs/experts")
"""Where `experts train` writes, one folder per task, unless `--out` names another: the shipped experts'
folder (`pbvi_bench/data/experts/`) is written only when `--out` names it."""

datasets_app = typer.Typer(help="Shipped expert demonstrations: list, verify, re-collect.")
experts_app = typer.Typer(help="Expert demonstrators: train and list.")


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
    split: Annotated[
        str,
        typer.Option(
            help="standard (the shipped train/validation splits) | certify (fresh episodes for "
            "episode-level certificates, not shipped; needs --episodes)"
        ),
    ] = "standard",
    episodes: Annotated[int | None, typer.Option(help="Episodes of a certify split, e.g. 1000.")] = None,
    threads: Annotated[int, typer.Option(help=THREADS_HELP)] = 1,
) -> None:
    """Re-collect a task's splits from its committed expert (seeded, byte-identical on one machine).

    The expert's actions, and with them the chaotic episodes' bytes, depend on the thread count:
    the same count (one, by default) gives the same bytes.
    """
    from pbvi_bench import datasets

    try:
        _pin_threads(threads)
        if split == "certify":
            if episodes is None:
                raise PbviError("--split certify needs --episodes N (e.g. --episodes 1000)")
            file = datasets.collect_certify(task, episodes=episodes, folder=out, progress=True)
            typer.echo(
                f"certify: {file['num_episodes']} episodes, {file['num_steps']} steps, sha256 {file['sha256']}"
            )
            return
        if split != "standard":
            raise PbviError(f"unknown --split {split!r}; allowed: standard, certify")
        if episodes is not None:
            raise PbviError(
                "--episodes applies to --split certify only (the standard splits have 10 episodes each)"
            )
        entry = datasets.collect(task, folder=out)
    except PbviError as error:
        raise fail(error) from None
    for name, file in entry["files"].items():
        typer.echo(f"{name}: {file['num_steps']} steps, sha256 {file['sha256']}")


@datasets_app.command(
    "export-minari", help=f"Write a shipped split as a Minari dataset (needs {escape(MINARI_INSTALL)})."
)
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
    """Write a shipped split as a Minari dataset (needs `MINARI_INSTALL`; the help escapes its brackets)."""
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
        Path | None,
        typer.Option(
            help=f"Output folder (default {TRAINED_EXPERTS}/<task name>, e.g. {TRAINED_EXPERTS}/Swimmer-v0). "
            "The shipped experts are in pbvi_bench/data/experts/<task name>; only an --out naming one "
            "replaces it."
        ),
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
    """Train a task's expert (PPO or SAC; for swimmer6, CMA-ES and DAgger) from its committed config, with a progress bar.

    It writes to runs/experts/<task name> unless --out names another folder; the shipped experts
    (pbvi_bench/data/experts/) change only when --out names one of their folders.
    """
    import dataclasses

    from pbvi_bench.expert_training import ExpertConfig, config_path_for, train_expert
    from pbvi_bench.experts import expert_name

    try:
        _pin_threads(threads)
        recipe = ExpertConfig.from_toml(config or config_path_for(task))
        if timesteps is not None:
            recipe = dataclasses.replace(
                recipe, total_timesteps=timesteps, eval_every=min(recipe.eval_every, timesteps)
            )
        out = out or TRAINED_EXPERTS / expert_name(task)
        record = train_expert(task, recipe, out, resume=resume, keep_checkpoint=keep_checkpoint)
    except PbviError as error:
        raise fail(error) from None
    typer.echo(json.dumps({k: v for k, v in record.items() if k.startswith("return_")}, indent=2))
    typer.echo(f"wrote the expert to {out}", err=True)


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
