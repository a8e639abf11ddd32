"""Leaderboard CSVs: the versioned schema, locked atomic appends, strict reading and migration.

One file per task, `<folder>/<TaskName>-v<N>.csv` (e.g. `leaderboard/Swimmer-v0.csv`), one row
per (run, seed, evaluated env). Only this module writes them. An append takes a file lock
(`filelock`; its lock files live in a per-account folder of the system's temporary folder, one
per CSV name, reused: none is left in a leaderboard folder and their number stays bounded),
writes the old content plus the new rows to a temporary file in the same folder and renames it
over the original, so concurrent writers lose nothing and a killed run leaves either all of its
rows or none.

The schema is versioned (`SCHEMA_VERSION`, the `schema_version` column). A file of an older
version is read with the newer columns empty; `migrate` (and any append) rewrites it in the
current version, filling in what the old rows determine (the protocol; the paper bound's λ and
its comparison; the certificate's validity) and leaving unknown cells empty (per-episode
returns). `fill_legacy` fills the same in rows read from an unmigrated file.

The statistics across seeds are `pbvi_bench.stats`: `aggregate` here checks the metric against
the schema and fills in schema-1 protocols, then calls `stats.aggregate`; `seed_values`,
`natural_key`, `GROUP_KEYS` and the metric directions are re-exported from there.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import getpass
import io
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from filelock import FileLock

from pbvi_bench import stats
from pbvi_bench.bounds import compare_paper_bound
from pbvi_bench.demonstrations import recorded_sha256
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.protocol import Protocol, legacy_protocol
from pbvi_bench.schema import _TEXT_COLUMNS, BOOLEAN_COLUMNS
from pbvi_bench.schema import COLUMNS as COLUMNS
from pbvi_bench.schema import NUMERIC_COLUMNS as NUMERIC_COLUMNS
from pbvi_bench.schema import SCHEMA_VERSION as SCHEMA_VERSION
from pbvi_bench.schema import SCHEMAS as SCHEMAS
from pbvi_bench.schema import ScoreResult as ScoreResult

# Across-seed aggregation lives in `pbvi_bench.stats` (which never imports this module); its
# names are re-exported here, where they were first defined.
from pbvi_bench.stats import GROUP_KEYS as GROUP_KEYS
from pbvi_bench.stats import HIGHER_IS_BETTER as HIGHER_IS_BETTER
from pbvi_bench.stats import LOWER_IS_BETTER as LOWER_IS_BETTER
from pbvi_bench.stats import natural_key as natural_key
from pbvi_bench.stats import seed_values as seed_values

DEFAULT_LEADERBOARD = "runs/leaderboard"
"""Every command's leaderboard folder unless told otherwise: where `run` and `sweep` append rows and what
`leaderboard`, `compare`, `report`, `site` and `verify` read (the committed `leaderboard/` only when named)."""

REFERENCE_LEADERBOARD = "leaderboard"
"""The committed reference rows (and their REPORT.md), relative to the repository root: named with
`--leaderboard leaderboard` or `--against leaderboard`, never a default."""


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


def lock_folder() -> Path:
    """This account's folder of leaderboard lock files: `<temp>/pbvi-bench-locks-<uid>` (created, private)."""
    account = os.getuid() if hasattr(os, "getuid") else getpass.getuser()
    folder = Path(tempfile.gettempdir()) / f"pbvi-bench-locks-{account}"
    folder.mkdir(mode=0o700, exist_ok=True)
    return folder


