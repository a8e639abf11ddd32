"""Sweeps: a grid of (task × policy × config × seed) runs on a local process pool or on Ray.

A grid file (TOML)::

    tasks = ["pbvi/Swimmer-v0"]
    seeds = [0, 1, 2, 3, 4]
    episodes = 100           # optional, as `pbvi-bench run` (the reference protocol's 100)
    inertia = "kept"         # optional: the shifted bodies' physics (default "recomputed")
    shifts = "default"       # optional
    quick = false            # optional
    certify_episodes = 1000  # optional: the fresh-episode certificate on the task's certify split
    certify_step = "bernstein"    # optional: its bound over the episodes (default "kl")
    perturbed_certificate = 1000  # optional: the perturbed-network certificate with m networks
    loss = "expert-calibrated"    # optional: the bounded loss (`bounded_loss.LOSSES`; default "default")
    monte_carlo = "bernstein"     # optional: the certificates' Monte-Carlo step (default "kl")

    [[runs]]
    policy = "bvi"
    configs = ["C1", "C2", "C3"]

    [[runs]]
    policy = "dnn"
    set = { epochs = 1000 }  # optional overrides
    tasks = ["pbvi/Swimmer-v0"]  # optional: only these of the grid's tasks (default: all)
    seeds = [0, 1, 2, 3, 4]      # optional: these seeds in place of the grid's
    demos = 1                    # optional: train on the first k training episodes (default all)

Each (task, policy, config, seed) is one harness run. Workers return their rows; the driver
alone appends them to the leaderboard, so a sweep never races with itself. A run whose
(policy, config hash, protocol hash, seed) already has rows in the leaderboard is skipped, so an
interrupted sweep started again resumes, and a run under another protocol (fewer episodes, other
shifts, `--quick`) never stands in for one under the grid's.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from pbvi_bench.bounded_loss import loss_by_name
from pbvi_bench.checks import check_integer, check_seeds
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.harness import DEFAULT_LEADERBOARD, RunSpec, identify, protocol_of, publish_traces
from pbvi_bench.leaderboard import ScoreResult, append_rows, completed
from pbvi_bench.protocol import DEFAULT_EPISODES

EXECUTORS = ("local", "ray")
GRID_KEYS = {
    "tasks", "seeds", "episodes", "shifts", "quick", "certify_episodes", "certify_step", "perturbed_certificate",
    "loss", "monte_carlo", "inertia", "runs",
}  # fmt: skip
RUN_KEYS = {"policy", "configs", "set", "tasks", "seeds", "demos"}


def load_grid(
    path: str | Path, *, out_dir: str = "runs", leaderboard_dir: str = DEFAULT_LEADERBOARD
) -> list[RunSpec]:
    """Expand a grid file into one `RunSpec` per (task, policy, config, seed), in file order."""
    path = Path(path)
    if not path.exists():
        raise PbviError(f"grid file {str(path)!r} does not exist")
    grid = tomllib.loads(path.read_text())
    for key in grid:
        if key not in GRID_KEYS:
            raise unknown_name(f"grid key in {path.name}", key, GRID_KEYS)
    for name in ("tasks", "seeds", "runs"):
        if not grid.get(name):
            raise PbviError(f"{path.name}: {name!r} must be a non-empty list")
    shifts = grid.get("shifts", "default")
    try:
        loss = loss_by_name(grid.get("loss", "default"))
    except PbviError as error:
        raise PbviError(f"{path.name}: {error}") from None
    check_seeds(f"{path.name}: 'seeds'", grid["seeds"])
    for entry in grid["runs"]:
        for key in entry:
            if key not in RUN_KEYS:
                raise unknown_name(f"[[runs]] key in {path.name}", key, RUN_KEYS)
        if "seeds" in entry:
            check_seeds(f"{path.name}: [[runs]] of {entry.get('policy')!r}: 'seeds'", entry["seeds"])
        tasks = entry.get("tasks", grid["tasks"])
        if not tasks or not isinstance(tasks, list):
            raise PbviError(
                f"{path.name}: [[runs]] of {entry.get('policy')!r}: 'tasks' must be a non-empty list, got {tasks!r}"
            )
        for task_id in tasks:
            if task_id not in grid["tasks"]:
                raise PbviError(
                    f"{path.name}: [[runs]] of {entry.get('policy')!r} names task {task_id!r}, which is not "
                    f"in the grid's tasks {grid['tasks']!r}"
                )
    specs = []
    for task_id in grid["tasks"]:
        for entry in grid["runs"]:
            if task_id not in entry.get("tasks", grid["tasks"]):
                continue
            for config in entry.get("configs", [None]):
                for seed in entry.get("seeds", grid["seeds"]):
                    specs.append(
                        RunSpec(
                            task_id=task_id,
                            policy=entry["policy"],
                            config=config,
                            overrides=dict(entry.get("set", {})),
                            seeds=(int(seed),),
                            episodes=int(grid.get("episodes", DEFAULT_EPISODES)),
                            shifts=shifts if isinstance(shifts, str) else tuple(shifts),
                            out_dir=out_dir,
                            leaderboard_dir=leaderboard_dir,
                            quick=bool(grid.get("quick", False)),
                            certify_episodes=grid.get("certify_episodes", 0),
                            certify_step=grid.get("certify_step", "kl"),
                            perturbed_certificate=grid.get("perturbed_certificate", 0),
                            loss=loss,
                            monte_carlo=grid.get("monte_carlo", "kl"),
                            demos=entry.get("demos", 0),
                            inertia=grid.get("inertia", "recomputed"),
                            progress=False,
                        )
                    )
    return specs


def run_key(spec: RunSpec) -> tuple[str, str, str, int]:
    """(policy, config hash, protocol hash, seed): what a finished run of `spec` has in its rows."""
    identity = identify(spec)
    return identity.policy, identity.config_hash, protocol_of(spec, identity).hash, spec.seeds[0]


def pending(specs: list[RunSpec]) -> list[RunSpec]:
    """The specs whose (policy, config hash, protocol hash, seed) has no rows yet in its leaderboard."""
    done: dict[tuple[str, str], set[tuple[str, str, str, int]]] = {}
    remaining = []
    for spec in specs:
        where = (str(spec.leaderboard_dir), spec.task_id)
        if where not in done:
            done[where] = completed(spec.leaderboard_dir, spec.task_id)
        if run_key(spec) not in done[where]:
            remaining.append(spec)
    return remaining


@dataclasses.dataclass(frozen=True)
class GridProgress:
    """One (task, policy, config, variant) of a grid: its seeds, and those already in the leaderboard."""

    task_id: str
    policy: str
    config: str
    variant: str
    seeds: tuple[int, ...]
    done: tuple[int, ...]


def grid_progress(specs: list[RunSpec]) -> list[GridProgress]:
    """Per (task, policy, config, variant) of the grid, in the grid's order: which seeds have rows
    (`pending` of each), the variant being `demos=k` and `inertia=kept` where set (`-` where neither is)."""
    todo = {id(spec) for spec in pending(specs)}
    cells: dict[tuple[str, str, str, str], tuple[list[int], list[int]]] = {}
    for spec in specs:
        variant = ";".join(
            part for part in (f"demos={spec.demos}" if spec.demos else "",
                              "inertia=kept" if spec.inertia == "kept" else "") if part
        )  # fmt: skip
        key = (spec.task_id, str(spec.policy), spec.config or "-", variant or "-")
        seeds, done = cells.setdefault(key, ([], []))
        seeds.extend(spec.seeds)
        if id(spec) not in todo:
            done.extend(spec.seeds)
    return [GridProgress(*key, tuple(seeds), tuple(done)) for key, (seeds, done) in cells.items()]


def run_one(spec: RunSpec) -> list[ScoreResult]:
    """Worker body: one run with one torch thread and one BLAS thread, rows returned instead of written."""
    import pbvi_bench  # noqa: F401  (registers the envs in this process: a Ray worker starts bare)
    from pbvi_bench import harness
    from pbvi_bench.threads import pin_threads

    pin_threads(1)
    return harness.run(dataclasses.replace(spec, leaderboard_dir=None))


def _local(specs: list[RunSpec], workers: int) -> Iterator[tuple[RunSpec, list[ScoreResult]]]:
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_one, spec): spec for spec in specs}
        for future in as_completed(futures):
            yield futures[future], future.result()


def _ray(specs: list[RunSpec], address: str | None) -> Iterator[tuple[RunSpec, list[ScoreResult]]]:
    try:
        import ray
    except ImportError:
        raise PbviError("--executor ray needs Ray: pip install 'pbvi-bench[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(run_one)
        refs = {remote.remote(spec): spec for spec in specs}
        waiting = list(refs)
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            yield refs[ready[0]], ray.get(ready[0])
    finally:
        if started_here:
            ray.shutdown()


def run_sweep(
    specs: list[RunSpec],
    *,
    executor: str = "local",
    address: str | None = None,
    workers: int | None = None,
    on_result: Callable[[RunSpec, list[ScoreResult]], Any] | None = None,
) -> list[ScoreResult]:
    """Run the pending specs of a grid and append each run's rows as it finishes.

    Args:
        specs: from `load_grid`.
        executor: `local` (a process pool of `workers`, default the machine's cores) or `ray`
            (tasks on the Ray cluster at `address`, or a local Ray instance when None).
        workers: local worker processes, an integer >= 1; None: the machine's cores.
        on_result: called after each run's rows are written (progress reporting).

    Returns:
        The rows written by this call (runs skipped for resume write none).
    """
    if executor not in EXECUTORS:
        raise unknown_name("executor", executor, EXECUTORS)
    if workers is not None:
        check_integer("workers", workers, minimum=1)
    todo = pending(specs)
    if not todo:
        return []
    results = _local(todo, workers or os.cpu_count() or 1) if executor == "local" else _ray(todo, address)
    written: list[ScoreResult] = []
    for spec, rows in results:
        append_rows(spec.leaderboard_dir, spec.task_id, rows)
        publish_traces(Path(spec.out_dir) / rows[0].run_id, Path(spec.leaderboard_dir))
        written.extend(rows)
        if on_result is not None:
            on_result(spec, rows)
    return written
