"""rliable's score matrices of leaderboard rows: `score_matrix` builds one, `export_rliable` writes it.

A score matrix is rliable's layout: `{method: array of shape (runs, tasks)}`, `scores[n, m]` the
score of run `n` on task `m`. Here a method is a `"policy config"` label (`"bvi C3"`), a run is a
training seed and a task is a column: one evaluated env of a task (`over="shifts"`) or the
nominal env of each task (`over="tasks"`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from pbvi_bench import leaderboard
from pbvi_bench.aggregates.estimators import check_matrix
from pbvi_bench.checks import check_choice
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.protocol import preference
from pbvi_bench.stats import natural_key, untrained_deterministic

__all__ = ["OVER", "ScoreMatrix", "export_rliable", "score_matrix"]

OVER = ("shifts", "tasks")
"""What the columns of a score matrix are: a task's shifted envs, or each task's nominal env."""


class ScoreMatrix(dict[str, np.ndarray]):
    """rliable's score dict, `{method: (runs, tasks) float64 array}`, with what it was built from.

    A `dict`, so rliable's functions take it as it is. Its arrays are read-only.

    Attributes:
        metric: the leaderboard column the scores are.
        over: `"shifts"` or `"tasks"` (see `score_matrix`).
        task: the task whose shifts the columns are (`None` with `over="tasks"`).
        columns: the env id of each column, in column order.
        seeds: per method, the seed of each row, in row order.
        protocols: per method and task, the (config_hash, protocol_hash) its rows come from.
        notes: one line per choice `score_matrix` made: a protocol, seeds or a method left out.
    """

    def __init__(
        self,
        scores: Mapping[str, np.ndarray],
        *,
        metric: str,
        over: str,
        task: str | None,
        columns: Sequence[str],
        seeds: Mapping[str, Sequence[int]],
        protocols: Mapping[str, Mapping[str, tuple[str, str]]],
        notes: Sequence[str] = (),
    ) -> None:
        super().__init__(scores)
        self.metric = metric
        self.over = over
        self.task = task
        self.columns = tuple(columns)
        self.seeds = {label: tuple(int(s) for s in seeds[label]) for label in self}
        self.protocols = {label: dict(protocols[label]) for label in self}
        self.notes = tuple(notes)


_REQUIRED = ("task", "env", "policy", "config", "overrides", "config_hash", "protocol_hash", "seed")
"""The leaderboard columns `score_matrix` reads besides the metric."""


def _label(policy: str, config: str, source: str | None) -> str:
    return f"{policy} {config}" if source is None else f"{policy} {config} ({source})"


def _protocol_order(item: tuple[tuple[Any, Any], pd.DataFrame], complete: int) -> tuple:
    """`protocol.preference` of one protocol's rows: it covers the matrix's columns where it has a
    complete seed, and its seeds are its complete ones; on a full tie, by its (config hash, protocol hash)."""
    (config_hash, protocol_hash), rows = item
    return (
        *preference(
            str(rows["protocol"].iloc[0]) if "protocol" in rows else "",
            covers=complete > 0,
            seeds=complete,
            episodes=pd.to_numeric(rows["episodes"], errors="coerce").tolist() if "episodes" in rows else [],
            overrides=str(rows["overrides"].iloc[0]),
        ),
        str(config_hash),
        str(protocol_hash),
    )


def _per_seed(rows: pd.DataFrame, metric: str, columns: Sequence[str]) -> pd.DataFrame:
    """(seed x column) table of each seed's mean value on each column; NaN where a seed has none."""
    table = rows.groupby(["seed", "env"])[metric].mean().unstack("env")
    return table.reindex(columns=list(columns)).sort_index()


def _text(column: pd.Series, missing: str) -> pd.Series:
    """A text column with `missing` in its empty cells (whatever dtype an all-empty column was read as)."""
    return column.astype(object).where(column.notna(), missing).astype(str)


def _short(env: str) -> str:
    return env.split("/", 1)[-1]


