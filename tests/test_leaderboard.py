"""Leaderboard: schema, atomic locked appends, strict reading, aggregation."""

from __future__ import annotations

import csv
import io
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pbvi_bench import leaderboard, stats
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import COLUMNS, ScoreResult, aggregate, append_rows, completed, csv_path, read

REPO = Path(__file__).resolve().parent.parent


def row(
    seed: int, value: float, policy: str = "dnn", env: str = "pbvi/Swimmer-v0", run_id: str = "r1"
) -> dict:
    return {"run_id": run_id, "task": "pbvi/Swimmer-v0", "env": env, "policy": policy, "config": "default",
            "config_hash": "abc", "protocol_hash": "p1", "trained": True, "seed": seed, "return_mean": value,
            "cert_bound_holds": value > 0}  # fmt: skip


def test_rows_round_trip_with_the_schema(tmp_path):
    append_rows(tmp_path, "pbvi/Swimmer-v0", [row(0, 1.5), row(1, -2.0)])
    frame = read(tmp_path, "pbvi/Swimmer-v0")
    assert list(frame.columns) == list(COLUMNS)
    assert frame["return_mean"].tolist() == [1.5, -2.0]
    assert frame["cert_bound_holds"].tolist() == [True, False]
    assert frame["paper_bound"].isna().all()  # empty cells are "not applicable", not zero
    assert csv_path(tmp_path, "pbvi/Swimmer-v0").name == "Swimmer-v0.csv"


def test_score_result_fields_are_the_columns():
    result = ScoreResult(run_id="r", time="t", task="pbvi/Swimmer-v0", env="pbvi/Swimmer-v0", env_role="nominal",
                         shift_value=1.0, policy="dnn", config="default", overrides="", config_hash="h", seed=0, episodes=1,
                         failed_episodes=0, return_mean=1.0, return_std=0.0, normalized_score=None,
                         score_reference=None)  # fmt: skip
    assert tuple(result.to_dict()) == COLUMNS
    assert ScoreResult.from_dict(result.to_dict()) == result


def test_unknown_columns_and_missing_ids_are_refused(tmp_path):
    with pytest.raises(PbviError, match="unknown columns \\['reward'\\]"):
        append_rows(tmp_path, "pbvi/Swimmer-v0", [{**row(0, 1.0), "reward": 3}])
    with pytest.raises(PbviError, match="lacks 'run_id'"):
        append_rows(tmp_path, "pbvi/Swimmer-v0", [{**row(0, 1.0), "run_id": ""}])
    assert not csv_path(tmp_path, "pbvi/Swimmer-v0").exists()


def test_a_malformed_file_names_the_line(tmp_path):
    path = append_rows(tmp_path, "pbvi/Swimmer-v0", [row(0, 1.0), row(1, 2.0)])
    lines = path.read_text().splitlines()
    lines[2] = lines[2] + ",extra"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PbviError, match=r"Swimmer-v0.csv:3: .* fields, expected"):
        read(tmp_path)
    with pytest.raises(PbviError, match=r"Swimmer-v0.csv:3"):
        append_rows(tmp_path, "pbvi/Swimmer-v0", [row(2, 3.0)])  # refuses to extend it
    path.write_text("run_id,task\n")
    with pytest.raises(PbviError, match=r"Swimmer-v0.csv:1: header does not match"):
        read(tmp_path)


def test_a_non_numeric_cell_names_its_line(tmp_path):
    path = append_rows(tmp_path, "pbvi/Swimmer-v0", [row(0, 1.0), row(1, 2.0)])
    path.write_text(path.read_text().replace("2.0", "lots", 1))
    with pytest.raises(PbviError, match=r"Swimmer-v0.csv:3: column 'return_mean' is not numeric"):
        read(tmp_path)


def test_a_crash_during_append_leaves_the_file_as_it_was(tmp_path, monkeypatch):
    path = append_rows(tmp_path, "pbvi/Swimmer-v0", [row(0, 1.0)])
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        append_rows(tmp_path, "pbvi/Swimmer-v0", [row(1, 2.0)])
    assert path.read_bytes() == before


