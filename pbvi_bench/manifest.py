"""The data folder's manifest: where it is, reading it (with a clear error for a damaged one), recording an entry.

`manifest.json` maps each task to its entry: the files of its splits with their SHA-256, the
expert, the env spec, the score references and the package versions of the collection.
"""

from __future__ import annotations

import builtins
import json
import os
from pathlib import Path
from typing import Any

from pbvi_bench.errors import PbviError

FORMAT_VERSION = 1


DEFAULT_DATA_DIR = Path(__file__).resolve().parent / "data" / "datasets"


def data_dir() -> Path:
    """The data folder in use: `$PBVI_DATA_DIR` if set, else the one shipped in the package."""
    return Path(os.environ.get("PBVI_DATA_DIR") or DEFAULT_DATA_DIR)


def read_manifest(folder: Path | None = None) -> dict[str, Any]:
    """The manifest of a data folder (`{"format_version": 1, "datasets": {task_id: entry}}`).

    Args:
        folder: the data folder; None for the one in use (`data_dir()`).

    Returns:
        The parsed manifest; each entry of `datasets` is an object with a `files` object that maps
        a split to an object holding at least its `path` and `sha256` strings.

    Raises:
        PbviError: when the manifest is missing, unreadable, not UTF-8 JSON, of an unsupported
            `format_version`, or not of that shape; the message names the file.
    """
    path = (folder or data_dir()) / "manifest.json"
    if not path.exists():
        raise PbviError(
            f"no dataset manifest at {str(path)!r}; set PBVI_DATA_DIR to a pbvi-bench data folder"
        )
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as error:
        raise PbviError(
            f"dataset manifest {str(path)!r} cannot be read: {error.strerror or error}"
        ) from error
    except UnicodeDecodeError as error:
        raise PbviError(
            f"dataset manifest {str(path)!r} is not UTF-8 text (byte {error.start}); it must be a JSON object"
        ) from error
    except json.JSONDecodeError as error:
        raise PbviError(
            f"dataset manifest {str(path)!r} is not valid JSON: {error.msg} at line {error.lineno} "
            f"column {error.colno}"
        ) from error
    if not isinstance(manifest, dict):
        raise PbviError(
            f"dataset manifest {str(path)!r} must hold a JSON object, got a JSON {_json_kind(manifest)}"
        )
    if manifest.get("format_version") != FORMAT_VERSION:
        raise PbviError(
            f"{path}: unsupported dataset format_version {manifest.get('format_version')!r}; "
            f"supported: [{FORMAT_VERSION}]"
        )
    _check_manifest_shape(path, manifest)
    return manifest


_MISSING = object()
"""Stands for a key that a manifest lacks."""


def _json_kind(value: object) -> str:
    """The JSON type name of a parsed value, for messages: object, array, string, number, ..."""
    if isinstance(value, dict):
        return "object"
    if isinstance(value, builtins.list):
        return "array"
    if isinstance(value, str):
        return "string"
    if isinstance(value, bool):
        return "boolean"
    if value is None:
        return "null"
    return "number"


def _check_manifest_shape(path: Path, manifest: dict[str, Any]) -> None:
    """A `PbviError` naming the manifest and the first key whose value has the wrong JSON type."""

    def expect(keys: tuple[str, ...], value: object, kind: str) -> None:
        if value is _MISSING or _json_kind(value) != kind:
            where = "".join(f"[{json.dumps(key)}]" for key in keys)
            found = "nothing" if value is _MISSING else f"a JSON {_json_kind(value)}"
            raise PbviError(f"dataset manifest {str(path)!r}: {where} must be a JSON {kind}, got {found}")

    entries = manifest.get("datasets", _MISSING)
    expect(("datasets",), entries, "object")
    for task_id, entry in entries.items():
        expect(("datasets", task_id), entry, "object")
        files = entry.get("files", _MISSING)
        expect(("datasets", task_id, "files"), files, "object")
        for split, file in files.items():
            expect(("datasets", task_id, "files", split), file, "object")
            for key in ("path", "sha256"):
                expect(("datasets", task_id, "files", split, key), file.get(key, _MISSING), "string")


def record_entry(task_id: str, entry: dict[str, Any], folder: Path | None = None) -> None:
    """Put a task's entry into a data folder's manifest, replacing its old one.

    A folder without a readable manifest gets a new one. The manifest is written beside the old
    one and renamed over it, so a reader never sees half of it.

    Args:
        task_id: the task the entry is for.
        entry: its manifest entry; `files` maps each split to `write_split`'s record.
        folder: the data folder; None for the one in use (`data_dir()`).
    """
    folder = folder or data_dir()
    try:
        manifest = read_manifest(folder)
    except PbviError:
        manifest = {"format_version": FORMAT_VERSION, "datasets": {}}
    manifest["datasets"][task_id] = entry
    tmp = folder / f"manifest.json.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, folder / "manifest.json")
