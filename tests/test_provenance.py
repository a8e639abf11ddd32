"""The commit recorded with every row: `+dirty` marks changed code, not changed results."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from pbvi_bench.provenance import git_commit


def _git(root: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-c", "user.name=test", "-c", "user.email=test@example.invalid", *args],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    (tmp_path / "pbvi_bench").mkdir()
    (tmp_path / "pbvi_bench" / "metrics.py").write_text("SCALE = 1\n")
    (tmp_path / "leaderboard").mkdir()
    (tmp_path / "leaderboard" / "Swimmer-v0.csv").write_text("run_id\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "initial")
    return tmp_path


def test_clean_checkout_records_the_bare_commit(checkout: Path) -> None:
    assert git_commit(checkout) == _git(checkout, "rev-parse", "HEAD")


def test_new_leaderboard_rows_do_not_make_the_checkout_dirty(checkout: Path) -> None:
    (checkout / "leaderboard" / "Swimmer-v0.csv").write_text("run_id\n20261215-000000-abcdef\n")
    assert git_commit(checkout) == _git(checkout, "rev-parse", "HEAD")


def test_changed_code_makes_the_checkout_dirty(checkout: Path) -> None:
    (checkout / "pbvi_bench" / "metrics.py").write_text("SCALE = 2\n")
    assert git_commit(checkout) == _git(checkout, "rev-parse", "HEAD") + "+dirty"


def test_outside_a_checkout_the_commit_is_unknown(tmp_path: Path) -> None:
    assert git_commit(tmp_path) == "unknown"


def test_committed_bytes_are_heads_not_the_working_trees(checkout: Path) -> None:
    from pbvi_bench.provenance import committed_bytes

    source = checkout / "pbvi_bench" / "metrics.py"
    source.write_text("SCALE = 2\n")
    assert committed_bytes(source, checkout) == b"SCALE = 1\n"
    (checkout / "new.toml").write_text("k = 1\n")
    assert committed_bytes(checkout / "new.toml", checkout) is None  # never committed
    assert committed_bytes(source, checkout.parent / "elsewhere") is None  # outside a checkout