def _append_many(args: tuple[str, int]) -> None:
    folder, worker = args
    for i in range(10):
        append_rows(folder, "pbvi/Swimmer-v0", [row(i, float(worker), run_id=f"w{worker}")])


@pytest.mark.slow
def test_concurrent_appends_lose_no_row(tmp_path):
    with multiprocessing.get_context("spawn").Pool(8) as pool:
        pool.map(_append_many, [(str(tmp_path), w) for w in range(8)])
    frame = read(tmp_path)
    assert len(frame) == 80
    assert sorted(frame.groupby("run_id").size().tolist()) == [10] * 8


@pytest.mark.slow
def test_eight_concurrent_runs_write_every_row(tmp_path):
    board = tmp_path / "board"
    command = [sys.executable, "-m", "pbvi_bench", "run", "--task", "pbvi/Swimmer-v0", "--policy",
               "tests/plugins/toy_policies.py:ZeroPolicy", "--shifts", "none", "--episodes", "1",
               "--leaderboard", str(board), "--out", str(tmp_path / "runs")]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    processes = [
        subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for _ in range(8)
    ]
    outputs = [p.communicate(timeout=600)[0].decode() for p in processes]
    assert [p.returncode for p in processes] == [0] * 8, outputs
    frame = read(board, "pbvi/Swimmer-v0")
    assert len(frame) == 8
    assert frame["run_id"].nunique() == 8


@pytest.mark.slow
def test_a_killed_run_leaves_no_partial_row(tmp_path):
    board = tmp_path / "board"
    append_rows(board, "pbvi/Swimmer-v0", [row(0, 1.0)])
    before = csv_path(board, "pbvi/Swimmer-v0").read_bytes()
    # A SlowZeroPolicy that leaves a mark when it acts: the kill lands inside the rollout (1000 steps
    # of at least 10 ms), however long the start takes on a busy machine.
    started = tmp_path / "rollout-started"
    plugin = tmp_path / "marked_policies.py"
    plugin.write_text(f"""
import pathlib, time
import numpy as np
class MarkedSlowZeroPolicy:
    def act(self, observations):
        pathlib.Path({str(started)!r}).touch()
        time.sleep(0.01)
        return np.zeros((observations.shape[0], 2), dtype=np.float32)
""")
    command = [sys.executable, "-m", "pbvi_bench", "run", "--task", "pbvi/Swimmer-v0", "--policy",
               f"{plugin}:MarkedSlowZeroPolicy", "--shifts", "none", "--episodes", "1",
               "--leaderboard", str(board), "--out", str(tmp_path / "runs")]  # fmt: skip
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600  # only bounds a hang
    while not started.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    in_rollout = started.exists() and process.poll() is None
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert in_rollout, "the run never reached its rollout"
    assert csv_path(board, "pbvi/Swimmer-v0").read_bytes() == before
    assert not [p for p in board.iterdir() if p.suffix == ".tmp"]


def test_aggregate_gives_mean_ci_iqm_and_rank():
    frame = read_rows([row(s, v, "dnn") for s, v in enumerate([1.0, 2.0, 3.0, 4.0, 100.0])]
                      + [row(s, v, "bvi") for s, v in enumerate([5.0, 6.0, 7.0])])  # fmt: skip
    summary = aggregate(frame, "return_mean").set_index("policy")
    assert summary.loc["dnn", "mean"] == pytest.approx(22.0)
    assert summary.loc["dnn", "iqm"] == pytest.approx(3.0)  # trims the 100
    assert np.isnan(summary.loc["bvi", "iqm"])  # fewer than 5 seeds
    assert summary.loc["bvi", "ci_low"] <= 6.0 <= summary.loc["bvi", "ci_high"]
    assert summary.loc["dnn", "rank"] == 1 and summary.loc["bvi", "rank"] == 2
    nll = aggregate(frame.assign(nll_gibbs=frame["return_mean"]), "nll_gibbs").set_index("policy")
    assert nll.loc["bvi", "rank"] == 1  # lower is better