def _lock(path: Path) -> FileLock:
    """The lock of leaderboard files named like `path`: one lock file per CSV name, reused for ever.

    Deleting a flock file on release is unsafe on POSIX: a writer that opened it just before the
    unlink would lock the removed inode while the next writer creates and locks a new one, and
    both would rewrite the CSV at once. So lock files are never removed; instead their number is
    bounded: the lock is keyed by the CSV's name (`Swimmer-v0.csv.lock`), not its full path, so
    however many leaderboard folders (a test's temporary ones included) are written there is at
    most one lock file per task. Two folders' files of one task share a lock and their appends
    (milliseconds each) wait for each other, which costs little. The folder is per account: a
    shared one was created with its first user's permissions, and another account could then
    not create its lock files there (two accounts appending to one folder do not exclude each
    other; give each account its own leaderboard folder).
    """
    return FileLock(str(lock_folder() / f"{path.name}.lock"), timeout=300)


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
        older = ", ".join(str(v) for v in SCHEMAS if v != SCHEMA_VERSION)
        raise PbviError(
            f"{path}:1: header does not match schema version {SCHEMA_VERSION} or an older one ({older}) "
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
        if column not in frame:  # a newer column, empty; a text one stays text (object), as when present
            frame[column] = (
                version if column == "schema_version" else pd.Series(np.nan, index=frame.index, dtype=object)
            )
    frame = frame[list(COLUMNS)]
    for column in COLUMNS:
        if column in BOOLEAN_COLUMNS:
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


def fill_legacy(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows of an older schema version get the columns their recorded cells determine.

    Schema 1 (no protocol): `_fill_protocol`. Schemas 1 and 2 (the paper bound compared with the
    unscaled NLL, no certificate validity): `_fill_bound_columns`. Schemas 1 to 3 (the certify
    split's checksum not in the protocol): `_fill_certify_identity`. Rows of the current version
    are unchanged. Works on rows as read (`read`) and on the text cells of a file (`migrate_text`).
    """
    return _fill_certify_identity(_fill_bound_columns(_fill_protocol(frame)))


_CERTIFY_IDENTITY_SINCE = 4
"""The schema version whose protocol holds the certify split's checksum (`certify_sha256`)."""


def _fill_certify_identity(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows of a fresh-episode certificate made before schema 4 get the certify split's checksum.

    Such a row was scored on the certify split its task's manifest records (the split is
    checksum-verified against it when loaded), so that SHA-256 becomes its `certify_sha256`
    and enters its protocol. The protocol is rebuilt from the row's `protocol` text and its
    run's envs (`Protocol.parse`) and rewritten only when the rebuilt one reproduces the
    recorded `protocol_hash`; otherwise the row is left as it was.
    """
    if "certify_sha256" not in frame:
        return frame
    versions = pd.to_numeric(frame["schema_version"].replace("", np.nan), errors="coerce")
    # the protocol is the run's: every env's row of a certified run says certify_episodes=N
    certified = frame["protocol"].astype(str).str.contains(";certify_episodes=", regex=False)
    old = (versions < _CERTIFY_IDENTITY_SINCE) & certified
    if not old.any():
        return frame
    frame = frame.copy()
    for column in ("protocol", "protocol_hash", "certify_sha256"):
        frame[column] = frame[column].astype(object)
    envs = {key: list(rows["env"]) for key, rows in frame.groupby(["run_id", "seed"], sort=False)}
    for index, row in frame[old].iterrows():
        sha256 = recorded_sha256(str(row["task"]), "certify")
        try:
            protocol = Protocol.parse(str(row["protocol"]), envs[(row["run_id"], row["seed"])])
        except PbviError:
            continue
        if not sha256 or protocol.hash != str(row["protocol_hash"]):
            continue
        protocol = dataclasses.replace(protocol, certify_sha256=sha256)
        frame.at[index, "protocol"] = protocol.describe()
        frame.at[index, "protocol_hash"] = protocol.hash
        frame.at[index, "certify_sha256"] = sha256
    return frame


def _fill_protocol(frame: pd.DataFrame) -> pd.DataFrame:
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

_BOUND_COLUMNS_SINCE = 3
"""The schema version that brought `paper_bound_lambda`, `cert_valid` and `cert_invalid_reason`."""
_BOUND_COLUMNS = (
    "schema_version", "policy", "config", "overrides", "nll_paper_units", "paper_bound", "paper_bound_lambda",
    "paper_bound_holds", "paper_bound_margin", "cert_bound", "cert_valid", "cert_invalid_reason",
    "cert_bound_holds",
)  # fmt: skip


def _empty(value: Any) -> bool:
    return (
        value is None
        or (isinstance(value, str) and value == "")
        or (not isinstance(value, str) and pd.isna(value))
    )


def _cell_number(value: Any, column: str) -> float | None:
    """A numeric cell as read or as text; None when empty."""
    if _empty(value):
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise PbviError(f"column {column!r} holds {value!r}, not a number") from None


def _cell_text(value: Any) -> str:
    return "" if _empty(value) else str(value)


def _overrides(text: str) -> dict[str, Any]:
    """`likelihood_weight=1000000.0;epochs=300` -> typed values (`format_overrides` wrote `str(value)`)."""
    values: dict[str, Any] = {}
    for token in text.split(";"):
        key, equals, value = token.partition("=")
        if not equals:
            continue  # `quick` of schema 1
        try:
            values[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            values[key] = value
    return values


def _legacy_config(policy: str, config: str, overrides: str) -> dict[str, Any] | None:
    """The resolved config of an old row of a built-in learner, from its `config` and `overrides`.

    The committed config file decides (`policies.load_config`, the values of today: the named
    configs C1-C3 have not changed). None for a plug-in, the expert, or a config that no longer
    resolves (a config file that is gone, a key that was renamed).
    """
    if policy not in LEARNER_NAMES:
        return None
    from pbvi_bench import policies  # torch: only for rows of an older schema

    named = None if config in ("", "default") else config
    try:
        return policies.load_config(policy, named, _overrides(overrides))
    except PbviError:
        return None


def _bound_cells(row: Mapping[str, Any], configs: dict[tuple[str, str, str], Any]) -> dict[str, Any]:
    """The schema-3 cells of one older row: λ and the paper bound's comparison; certificate validity."""
    from pbvi_bench.policies.caveats import UNKNOWN_CAVEAT, invalid_reason, learner_caveats

    key = (_cell_text(row["policy"]), _cell_text(row["config"]), _cell_text(row["overrides"]))
    if key not in configs:
        configs[key] = _legacy_config(*key)
    config = configs[key]
    cells: dict[str, Any] = {}
    bound = _cell_number(row["paper_bound"], "paper_bound")
    if bound is not None:
        nll = _cell_number(row["nll_paper_units"], "nll_paper_units")
        weight = config.get("likelihood_weight") if config is not None else None
        # an unknown λ leaves holds and margin empty: the old comparison may have mixed units
        cells.update(paper_bound_lambda=np.nan, paper_bound_holds=np.nan, paper_bound_margin=np.nan)
        if weight is not None:
            cells["paper_bound_lambda"] = float(weight)
        if weight is not None and nll is not None:
            comparison = compare_paper_bound(bound, nll, float(weight))
            cells.update(paper_bound_holds=comparison.holds, paper_bound_margin=comparison.margin)
    if _cell_number(row["cert_bound"], "cert_bound") is not None:
        caveats = learner_caveats(key[0], config or {}) if key[0] in LEARNER_NAMES else [UNKNOWN_CAVEAT]
        cells.update(cert_valid=not caveats, cert_invalid_reason=invalid_reason(caveats) or np.nan)
        if caveats:
            cells["cert_bound_holds"] = np.nan
    return cells


def _fill_bound_columns(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows of schema 1 or 2 get λ, the paper bound's comparison and the certificate's validity.

    Those rows compared the λ-scaled paper bound with the unscaled NLL; here `paper_bound_lambda`
    is the row's config's λ, and holds and margin are `bounds.compare_paper_bound` of the stored
    `paper_bound` and `nll_paper_units` (unchanged at λ = 1; empty where λ is unknown). Where a
    row has a certificate, `cert_valid` is false with the learner's caveats (every built-in
    learner has some; a plug-in's are unknown) and `cert_bound_holds` is emptied. Other cells
    stay as they were.
    """
    if any(column not in frame for column in _BOUND_COLUMNS):
        return frame
    versions = pd.to_numeric(frame["schema_version"].replace("", np.nan), errors="coerce")
    old = versions < _BOUND_COLUMNS_SINCE
    if not old.any():
        return frame
    frame = frame.copy()
    written = _BOUND_COLUMNS[6:]
    numeric = [c for c in written if pd.api.types.is_float_dtype(frame[c])]  # rows as read, not text cells
    for column in written:
        frame[column] = frame[column].astype(object)  # booleans, numbers and text beside NaN
    configs: dict[tuple[str, str, str], Any] = {}
    for position in np.flatnonzero(old.to_numpy()):
        for column, value in _bound_cells(frame.iloc[position], configs).items():
            frame.iloc[position, frame.columns.get_loc(column)] = value
    for column in numeric:
        if column not in BOOLEAN_COLUMNS and column != "cert_invalid_reason":
            frame[column] = pd.to_numeric(frame[column])
    return frame


def migrate_text(path: Path, text: str) -> str:
    """A leaderboard file's text in the current schema version (unchanged when it already is).

    Every recorded cell keeps its exact text, except the ones schema 3 corrects: the paper
    bound's `paper_bound_holds` and `paper_bound_margin` (recomputed with λ) and the
    `cert_bound_holds` of an invalid certificate (emptied). The new columns get what the old rows
    determine (`fill_legacy`) and are empty where nothing does (`policy_hash`, `failure`, `returns`).
    """
    version, header, records = _records(path, text)
    if version == SCHEMA_VERSION:
        return text
    frame = pd.DataFrame(records, columns=header, dtype=object)
    for column in COLUMNS:
        if column not in frame:
            frame[column] = ""
    frame["schema_version"] = str(version)  # what `fill_legacy` fills depends on it
    try:
        frame = fill_legacy(frame.replace({"protocol_hash": {"": np.nan}}))
    except PbviError as error:
        raise PbviError(f"{path}: {error}") from None
    frame["schema_version"] = str(SCHEMA_VERSION)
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


def aggregate(frame: pd.DataFrame, metric: str, *, seed: int = 0) -> pd.DataFrame:
    """Aggregate a metric of leaderboard rows across seeds: `stats.aggregate` on the schema.

    What only the schema knows happens here: the metric must be a numeric column of the schema,
    and schema-1 rows get the protocol they determine (`fill_legacy`); `stats.aggregate` then
    pools each (task, env, policy, config, config_hash, protocol_hash) group (and `source`, for
    rows of several folders from `read_many`), each seed counting once.

    Args:
        frame: leaderboard rows (`read` or `read_many`).
        metric: a numeric column of the schema (`NUMERIC_COLUMNS`).
        seed: seed of the bootstrap intervals (used only for more than 6 seeds).

    Returns:
        One row per group, as `stats.aggregate` gives it: `seeds`, `n`, `mean`, `ci_low`,
        `ci_high` (exact 95% percentile bootstrap for n <= 6), `iqm` (n >= 5) and `rank` within
        (task, env, protocol_hash), sorted by task, env (numbers in names by value), protocol and rank.

    Raises:
        PbviError: a text or unknown metric.
    """
    if metric not in NUMERIC_COLUMNS:
        raise unknown_name("metric", metric, NUMERIC_COLUMNS)
    return stats.aggregate(fill_legacy(frame), metric, seed=seed)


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
