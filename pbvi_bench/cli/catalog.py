"""`pbvi-bench tasks`: the registered tasks, or one task's compiled bodies."""

from __future__ import annotations

from typing import Annotated

import typer

from pbvi_bench.cli.common import _print_table, console, fail
from pbvi_bench.errors import PbviError


def _changes_text(changes: dict[str, dict[str, float]]) -> str:
    parts = [
        f"{kind}: {', '.join(f'{b}={v:g}' for b, v in bodies.items())}"
        for kind, bodies in changes.items()
        if bodies
    ]
    return "; ".join(parts) or "none"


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