def _seed_list(seeds: Sequence[int]) -> str:
    return ", ".join(str(int(s)) for s in seeds)


def _check_request(frame: pd.DataFrame, metric: str, over: str) -> None:
    """Refuse an unknown `over` or metric, no rows, or rows without the columns `score_matrix` reads."""
    check_choice("over", over, OVER)
    if metric not in leaderboard.NUMERIC_COLUMNS:
        raise unknown_name("metric", metric, leaderboard.NUMERIC_COLUMNS)
    if frame.empty:
        raise PbviError("no leaderboard rows to build a score matrix from")
    missing = [c for c in (*_REQUIRED, metric) if c not in frame.columns]
    if missing:
        raise PbviError(f"leaderboard rows lack the columns {missing!r} (read them with leaderboard.read)")


def _rows_on_columns(frame: pd.DataFrame, over: str, task: str | None) -> pd.DataFrame:
    """The rows whose env is a column: `task`'s shifted envs, or every task's nominal env."""
    tasks = sorted(set(frame["task"].astype(str)), key=natural_key)
    if over == "tasks":
        if task is not None:
            raise PbviError(
                f"task must be None with over='tasks' (filter the rows to choose tasks), got {task!r}"
            )
        return frame[frame["env"] == frame["task"]]
    if task is None:
        raise PbviError(f"over='shifts' needs a task; tasks in these rows: {', '.join(tasks)}")
    if task not in tasks:
        raise unknown_name("task in these rows", task, tasks)
    rows = frame[(frame["task"] == task) & (frame["env"] != task)]
    if rows.empty:
        raise PbviError(f"task {task!r} has no rows on a shifted env (env != task) to aggregate over")
    return rows


def _scored_rows(frame: pd.DataFrame, metric: str, over: str, task: str | None) -> pd.DataFrame:
    """The rows to score: protocols filled in, empty configs `default`, only those with a value."""
    frame = leaderboard.fill_legacy(frame).copy()
    frame["config"] = _text(frame["config"], "default")
    frame["overrides"] = _text(frame["overrides"], "")
    rows = _rows_on_columns(frame, over, task)
    rows = rows.assign(**{metric: pd.to_numeric(rows[metric], errors="coerce")})
    rows = rows[rows[metric].notna()]
    if rows.empty:
        raise PbviError(f"no row has a value of {metric!r} on the envs to aggregate over")
    return rows


