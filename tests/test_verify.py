"""`pbvi-bench verify`: a row re-run from what it records reproduces, and a changed one is caught."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from pbvi_bench import harness
from pbvi_bench.cli import app
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import csv_path, read
from pbvi_bench.verify import verify_run

TASK = "pbvi/Swimmer-v0"


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    folder = tmp_path_factory.mktemp("board")
    spec = harness.RunSpec(TASK, "dnn", overrides={"epochs": 2}, shifts=("pbvi/SwimmerHeavy-v0",), episodes=2,
                           seeds=(1,), out_dir=str(folder / "runs"), leaderboard_dir=str(folder), progress=False)  # fmt: skip
    harness.run(spec)
    return folder


def _run_id(folder) -> str:
    return str(read(folder, TASK)["run_id"].iloc[0])


def test_a_row_rebuilt_from_its_columns_reproduces_exactly(board):
    outcome = verify_run(board, TASK, _run_id(board), 1)
    assert outcome.exact and outcome.envs == (TASK, "pbvi/SwimmerHeavy-v0")
    assert outcome.compared >= 12  # returns, their mean, NLLs, RMSE, the held-out bound, on both envs


def test_a_changed_value_is_named_with_its_size(tmp_path, board):
    path = csv_path(board, TASK)
    frame = pd.read_csv(path)
    frame.loc[1, "return_mean"] += 0.25
    copy = tmp_path / "copy"
    copy.mkdir()
    frame.to_csv(csv_path(copy, TASK), index=False)
    outcome = verify_run(copy, TASK, _run_id(board), 1)
    assert [(d.env, d.column) for d in outcome.differences] == [("pbvi/SwimmerHeavy-v0", "return_mean")]
    assert outcome.differences[0].largest == pytest.approx(0.25)
    assert outcome.reasons  # what differs between then and now, even if only the machine
    result = CliRunner().invoke(app, ["verify", "--task", TASK, "--run-id", _run_id(board), "--seed", "1",
                                      "--leaderboard", str(copy)])  # fmt: skip
    assert (
        result.exit_code == 1 and "pbvi/SwimmerHeavy-v0 return_mean: largest difference 0.25" in result.output
    )


def test_a_row_records_its_machine_and_a_difference_names_both(tmp_path, board):
    from pbvi_bench.provenance import machine_text

    frame = pd.read_csv(csv_path(board, TASK))
    assert set(frame["machine"]) == {machine_text()}
    assert "torch thread" in machine_text() and "family" in machine_text()  # the CPU's family and model
    frame.loc[1, "return_mean"] += 0.25
    reasons = {}
    for label, recorded in (("other", "x86_64; Some CPU; GenuineIntel family 6 model 143; AVX512; 1 torch thread"),
                            ("unrecorded", float("nan"))):  # fmt: skip
        copy = tmp_path / label
        copy.mkdir()
        frame.assign(machine=recorded).to_csv(csv_path(copy, TASK), index=False)
        reasons[label] = verify_run(copy, TASK, _run_id(board), 1).reasons
    assert (
        f"made on x86_64; Some CPU; GenuineIntel family 6 model 143; AVX512; 1 torch thread, re-run on {machine_text()}"
        in reasons["other"]
    )
    assert any("does not record its machine" in reason for reason in reasons["unrecorded"])


def test_rows_that_cannot_be_rebuilt_are_refused_in_one_line(tmp_path, board):
    with pytest.raises(PbviError, match="no rows of run 'nope' seed 1"):
        verify_run(board, TASK, "nope", 1)
    frame = pd.read_csv(csv_path(board, TASK))
    frame["protocol_hash"] = "000000000000"
    copy = tmp_path / "copy"
    copy.mkdir()
    frame.to_csv(csv_path(copy, TASK), index=False)
    result = CliRunner().invoke(app, ["verify", "--task", TASK, "--run-id", _run_id(board), "--seed", "1",
                                      "--leaderboard", str(copy)])  # fmt: skip
    assert result.exit_code == 2 and "cannot be rebuilt from its row" in result.output
    assert "Traceback" not in result.output


def test_a_pbb_row_made_before_candidate_files_is_verified_at_its_commit():
    from pathlib import Path

    from pbvi_bench.verify import spec_of

    frame = read(Path(__file__).resolve().parents[1] / "leaderboard", TASK)
    rows = frame[
        (frame["policy"] == "pbb") & (frame["config"] == "f-quad-prior-50") & (frame["overrides"].isna())
    ]
    rows = rows[(rows["run_id"] == rows["run_id"].iloc[0]) & (rows["seed"] == rows["seed"].iloc[0])]
    with pytest.raises(PbviError) as error:
        spec_of(rows, out_dir="runs")
    assert "made before candidate files, when K was the config's prior_std_grid_size" in str(error.value)
    assert f"verify them at their commit {rows['git_commit'].iloc[0]}" in str(error.value)