def test_aggregate_refuses_a_text_or_unknown_metric():
    with pytest.raises(PbviError, match="unknown metric 'reward'"):
        aggregate(read_rows([row(0, 1.0)]), "reward")


def test_completed_lists_finished_runs(tmp_path):
    append_rows(tmp_path, "pbvi/Swimmer-v0", [row(0, 1.0), row(3, 1.0)])
    assert completed(tmp_path, "pbvi/Swimmer-v0") == {("dnn", "abc", "p1", 0), ("dnn", "abc", "p1", 3)}
    assert completed(tmp_path, "pbvi/Hopper-v0") == set()


def read_rows(rows: list[dict]):
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        append_rows(folder, "pbvi/Swimmer-v0", rows)
        return leaderboard.read(folder)


def test_aggregate_keeps_protocols_apart():
    reduced = [{**row(s, 10.0 + s), "overrides": "epochs=300", "config_hash": "c300"} for s in range(3)]
    few_episodes = [{**row(s, 50.0 + s), "protocol_hash": "p2"} for s in range(2)]
    frame = read_rows(reduced + few_episodes + [row(0, 100.0)])
    summary = aggregate(frame, "return_mean").set_index(["config_hash", "protocol_hash"])
    assert summary.loc[("c300", "p1"), "mean"] == pytest.approx(11.0)
    assert summary.loc[("c300", "p1"), "seeds"] == 3
    assert summary.loc[("abc", "p2"), "mean"] == pytest.approx(50.5)
    assert (
        summary.loc[("abc", "p1"), "mean"] == pytest.approx(100.0)
        and summary.loc[("abc", "p1"), "seeds"] == 1
    )


# --- statistics: one value per seed, order-independent, nothing from a single value ------------


def test_aggregate_is_the_same_for_any_row_order():
    rng = np.random.default_rng(0)
    rows = [
        {**row(s, float(rng.normal(10 * k, 3)), policy), "run_id": f"r{k}{s}"}
        for k, policy in enumerate(["dnn", "bvi", "ensemble"])
        for s in range(int(rng.integers(2, 9)))
    ]
    rows += [{**row(0, 1.0, "dnn"), "run_id": "again"}]  # a seed run twice
    frame = read_rows(rows)
    reference = aggregate(frame, "return_mean")
    for trial in range(20):
        shuffled = frame.sample(frac=1.0, random_state=trial).reset_index(drop=True)
        result = aggregate(shuffled, "return_mean")
        assert result.equals(reference), trial


def test_each_seed_counts_once():
    frame = read_rows([row(0, 0.0), {**row(0, 2.0), "run_id": "r2"}, row(1, 5.0)])
    summary = aggregate(frame, "return_mean").iloc[0]
    assert summary["mean"] == pytest.approx(3.0)  # mean of the seeds' means 1 and 5, not of 3 rows
    assert (summary["seeds"], summary["n"]) == (2, 2)
    assert (summary["ci_low"], summary["ci_high"]) == (1.0, 5.0)  # exact: resamples {1,1},{1,5},{5,5}


def test_one_seed_gets_no_interval_and_no_rank():
    frame = read_rows([row(0, 5.0, "bvi"), row(0, 1.0, "dnn"), row(1, 2.0, "dnn")])
    summary = aggregate(frame, "return_mean").set_index("policy")
    assert np.isnan(summary.loc["bvi", "ci_low"]) and pd.isna(summary.loc["bvi", "rank"])
    assert summary.loc["dnn", "rank"] == 1


def test_an_untrained_deterministic_policy_counts_as_one_value():
    deterministic = "train[config];episodes=10;envs=1;actions=deterministic"
    expert = [{**row(s, 357.7, "expert"), "trained": False, "protocol": deterministic} for s in range(5)]
    dnn = [{**row(s, 300.0 + s, "dnn"), "protocol": deterministic} for s in range(5)]
    summary = aggregate(read_rows(expert + dnn), "return_mean").set_index("policy")
    assert (summary.loc["expert", "seeds"], summary.loc["expert", "n"]) == (5, 1)
    assert np.isnan(summary.loc["expert", "ci_low"]) and pd.isna(summary.loc["expert", "rank"])
    assert summary.loc["dnn", "n"] == 5 and summary.loc["dnn", "rank"] == 1


