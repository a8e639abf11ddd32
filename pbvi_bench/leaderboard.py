"""Leaderboard CSVs: the versioned schema, locked atomic appends, strict reading, aggregation.

One file per task, `<folder>/<TaskName>-v<N>.csv` (e.g. `leaderboard/Swimmer-v0.csv`), one row
per (run, seed, evaluated env). Only this module writes them. An append takes a file lock
(`filelock`; the lock file lives in the system's temporary folder, so no lock file is left in a
leaderboard folder), writes the old content plus the new rows to a temporary file in the same
folder and renames it over the original, so concurrent writers lose nothing and a killed run
leaves either all of its rows or none.

The schema is versioned (`SCHEMA_VERSION`, the `schema_version` column). A file of an older
version is read with the newer columns empty; `migrate` (and any append) rewrites it in the
current version, filling in what the old rows determine (the protocol) and leaving unknown cells
empty (per-episode returns).
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import os
import re
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from filelock import FileLock

from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.protocol import legacy_protocol

DEFAULT_LEADERBOARD = "runs/leaderboard"
"""Where `run` and `sweep` append rows unless told otherwise (the committed `leaderboard/` only when named)."""
SCHEMA_VERSION = 2
"""The leaderboard schema written by this version (1: before protocol identity)."""


@dataclass(frozen=True, kw_only=True)
class ScoreResult:
    """One leaderboard row: a policy trained with one seed, evaluated on one env.

    Units: returns are undiscounted episode sums; NLLs are nats per step in the actions' own
    units (summed over action dimensions) unless named `paper_units` (z-scored actions, the
    paper's); bounded-loss risks and certified bounds lie in [0, 1]. `None` means "does not
    apply" (e.g. no certificate for a policy without a posterior) and is written as an empty cell.
    The identifiers say exactly what produced the row: rows pool across seeds only when their
    (task, env, policy, config, config_hash, protocol_hash) agree.
    """

    # identifiers
    schema_version: int = SCHEMA_VERSION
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
    policy_hash: str = ""
    trained: bool | None = None
    protocol: str | None = None
    protocol_hash: str | None = None
    seed: int
    # reward
    episodes: int
    failed_episodes: int
    failure: str | None = None
    return_mean: float
    return_std: float
    returns: str | None = None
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
_ADDED_IN_2 = {"schema_version", "policy_hash", "trained", "protocol", "protocol_hash", "failure", "returns"}
SCHEMAS: dict[int, tuple[str, ...]] = {
    1: tuple(c for c in COLUMNS if c not in _ADDED_IN_2),
    SCHEMA_VERSION: COLUMNS,
}
"""The columns of every schema version this reader accepts."""

HIGHER_IS_BETTER = {"return_mean", "normalized_score", "cert_gap", "paper_bound_margin"}
LOWER_IS_BETTER = {
    "nll_gibbs", "nll_predictive", "nll_expert", "action_rmse", "nll_paper_units", "paper_bound", "cert_bound",
    "cert_risk_val", "heldout_bound", "return_std",
}  # fmt: skip
GROUP_KEYS = ["task", "env", "policy", "config", "config_hash", "protocol_hash"]
"""What rows must share to be pooled across seeds: the same policy and config under one protocol."""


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
        row = {"schema_version": SCHEMA_VERSION, **row}
        lines.append([_format(row.get(column)) for column in COLUMNS])
    return lines


def _lock(path: Path) -> FileLock:
    """The lock of one leaderboard file, kept in the temporary folder (keyed by the file's real path)."""
    key = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:24]
    folder = Path(tempfile.gettempdir()) / "pbvi-bench-locks"
    folder.mkdir(exist_ok=True)
    return FileLock(str(folder / f"{key}.lock"), timeout=300)


def _replace(path: Path, text: str) -> None:
    """Write `text` to a temporary file beside `path`, fsync it and rename it over `path`.

    The temporary file is removed if anything (an error, Ctrl-C) stops the write before the rename.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def append_rows(folder: str | Path, task_id: str, rows: Iterable[ScoreResult | Mapping[str, Any]]) -> Path:
    """Append rows to a task's leaderboard, atomically and under a file lock.

    A file of an older schema version is rewritten in the current one first (`migrate_text`).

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
    with _lock(path):
        old = _read_text(path) if path.exists() else ""
        if old:
            old = migrate_text(path, old)  # also refuses to extend a malformed file
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        if not old:
            writer.writerow(COLUMNS)
        writer.writerows(lines)
        _replace(path, old + buffer.getvalue())
    return path


def _read_text(path: Path) -> str:
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise PbviError(
            f"{path}: not a UTF-8 text file (byte 0x{data[error.start]:02x} at offset {error.start}); "
            "a leaderboard file is a UTF-8 CSV"
        ) from None


def _records(path: Path, text: str) -> tuple[int, list[str], list[list[str]]]:
    """(schema version, header, data rows as strings) of a leaderboard file's text."""
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
        records = list(reader)
    except StopIteration:
        raise PbviError(f"{path}: empty leaderboard file (expected the header line)") from None
    except csv.Error as error:
        raise PbviError(f"{path}:{reader.line_num}: not a CSV line ({error})") from None
    version = next((v for v, columns in SCHEMAS.items() if tuple(header) == columns), None)
    if version is None:
        if "schema_version" in header and records:
            found = records[0][header.index("schema_version")] if len(records[0]) == len(header) else "?"
            known = ", ".join(str(v) for v in SCHEMAS)
            raise PbviError(
                f"{path}: cannot read leaderboard schema version {found!r}; this pbvi-bench reads "
                f"versions {known} (a newer pbvi-bench wrote it?)"
            )
        columns = SCHEMAS[SCHEMA_VERSION]
        missing = [c for c in columns if c not in header]
        extra = [c for c in header if c not in columns]
        raise PbviError(
            f"{path}:1: header does not match schema version {SCHEMA_VERSION} or 1 "
            f"(missing {missing!r}, unexpected {extra!r})"
        )
    for line_number, cells in enumerate(records, start=2):
        if len(cells) != len(header):
            raise PbviError(f"{path}:{line_number}: {len(cells)} fields, expected {len(header)}")
    return version, header, records


def _parse(path: Path, text: str) -> pd.DataFrame:
    version, header, records = _records(path, text)
    frame = pd.DataFrame(records, columns=header, dtype=object).replace("", np.nan)
    for column in COLUMNS:
        if column not in frame:
            frame[column] = version if column == "schema_version" else np.nan
    frame = frame[list(COLUMNS)]
    for column in COLUMNS:
        if column.endswith("_holds") or column == "trained":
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
    "run_id", "time", "task", "env", "env_role", "policy", "config", "overrides", "config_hash", "policy_hash",
    "protocol", "protocol_hash", "failure", "returns", "score_reference", "nll_gibbs_per_dim",
    "nll_predictive_per_dim", "cert_assumption", "pbvi_bench_version", "git_commit", "gymnasium_version",
    "mujoco_version", "torch_version", "dataset_sha256",
}  # fmt: skip


