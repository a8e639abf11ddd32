"""The `pbvi-bench` command line: thin wrappers over the library, one subcommand group each.

The commands live in one module per group (`catalog`, `data`, `runs`, `certify`, `board`, `site`,
`verify`) and import the heavy libraries (torch, the harness, pandas' aggregates) inside
themselves, so the command line starts fast; this module only puts them together.
"""

from __future__ import annotations

from typing import Annotated

import typer

from pbvi_bench.cli.board import AGGREGATE_REPS, compare, leaderboard_command, report
from pbvi_bench.cli.catalog import tasks
from pbvi_bench.cli.certify import certify_app, certify_select
from pbvi_bench.cli.common import THREADS_HELP, console, fail
from pbvi_bench.cli.data import (
    datasets_app,
    datasets_collect,
    datasets_export_minari,
    datasets_list,
    datasets_path,
    datasets_verify,
    experts_app,
    experts_list,
    experts_train,
)
from pbvi_bench.cli.runs import run, sweep
from pbvi_bench.cli.site import site
from pbvi_bench.cli.verify import verify

app = typer.Typer(help="pbvi-bench: generalization and certified uncertainty of learned MuJoCo controllers.")


def _print_version(value: bool) -> None:
    """`--version`: print the package version and exit 0."""
    if value:
        from pbvi_bench import __version__

        console.print(f"pbvi-bench {__version__}", highlight=False, markup=False)
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_print_version,
            is_eager=True,
            help="Print the version of pbvi-bench and exit.",
        ),
    ] = False,
) -> None:
    """The options before any command (`--version`)."""


app.add_typer(datasets_app, name="datasets")
app.add_typer(experts_app, name="experts")
app.add_typer(certify_app, name="certify")
app.command()(tasks)
app.command()(run)
app.command("leaderboard")(leaderboard_command)
app.command()(sweep)
app.command()(report)
app.command()(compare)
app.command()(site)
app.command()(verify)

__all__ = [
    "AGGREGATE_REPS",
    "THREADS_HELP",
    "app",
    "certify_app",
    "certify_select",
    "compare",
    "console",
    "datasets_app",
    "datasets_collect",
    "datasets_export_minari",
    "datasets_list",
    "datasets_path",
    "datasets_verify",
    "experts_app",
    "experts_list",
    "experts_train",
    "fail",
    "leaderboard_command",
    "main",
    "report",
    "run",
    "site",
    "sweep",
    "tasks",
]


def main() -> None:
    """Console-script entry point."""
    app()
