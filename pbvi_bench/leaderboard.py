"""Leaderboard CSVs: the fixed schema, locked atomic appends, strict reading, aggregation.

One file per task, `<folder>/<TaskName>-v<N>.csv` (e.g. `leaderboard/Swimmer-v0.csv`), one row
per (run, seed, evaluated env). Only this module writes them. An append takes a file lock
(`filelock`), writes the old content plus the new rows to a temporary file in the same folder and
renames it over the original, so concurrent writers lose nothing and a killed run leaves either
all of its rows or none.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from filelock import FileLock

from pbvi_bench.errors import PbviError, unknown_name


@dataclass(frozen=True)
class ScoreResult:
    """One leaderboard row: a policy trained with one seed, evaluated on one env.

    Units: returns are undiscounted episode sums; NLLs are nats per step in the actions' own
    units (summed over action dimensions) unless named `paper_units` (z-scored actions, the
    paper's); bounded-loss risks and certified bounds lie in [0, 1]. `None` means "does not
    apply" (e.g. no certificate for a policy without a posterior) and is written as an empty cell.
    """

    # identifiers
    run_id: str
    time: str
    task: str
    env: str
    env_role: str
    shift_value: float
    policy: str
    config: str
    overrides: str
    config_hash: str
    seed: int
    # reward
    episodes: int
    failed_episodes: int
    return_mean: float
    return_std: float
    normalized_score: float | None
    score_reference: str | None
    # validation NLL of the demonstrator's executed actions
    validation_steps: int | None = None
    nll_gibbs: float | None = None
    nll_predictive: float | None = None
    nll_gibbs_per_dim: str | None = None
    nll_predictive_per_dim: str | None = None
    nll_expert: float | None = None
    action_rmse: float | None = None
    coverage90: float | None = None
    # the paper's heuristic bound, in its units (z-scored actions)
    nll_paper_units: float | None = None
    paper_bound: float | None = None
    paper_bound_holds: bool | None = None
    paper_bound_margin: float | None = None
    # the certified bound on the bounded NLL
    cert_bound: float | None = None
    cert_bound_episodes: float | None = None
    cert_risk_train: float | None = None
    cert_risk_val: float | None = None
    cert_bound_holds: bool | None = None
    cert_gap: float | None = None
    cert_kl: float | None = None
    cert_assumption: str | None = None
    heldout_bound: float | None = None
    # the training trace: Pearson r of the training loss (-ELBO) with each bound over epochs
    trace_r_paper: float | None = None
    trace_r_cert: float | None = None
    # provenance
    pbvi_bench_version: str = ""
    git_commit: str = ""
    gymnasium_version: str = ""
    mujoco_version: str = ""
    torch_version: str = ""
    dataset_sha256: str = ""
    wall_seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ScoreResult:
        return cls(**data)


COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(ScoreResult))
"""The schema, in file order (the fields of `ScoreResult`)."""

HIGHER_IS_BETTER = {"return_mean", "normalized_score", "cert_gap", "paper_bound_margin"}
LOWER_IS_BETTER = {
    "nll_gibbs", "nll_predictive", "nll_expert", "action_rmse", "nll_paper_units", "paper_bound", "cert_bound",
    "cert_risk_val", "heldout_bound", "return_std",
}  # fmt: skip
# Rows of one protocol: a run with `--set` overrides (e.g. fewer epochs) is never pooled with one
# without.
GROUP_KEYS = ["task", "env", "policy", "config", "overrides"]


def csv_path(folder: str | Path, task_id: str) -> Path:
    """`pbvi/Swimmer-v0` -> `<folder>/Swimmer-v0.csv`."""
    return Path(folder) / f"{task_id.split('/', 1)[-1]}.csv"


def _format(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, float | np.floating):
        return "" if math.isnan(value) else repr(float(value))
    return str(value)


def _check_rows(rows: Iterable[ScoreResult | Mapping[str, Any]]) -> list[list[str]]:
    lines = []
    for row in rows:
        if isinstance(row, ScoreResult):
            row = row.to_dict()
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise PbviError(
                f"leaderboard row has unknown columns {sorted(unknown)!r}; schema: {', '.join(COLUMNS)}"
            )
        for key in ("run_id", "task", "env", "policy", "seed"):
            if row.get(key) in (None, ""):
                raise PbviError(f"leaderboard row lacks {key!r}")
        lines.append([_format(row.get(column)) for column in COLUMNS])
    return lines


def append_rows(folder: str | Path, task_id: str, rows: Iterable[ScoreResult | Mapping[str, Any]]) -> Path:
    """Append rows to a task's leaderboard, atomically and under a file lock.

    Args:
        folder: leaderboard folder (created if missing).
        task_id: the task the rows belong to (one file per task).
        rows: `ScoreResult`s, or mappings from column name to value (missing columns left empty).

    Returns:
        The CSV path.

    Raises:
        PbviError: a row with an unknown column or no identifier, or an existing file that is
            malformed (nothing is written then).
    """
    lines = _check_rows(rows)
    path = csv_path(folder, task_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(path) + ".lock", timeout=300):
        old = path.read_text() if path.exists() else ""
        if old:
            _parse(path, old)  # refuse to extend a malformed file
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        if not old:
            writer.writerow(COLUMNS)
        writer.writerows(lines)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "w") as handle:
            handle.write(old + buffer.getvalue())
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    return path


def _parse(path: Path, text: str) -> pd.DataFrame:
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise PbviError(f"{path}: empty leaderboard file (expected the header line)") from None
    if tuple(header) != COLUMNS:
        missing = [c for c in COLUMNS if c not in header]
        extra = [c for c in header if c not in COLUMNS]
        raise PbviError(
            f"{path}:1: header does not match the schema (missing {missing!r}, unexpected {extra!r})"
        )
    records = []
    for line_number, cells in enumerate(reader, start=2):
        if len(cells) != len(COLUMNS):
            raise PbviError(f"{path}:{line_number}: {len(cells)} fields, expected {len(COLUMNS)}")
        records.append(cells)
    frame = pd.DataFrame(records, columns=list(COLUMNS), dtype=object).replace("", np.nan)
    for column in COLUMNS:
        if column.endswith("_holds"):
            frame[column] = frame[column].map({"true": True, "false": False})
        elif column not in _TEXT_COLUMNS:
            try:
                frame[column] = pd.to_numeric(frame[column])
            except (ValueError, TypeError) as error:
                bad = frame[column][
                    pd.to_numeric(frame[column], errors="coerce").isna() & frame[column].notna()
                ]
                line = int(bad.index[0]) + 2 if len(bad) else "?"
                raise PbviError(f"{path}:{line}: column {column!r} is not numeric ({error})") from None
    return frame


_TEXT_COLUMNS = {
    "run_id", "time", "task", "env", "env_role", "policy", "config", "overrides", "config_hash", "score_reference",
    "nll_gibbs_per_dim", "nll_predictive_per_dim", "cert_assumption", "pbvi_bench_version", "git_commit",
    "gymnasium_version", "mujoco_version", "torch_version", "dataset_sha256",
}  # fmt: skip


def read(folder: str | Path, task_id: str | None = None) -> pd.DataFrame:
    """All rows of a leaderboard folder (or one task's file) as a DataFrame with the schema's columns.

    Raises:
        PbviError: a missing folder or task file, or a malformed file (naming the file and line).
    """
    folder = Path(folder)
    if task_id is not None:
        paths = [csv_path(folder, task_id)]
        if not paths[0].exists():
            available = sorted(f"pbvi/{p.stem}" for p in folder.glob("*.csv"))
            raise unknown_name(f"leaderboard task in {folder}", task_id, available)
    else:
        if not folder.is_dir():
            raise PbviError(f"leaderboard folder {str(folder)!r} does not exist")
        paths = sorted(folder.glob("*.csv"))
    frames = [_parse(path, path.read_text()) for path in paths]
    if not frames:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.concat(frames, ignore_index=True)


def aggregate(frame: pd.DataFrame, metric: str, *, seed: int = 0) -> pd.DataFrame:
    """Aggregate a metric across seeds per (task, env, policy, config, overrides): protocols never pool.

    Returns:
        One row per group: `seeds`, `mean`, `ci_low`, `ci_high` (95% percentile bootstrap of the
        mean), `iqm` (interquartile mean, only with ≥ 5 seeds) and `rank` within (task, env)
        (1 = best; the direction depends on the metric, coverage ranks by distance to 0.9).
    """
    from pbvi_bench.metrics import bootstrap_ci, iqm

    if metric not in COLUMNS or metric in _TEXT_COLUMNS:
        numeric = [c for c in COLUMNS if c not in _TEXT_COLUMNS]
        raise unknown_name("metric", metric, numeric)
    rows = []
    frame = frame.assign(overrides=frame["overrides"].fillna("").astype(str))
    for keys, group in frame.groupby(GROUP_KEYS, sort=True, dropna=False):
        values = pd.to_numeric(group[metric], errors="coerce").dropna().to_numpy(dtype=float)
        if values.size == 0:
            continue
        low, high = bootstrap_ci(values, seed=seed)
        rows.append(
            {
                **dict(zip(GROUP_KEYS, keys, strict=True)),
                "seeds": int(group["seed"].nunique()),
                "mean": float(values.mean()),
                "ci_low": low,
                "ci_high": high,
                "iqm": iqm(values) if values.size >= 5 else np.nan,
            }
        )
    result = pd.DataFrame(rows, columns=[*GROUP_KEYS, "seeds", "mean", "ci_low", "ci_high", "iqm"])
    if result.empty:
        return result.assign(rank=pd.Series(dtype=int))
    if metric == "coverage90":
        score = -(result["mean"] - 0.9).abs()
    else:
        score = result["mean"] if metric not in LOWER_IS_BETTER else -result["mean"]
    result["rank"] = (
        score.groupby([result["task"], result["env"]]).rank(ascending=False, method="min").astype(int)
    )
    return result.sort_values(["task", "env", "rank"]).reset_index(drop=True)


def completed(folder: str | Path, task_id: str) -> set[tuple[str, str, int]]:
    """(policy, config_hash, seed) triples that already have rows in a task's file (for resume)."""
    path = csv_path(folder, task_id)
    if not path.exists():
        return set()
    frame = _parse(path, path.read_text())
    return {
        (str(p), str(h), int(s))
        for p, h, s in zip(frame["policy"], frame["config_hash"], frame["seed"], strict=True)
    }


def markdown_table(frame: pd.DataFrame, *, digits: int = 4) -> str:
    """A GitHub-flavoured Markdown table of a frame (floats to `digits` significant digits)."""

    def cell(value: Any) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "–"
        if isinstance(value, float | np.floating):
            return f"{float(value):.{digits}g}"
        return str(value).replace("|", "\\|")

    header = "| " + " | ".join(str(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([header, rule, *body])
