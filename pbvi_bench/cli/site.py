"""`pbvi-bench site`: the static leaderboard site of a folder of CSVs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pbvi_bench.cli.common import fail, leaderboard_help
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD, REFERENCE_LEADERBOARD


def site(
    leaderboard: Annotated[
        Path,
        typer.Option(
            help=leaderboard_help(
                "Leaderboard folder the site shows, with --against as the reference",
                f"--leaderboard {REFERENCE_LEADERBOARD} --against {DEFAULT_LEADERBOARD} shows your rows "
                "beside the reference.",
            )
        ),
    ] = Path(DEFAULT_LEADERBOARD),
    out: Annotated[
        Path, typer.Option(help="Folder the site is written to (new, empty, or a site built before).")
    ] = Path("site"),
    against: Annotated[
        Path | None,
        typer.Option(
            help="A folder of your rows (e.g. runs/leaderboard), shown beside the reference, marked yours."
        ),
    ] = None,
) -> None:
    """Write a static leaderboard site (opens from file://, no server or network): claims, tasks, methods."""
    from pbvi_bench.site import build_site

    try:
        if against is not None and against.resolve() == leaderboard.resolve():
            raise PbviError(
                f"--against {str(against)!r} is the folder the site shows; name the reference with "
                f"--leaderboard (the committed one: --leaderboard {REFERENCE_LEADERBOARD})"
            )
        result = build_site(leaderboard, out, against=against)
    except PbviError as error:
        raise fail(error) from None
    typer.echo(f"wrote {len(result.pages)} pages and {len(result.figures)} figures to {result.folder}")
    typer.echo(f"open {(result.folder / 'index.html').resolve().as_uri()}")