def _methods(rows: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """(label, rows) of each method, sorted by label; the folder is part of it when rows come from several."""
    sources = sorted(set(rows["source"].astype(str))) if "source" in rows else []
    rows = rows.assign(_source=rows["source"].astype(str) if len(sources) > 1 else "")
    methods = sorted(
        rows.groupby(["policy", "config", "_source"], sort=True),
        key=lambda item: natural_key(_label(item[0][0], item[0][1], item[0][2] or None)),
    )
    return [(_label(policy, config, source or None), group) for (policy, config, source), group in methods]


@dataclass(frozen=True)
class _Choice:
    """The protocol a method keeps on one task: its (seed x column) table and what was left out."""

    table: pd.DataFrame
    protocol: tuple[str, str]
    rows: pd.DataFrame
    notes: tuple[str, ...]


def _choose_protocol(label: str, rows: pd.DataFrame, envs: Sequence[str], metric: str, task: str) -> _Choice:
    """Of a method's (config_hash, protocol_hash) groups on one task, the one first by `_protocol_order`."""
    groups = []
    for key, group in rows.groupby(["config_hash", "protocol_hash"], sort=True, dropna=False):
        table = _per_seed(group, metric, envs)
        groups.append(((key, group), table, int(table.notna().all(axis=1).sum())))
    groups.sort(key=lambda entry: _protocol_order(entry[0], entry[2]))
    (key, group), table, complete = groups[0]
    notes = tuple(
        f"{label} on {_short(task)}: left out config {other[0]} protocol {other[1]} "
        f"({other_complete} complete seeds; kept config {key[0]} protocol {key[1]}, {complete})"
        for (other, _), _, other_complete in groups[1:]
    )
    return _Choice(table, (str(key[0]), str(key[1])), group, notes)


def _whole_runs(label: str, table: pd.DataFrame, columns: Sequence[str]) -> tuple[pd.DataFrame, list[str]]:
    """The seeds with a value on every column, and a note naming the seeds dropped."""
    whole = table.notna().all(axis=1)
    if whole.all():
        return table, []
    gaps = [_short(env) for env in columns if table.loc[~whole, env].isna().any()]
    note = f"{label}: seeds {_seed_list(table.index[~whole])} left out, no value on {', '.join(gaps)}"
    return table[whole], [note]


def _method_runs(
    label: str, rows: pd.DataFrame, column_task: Mapping[str, str], metric: str
) -> tuple[pd.DataFrame | None, dict[str, tuple[str, str]], list[str]]:
    """One method's (seed x column) table of whole runs (None: left out), its protocols and notes."""
    columns = list(column_task)
    missing = [env for env in columns if not (rows["env"] == env).any()]
    if missing:
        return None, {}, [f"{label}: left out, no value of {metric} on {', '.join(map(_short, missing))}"]
    choices = {}
    for task in sorted(set(column_task.values()), key=natural_key):
        envs = [env for env in columns if column_task[env] == task]
        choices[task] = _choose_protocol(label, rows[rows["env"].isin(envs)], envs, metric, task)
    notes = [note for choice in choices.values() for note in choice.notes]
    table, dropped = _whole_runs(
        label, pd.concat([c.table for c in choices.values()], axis=1)[columns], columns
    )
    notes += dropped
    if table.empty:
        return None, {}, [*notes, f"{label}: left out, no seed has a value of {metric} on every column"]
    values = table.to_numpy(dtype=np.float64)
    kept = pd.concat([c.rows for c in choices.values()])
    if len(values) > 1 and untrained_deterministic(kept) and (values == values[0]).all():
        notes.append(
            f"{label}: untrained and deterministic, its {len(values)} identical seeds count as one run"
        )
        table = table.iloc[:1]
    return table, {task: choice.protocol for task, choice in choices.items()}, notes


def _read_only(table: pd.DataFrame) -> np.ndarray:
    """A method's (runs, tasks) array as `ScoreMatrix` holds it: contiguous float64, not writeable."""
    values = np.ascontiguousarray(table.to_numpy(dtype=np.float64))
    values.setflags(write=False)
    return values


def score_matrix(
    frame: pd.DataFrame, *, metric: str = "normalized_score", over: str = "shifts", task: str | None = None
) -> ScoreMatrix:
    """rliable's `{method: (runs, tasks)}` score matrix of leaderboard rows.

    Columns: with `over="shifts"`, the evaluated envs of `task` other than its nominal env (the
    task itself), so every column is a shift; with `over="tasks"`, the nominal env of each task in
    the rows. Columns are sorted by name, numbers by value (`stats.natural_key`).

    Methods are `"policy config"` labels (a missing config is `default`); rows of several
    folders (a `source` column, `leaderboard.read_many`) get the folder in parentheses,
    `"dnn default (reference:leaderboard)"`, and never pool. One method has one protocol per
    task: of its (config_hash, protocol_hash) groups on a task, the one first by `protocol.preference`,
    the report's rule, is kept (the experiment's own before a variant's; then the reference
    protocol's episodes; then most seeds with a value on every column of that task; on a tie, more
    envs, more episodes, no overrides, then by name), and each group left out is named in `notes`. Rows of schema 1 get the protocol
    they determine (`leaderboard.fill_legacy`).

    Runs are seeds: each seed's value on a column is the mean of its rows there (as in
    `stats.seed_values`). A seed without a value on some column (no row, or an empty
    cell) is dropped from all of the method's columns, so rows stay whole runs, and the seeds
    dropped are named in `notes`; with `over="tasks"` the seeds kept are those present on every
    task. A method with no value at all on some column is left out (named in `notes`). An
    untrained policy that acts deterministically (the expert) whose seeds all give identical
    values counts as one run, as in `stats.seed_values`.

    Args:
        frame: leaderboard rows (`leaderboard.read` or `read_many`).
        metric: a numeric leaderboard column, e.g. `normalized_score` or `return_mean`.
        over: `"shifts"` or `"tasks"`.
        task: the task id whose shifts are the columns; required with `over="shifts"`, and
            must be `None` with `over="tasks"` (filter the rows to choose the tasks).

    Returns:
        A `ScoreMatrix`: methods sorted by label (numbers by value), each array's rows in seed
        order.

    Raises:
        PbviError: an unknown metric, `over` or task; a task without shifted envs; or rows that
            give no method a value on every column.
    """
    _check_request(frame, metric, over)
    rows = _scored_rows(frame, metric, over, task)
    columns = sorted(set(rows["env"].astype(str)), key=natural_key)
    column_task = {env: task if over == "shifts" else env for env in columns}
    scores, seeds, protocols, notes = {}, {}, {}, []
    for label, method_rows in _methods(rows):
        table, chosen, method_notes = _method_runs(label, method_rows, column_task, metric)
        notes += method_notes
        if table is not None:
            scores[label] = _read_only(table)
            seeds[label] = [int(s) for s in table.index]
            protocols[label] = chosen
    if not scores:
        raise PbviError(f"no method has a value of {metric!r} on every column ({'; '.join(notes)})")
    return ScoreMatrix(
        scores,
        metric=metric,
        over=over,
        task=task,
        columns=columns,
        seeds=seeds,
        protocols=protocols,
        notes=notes,
    )


def export_rliable(scores: Mapping[str, ArrayLike], path: str | Path) -> Path:
    """Write a score matrix for rliable: `.npz` (the arrays) or `.json` (the arrays and their names).

    Load it back as rliable's score dict with `dict(np.load(path))` (`.npz`) or
    `{m: np.array(v["scores"]) for m, v in json.load(open(path))["methods"].items()}` (`.json`).
    The JSON also records the metric, `over`, the column env ids (`tasks`), and per method its
    seeds and protocols, with the notes of `score_matrix`; floats are written exactly (`repr`).

    Args:
        scores: `{method: (runs, tasks)}`, e.g. a `ScoreMatrix`.
        path: the file to write, ending in `.npz` or `.json`.

    Returns:
        The path written.

    Raises:
        PbviError: another suffix, an empty mapping, or arrays that are not finite 2-D matrices
            with the same number of columns.
    """
    path = Path(path)
    check_choice("export suffix", path.suffix, (".json", ".npz"))
    arrays = {str(label): check_matrix(f"scores[{label!r}]", value) for label, value in scores.items()}
    if not arrays:
        raise PbviError("scores must hold at least one method, got an empty mapping")
    widths = sorted({array.shape[1] for array in arrays.values()})
    if len(widths) > 1:
        raise PbviError(f"every method must have the same number of tasks (columns), got {widths}")
    if path.suffix == ".npz":
        np.savez(path, **arrays)
        return path
    seeds = getattr(scores, "seeds", {})
    protocols = getattr(scores, "protocols", {})
    document = {
        "format": "rliable score matrix: scores[run][task]",
        "metric": getattr(scores, "metric", None),
        "over": getattr(scores, "over", None),
        "task": getattr(scores, "task", None),
        "tasks": list(getattr(scores, "columns", [])) or None,
        "methods": {
            label: {
                "seeds": list(seeds[label]) if label in seeds else None,
                "protocols": {
                    task: {"config_hash": pair[0], "protocol_hash": pair[1]}
                    for task, pair in protocols.get(label, {}).items()
                },
                "scores": array.tolist(),
            }
            for label, array in arrays.items()
        },
        "notes": list(getattr(scores, "notes", [])),
    }
    path.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return path
