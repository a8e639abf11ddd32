"""Shared fixtures: a private model cache, a quiet MuJoCo, and a pbb candidate file taken as committed."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import pytest
from candidate_files import candidate_text

os.environ.setdefault("MUJOCO_GL", "disable")
warnings.filterwarnings("ignore", message=".*settotalmass.*")


@pytest.fixture(autouse=True)
def _no_inherited_width(monkeypatch):
    """Tables are drawn as when piped, whatever `COLUMNS` the shell (or a test worker) exports."""
    monkeypatch.delenv("COLUMNS", raising=False)
    monkeypatch.delenv("LINES", raising=False)


@pytest.fixture(autouse=True)
def _private_model_cache(tmp_path_factory, monkeypatch):
    """Generated model files go to a per-session folder, never to the user's cache."""
    monkeypatch.setenv("PBVI_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "model-cache"))


@pytest.fixture
def commit_candidates(tmp_path, monkeypatch):
    """`commit_candidates(task, entries, seed=0)`: write a task's pbb candidate file as if committed.

    Each entry is (config, set, loss, monte_carlo). The file replaces the task's committed one
    (`pbb_candidates.candidates_path`) for the test, and its bytes now are the committed ones:
    an edit after the call is an uncommitted change. The checkout reads as a git one with
    uncommitted changes, inside a git checkout or not (so the rule's choice is not kept across
    runs). Returns the file's path.
    """
    from pbvi_bench.harness import registration
    from pbvi_bench.policies import pbb_candidates

    folder = tmp_path / "committed-candidates"
    folder.mkdir()
    committed: dict[Path, bytes] = {}
    monkeypatch.setattr(pbb_candidates, "CANDIDATES_DIR", folder)
    monkeypatch.setattr(
        registration, "committed_bytes", lambda path, root=None: committed.get(Path(path).resolve())
    )
    monkeypatch.setattr(registration, "git_commit", lambda: "0" * 40 + "+dirty")

    def commit(task: str, entries: list[tuple[str, dict, str, str]], seed: int = 0) -> Path:
        path = pbb_candidates.candidates_path(task)
        path.write_text(candidate_text(task, entries, seed))
        committed[path.resolve()] = path.read_bytes()
        return path

    return commit
