"""Aggregate performance across runs and tasks, as rliable defines it (Agarwal et al., NeurIPS 2021).

A score matrix is rliable's layout: `{method: array of shape (runs, tasks)}`, `scores[n, m]` the
score of run `n` on task `m`. Here a method is a `"policy config"` label (`"bvi C3"`), a run is a
training seed and a task is a column: one evaluated env of a task (`over="shifts"`) or the
nominal env of each task (`over="tasks"`). `score_matrix` builds it from leaderboard rows and
`export_rliable` writes it for rliable's own functions.

The definitions are those of rliable 1.2.0 (`rliable/metrics.py`, `rliable/library.py`):

- `iqm`: `scipy.stats.trim_mean(scores, 0.25, axis=None)`, over all runs x tasks at once;
- `mean`, `median`: of the per-task means (each column averaged over its runs first);
- `optimality_gap`: `gamma - mean(minimum(scores, gamma))` over all runs x tasks; `gamma=100`
  here, where a normalized score of 100 is the expert's (rliable's default 1 is for scores
  normalized to 1);
- `probability_of_improvement`: the mean over tasks of P(X > Y) + 1/2 P(X = Y) for a random run
  X of method x and Y of y on that task, i.e. the Mann-Whitney U statistic over nx * ny;
- `performance_profile`: the fraction of all runs x tasks whose score is > tau, for each tau;
- `stratified_bootstrap_ci`: the percentile interval of the statistic over `reps` resamples,
  each drawing, independently for every task, that task's runs with replacement (the tasks are
  kept; two score matrices, as in the probability of improvement, are resampled independently
  of each other); `np.percentile` (linear interpolation) at 100 (1 - c)/2 and 100 (1 + c)/2,
  arch's `percentile` method.

Random draws come from `np.random.RandomState(seed)`, in the order in which rliable draws them
from NumPy's global generator, so `seed=s` gives exactly the interval rliable gives right after
`np.random.seed(s)` (NumPy keeps the `RandomState` stream fixed across versions). Every interval
starts from its own generator: adding a method never changes another method's interval. The
defaults follow rliable: `REPS` resamples for intervals, `PROFILE_REPS` for profiles.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.stats
from numpy.typing import ArrayLike

from pbvi_bench import leaderboard
from pbvi_bench.checks import check_choice, finite_array
from pbvi_bench.errors import PbviError, unknown_name

__all__ = [
    "AGGREGATES",
    "OVER",
    "PROFILE_REPS",
    "REPS",
    "ScoreMatrix",
    "export_rliable",
    "iqm",
    "mean",
    "median",
    "optimality_gap",
    "performance_profile",
    "performance_profile_ci",
    "probability_of_improvement",
    "probability_of_improvement_ci",
    "score_matrix",
    "stratified_bootstrap_ci",
    "summary",
]

REPS = 50_000
"""Bootstrap resamples of an interval by default (rliable's `get_interval_estimates`)."""
PROFILE_REPS = 2_000
"""Bootstrap resamples of a performance profile's band by default (rliable's `create_performance_profile`)."""
OVER = ("shifts", "tasks")
"""What the columns of a score matrix are: a task's shifted envs, or each task's nominal env."""
_CHUNK_CELLS = 4_000_000
"""Most array cells one batch of resamples holds (the batch size never changes the numbers)."""


# ---------------------------------------------------------------------------------------------
# Score matrices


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
    """Most complete seeds first; then the config's own values (no overrides); then by name."""
    (config_hash, protocol_hash), rows = item
    overrides = rows["overrides"].iloc[0]
    return (-complete, overrides != "", overrides, str(config_hash), str(protocol_hash))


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


def _untrained_deterministic(rows: pd.DataFrame) -> bool:
    """The rule of `leaderboard.seed_values`: an untrained policy that acts deterministically."""
    return bool(
        {"trained", "protocol"} <= set(rows.columns)
        and rows["trained"].eq(False).all()
        and rows["protocol"].astype(str).str.contains("actions=deterministic", regex=False).all()
    )


def score_matrix(
    frame: pd.DataFrame, *, metric: str = "normalized_score", over: str = "shifts", task: str | None = None
) -> ScoreMatrix:
    """rliable's `{method: (runs, tasks)}` score matrix of leaderboard rows.

    Columns: with `over="shifts"`, the evaluated envs of `task` other than its nominal env (the
    task itself), so every column is a shift; with `over="tasks"`, the nominal env of each task in
    the rows. Columns are sorted by name, numbers by value (`leaderboard.natural_key`).

    Methods are `"policy config"` labels (a missing config is `default`); rows of several
    folders (a `source` column, `leaderboard.read_many`) get the folder in parentheses,
    `"dnn default (reference:leaderboard)"`, and never pool. One method has one protocol per
    task: of its (config_hash, protocol_hash) groups on a task, the one with the most seeds that
    have a value on every column of that task is kept (on a tie, the one without overrides, then
    by name), and each group left out is named in `notes`. Rows of schema 1 get the protocol
    they determine (`leaderboard.fill_legacy`).

    Runs are seeds: each seed's value on a column is the mean of its rows there (as in
    `leaderboard.seed_values`). A seed without a value on some column (no row, or an empty
    cell) is dropped from all of the method's columns, so rows stay whole runs, and the seeds
    dropped are named in `notes`; with `over="tasks"` the seeds kept are those present on every
    task. A method with no value at all on some column is left out (named in `notes`). An
    untrained policy that acts deterministically (the expert) whose seeds all give identical
    values counts as one run, as in `leaderboard.seed_values`.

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
    check_choice("over", over, OVER)
    numeric = [c for c in leaderboard.COLUMNS if c not in leaderboard._TEXT_COLUMNS]
    if metric not in numeric:
        raise unknown_name("metric", metric, numeric)
    if frame.empty:
        raise PbviError("no leaderboard rows to build a score matrix from")
    missing = [c for c in (*_REQUIRED, metric) if c not in frame.columns]
    if missing:
        raise PbviError(f"leaderboard rows lack the columns {missing!r} (read them with leaderboard.read)")
    frame = leaderboard.fill_legacy(frame).copy()
    frame["config"] = _text(frame["config"], "default")
    frame["overrides"] = _text(frame["overrides"], "")
    tasks = sorted(set(frame["task"].astype(str)), key=leaderboard.natural_key)
    if over == "shifts":
        if task is None:
            raise PbviError(f"over='shifts' needs a task; tasks in these rows: {', '.join(tasks)}")
        if task not in tasks:
            raise unknown_name("task in these rows", task, tasks)
        rows = frame[(frame["task"] == task) & (frame["env"] != task)]
        if rows.empty:
            raise PbviError(f"task {task!r} has no rows on a shifted env (env != task) to aggregate over")
    else:
        if task is not None:
            raise PbviError(
                f"task must be None with over='tasks' (filter the rows to choose tasks), got {task!r}"
            )
        rows = frame[frame["env"] == frame["task"]]
    rows = rows.assign(**{metric: pd.to_numeric(rows[metric], errors="coerce")})
    rows = rows[rows[metric].notna()]
    if rows.empty:
        raise PbviError(f"no row has a value of {metric!r} on the envs to aggregate over")
    columns = sorted(set(rows["env"].astype(str)), key=leaderboard.natural_key)
    column_task = {env: task if over == "shifts" else env for env in columns}
    sources = sorted(set(rows["source"].astype(str))) if "source" in rows else []
    rows = rows.assign(_source=rows["source"].astype(str) if len(sources) > 1 else "")

    scores, seeds, protocols, notes = {}, {}, {}, []
    methods = sorted(
        rows.groupby(["policy", "config", "_source"], sort=True),
        key=lambda item: leaderboard.natural_key(_label(item[0][0], item[0][1], item[0][2] or None)),
    )
    for (policy, config, source), method_rows in methods:
        label = _label(policy, config, source or None)
        missing = [env for env in columns if not (method_rows["env"] == env).any()]
        if missing:
            notes.append(f"{label}: left out, no value of {metric} on {', '.join(map(_short, missing))}")
            continue
        tables, chosen, kept_rows = [], {}, []
        for column_of_task in sorted(set(column_task.values()), key=leaderboard.natural_key):
            envs = [env for env in columns if column_task[env] == column_of_task]
            on_task = method_rows[method_rows["env"].isin(envs)]
            groups = []
            for key, group in on_task.groupby(["config_hash", "protocol_hash"], sort=True, dropna=False):
                table = _per_seed(group, metric, envs)
                groups.append(((key, group), table, int(table.notna().all(axis=1).sum())))
            groups.sort(key=lambda entry: _protocol_order(entry[0], entry[2]))
            (key, group), table, complete = groups[0]
            chosen[column_of_task] = (str(key[0]), str(key[1]))
            tables.append(table)
            kept_rows.append(group)
            for (other, _), _, other_complete in groups[1:]:
                notes.append(
                    f"{label} on {_short(column_of_task)}: left out config {other[0]} protocol {other[1]} "
                    f"({other_complete} complete seeds; kept config {key[0]} protocol {key[1]}, {complete})"
                )
        table = pd.concat(tables, axis=1)[columns]
        whole = table.notna().all(axis=1)
        if not whole.all():
            gaps = [_short(env) for env in columns if table.loc[~whole, env].isna().any()]
            notes.append(
                f"{label}: seeds {_seed_list(table.index[~whole])} left out, no value on {', '.join(gaps)}"
            )
        table = table[whole]
        if table.empty:
            notes.append(f"{label}: left out, no seed has a value of {metric} on every column")
            continue
        values = table.to_numpy(dtype=np.float64)
        if len(values) > 1 and _untrained_deterministic(pd.concat(kept_rows)) and (values == values[0]).all():
            notes.append(
                f"{label}: untrained and deterministic, its {len(values)} identical seeds count as one run"
            )
            table, values = table.iloc[:1], values[:1]
        values = np.ascontiguousarray(values)
        values.setflags(write=False)
        scores[label] = values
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
    arrays = {str(label): _matrix(f"scores[{label!r}]", value) for label, value in scores.items()}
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


# ---------------------------------------------------------------------------------------------
# Aggregates of one score matrix


def _matrix(name: str, scores: ArrayLike) -> np.ndarray:
    """`scores` as a finite (runs, tasks) float64 array with at least one run and one task."""
    array = finite_array(name, scores)
    if array.ndim != 2 or 0 in array.shape:
        raise PbviError(
            f"{name} must be a (runs, tasks) matrix with at least one of each, got shape {array.shape}"
        )
    return array


def iqm(scores: ArrayLike) -> float:
    """Interquartile mean over all runs x tasks: `scipy.stats.trim_mean(scores, 0.25, axis=None)`.

    Args:
        scores: (runs, tasks) float.

    Returns:
        The mean of the middle 50% of the runs x tasks scores (rliable's `aggregate_iqm`).

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix.
    """
    return float(scipy.stats.trim_mean(_matrix("scores", scores), proportiontocut=0.25, axis=None))


def mean(scores: ArrayLike) -> float:
    """The mean over tasks of each task's mean over runs (rliable's `aggregate_mean`).

    Args:
        scores: (runs, tasks) float.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix.
    """
    return float(np.mean(np.mean(_matrix("scores", scores), axis=0)))


def median(scores: ArrayLike) -> float:
    """The median over tasks of each task's mean over runs (rliable's `aggregate_median`).

    Not the median of all runs x tasks: a task's runs are averaged first.

    Args:
        scores: (runs, tasks) float.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix.
    """
    return float(np.median(np.mean(_matrix("scores", scores), axis=0)))


def optimality_gap(scores: ArrayLike, gamma: float = 100.0) -> float:
    """How far scores fall short of `gamma`: `gamma - mean(minimum(scores, gamma))` over all runs x tasks.

    rliable's `aggregate_optimality_gap`; lower is better, and scores above `gamma` earn nothing
    more. `gamma=100` is the expert's normalized score.

    Args:
        scores: (runs, tasks) float.
        gamma: the target score, finite.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix, or a non-finite gamma.
    """
    gamma = _gamma(gamma)
    return float(gamma - np.mean(np.minimum(_matrix("scores", scores), gamma)))


def _gamma(gamma: float) -> float:
    if isinstance(gamma, bool) or not isinstance(gamma, int | float | np.integer | np.floating):
        raise PbviError(f"gamma must be a finite number, got {gamma!r}")
    if not math.isfinite(float(gamma)):
        raise PbviError(f"gamma must be a finite number, got {gamma!r}")
    return float(gamma)


AGGREGATES: Mapping[str, Callable[[ArrayLike], float]] = {
    "iqm": iqm,
    "mean": mean,
    "median": median,
    "optimality_gap": optimality_gap,
}
"""The aggregates `summary` reports, by column name (the optimality gap at gamma = 100)."""


# Each takes a stack (R, runs, tasks) of resampled matrices and returns (R,): the aggregate of each,
# computed as the function it stands for computes it on one matrix.
def _iqm_stack(stack: np.ndarray) -> np.ndarray:
    return scipy.stats.trim_mean(stack.reshape(len(stack), -1), proportiontocut=0.25, axis=1)


def _mean_stack(stack: np.ndarray) -> np.ndarray:
    return np.mean(np.mean(stack, axis=1), axis=1)


def _median_stack(stack: np.ndarray) -> np.ndarray:
    return np.median(np.mean(stack, axis=1), axis=1)


def _optimality_gap_stack(stack: np.ndarray, gamma: float = 100.0) -> np.ndarray:
    gamma = _gamma(gamma)
    return gamma - np.mean(np.minimum(stack, gamma).reshape(len(stack), -1), axis=1)


_STACKED: dict[Callable[..., float], Callable[..., np.ndarray]] = {
    iqm: _iqm_stack,
    mean: _mean_stack,
    median: _median_stack,
    optimality_gap: _optimality_gap_stack,
}


def _stacked(aggregate_fn: Callable[..., float]) -> Callable[[np.ndarray], np.ndarray] | None:
    """The stack version of one of this module's aggregates (or a keyword partial of one), else None."""
    if isinstance(aggregate_fn, functools.partial) and not aggregate_fn.args:
        base = _STACKED.get(aggregate_fn.func)
        return None if base is None else functools.partial(base, **aggregate_fn.keywords)
    try:
        return _STACKED.get(aggregate_fn)
    except TypeError:  # an unhashable callable
        return None


