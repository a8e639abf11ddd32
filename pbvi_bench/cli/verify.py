"""`pbvi-bench verify`: re-run a leaderboard row from what it records and say whether it reproduces."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pbvi_bench.cli.common import THREADS_HELP, _pin_threads, console, fail, leaderboard_help
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD


def verify(
    task: Annotated[str, typer.Option(help="The rows' task (the CSV), e.g. pbvi/HalfCheetah-v0.")],
    run_id: Annotated[str, typer.Option(help="The rows' run_id column.")],
    seed: Annotated[int, typer.Option(help="The rows' seed.")] = 0,
    leaderboard: Annotated[
        Path, typer.Option(help=leaderboard_help("Leaderboard folder holding the rows"))
    ] = Path(DEFAULT_LEADERBOARD),
    threads: Annotated[int, typer.Option(help=THREADS_HELP)] = 1,
) -> None:
    """Re-run the rows of one (run, seed) from their recorded task, policy, config and protocol; compare.

    Exit 0 when every scored value reproduces bit for bit, 1 when some differ (each is listed with
    its largest difference, and what differs between then and now), 2 when the rows cannot be re-run.
    """
    from pbvi_bench.verify import verify_run

    try:
        _pin_threads(threads)
        outcome = verify_run(leaderboard, task, run_id, seed)
    except PbviError as error:
        raise fail(error) from None
    where = f"{outcome.policy} {outcome.config} seed {outcome.seed} (run {outcome.run_id})"
    if outcome.exact:
        console.print(f"reproduced exactly: {where}, {outcome.compared} values on {len(outcome.envs)} envs")
        return
    console.print(
        f"did not reproduce: {where}: {len(outcome.differences)} of {outcome.compared} values differ"
    )
    for item in outcome.differences:
        console.print(f"  {item.env} {item.column}: largest difference {item.largest:.6g}", highlight=False)
    for reason in outcome.reasons:
        console.print(f"  why: {reason}", highlight=False)
    raise typer.Exit(code=1)