def test_rows_of_different_protocols_are_ranked_apart():
    quick = [
        {**row(s, 500.0 + s, "bvi"), "protocol_hash": "p300", "protocol": "train[epochs=300]"}
        for s in range(3)
    ]
    full = [row(s, 300.0 + s, "dnn") for s in range(3)] + [row(s, 200.0 + s, "mcdropout") for s in range(3)]
    summary = aggregate(read_rows(quick + full), "return_mean")
    ranks = dict(zip(summary["policy"], summary["rank"], strict=True))
    # the epochs=300 rows rank first among their own protocol only, never above the full protocol's
    assert ranks == {"bvi": 1, "dnn": 1, "mcdropout": 2}
    # each protocol's list reads as one block: the protocol with more groups first
    assert summary["protocol_hash"].tolist() == ["p1", "p1", "p300"]


def test_a_deterministic_plugin_counts_once_and_a_trained_policy_does_not():
    deterministic = "train[config];episodes=2;envs=1;actions=deterministic"
    plugin = [{**row(s, 20.27, "mine"), "trained": False, "protocol": deterministic} for s in range(3)]
    fitted = [{**row(s, 20.27, "ridge"), "trained": True, "protocol": deterministic} for s in range(3)]
    sampled = [
        {**row(s, 20.27, "noisy"), "trained": False, "protocol": "actions=stochastic"} for s in range(3)
    ]
    summary = aggregate(read_rows(plugin + fitted + sampled), "return_mean").set_index("policy")
    assert (summary.loc["mine", "seeds"], summary.loc["mine", "n"]) == (3, 1)
    assert np.isnan(summary.loc["mine", "ci_low"]) and pd.isna(summary.loc["mine", "rank"])
    assert (summary.loc["ridge", "seeds"], summary.loc["ridge", "n"]) == (3, 3)
    assert (summary.loc["noisy", "seeds"], summary.loc["noisy", "n"]) == (3, 3)


def test_envs_sort_by_the_numbers_in_their_names():
    envs = [
        "pbvi/SwimmerTorso10-v0",
        "pbvi/SwimmerTorso6-v0",
        "pbvi/SwimmerTorso1.5-v0",
        "pbvi/SwimmerTorso2-v0",
    ]
    frame = read_rows([row(s, 1.0, env=env) for env in envs for s in range(2)])
    assert aggregate(frame, "return_mean")["env"].tolist() == [
        "pbvi/SwimmerTorso1.5-v0", "pbvi/SwimmerTorso2-v0", "pbvi/SwimmerTorso6-v0", "pbvi/SwimmerTorso10-v0",
    ]  # fmt: skip


def test_several_folders_rank_together_with_the_reference_marked(tmp_path):
    append_rows(tmp_path / "mine", "pbvi/Swimmer-v0", [row(0, 9.0), row(1, 11.0)])
    append_rows(tmp_path / "ref", "pbvi/Swimmer-v0", [row(0, 1.0), row(1, 3.0)])
    frame = leaderboard.read_many([tmp_path / "mine"], references=[tmp_path / "ref"])
    summary = aggregate(frame, "return_mean").set_index("source")
    assert summary.loc[str(tmp_path / "mine"), "rank"] == 1
    assert summary.loc[f"reference:{tmp_path / 'ref'}", "rank"] == 2


# --- the statistics are pbvi_bench.stats; the leaderboard adds the schema ----------------------


def test_the_leaderboard_re_exports_the_statistics_of_stats():
    for name in ("seed_values", "natural_key", "GROUP_KEYS", "HIGHER_IS_BETTER", "LOWER_IS_BETTER"):
        assert getattr(leaderboard, name) is getattr(stats, name), name