# ---------------------------------------------------------------------------------------------
# The stratified bootstrap


def _check_bootstrap(reps: int, confidence: float, seed: int) -> None:
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < 1:
        raise PbviError(f"reps must be an integer >= 1, got {reps!r}")
    if not isinstance(confidence, int | float | np.floating) or not 0.0 < float(confidence) < 1.0:
        raise PbviError(f"confidence must be a number in (0, 1), got {confidence!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**32:
        raise PbviError(f"seed must be an integer in [0, 2**32), got {seed!r}")


def _chunks(reps: int, cells_per_rep: int) -> Iterator[int]:
    """Batch sizes adding up to `reps`, each batch holding at most about `_CHUNK_CELLS` cells."""
    size = max(1, _CHUNK_CELLS // max(1, cells_per_rep))
    for start in range(0, reps, size):
        yield min(size, reps - start)


def _resample(rng: np.random.RandomState, scores: np.ndarray, count: int) -> np.ndarray:
    """`count` stratified resamples, (count, runs, tasks): each task's runs drawn with replacement.

    Drawn as rliable's `StratifiedBootstrap.update_indices` draws them, one (runs, tasks) index
    matrix per resample; one call for the whole batch gives the same stream.
    """
    runs, tasks = scores.shape
    rows = rng.choice(runs, size=(count, runs, tasks), replace=True)
    return scores[rows, np.arange(tasks)]


def _interval(statistics: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """arch's percentile interval of bootstrap statistics (R, K): (lower (K,), upper (K,))."""
    alpha = (1.0 - confidence) / 2
    lower, upper = np.percentile(statistics, [100 * alpha, 100 * (1.0 - alpha)], axis=0)
    return lower, upper


def _bootstrap(
    scores: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], reps: int, seed: int, width: int
) -> np.ndarray:
    """(reps, width) statistics of stratified resamples; `statistic` maps a stack to (R,) or (R, width)."""
    rng = np.random.RandomState(seed)
    results = []
    for count in _chunks(reps, scores.size * width):
        results.append(
            np.asarray(statistic(_resample(rng, scores, count)), dtype=np.float64).reshape(count, width)
        )
    return np.concatenate(results)


def stratified_bootstrap_ci(
    scores: ArrayLike,
    aggregate_fn: Callable[[np.ndarray], float],
    *,
    reps: int = REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Stratified-bootstrap percentile interval of an aggregate of one score matrix.

    Each of `reps` resamples draws, for every task (column) independently, that task's runs
    with replacement; the interval is the (1 - c)/2 and (1 + c)/2 percentiles of the aggregate
    over the resamples (rliable's `get_interval_estimates` with `method="percentile"`). This
    module's aggregates (and `functools.partial(optimality_gap, gamma=...)`) are computed on all
    resamples at once; any other `aggregate_fn` is called once per resample.

    Args:
        scores: (runs, tasks) float.
        aggregate_fn: maps a (runs, tasks) matrix to a number, e.g. `iqm`.
        reps: number of resamples, an integer >= 1.
        confidence: coverage of the interval, in (0, 1).
        seed: seed of `np.random.RandomState`, an integer in [0, 2**32); the same seed gives the
            same interval, the interval rliable gives after `np.random.seed(seed)`.

    Returns:
        (lower, upper). With one run per task every resample is the matrix itself, so both are
        the aggregate of `scores`.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix; a bad `reps`,
            `confidence` or `seed`; or an `aggregate_fn` that does not return one number.
    """
    scores = _matrix("scores", scores)
    _check_bootstrap(reps, confidence, seed)
    stacked = _stacked(aggregate_fn)
    if stacked is None:

        def stacked(stack: np.ndarray) -> np.ndarray:
            values = [np.asarray(aggregate_fn(matrix), dtype=np.float64) for matrix in stack]
            if any(value.size != 1 for value in values):
                raise PbviError(f"aggregate_fn must return one number, got shape {values[0].shape}")
            return np.array([value.item() for value in values])

    statistics = _bootstrap(scores, stacked, int(reps), int(seed), 1)
    lower, upper = _interval(statistics, float(confidence))
    return float(lower[0]), float(upper[0])


# ---------------------------------------------------------------------------------------------
# Probability of improvement


def _pair(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    x, y = _matrix("x", x), _matrix("y", y)
    if x.shape[1] != y.shape[1]:
        raise PbviError(
            f"x and y must have the same number of tasks (columns), got {x.shape[1]} and {y.shape[1]}"
        )
    return x, y


def _improvement_stack(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + 1/2 P(X = Y) averaged over tasks, for stacks x (R, nx, tasks) and y (R, ny, tasks)."""
    above = x[:, :, None, :] > y[:, None, :, :]
    ties = x[:, :, None, :] == y[:, None, :, :]
    per_task = (above.sum(axis=(1, 2)) + 0.5 * ties.sum(axis=(1, 2))) / (x.shape[1] * y.shape[1])
    return np.mean(per_task, axis=1)


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """Probability that method x beats method y on a random task: rliable's `probability_of_improvement`.

    The mean over tasks m of P(X_m > Y_m) + 1/2 P(X_m = Y_m), with X_m a random run of x and
    Y_m one of y on task m: the Mann-Whitney U statistic of the two columns over nx * ny.

    Args:
        x: (nx, tasks) float, the scores of method x.
        y: (ny, tasks) float, the scores of method y on the same tasks, in the same order.

    Returns:
        A probability in [0, 1]; 0.5 when the two are indistinguishable.

    Raises:
        PbviError: inputs that are not finite, non-empty 2-D matrices, or different task counts.
    """
    x, y = _pair(x, y)
    return float(_improvement_stack(x[None], y[None])[0])


def probability_of_improvement_ci(
    x: ArrayLike, y: ArrayLike, *, reps: int = REPS, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Stratified-bootstrap percentile interval of `probability_of_improvement(x, y)`.

    Each resample draws, per task, the runs of x and, independently, the runs of y with
    replacement (rliable's `StratifiedIndependentBootstrap`).

    Args:
        x: (nx, tasks) float.
        y: (ny, tasks) float.
        reps: number of resamples, an integer >= 1.
        confidence: coverage of the interval, in (0, 1).
        seed: seed of `np.random.RandomState`, an integer in [0, 2**32); the interval rliable
            gives for the pair `(x, y)` after `np.random.seed(seed)`.

    Returns:
        (lower, upper).

    Raises:
        PbviError: bad inputs (as `probability_of_improvement`), `reps`, `confidence` or `seed`.
    """
    x, y = _pair(x, y)
    _check_bootstrap(reps, confidence, seed)
    rng = np.random.RandomState(int(seed))
    (nx, tasks), ny = x.shape, y.shape[0]
    statistics = []
    for count in _chunks(int(reps), nx * ny * tasks):
        if nx == ny:
            # per resample: the x indices, then the y indices, all of one bound: one call draws them
            rows = rng.choice(nx, size=(count, 2, nx, tasks), replace=True)
            rows_x, rows_y = rows[:, 0], rows[:, 1]
        else:
            draws = [
                (rng.choice(nx, size=(nx, tasks)), rng.choice(ny, size=(ny, tasks))) for _ in range(count)
            ]
            rows_x, rows_y = np.array([d[0] for d in draws]), np.array([d[1] for d in draws])
        columns = np.arange(tasks)
        statistics.append(_improvement_stack(x[rows_x, columns], y[rows_y, columns]))
    lower, upper = _interval(np.concatenate(statistics)[:, None], float(confidence))
    return float(lower[0]), float(upper[0])


# ---------------------------------------------------------------------------------------------
# Performance profiles


def _taus(taus: ArrayLike) -> np.ndarray:
    array = finite_array("taus", taus)
    if array.ndim != 1 or array.size == 0:
        raise PbviError(f"taus must be 1-D with at least one threshold, got shape {array.shape}")
    return array


def _profile_stack(stack: np.ndarray, taus: np.ndarray) -> np.ndarray:
    flat = stack.reshape(len(stack), -1)
    return np.mean(flat[:, :, None] > taus, axis=1)


def performance_profile(scores: ArrayLike, taus: ArrayLike) -> np.ndarray:
    """Score distribution: for each tau, the fraction of all runs x tasks with a score > tau.

    rliable's `create_performance_profile` with `use_score_distribution=True`
    (`mean(scores > tau)`).

    Args:
        scores: (runs, tasks) float.
        taus: (K,) float thresholds.

    Returns:
        (K,) float64 in [0, 1], non-increasing where the taus increase.

    Raises:
        PbviError: scores that are not a finite, non-empty 2-D matrix, or taus that are not a
            finite, non-empty 1-D array.
    """
    return _profile_stack(_matrix("scores", scores)[None], _taus(taus))[0]


def performance_profile_ci(
    scores: ArrayLike, taus: ArrayLike, *, reps: int = PROFILE_REPS, confidence: float = 0.95, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Stratified-bootstrap percentile band of `performance_profile(scores, taus)`, tau by tau.

    Args:
        scores: (runs, tasks) float.
        taus: (K,) float thresholds.
        reps: number of resamples, an integer >= 1 (default rliable's 2,000 for profiles).
        confidence: coverage of each tau's interval, in (0, 1).
        seed: seed of `np.random.RandomState`, an integer in [0, 2**32).

    Returns:
        (lower, upper), each (K,) float64.

    Raises:
        PbviError: bad scores or taus (as `performance_profile`), `reps`, `confidence` or `seed`.
    """
    scores, taus = _matrix("scores", scores), _taus(taus)
    _check_bootstrap(reps, confidence, seed)
    statistics = _bootstrap(
        scores, lambda stack: _profile_stack(stack, taus), int(reps), int(seed), taus.size
    )
    return _interval(statistics, float(confidence))


# ---------------------------------------------------------------------------------------------
# Several methods


def summary(
    scores: Mapping[str, ArrayLike],
    *,
    gamma: float | None = 100.0,
    reps: int = REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> pd.DataFrame:
    """IQM, mean, median and optimality gap of each method, each with its stratified-bootstrap interval.

    Args:
        scores: `{method: (runs, tasks)}`, e.g. a `ScoreMatrix`.
        gamma: the optimality gap's target (100: the expert's normalized score); `None` leaves
            the optimality gap out (for a metric without a natural target).
        reps: resamples of each interval.
        confidence: coverage of each interval, in (0, 1).
        seed: every interval's generator seed (each interval starts afresh from it).

    Returns:
        One row per method, in the mapping's order: `method`, `runs`, `tasks`, then per
        aggregate `<name>`, `<name>_low`, `<name>_high`.

    Raises:
        PbviError: a bad matrix (naming its method), `gamma`, `reps`, `confidence` or `seed`.
    """
    aggregates: dict[str, Callable[[ArrayLike], float]] = {
        name: fn for name, fn in AGGREGATES.items() if name != "optimality_gap"
    }
    if gamma is not None:
        aggregates["optimality_gap"] = functools.partial(optimality_gap, gamma=_gamma(gamma))
    records = []
    for label, value in scores.items():
        matrix = _matrix(f"scores[{label!r}]", value)
        record: dict[str, Any] = {"method": label, "runs": matrix.shape[0], "tasks": matrix.shape[1]}
        for name, fn in aggregates.items():
            low, high = stratified_bootstrap_ci(matrix, fn, reps=reps, confidence=confidence, seed=seed)
            record.update({name: fn(matrix), f"{name}_low": low, f"{name}_high": high})
        records.append(record)
    columns = ["method", "runs", "tasks", *(f"{n}{s}" for n in aggregates for s in ("", "_low", "_high"))]
    return pd.DataFrame(records, columns=columns)