def fill_legacy(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows without a protocol (schema 1) get the one their recorded columns determine.

    `protocol.legacy_protocol` says what a schema-1 row recorded; the envs of its run are the
    rows sharing its (run id, seed), in file order. `trained` is true for the built-in
    learners, false for `expert`, unknown otherwise. Rows that have a protocol are unchanged.
    """
    missing = frame["protocol_hash"].isna() | (frame["protocol_hash"].astype(str) == "")
    if not missing.any():
        return frame
    frame = frame.copy()
    for column in ("protocol", "protocol_hash", "trained"):
        frame[column] = frame[column].astype(object)
    legacy = frame[missing]
    envs = {key: list(rows["env"]) for key, rows in legacy.groupby(["run_id", "seed"], sort=False)}
    for index, row in legacy.iterrows():
        if pd.isna(row["episodes"]) or row["episodes"] == "":
            continue  # not a leaderboard row of schema 1: nothing determines its protocol
        policy = str(row["policy"])
        learner = policy in LEARNER_NAMES
        overrides = "" if pd.isna(row["overrides"]) else str(row["overrides"])
        protocol = legacy_protocol(
            overrides, int(float(row["episodes"])), envs[(row["run_id"], row["seed"])], learner=learner
        )
        frame.at[index, "protocol"] = protocol.describe()
        frame.at[index, "protocol_hash"] = protocol.hash
        if pd.isna(row["trained"]) or row["trained"] == "":
            frame.at[index, "trained"] = True if learner else (False if policy == "expert" else np.nan)
    return frame


LEARNER_NAMES = ("bvi", "dnn", "ensemble", "mcdropout")
"""The built-in learners' names (the rows of schema 1 that were trained)."""


def migrate_text(path: Path, text: str) -> str:
    """A leaderboard file's text in the current schema version (unchanged when it already is).

    Every recorded cell keeps its exact text; the new columns get what the old rows determine
    (`fill_legacy`) and are empty where nothing does (`policy_hash`, `failure`, `returns`).
    """
    version, header, records = _records(path, text)
    if version == SCHEMA_VERSION:
        return text
    frame = pd.DataFrame(records, columns=header, dtype=object)
    for column in COLUMNS:
        if column not in frame:
            frame[column] = ""
    frame["schema_version"] = str(SCHEMA_VERSION)
    frame = fill_legacy(frame.replace({"protocol_hash": {"": np.nan}}))
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for _, row in frame.iterrows():
        writer.writerow([row[c] if isinstance(row[c], str) else _format(row[c]) for c in COLUMNS])
    return buffer.getvalue()


def migrate(folder: str | Path) -> list[tuple[Path, int]]:
    """Rewrite every leaderboard file of an older schema version in the current one, in place.

    Returns:
        (path, old version) of each file rewritten.
    """
    rewritten = []
    for path in sorted(Path(folder).glob("*.csv")):
        with _lock(path):
            text = _read_text(path)
            version = _records(path, text)[0]
            if version != SCHEMA_VERSION:
                _replace(path, migrate_text(path, text))
                rewritten.append((path, version))
    return rewritten


def read(folder: str | Path, task_id: str | None = None) -> pd.DataFrame:
    """All rows of a leaderboard folder (or one task's file) as a DataFrame with the schema's columns.

    Rows of an older schema version have the newer columns empty.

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
    frames = [_parse(path, _read_text(path)) for path in paths]
    if not frames:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.concat(frames, ignore_index=True)


def natural_key(text: str) -> tuple:
    """Sort key that orders the numbers inside a name by value (`Torso6` before `Torso10`)."""
    return tuple(
        (0, float(part), "") if index % 2 else (1, 0.0, part)
        for index, part in enumerate(re.split(r"(\d+(?:\.\d+)?)", str(text)))
    )


def seed_values(group: pd.DataFrame, metric: str) -> tuple[np.ndarray, int]:
    """One value per seed (the mean of that seed's rows), sorted by seed, and the number of seeds.

    A policy that is not trained and acts deterministically (the committed expert) gives the
    same numbers for every seed: its identical per-seed values count as one.
    """
    values = pd.to_numeric(group[metric], errors="coerce")
    per_seed = values.groupby(group["seed"]).mean().dropna().sort_index()
    result = per_seed.to_numpy(dtype=float)
    untrained = (
        {"trained", "protocol"} <= set(group.columns)
        and group["trained"].eq(False).all()
        and group["protocol"].astype(str).str.contains("actions=deterministic", regex=False).all()
    )
    if untrained and result.size > 1 and np.all(result == result[0]):
        result = result[:1]
    return result, int(per_seed.size)


def aggregate(frame: pd.DataFrame, metric: str, *, seed: int = 0) -> pd.DataFrame:
    """Aggregate a metric across seeds per (task, env, policy, config, config_hash, protocol_hash).

    Rows of different protocols never pool; with a `source` column (rows of several folders,
    `read_many`), neither do rows of different folders. Each seed counts once (its rows'
    mean); schema-1 rows get the protocol they determine (`fill_legacy`).

    Returns:
        One row per group: `seeds`, `n` (independent values: seeds, or 1 for an untrained
        deterministic policy), `mean`, `ci_low`, `ci_high` (95% percentile bootstrap of the mean,
        `metrics.bootstrap_ci`: exact for n <= 6; empty for n < 2), `iqm` (interquartile mean,
        n >= 5) and `rank` within (task, env) among groups with n >= 2 (1 = best; the direction
        depends on the metric, coverage ranks by distance to 0.9; empty for n < 2). Sorted by
        task, env (numbers in names by value), rank.
    """
    from pbvi_bench.metrics import bootstrap_ci, iqm

    if metric not in COLUMNS or metric in _TEXT_COLUMNS:
        numeric = [c for c in COLUMNS if c not in _TEXT_COLUMNS]
        raise unknown_name("metric", metric, numeric)
    keys = [*GROUP_KEYS, *(["source"] if "source" in frame else [])]
    frame = fill_legacy(frame)
    rows = []
    for values_of_keys, group in frame.groupby(keys, sort=True, dropna=False):
        values, seeds = seed_values(group, metric)
        if values.size == 0:
            continue
        low, high = bootstrap_ci(values, seed=seed)
        named = dict(zip(keys, values_of_keys, strict=True))
        rows.append(
            {
                **{key: named[key] for key in ("source", "task", "env", "policy", "config") if key in named},
                "overrides": group["overrides"].fillna("").iloc[0],
                "config_hash": named["config_hash"],
                "protocol_hash": named["protocol_hash"],
                "seeds": seeds,
                "n": int(values.size),
                "mean": float(values.mean()),
                "ci_low": low,
                "ci_high": high,
                "iqm": iqm(values) if values.size >= 5 else np.nan,
                "rank": pd.NA,
                "protocol": group["protocol"].iloc[0],
            }
        )
    columns = [*(["source"] if "source" in keys else []), "task", "env", "policy", "config", "overrides"]
    columns += ["config_hash", "protocol_hash", "seeds", "n", "mean", "ci_low", "ci_high", "iqm", "rank"]
    result = pd.DataFrame(rows, columns=[*columns, "protocol"])
    result["rank"] = result["rank"].astype("Int64")
    if result.empty:
        return result
    if metric == "coverage90":
        score = -(result["mean"] - 0.9).abs()
    else:
        score = result["mean"] if metric not in LOWER_IS_BETTER else -result["mean"]
    rankable = result["n"] >= 2
    ranks = (
        score[rankable]
        .groupby([result["task"][rankable], result["env"][rankable]])
        .rank(ascending=False, method="min")
    )
    result.loc[rankable, "rank"] = ranks.astype(int)
    order = sorted(
        result.index,
        key=lambda i: (
            natural_key(result.at[i, "task"]),
            natural_key(result.at[i, "env"]),
            pd.isna(result.at[i, "rank"]),
            0 if pd.isna(result.at[i, "rank"]) else int(result.at[i, "rank"]),
        ),
    )
    return result.loc[order].reset_index(drop=True)


def read_many(folders: Sequence[str | Path], *, references: Sequence[str | Path] = ()) -> pd.DataFrame:
    """Rows of several leaderboard folders, with a `source` column naming each row's folder.

    One folder and no reference gives its rows as `read` does, without a `source` column.

    Args:
        folders: your folders (e.g. `runs/leaderboard`).
        references: folders whose rows are marked as reference (`source` = `reference:<folder>`).
    """
    if len(folders) == 1 and not references:
        return read(folders[0])
    frames = [read(f).assign(source=str(f)) for f in folders]
    frames += [read(f).assign(source=f"reference:{f}") for f in references]
    frames = [f for f in frames if not f.empty]
    if not frames:
        return pd.DataFrame(columns=[*COLUMNS, "source"])
    return pd.concat(frames, ignore_index=True)


def completed(folder: str | Path, task_id: str) -> set[tuple[str, str, str, int]]:
    """(policy, config_hash, protocol_hash, seed) of every run with rows in a task's file (for resume)."""
    path = csv_path(folder, task_id)
    if not path.exists():
        return set()
    frame = fill_legacy(_parse(path, _read_text(path)))
    return {
        (str(p), str(c), str(h), int(s))
        for p, c, h, s in zip(
            frame["policy"], frame["config_hash"], frame["protocol_hash"], frame["seed"], strict=True
        )
    }


def markdown_table(frame: pd.DataFrame, *, digits: int = 4) -> str:
    """A GitHub-flavoured Markdown table of a frame (floats to `digits` significant digits)."""

    def cell(value: Any) -> str:
        if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
            return "–"
        if isinstance(value, float | np.floating):
            return f"{float(value):.{digits}g}"
        return str(value).replace("|", "\\|")

    header = "| " + " | ".join(str(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([header, rule, *body])
