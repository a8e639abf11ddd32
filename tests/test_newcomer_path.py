"""The README's "Your own policy, ranked against the reference": write a plug-in, score it, rank it, compare it.

The commands are the walk-through's, with small settings (2 episodes, no shifts) and a small
reference folder: the committed Swimmer rows of dnn, bvi and the expert on the nominal env.
"""

from __future__ import annotations

import csv
from pathlib import Path

from typer.testing import CliRunner

from pbvi_bench.cli import app

runner = CliRunner()
COMMITTED = Path(__file__).resolve().parents[1] / "leaderboard" / "Swimmer-v0.csv"
REFERENCE_PROTOCOL = "be75b3123933"  # the committed full-protocol rows of Swimmer (10 episodes, 8 envs)

PLUGIN = """\
import numpy as np


class MyPolicy:
    name = "mine"

    def act(self, observations):
        return np.zeros((len(observations), 2), dtype=np.float32)
"""


def _small_reference(folder: Path) -> None:
    """A copy of the committed Swimmer rows of dnn, bvi and the expert on the nominal env, full protocol."""
    folder.mkdir()
    with open(COMMITTED, encoding="utf-8", newline="") as source:
        reader = csv.DictReader(source)
        kept = [
            row
            for row in reader
            if row["env"] == "pbvi/Swimmer-v0"
            and row["policy"] in ("dnn", "bvi", "expert")
            and row["protocol_hash"] == REFERENCE_PROTOCOL
        ]
        columns = reader.fieldnames
    with open(folder / COMMITTED.name, "w", encoding="utf-8", newline="") as target:
        writer = csv.DictWriter(target, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(kept)


def test_your_policy_scored_ranked_and_compared_against_the_reference(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "my_policy.py").write_text(PLUGIN)
    _small_reference(tmp_path / "leaderboard")
    narrow = {"COLUMNS": "80"}

    run = runner.invoke(
        app,
        ["run", "--policy", "my_policy.py:MyPolicy", "--task", "pbvi/Swimmer-v0", "--seeds", "0,1,2",
         "--episodes", "2", "--shifts", "none"],
        env=narrow,
    )  # fmt: skip
    assert run.exit_code == 0, run.output
    assert "mine (default) on pbvi/Swimmer-v0" in run.stdout
    assert (
        "note: not the reference protocol" in run.stdout
        and "episodes=2 (reference: episodes=100)" in run.stdout
    )
    assert (tmp_path / "runs" / "leaderboard" / "Swimmer-v0.csv").exists()

    board = runner.invoke(app, ["leaderboard", "--against", "leaderboard"], env=narrow)
    assert board.exit_code == 0, board.output
    tables = [line for line in board.stdout.splitlines() if not line.startswith(("protocol ", "source: "))]
    assert all(len(line) <= 80 for line in tables), board.stdout
    assert "source: reference = leaderboard, yours = runs/leaderboard" in board.stdout
    rows = {
        cells[2]: cells
        for cells in (line.split() for line in tables)
        if cells[:1] in (["yours"], ["reference"])
    }
    # three identical seeds of a deterministic plug-in: one value, no interval, no rank; ranked apart
    assert rows["mine"][0] == "yours" and rows["mine"][4:] == ["1/3", "2.61", "-", "-"]
    assert rows["dnn"][-1] == "1" and rows["expert"][4] == "1/5"
    assert f"protocol {REFERENCE_PROTOCOL}: train[config];episodes=10;envs=8" in board.stdout

    compare = runner.invoke(
        app,
        ["compare", "mine", "dnn", "--against", "leaderboard", "--task", "pbvi/Swimmer-v0", "--over", "tasks",
         "--reps", "2000", "--csv", "mine-vs-dnn.csv"],
    )  # fmt: skip
    assert compare.exit_code == 0, compare.output
    a, b = "mine default (runs/leaderboard)", "dnn default (reference:leaderboard)"
    assert f"P({a} > {b}) = 0.00 [0.00, 0.00]" in compare.stdout
    assert f"{a}: 1 runs, {b}: 5 runs" in compare.stdout
    assert "warning: on Swimmer-v0" in compare.stdout and "episodes=2 vs episodes=10" in compare.stdout
    with open("mine-vs-dnn.csv", encoding="utf-8") as handle:
        assert next(csv.DictReader(handle))["p"] == "0.0"

    report = runner.invoke(app, ["report", "--against", "leaderboard"])
    assert report.exit_code == 0, report.output
    text = (tmp_path / "runs" / "leaderboard" / "REPORT.md").read_text(encoding="utf-8")
    assert "| mine (runs/leaderboard) | default | 3 × 2 | 2.61 (same for 3 seeds) |" in text
    assert not (tmp_path / "leaderboard" / "REPORT.md").exists()