def test_aggregate_is_stats_aggregate_once_legacy_rows_have_their_protocol():
    legacy = [{**row(s, float(s)), "protocol_hash": None, "episodes": 10} for s in range(3)]
    frame = read_rows(legacy + [row(s, 5.0 + s) for s in range(2)])
    result = aggregate(frame, "return_mean")
    assert result["protocol_hash"].notna().all() and len(result) == 2
    assert result.equals(stats.aggregate(leaderboard.fill_legacy(frame), "return_mean"))


def test_stats_depends_on_neither_the_leaderboard_nor_the_metrics():
    code = (
        "import sys, pbvi_bench.stats\n"
        "assert not {'pbvi_bench.leaderboard', 'pbvi_bench.metrics', 'pbvi_bench.aggregates'} & set(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --- schema versions ---------------------------------------------------------------------------


def _schema_1_file(folder: Path) -> Path:
    header = leaderboard.SCHEMAS[1]
    values = {"run_id": "old", "task": "pbvi/Swimmer-v0", "env": "pbvi/Swimmer-v0", "policy": "dnn", "config": "default",
              "overrides": "epochs=300", "config_hash": "abc", "seed": "0", "episodes": "10", "failed_episodes": "0",
              "return_mean": "12.5", "validation_steps": "10000"}  # fmt: skip
    path = folder / "Swimmer-v0.csv"
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(",".join(header) + "\n" + ",".join(values.get(c, "") for c in header) + "\n")
    return path


def test_an_old_schema_is_read_with_the_new_columns_empty(tmp_path):
    _schema_1_file(tmp_path)
    frame = read(tmp_path, "pbvi/Swimmer-v0")
    assert list(frame.columns) == list(COLUMNS)
    assert frame["schema_version"].tolist() == [1] and frame["protocol_hash"].isna().all()
    assert frame["return_mean"].tolist() == [12.5]
    # a text column the file lacks reads as text (object), as a present one does, and a numeric one as a number
    assert frame["machine"].dtype == object and frame["protocol_hash"].dtype == object
    assert frame["cert_effective_steps"].dtype == float


def test_an_append_migrates_an_old_file_keeping_every_cell(tmp_path):
    path = _schema_1_file(tmp_path)
    old_line = next(csv.reader(path.read_text().splitlines()[1:]))
    append_rows(tmp_path, "pbvi/Swimmer-v0", [row(1, 2.0)])
    frame = read(tmp_path, "pbvi/Swimmer-v0")
    assert frame["schema_version"].tolist() == [leaderboard.SCHEMA_VERSION] * 2
    cells = dict(zip(leaderboard.SCHEMAS[1], old_line, strict=True))
    migrated = next(csv.reader(path.read_text().splitlines()[1:]))
    assert {c: migrated[COLUMNS.index(c)] for c in cells} == cells  # "10000" stays "10000", not "10000.0"
    assert frame["protocol"].iloc[0].startswith("train[epochs=300];episodes=10;envs=1")
    assert frame["trained"].iloc[0] is True or frame["trained"].iloc[0] == True  # noqa: E712
    assert pd.isna(frame["returns"].iloc[0])  # per-episode returns were never stored: unknown
    assert leaderboard.migrate(tmp_path) == []


def test_a_newer_schema_is_named_and_junk_is_refused(tmp_path):
    path = tmp_path / "Swimmer-v0.csv"
    path.write_text(",".join([*COLUMNS, "new_metric"]) + "\n" + ",".join(["4", *[""] * len(COLUMNS)]) + "\n")
    with pytest.raises(
        PbviError, match="cannot read leaderboard schema version '4'; this pbvi-bench reads versions 1, 2, 3"
    ):
        read(tmp_path, "pbvi/Swimmer-v0")
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(PbviError, match="not a UTF-8 text file"):
        read(tmp_path, "pbvi/Swimmer-v0")
    with pytest.raises(PbviError, match="not a UTF-8 text file"):
        append_rows(tmp_path, "pbvi/Swimmer-v0", [row(0, 1.0)])


# A schema-2 file: bvi C1 and C2 rows with the paper bound and a certificate, as the harness wrote
# them before schema 3 (holds and margin compared the λ-scaled bound with the unscaled NLL).
C2_BOUND = "6943448.0"  # 1e6 * 6.443 + (100 + 1e6) / 2 + (KL + ln 10) / N, about
V2_ROWS = [
    {"config": "C1", "nll_paper_units": "6.44", "paper_bound": "56.96", "paper_bound_holds": "true",
     "paper_bound_margin": "50.52", "cert_bound": "0.5", "cert_risk_val": "0.3", "cert_bound_holds": "true",
     "cert_gap": "0.2"},
    {"config": "C2", "nll_paper_units": "6.4430", "paper_bound": C2_BOUND, "paper_bound_holds": "true",
     "paper_bound_margin": "6943441.557", "cert_bound": "0.5", "cert_risk_val": "0.3", "cert_bound_holds": "true",
     "cert_gap": "0.2"},
    # λ·NLL = 7e6 > bound: the old comparison (7 ≤ 6.94e6) held, the scaled one does not
    {"config": "C2", "nll_paper_units": "7.0", "paper_bound": C2_BOUND, "paper_bound_holds": "true",
     "paper_bound_margin": "6943441.0", "cert_bound": "", "cert_risk_val": "", "cert_bound_holds": "",
     "cert_gap": ""},
    {"config": "C2", "overrides": "likelihood_weight=1.0", "nll_paper_units": "6.5", "paper_bound": "57.0",
     "paper_bound_holds": "true", "paper_bound_margin": "50.5"},
    {"policy": "tests/plugins/toy_policies.py:Bayes", "nll_paper_units": "6.5", "paper_bound": "7000000.0",
     "paper_bound_holds": "true", "paper_bound_margin": "6999993.5", "cert_bound": "0.4",
     "cert_bound_holds": "true"},
    {"policy": "dnn", "config": "default", "nll_gibbs": "1.25"},
]  # fmt: skip


def _schema_2_file(folder: Path, rows: list[dict] = V2_ROWS) -> Path:
    header = leaderboard.SCHEMAS[2]
    base = {"schema_version": "2", "run_id": "old", "task": "pbvi/Swimmer-v0", "env": "pbvi/Swimmer-v0",
            "policy": "bvi", "config_hash": "abc", "protocol": "train[config];episodes=10", "protocol_hash": "p1",
            "seed": "0", "episodes": "10", "failed_episodes": "0", "return_mean": "12.5", "trained": "true"}  # fmt: skip
    lines = [",".join(header)]
    lines += [",".join({**base, **row}.get(c, "") for c in header) for row in rows]
    path = folder / "Swimmer-v0.csv"
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_migrating_schema_2_compares_the_scaled_bound_with_lambda_times_the_nll(tmp_path):
    path = _schema_2_file(tmp_path)
    before = list(csv.DictReader(path.read_text().splitlines()))
    assert leaderboard.migrate(tmp_path) == [(path, 2)]
    after = list(csv.DictReader(path.read_text().splitlines()))
    assert list(after[0]) == list(COLUMNS) and {r["schema_version"] for r in after} == {
        str(leaderboard.SCHEMA_VERSION)
    }
    corrected = {"schema_version", "paper_bound_holds", "paper_bound_margin", "cert_bound_holds"}
    for old, new in zip(before, after, strict=True):
        assert {c: new[c] for c in old if c not in corrected} == {
            c: v for c, v in old.items() if c not in corrected
        }
    c1, c2, c2_over, c2_unit_weight, plugin, dnn = after
    # λ = 1: nothing changes, to the byte
    assert (c1["paper_bound_lambda"], c1["paper_bound_holds"], c1["paper_bound_margin"]) == (
        "1.0",
        "true",
        "50.52",
    )
    # λ = 1e6 from C2: the margin is (bound - λ·NLL)/λ, about half a nat
    assert c2["paper_bound_lambda"] == "1000000.0" and c2["paper_bound_holds"] == "true"
    assert (
        float(c2["paper_bound_margin"])
        == pytest.approx((6943448.0 - 1e6 * 6.443) / 1e6)
        == pytest.approx(0.5, abs=1e-3)
    )
    assert c2_over["paper_bound_holds"] == "false"
    assert float(c2_over["paper_bound_margin"]) == pytest.approx(-0.056552)
    # an override of λ wins over the named config's
    assert (c2_unit_weight["paper_bound_lambda"], c2_unit_weight["paper_bound_margin"]) == ("1.0", "50.5")
    # a plug-in's λ is unknown: no comparison rather than one that may mix units
    assert (plugin["paper_bound_lambda"], plugin["paper_bound_holds"], plugin["paper_bound_margin"]) == (
        "",
        "",
        "",
    )
    assert dnn["nll_gibbs"] == "1.25" and dnn["paper_bound_lambda"] == dnn["paper_bound_holds"] == ""
    assert leaderboard.migrate(tmp_path) == []


def test_migrating_schema_2_marks_the_built_in_certificates_invalid_and_empties_holds(tmp_path):
    from pbvi_bench.policies import caveats

    path = _schema_2_file(tmp_path)
    leaderboard.migrate(tmp_path)
    c1, c2, c2_over, _, plugin, dnn = list(csv.DictReader(path.read_text().splitlines()))
    for row in (c1, c2):
        assert (row["cert_valid"], row["cert_bound_holds"], row["cert_bound"], row["cert_gap"]) == (
            "false",
            "",
            "0.5",
            "0.2",
        )
        assert row["cert_invalid_reason"] == f"{caveats.Z_SCORING}; {caveats.TRAINING_ACTION_VARIANCE}"
        assert "," not in row["cert_invalid_reason"]
    assert (plugin["cert_valid"], plugin["cert_invalid_reason"], plugin["cert_bound_holds"]) == (
        "false", caveats.UNKNOWN_CAVEAT, "")  # fmt: skip
    for row in (c2_over, dnn):  # no certificate: validity does not apply
        assert row["cert_valid"] == row["cert_invalid_reason"] == row["cert_bound_holds"] == ""


def test_an_unmigrated_schema_2_file_is_read_with_the_corrected_columns(tmp_path):
    _schema_2_file(tmp_path)
    frame = leaderboard.fill_legacy(read(tmp_path, "pbvi/Swimmer-v0"))
    assert frame["schema_version"].tolist() == [2] * len(V2_ROWS)  # the file is left as it is
    assert frame["paper_bound_holds"].tolist()[:3] == [True, True, False]
    assert frame["paper_bound_lambda"].tolist()[:2] == [1.0, 1e6]
    assert frame["paper_bound_margin"].iloc[1] == pytest.approx(0.5, abs=1e-3)
    assert (
        frame["cert_valid"].tolist()[:2] == [False, False] and frame["cert_bound_holds"].iloc[:2].isna().all()
    )
    assert frame["paper_bound_margin"].dtype == float  # still a column to aggregate
    same = leaderboard.fill_legacy(frame)
    assert same["paper_bound_margin"].tolist()[:3] == frame["paper_bound_margin"].tolist()[:3]


def test_a_migration_names_a_cell_that_is_not_a_number(tmp_path):
    _schema_2_file(tmp_path, [{**V2_ROWS[1], "paper_bound": "6.9e6x"}])
    with pytest.raises(PbviError, match="Swimmer-v0.csv: column 'paper_bound' holds '6.9e6x', not a number"):
        leaderboard.migrate(tmp_path)


def _schema_3_text(rows: list[dict[str, str]]) -> str:
    header = leaderboard.SCHEMAS[3]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerows([header, *([row.get(c, "") for c in header] for row in rows)])
    return buffer.getvalue()


def test_migrating_schema_3_puts_the_certify_checksum_in_every_row_of_a_certified_run(tmp_path):
    from pbvi_bench import datasets
    from pbvi_bench.protocol import Protocol

    committed = list(csv.DictReader((REPO / "leaderboard" / "Swimmer-v0.csv").read_text().splitlines()))
    certified = [r for r in committed if "certify_episodes=" in r["protocol"]]
    run_id, seed = certified[0]["run_id"], certified[0]["seed"]
    run = [r for r in committed if (r["run_id"], r["seed"]) == (run_id, seed)]
    plain = next(r for r in committed if "certify_episodes=" not in r["protocol"])
    old = [{**r, "schema_version": "3", "protocol": Protocol.parse(r["protocol"].rsplit(";certify_sha256=", 1)[0],
            [x["env"] for x in run]).describe()} for r in run]  # fmt: skip
    old = [{**r, "protocol_hash": Protocol.parse(r["protocol"], [x["env"] for x in run]).hash} for r in old]
    tampered = {**old[0], "run_id": "other", "protocol_hash": "000000000000"}
    path = tmp_path / "Swimmer-v0.csv"
    path.write_text(_schema_3_text([*old, tampered, {**plain, "schema_version": "3"}]))
    assert leaderboard.migrate(tmp_path) == [(path, 3)]
    after = list(csv.DictReader(path.read_text().splitlines()))
    recorded = datasets.recorded_sha256("pbvi/Swimmer-v0", "certify")
    envs = [r["env"] for r in run]
    for before, new in zip(old, after[: len(old)], strict=True):
        assert new["certify_sha256"] == recorded  # every env's row, not only the nominal one
        expected = Protocol.parse(before["protocol"], envs)
        assert new["protocol_hash"] == Protocol(**{**expected.__dict__, "certify_sha256": recorded}).hash
        assert new["protocol_hash"] != before["protocol_hash"] and new["protocol"].endswith(recorded[:12])
        unchanged = set(before) - {"schema_version", "protocol", "protocol_hash", "certify_sha256"}
        assert {c: new[c] for c in unchanged} == {c: before[c] for c in unchanged}
    # a row whose text does not rebuild its recorded hash, and a row without a certify split: as they were
    assert after[len(old)]["protocol_hash"] == "000000000000" and after[len(old)]["certify_sha256"] == ""
    assert after[-1]["protocol_hash"] == plain["protocol_hash"] and after[-1]["certify_sha256"] == ""


def test_the_committed_leaderboard_is_the_current_schema():
    for path in sorted((REPO / "leaderboard").glob("*.csv")):
        assert path.read_text().splitlines()[0] == ",".join(COLUMNS), path.name


def test_the_cli_and_the_report_print_the_same_interval_for_the_same_rows():
    from pbvi_bench.report.stats import estimate

    rng = np.random.default_rng(3)
    rows = [{**row(s, float(rng.normal(100, 30))), "run_id": f"r{s}"} for s in (4, 0, 7, 2, 9, 1, 5, 3)]
    frame = read_rows(rows)
    cli = aggregate(frame, "return_mean").iloc[0]
    report = estimate(frame.sample(frac=1.0, random_state=1), "return_mean")
    assert (report.mean, report.low, report.high) == (cli["mean"], cli["ci_low"], cli["ci_high"])


def test_lock_files_stay_one_per_csv_name_however_many_folders_are_written(tmp_path, monkeypatch):
    import tempfile

    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    for index in range(12):
        for task in ("pbvi/Swimmer-v0", "pbvi/HalfCheetah-v0"):
            append_rows(tmp_path / f"board{index}", task, [{**row(0, 1.0), "task": task, "env": task}])
            append_rows(tmp_path / f"board{index}", task, [{**row(1, 2.0), "task": task, "env": task}])
    locks = sorted(path.name for path in temp.rglob("*") if path.is_file())
    assert locks == ["HalfCheetah-v0.csv.lock", "Swimmer-v0.csv.lock"]
    assert all(path.parent == leaderboard.lock_folder() for path in temp.rglob("*.lock"))
    assert len(read(tmp_path / "board11", "pbvi/HalfCheetah-v0")) == 2
