"""What every command shares: the console, the error exit, tables and the parsing of options."""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence

import typer
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperArgument, TyperOption

from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD, REFERENCE_LEADERBOARD
from pbvi_bench.protocol import parse_value

console = Console(width=None if sys.stdout.isatty() else 200)  # no wrapping when piped

THREADS_HELP = "Torch intra-op threads of this process (1: fastest when other work shares the cores)."


def leaderboard_help(what: str, then: str = "") -> str:
    """A `--leaderboard` help: `what`, the default folder and where the committed reference rows are, `then`."""
    default = f"default {DEFAULT_LEADERBOARD}; the committed reference rows are in {REFERENCE_LEADERBOARD}/"
    return f"{what} ({default}).{' ' + then if then else ''}"


TYPE_NAMES = {"str": "TEXT", "int": "INTEGER", "float": "FLOAT", "bool": "BOOLEAN", "path": "PATH"}
"""click's metavars of the types typer labels `<str>`, `<int>`, `<float>`, `<bool>`, `<path>`."""


def conventional_metavar(label: str) -> str:
    """typer's type label as click writes it: `<int>` -> `INTEGER`, `<list[str]>` -> `TEXT`, `<a|b>` -> `[a|b]`."""
    inner = label.removeprefix("<").removesuffix(">")
    if inner.startswith("list[") and inner.endswith("]"):
        inner = inner[len("list[") : -1]
    if "|" in inner:
        return f"[{inner}]"
    return " ".join(TYPE_NAMES.get(word.lower(), word.upper()) for word in inner.split())


def _option_metavar(option: TyperOption, ctx: typer.Context) -> str | None:
    """An option's help metavar: its own, none for a flag (`--help`, `--quick`), else click's name of its type."""
    if option.metavar is not None:
        return option.metavar
    if option.is_flag or option.count:
        return None
    metavar = conventional_metavar(option.display_type(ctx))
    return metavar + "..." if option.nargs != 1 else metavar


def _argument_metavar(argument: TyperArgument, ctx: typer.Context) -> str:
    """An argument's help type column: click's name of its type (`PATH`)."""
    return conventional_metavar(argument.display_type(ctx))


# every command's help shows click's metavars (TEXT, INTEGER, PATH; none for a flag), not typer's
# `<str>`, `<int>`, `<bool>`: typer has no setting for it, so its two parameter classes get ours
TyperOption.display_type_rich = _option_metavar
TyperArgument.display_type_rich = _argument_metavar


def fail(error: Exception) -> typer.Exit:
    """Print a one-line error and return the exit to raise (status 2)."""
    Console(stderr=True).print(f"[bold red]error:[/] {escape(str(error))}", highlight=False, soft_wrap=True)
    return typer.Exit(code=2)


def _pin_threads(threads: int) -> None:
    """One torch and one BLAS thread per process by default (`pbvi_bench.threads`)."""
    from pbvi_bench.threads import pin_threads  # lazy: torch is slow to import

    pin_threads(threads)


def terminal_width() -> int | None:
    """The width tables are drawn at: `COLUMNS` when set, else the terminal's (None), else 200 when piped."""
    columns = os.environ.get("COLUMNS", "")
    if columns.isdigit() and int(columns) > 0:
        return int(columns)
    return None if sys.stdout.isatty() else 200


def _print_table(
    title: str, columns: list[str], rows: list[list[str]], *, numeric: Sequence[str] = ()
) -> None:
    """A table on stdout at `terminal_width()`; the `numeric` columns never wrap (text columns fold instead)."""
    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    for column in columns:
        if column in numeric:
            table.add_column(column, no_wrap=True, justify="right")
        else:
            table.add_column(column, overflow="fold")
    for row in rows:
        table.add_row(*row)
    Console(width=terminal_width()).print(table)


def _print_lines(lines: list[str], *, stderr: bool) -> None:
    out = Console(stderr=True, width=200) if stderr else console
    for line in lines:
        out.print(line, highlight=False, markup=False, soft_wrap=True)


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


def _parse_sets(values: list[str]) -> dict[str, object]:
    """`key=value` pairs, each value typed by `protocol.parse_value`; a repeated key is an error."""
    parsed: dict[str, object] = {}
    for item in values:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise PbviError(f"--set expects key=value, got {item!r}")
        if key in parsed:
            raise PbviError(f"--set {key} is given twice ({parsed[key]!r} and {raw!r})")
        parsed[key] = parse_value(raw)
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
