"""Aggregates across runs and tasks: rliable's definitions against brute force, properties, score matrices, CLI."""

from __future__ import annotations

import csv
import functools
import json
import math
import os

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pbvi_bench import aggregates as ag
from pbvi_bench.cli import AGGREGATE_REPS, app
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import append_rows, read
from pbvi_bench.report import FIGURE_FILES, write_report

runner = CliRunner()
REPS = 400  # enough to test the resampling, few enough for brute force


def random_scores(seed: int, runs: int = 5, tasks: int = 4, *, ties: bool = False) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if ties:
        return rng.integers(0, 4, size=(runs, tasks)).astype(float)
    return rng.normal(50.0, 40.0, size=(runs, tasks))  # some above gamma = 100, some below 0


# ---------------------------------------------------------------------------------------------
# Independent implementations, written from the definitions with loops


def brute_iqm(scores: np.ndarray) -> float:
    values = sorted(float(v) for v in scores.ravel())
    cut = int(0.25 * len(values))  # trim_mean cuts floor(0.25 n) from each end
    kept = values[cut : len(values) - cut]
    return sum(kept) / len(kept)


def brute_task_means(scores: np.ndarray) -> list[float]:
    runs, tasks = scores.shape
    return [sum(float(scores[n, m]) for n in range(runs)) / runs for m in range(tasks)]


def brute_mean(scores: np.ndarray) -> float:
    means = brute_task_means(scores)
    return sum(means) / len(means)


def brute_median(scores: np.ndarray) -> float:
    means = sorted(brute_task_means(scores))
    half = len(means) // 2
    return means[half] if len(means) % 2 else (means[half - 1] + means[half]) / 2


def brute_gap(scores: np.ndarray, gamma: float = 100.0) -> float:
    clipped = [min(float(v), gamma) for v in scores.ravel()]
    return gamma - sum(clipped) / len(clipped)


def brute_poi(x: np.ndarray, y: np.ndarray) -> float:
    per_task = []
    for m in range(x.shape[1]):
        wins = 0.0
        for a in x[:, m]:
            for b in y[:, m]:
                wins += 1.0 if a > b else 0.5 if a == b else 0.0
        per_task.append(wins / (x.shape[0] * y.shape[0]))
    return sum(per_task) / len(per_task)


def brute_profile(scores: np.ndarray, taus: np.ndarray) -> list[float]:
    cells = [float(v) for v in scores.ravel()]
    return [sum(1 for v in cells if v > tau) / len(cells) for tau in taus]


def brute_resample(rng: np.random.RandomState, scores: np.ndarray) -> np.ndarray:
    """One stratified resample as rliable draws it: a (runs, tasks) index matrix, cell (n, m) <- run idx[n, m] of task m."""
    runs, tasks = scores.shape
    index = rng.choice(runs, size=(runs, tasks), replace=True)
    out = np.empty_like(scores)
    for n in range(runs):
        for m in range(tasks):
            out[n, m] = scores[index[n, m], m]
    return out


def brute_percentiles(values: list[float], confidence: float = 0.95) -> tuple[float, float]:
    alpha = (1.0 - confidence) / 2
    return (float(np.percentile(values, 100 * alpha)), float(np.percentile(values, 100 * (1.0 - alpha))))


def brute_ci(scores, statistic, reps: int, seed: int) -> tuple[float, float]:
    rng = np.random.RandomState(seed)
    return brute_percentiles([statistic(brute_resample(rng, scores)) for _ in range(reps)])


BRUTE = {"iqm": brute_iqm, "mean": brute_mean, "median": brute_median, "optimality_gap": brute_gap}


# ---------------------------------------------------------------------------------------------
# Point estimates


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("name", sorted(BRUTE))
def test_aggregates_match_brute_force(name, seed):
    runs, tasks = [(5, 4), (3, 7), (4, 5), (1, 6), (10, 3), (2, 2)][seed]
    scores = random_scores(seed, runs, tasks, ties=seed % 2 == 1) * (30.0 if seed % 2 else 1.0)
    assert ag.AGGREGATES[name](scores) == pytest.approx(BRUTE[name](scores), rel=1e-12, abs=1e-12)


def test_iqm_trims_a_quarter_from_each_end_by_hand():
    # 20 values 1..20: a quarter is 5 from each end, the IQM is the mean of 6..15
    scores = np.arange(1.0, 21.0).reshape(5, 4)
    assert ag.iqm(scores) == 10.5
    scores[0, 0] = -1000.0  # an outlier in the trimmed tail changes nothing
    assert ag.iqm(scores) == 10.5


def test_median_is_of_the_task_means_not_of_all_scores():
    scores = np.array([[0.0, 10.0, 10.0], [0.0, 0.0, 10.0], [0.0, 0.0, 10.0]])
    assert ag.median(scores) == pytest.approx(10.0 / 3.0)
    assert float(np.median(scores)) == 0.0


def test_optimality_gap_clips_at_gamma():
    assert ag.optimality_gap(np.array([[150.0, 50.0]])) == 25.0
    assert ag.optimality_gap(np.array([[1.5, 0.5]]), gamma=1) == 0.25


@pytest.mark.parametrize("seed", range(6))
def test_probability_of_improvement_matches_brute_force_with_and_without_ties(seed):
    ties = seed % 2 == 0
    x = random_scores(seed, 3 + seed % 3, 5, ties=ties)
    y = random_scores(seed + 100, 4, 5, ties=ties)
    assert ag.probability_of_improvement(x, y) == pytest.approx(brute_poi(x, y), abs=1e-15)


def test_probability_of_improvement_by_hand():
    same = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert ag.probability_of_improvement(same, same) == 0.5  # every tie counts one half
    x = np.array([[1.0, 5.0], [2.0, 5.0]])
    y = np.array([[0.0, 5.0], [3.0, 6.0]])
    # task 0: pairs (1,0) win, (1,3) lose, (2,0) win, (2,3) lose -> 1/2; task 1: 5 vs 5 ties twice, 5 vs 6 loses twice -> 1/4
    assert ag.probability_of_improvement(x, y) == pytest.approx((0.5 + 0.25) / 2)
    assert ag.probability_of_improvement(x, y) + ag.probability_of_improvement(y, x) == pytest.approx(1.0)


def test_performance_profile_matches_brute_force():
    scores = random_scores(3, 4, 6, ties=True)
    taus = np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 3.0, 10.0])
    np.testing.assert_allclose(
        ag.performance_profile(scores, taus), brute_profile(scores, taus), rtol=0, atol=1e-15
    )
    assert ag.performance_profile(scores, [float(scores.max())])[0] == 0.0  # strictly above tau


# ---------------------------------------------------------------------------------------------
# The stratified bootstrap


@pytest.mark.parametrize("name", sorted(BRUTE))
def test_stratified_bootstrap_matches_brute_force_resampling(name):
    scores = random_scores(11, 5, 4)
    expected = brute_ci(scores, BRUTE[name], REPS, seed=7)
    got = ag.stratified_bootstrap_ci(scores, ag.AGGREGATES[name], reps=REPS, seed=7)
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_any_aggregate_fn_is_resampled_like_the_module_ones():
    scores = random_scores(12, 4, 3)
    fast = ag.stratified_bootstrap_ci(scores, ag.iqm, reps=REPS, seed=3)
    slow = ag.stratified_bootstrap_ci(scores, lambda s: ag.iqm(s), reps=REPS, seed=3)
    np.testing.assert_allclose(fast, slow, rtol=1e-12)
    gap = functools.partial(ag.optimality_gap, gamma=60.0)
    np.testing.assert_allclose(
        ag.stratified_bootstrap_ci(scores, gap, reps=REPS, seed=3),
        brute_ci(scores, functools.partial(brute_gap, gamma=60.0), REPS, seed=3),
        rtol=1e-12,
    )


def test_batches_give_the_same_interval_as_one_resample_at_a_time(monkeypatch):
    scores = random_scores(13, 5, 4)
    whole = ag.stratified_bootstrap_ci(scores, ag.mean, reps=REPS, seed=1)
    monkeypatch.setattr(ag.intervals, "_CHUNK_CELLS", 7)  # batches of one resample
    assert ag.stratified_bootstrap_ci(scores, ag.mean, reps=REPS, seed=1) == whole


def test_constant_tasks_give_a_point_interval_however_the_tasks_differ():
    # every run of a task equal: each stratified resample is the matrix itself (a pooled one would not be)
    scores = np.tile(np.array([0.0, 10.0, 50.0, 90.0]), (5, 1))
    for fn in ag.AGGREGATES.values():
        low, high = ag.stratified_bootstrap_ci(scores, fn, reps=REPS, seed=0)
        assert low == high == pytest.approx(fn(scores))


def test_one_run_per_task_gives_a_point_interval():
    scores = random_scores(14, 1, 6)
    assert ag.stratified_bootstrap_ci(scores, ag.iqm, reps=50, seed=0) == (ag.iqm(scores),) * 2


@pytest.mark.parametrize("nx", [4, 6])
def test_probability_of_improvement_ci_matches_brute_force(nx):
    x, y = random_scores(15, nx, 5, ties=True), random_scores(16, 4, 5, ties=True)
    rng = np.random.RandomState(5)
    values = []
    for _ in range(REPS):
        resampled_x = brute_resample(rng, x)  # rliable draws x's indices, then y's
        values.append(brute_poi(resampled_x, brute_resample(rng, y)))
    got = ag.probability_of_improvement_ci(x, y, reps=REPS, seed=5)
    np.testing.assert_allclose(got, brute_percentiles(values), rtol=1e-12)


def test_performance_profile_ci_matches_brute_force():
    scores, taus = random_scores(17, 4, 3), np.linspace(0.0, 100.0, 11)
    rng = np.random.RandomState(2)
    stats = np.array([brute_profile(brute_resample(rng, scores), taus) for _ in range(200)])
    low, high = ag.performance_profile_ci(scores, taus, reps=200, seed=2)
    expected = [brute_percentiles(list(stats[:, k])) for k in range(len(taus))]
    np.testing.assert_allclose(np.stack([low, high], axis=1), expected, rtol=1e-12)
    assert np.all(low <= ag.performance_profile(scores, taus)) and np.all(
        ag.performance_profile(scores, taus) <= high
    )


@pytest.mark.parametrize("seed", range(5))
def test_aggregates_do_not_depend_on_the_order_of_runs_within_a_task(seed):
    x, y = random_scores(seed, 6, 5, ties=seed % 2 == 1), random_scores(seed + 50, 4, 5, ties=seed % 2 == 1)
    rng = np.random.default_rng(seed)
    shuffled = np.stack(
        [rng.permutation(x[:, m]) for m in range(x.shape[1])], axis=1
    )  # each column on its own
    for fn in ag.AGGREGATES.values():
        assert fn(shuffled) == pytest.approx(fn(x), rel=1e-12, abs=1e-12)
    assert ag.probability_of_improvement(shuffled, y) == pytest.approx(ag.probability_of_improvement(x, y))
    taus = np.linspace(0.0, 100.0, 21)
    np.testing.assert_array_equal(ag.performance_profile(shuffled, taus), ag.performance_profile(x, taus))


@pytest.mark.parametrize("seed", range(8))
def test_intervals_contain_the_point_estimate(seed):
    x, y = random_scores(seed, 5, 6), random_scores(seed + 1, 5, 6)
    for fn in (ag.iqm, ag.mean, ag.optimality_gap):
        low, high = ag.stratified_bootstrap_ci(x, fn, reps=2000, seed=seed)
        assert low <= fn(x) <= high
    low, high = ag.probability_of_improvement_ci(x, y, reps=2000, seed=seed)
    assert low <= ag.probability_of_improvement(x, y) <= high


def test_same_seed_same_interval_other_seed_other_interval():
    x, y = random_scores(20), random_scores(21)
    assert ag.stratified_bootstrap_ci(x, ag.iqm, reps=REPS, seed=4) == ag.stratified_bootstrap_ci(
        x, ag.iqm, reps=REPS, seed=4
    )
    assert ag.stratified_bootstrap_ci(x, ag.iqm, reps=REPS, seed=4) != ag.stratified_bootstrap_ci(
        x, ag.iqm, reps=REPS, seed=5
    )
    assert ag.probability_of_improvement_ci(x, y, reps=REPS, seed=4) == ag.probability_of_improvement_ci(
        x, y, reps=REPS, seed=4
    )


def test_wider_confidence_gives_a_wider_interval():
    x = random_scores(22)
    narrow = ag.stratified_bootstrap_ci(x, ag.mean, reps=REPS, confidence=0.5, seed=0)
    wide = ag.stratified_bootstrap_ci(x, ag.mean, reps=REPS, confidence=0.99, seed=0)
    assert wide[0] < narrow[0] < narrow[1] < wide[1]


def test_summary_gives_every_aggregate_with_its_interval():
    scores = {"a": random_scores(23), "b": random_scores(24, 3, 4)}
    table = ag.summary(scores, reps=REPS, seed=2)
    assert list(table["method"]) == ["a", "b"] and list(table["runs"]) == [5, 3]
    for name, fn in ag.AGGREGATES.items():
        assert table.loc[0, name] == fn(scores["a"])
        assert (table.loc[0, f"{name}_low"], table.loc[0, f"{name}_high"]) == ag.stratified_bootstrap_ci(
            scores["a"], fn, reps=REPS, seed=2
        )
    assert "optimality_gap" not in ag.summary(scores, gamma=None, reps=10)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: ag.iqm(np.array([1.0, 2.0])),
            r"scores must be a \(runs, tasks\) matrix .* got shape \(2,\)",
        ),
        (lambda: ag.mean(np.zeros((0, 3))), r"got shape \(0, 3\)"),
        (lambda: ag.median([[1.0, math.nan]]), r"scores must be finite .* nan at index \(0, 1\)"),
        (lambda: ag.optimality_gap([[1.0]], gamma=math.inf), "gamma must be a finite number, got inf"),
        (lambda: ag.probability_of_improvement(np.ones((2, 3)), np.ones((2, 4))), "got 3 and 4"),
        (lambda: ag.stratified_bootstrap_ci([[1.0]], ag.iqm, reps=0), "reps must be an integer >= 1, got 0"),
        (
            lambda: ag.stratified_bootstrap_ci([[1.0]], ag.iqm, confidence=95),
            r"confidence must be .* \(0, 1\), got 95",
        ),
        (lambda: ag.probability_of_improvement_ci([[1.0]], [[1.0]], seed=-1), r"seed must be .* got -1"),
        (lambda: ag.performance_profile([[1.0]], []), "taus must be 1-D with at least one threshold"),
        (lambda: ag.stratified_bootstrap_ci([[1.0, 2.0]], lambda s: s[0], reps=2), "must return one number"),
    ],
)
def test_bad_input_is_refused_with_a_one_line_message(call, message):
    with pytest.raises(PbviError, match=message):
        call()


# ---------------------------------------------------------------------------------------------
# Score matrices from leaderboard rows

TASK = "pbvi/Swimmer-v0"
SHIFTS = ("pbvi/SwimmerTorso10-v0", "pbvi/SwimmerTorso2-v0", "pbvi/SwimmerHeavy-v0")


def value(policy: str, env: str, seed: int) -> float:
    base = {"bvi": 20.0, "dnn": 40.0, "mcdropout": 40.0, "expert": 90.0}[policy]
    return (
        base + (0.0 if policy == "expert" else 3.0 * seed) + 0.5 * len(env) + (30.0 if env == TASK else 0.0)
    )


def rows(policy: str, config: str, seeds, *, envs=(TASK, *SHIFTS), protocol="p1", config_hash="h", task=TASK):
    return [
        {"run_id": f"{policy}-{config}-{protocol}", "task": task, "env": env, "env_role": "ladder",
         "policy": policy, "config": config, "config_hash": config_hash, "protocol_hash": protocol, "seed": seed,
         "normalized_score": value(policy, env, seed), "return_mean": 10 * value(policy, env, seed),
         "trained": policy != "expert", "protocol": "train[config];actions=deterministic"}
        for seed in seeds for env in envs
    ]  # fmt: skip


@pytest.fixture
def board(tmp_path):
    append_rows(tmp_path, TASK, rows("bvi", "C3", range(5)) + rows("dnn", "default", range(5)))
    append_rows(tmp_path, TASK, rows("bvi", "C3", range(3), protocol="p0", config_hash="old"))
    append_rows(tmp_path, TASK, rows("expert", "default", range(3)))
    return tmp_path


def test_score_matrix_has_a_column_per_shift_and_a_row_per_seed(board):
    scores = ag.score_matrix(read(board), task=TASK)
    assert isinstance(scores, dict) and list(scores) == ["bvi C3", "dnn default", "expert default"]
    # the nominal env is not a shift; numbers in names sort by value
    assert scores.columns == ("pbvi/SwimmerHeavy-v0", "pbvi/SwimmerTorso2-v0", "pbvi/SwimmerTorso10-v0")
    expected = [[value("dnn", env, seed) for env in scores.columns] for seed in range(5)]
    np.testing.assert_array_equal(scores["dnn default"], expected)
    assert scores.seeds["dnn default"] == (0, 1, 2, 3, 4)
    assert not scores["dnn default"].flags.writeable


def test_score_matrix_keeps_the_protocol_with_most_seeds_and_says_so(board):
    scores = ag.score_matrix(read(board), task=TASK)
    assert scores.protocols["bvi C3"] == {TASK: ("h", "p1")} and scores["bvi C3"].shape == (5, 3)
    assert (
        "bvi C3 on Swimmer-v0: left out config old protocol p0 (3 complete seeds; kept config h protocol p1, 5)"
        in (scores.notes)
    )


def test_an_untrained_deterministic_policy_counts_as_one_run(board):
    scores = ag.score_matrix(read(board), task=TASK)
    assert scores["expert default"].shape == (1, 3) and scores.seeds["expert default"] == (0,)
    assert (
        "expert default: untrained and deterministic, its 3 identical seeds count as one run" in scores.notes
    )


def test_a_seed_missing_a_column_is_dropped_from_every_column(tmp_path):
    append_rows(tmp_path, TASK, rows("dnn", "default", range(3)))
    append_rows(tmp_path, TASK, rows("dnn", "default", [3], envs=(TASK, *SHIFTS[:2])))
    scores = ag.score_matrix(read(tmp_path), task=TASK)
    assert scores.seeds["dnn default"] == (0, 1, 2)
    assert "dnn default: seeds 3 left out, no value on SwimmerHeavy-v0" in scores.notes


def test_a_method_missing_a_whole_column_is_left_out(tmp_path):
    append_rows(
        tmp_path, TASK, rows("dnn", "default", range(3)) + rows("bvi", "C3", range(3), envs=SHIFTS[:2])
    )
    scores = ag.score_matrix(read(tmp_path), task=TASK)
    assert list(scores) == ["dnn default"]
    assert "bvi C3: left out, no value of normalized_score on SwimmerHeavy-v0" in scores.notes


def test_over_tasks_takes_each_tasks_nominal_env_and_the_seeds_common_to_all(tmp_path):
    hopper = "pbvi/Hopper-v0"
    append_rows(tmp_path, TASK, rows("dnn", "default", range(5)))
    append_rows(tmp_path, hopper, rows("dnn", "default", range(3), envs=(hopper,), task=hopper, protocol="q"))
    scores = ag.score_matrix(read(tmp_path), over="tasks", metric="return_mean")
    assert scores.columns == (hopper, TASK) and scores.seeds["dnn default"] == (0, 1, 2)
    assert scores.protocols["dnn default"] == {hopper: ("h", "q"), TASK: ("h", "p1")}
    np.testing.assert_array_equal(scores["dnn default"][:, 1], [10 * value("dnn", TASK, s) for s in range(3)])


def test_rows_of_several_folders_never_pool(board, tmp_path):
    other = tmp_path / "other"
    append_rows(other, TASK, rows("dnn", "default", range(2)))
    from pbvi_bench.leaderboard import read_many

    scores = ag.score_matrix(read_many([board], references=[other]), task=TASK)
    assert f"dnn default (reference:{other})" in scores and f"dnn default ({board})" in scores


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"over": "envs", "task": TASK}, r"over must be one of \['shifts', 'tasks'\], got 'envs'"),
        ({"task": None}, "over='shifts' needs a task; tasks in these rows: pbvi/Swimmer-v0"),
        ({"task": "pbvi/Swimer-v0"}, "Did you mean 'pbvi/Swimmer-v0'"),
        ({"over": "tasks", "task": TASK}, "task must be None with over='tasks'"),
        ({"task": TASK, "metric": "reward"}, "unknown metric 'reward'"),
        ({"task": TASK, "metric": "cert_bound"}, "no row has a value of 'cert_bound'"),
        ({"task": TASK, "frame": "no seed"}, r"leaderboard rows lack the columns \['seed'\]"),
    ],
)
def test_score_matrix_refuses_bad_input(board, kwargs, message):
    frame = read(board)
    if kwargs.pop("frame", None):
        frame = frame.drop(columns="seed")
    with pytest.raises(PbviError, match=message):
        ag.score_matrix(frame, **kwargs)


def test_export_for_rliable_round_trips_exactly(board, tmp_path):
    scores = ag.score_matrix(read(board), task=TASK)
    loaded = dict(np.load(ag.export_rliable(scores, tmp_path / "scores.npz")))
    assert loaded.keys() == scores.keys()
    for label in scores:
        np.testing.assert_array_equal(loaded[label], scores[label])
    document = json.loads(ag.export_rliable(scores, tmp_path / "scores.json").read_text())
    assert document["tasks"] == list(scores.columns) and document["metric"] == "normalized_score"
    assert document["methods"]["bvi C3"]["seeds"] == [0, 1, 2, 3, 4]
    assert document["methods"]["bvi C3"]["protocols"] == {TASK: {"config_hash": "h", "protocol_hash": "p1"}}
    for label, method in document["methods"].items():
        np.testing.assert_array_equal(np.array(method["scores"]), scores[label])
    with pytest.raises(PbviError, match=r"export suffix must be one of \['.json', '.npz'\], got '.csv'"):
        ag.export_rliable(scores, tmp_path / "scores.csv")


def test_rliable_itself_gives_the_same_numbers():
    # rliable does not install beside pandas 3; CI runs this in a second environment with
    # PBVI_REQUIRE_RLIABLE=1, where a missing rliable is a failure, not a skip
    if os.environ.get("PBVI_REQUIRE_RLIABLE"):
        import rliable.library as rly
    else:
        rly = pytest.importorskip("rliable.library")
    from rliable import metrics

    x, y = random_scores(30, 5, 4), random_scores(31, 3, 4)
    for ours, theirs in ((ag.iqm, metrics.aggregate_iqm), (ag.median, metrics.aggregate_median)):
        np.random.seed(9)
        point, interval = rly.get_interval_estimates(
            {"x": x}, lambda s, f=theirs: np.array([f(s)]), reps=REPS
        )
        assert ours(x) == point["x"][0]
        assert ag.stratified_bootstrap_ci(x, ours, reps=REPS, seed=9) == tuple(interval["x"][:, 0])
    np.random.seed(9)
    point, interval = rly.get_interval_estimates({"p": [x, y]}, metrics.probability_of_improvement, reps=REPS)
    assert ag.probability_of_improvement(x, y) == pytest.approx(point["p"])
    assert ag.probability_of_improvement_ci(x, y, reps=REPS, seed=9) == tuple(interval["p"][:, 0])


# ---------------------------------------------------------------------------------------------
# CLI and report


def test_cli_reps_are_rliables_default():
    assert AGGREGATE_REPS == ag.REPS == 50_000


def test_leaderboard_aggregate_prints_every_aggregate_with_intervals(board):
    result = runner.invoke(
        app, ["leaderboard", "--leaderboard", str(board), "--aggregate", "shifts", "--task", TASK]
    )
    assert result.exit_code == 0, result.output
    assert "IQM" in result.output and "optimality gap (γ=100)" in result.output
    scores = ag.score_matrix(read(board), task=TASK)
    low, high = ag.stratified_bootstrap_ci(scores["dnn default"], ag.iqm)
    iqm = ag.iqm(scores["dnn default"])
    assert f"{iqm:.1f} [{low:.1f}, {high:.1f}]" in result.output
    assert (
        "over the 3 shifts of pbvi/Swimmer-v0 (SwimmerHeavy-v0, SwimmerTorso2-v0, SwimmerTorso10-v0)"
        in result.output
    )
    assert "note: bvi C3 on Swimmer-v0: left out config old" in result.output
    csv = runner.invoke(
        app, ["leaderboard", "--leaderboard", str(board), "--aggregate", "tasks", "--metric", "return_mean",
              "--format", "csv"],
    )  # fmt: skip
    assert csv.exit_code == 0, csv.output
    assert csv.stdout.splitlines()[0] == "method,runs,tasks,iqm,iqm_low,iqm_high,mean,mean_low,mean_high,median,median_low,median_high"  # fmt: skip


def test_leaderboard_aggregate_refuses_bad_choices(board):
    no_task = runner.invoke(app, ["leaderboard", "--leaderboard", str(board), "--aggregate", "shifts"])
    assert no_task.exit_code == 2 and "needs exactly one --task, got 0" in no_task.output
    bad = runner.invoke(app, ["leaderboard", "--leaderboard", str(board), "--aggregate", "envs"])
    assert bad.exit_code == 2 and "over must be one of ['shifts', 'tasks'], got 'envs'" in bad.output


def test_compare_prints_the_probability_its_interval_and_a_reading(board):
    result = runner.invoke(
        app, ["compare", "dnn default", "bvi C3", "--task", TASK, "--leaderboard", str(board)]
    )
    assert result.exit_code == 0, result.output
    assert "P(dnn default > bvi C3) = 1.00 [1.00, 1.00]" in result.output
    assert "the 95% interval lies above 0.5, so dnn default is reliably better" in result.output
    loss = runner.invoke(
        app, ["compare", "dnn default", "bvi C3", "--task", TASK, "--leaderboard", str(board), "--metric",
              "return_mean", "--reps", "100"],
    )  # fmt: skip
    assert loss.exit_code == 0 and "dnn default is reliably better" in loss.output
    unknown = runner.invoke(
        app, ["compare", "bvi C2", "dnn default", "--task", TASK, "--leaderboard", str(board)]
    )
    assert unknown.exit_code == 2 and "unknown method 'bvi C2'. Did you mean 'bvi C3'?" in unknown.output
    same = runner.invoke(app, ["compare", "bvi C3", "bvi C3", "--task", TASK, "--leaderboard", str(board)])
    assert same.exit_code == 2 and "two different methods" in same.output


def test_compare_reads_an_interval_containing_one_half_as_no_difference(tmp_path):
    append_rows(tmp_path, TASK, rows("dnn", "default", range(5)) + rows("mcdropout", "default", range(5)))
    result = runner.invoke(app, ["compare", "dnn default", "mcdropout default", "--task", TASK,
                                 "--leaderboard", str(tmp_path), "--reps", "1000"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "= 0.500 [" in result.output and "contains 0.5, so neither is reliably better" in result.output


def test_report_embeds_a_performance_profile_per_task(board):
    text = write_report(board).read_text(encoding="utf-8")
    assert f"![Performance profiles of normalized score over the shifts]({FIGURE_FILES['profile']})" in text
    assert (board / FIGURE_FILES["profile"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_without_shifted_scores_omits_the_profile(tmp_path):
    append_rows(tmp_path, TASK, rows("dnn", "default", range(3), envs=(TASK,)))
    (tmp_path / FIGURE_FILES["profile"]).write_bytes(b"stale")
    text = write_report(tmp_path).read_text(encoding="utf-8")
    assert "No task has normalized scores of the figure's series on a shifted env: figure omitted." in text
    assert not (tmp_path / FIGURE_FILES["profile"]).exists()


def test_frames_with_object_columns_work():
    frame = pd.DataFrame(rows("dnn", "default", range(2))).astype(object)
    frame["overrides"] = np.nan
    for column in ("episodes", "failed_episodes", "shift_value", "schema_version"):
        frame[column] = np.nan
    scores = ag.score_matrix(frame, task=TASK)
    assert scores["dnn default"].shape == (2, 3)


def test_compare_against_a_reference_folder_resolves_names_and_writes_csv(board, tmp_path_factory):
    mine, out = tmp_path_factory.mktemp("mine"), tmp_path_factory.mktemp("out")
    append_rows(mine, TASK, rows("mcdropout", "default", range(4), protocol="p2"))
    append_rows(mine, TASK, rows("dnn", "default", range(2)))
    common = ["--task", TASK, "--leaderboard", str(mine), "--against", str(board), "--reps", "1000"]
    result = runner.invoke(app, ["compare", "mcdropout", "bvi C3", *common, "--csv", str(out / "p.csv")])
    assert result.exit_code == 0, result.output
    a, b = f"mcdropout default ({mine})", f"bvi C3 (reference:{board})"
    assert f"P({a} > {b}) = 1.00 [1.00, 1.00]" in result.output  # three significant digits
    assert f"warning: on Swimmer-v0 {a} is scored under protocol p2 and {b} under p1" in result.output
    with open(out / "p.csv", encoding="utf-8") as handle:
        record = next(csv.DictReader(handle))
    assert (record["a"], record["b"], float(record["p"]), record["a_runs"]) == (a, b, 1.0, "4")
    assert (record["a_protocols"], record["b_protocols"]) == ("p2", "p1")
    ambiguous = runner.invoke(app, ["compare", "dnn default", "bvi C3", *common])
    assert ambiguous.exit_code == 2
    assert (
        f"method 'dnn default' is ambiguous: it names 'dnn default ({mine})', 'dnn default (reference:{board})'"
        in ambiguous.output
    )
    exact = runner.invoke(app, ["compare", f"dnn default (reference:{board})", "bvi C3", *common])
    assert exact.exit_code == 0 and "protocol on Swimmer-v0: p1 for both" in exact.output


def test_one_run_has_no_interval_in_the_aggregates(board):
    scores = ag.score_matrix(read(board), task=TASK)
    assert (
        scores["expert default"].shape[0] == 1
    )  # three identical seeds of an untrained deterministic policy
    table = ag.summary(scores, reps=REPS).set_index("method")
    assert np.isnan(table.loc["expert default", "iqm_low"]) and np.isnan(
        table.loc["expert default", "mean_high"]
    )
    assert not np.isnan(table.loc["dnn default", "iqm_low"])
    result = runner.invoke(
        app, ["leaderboard", "--leaderboard", str(board), "--aggregate", "shifts", "--task", TASK]
    )
    assert result.exit_code == 0, result.output
    expert = next(line for line in result.output.splitlines() if "expert default" in line)
    assert "(1 run)" in expert and "[" not in expert


def test_report_against_puts_your_rows_beside_the_reference(board, tmp_path_factory):
    mine = tmp_path_factory.mktemp("mine")
    append_rows(mine, TASK, rows("mcdropout", "default", range(3), protocol="p2"))
    result = runner.invoke(app, ["report", "--leaderboard", str(mine), "--against", str(board)])
    assert result.exit_code == 0, result.output
    text = (mine / "REPORT.md").read_text(encoding="utf-8")
    assert f"| mcdropout ({mine}) |" in text and "| dnn |" in text
    assert not (board / "REPORT.md").exists()  # the reference folder is left as it is
    assert (mine / "site" / "index.html").exists()
    same = runner.invoke(app, ["report", "--leaderboard", str(board), "--against", str(board)])
    assert same.exit_code == 2 and "is the folder reported on" in same.output


def test_score_matrix_never_keeps_a_variant_and_then_prefers_the_fuller_run():
    def frame(protocol_hash: str, seeds, description: str) -> pd.DataFrame:
        episodes = int(description.split("episodes=")[1].split(";")[0])
        return pd.DataFrame(rows("dnn", "default", seeds, protocol=protocol_hash)).assign(
            protocol=f"train[config];{description}", episodes=episodes, overrides=""
        )

    def kept(*frames: pd.DataFrame) -> str:
        """The protocol hash the score matrix keeps of these frames' rows."""
        protocols = ag.score_matrix(pd.concat(frames, ignore_index=True), task=TASK).protocols
        return protocols["dnn default"][TASK][1]

    ten = frame("p1", range(5), "episodes=10;envs=4")
    # a variant (fewer demonstrations, kept inertia) never stands in, even with more complete seeds
    for variant in ("demos=1", "inertia=kept"):
        assert kept(ten, frame("p0", range(6), f"episodes=100;envs=4;{variant}")) == "p1", variant
    # the reference protocol's episodes per env come first ("p1" would win by name), before more seeds
    hundred = frame("p2", range(5), "episodes=100;envs=4")
    more = frame("p0", range(6), "episodes=10;envs=4")
    assert kept(ten, hundred) == "p2" and kept(hundred, more) == "p2"
    # among other protocols: most complete seeds, then more envs, then more episodes per env
    assert kept(ten, more) == "p0"
    assert kept(ten, frame("p3", range(5), "episodes=10;envs=9")) == "p3"
    assert kept(ten, frame("p4", range(5), "episodes=20;envs=4")) == "p4"


def test_the_report_and_the_score_matrix_keep_the_same_protocol():
    from pbvi_bench.report import frames

    def frame(protocol_hash: str, seeds, episodes: int, envs: int, extra: str = "") -> pd.DataFrame:
        return pd.DataFrame(rows("dnn", "default", seeds, protocol=protocol_hash)).assign(
            protocol=f"train[config];episodes={episodes};envs={envs}{extra}", episodes=episodes, overrides=""
        )

    candidates = [
        frame("p0", range(6), 10, 4),
        frame("p1", range(5), 100, 4),
        frame("p2", range(7), 100, 4, ";demos=1"),
        frame("p3", range(3), 10, 9),
    ]
    for chosen in range(len(candidates)):
        # each subset that holds the rule's winner and one other protocol
        for other in range(len(candidates)):
            if other == chosen:
                continue
            pair = pd.concat([candidates[chosen], candidates[other]], ignore_index=True)
            matrix = ag.score_matrix(pair, task=TASK).protocols["dnn default"][TASK][1]
            report = set(frames.one_protocol(pair.assign(task=TASK))[0]["protocol_hash"])
            assert report == {matrix}, (chosen, other)
    both = pd.concat(candidates, ignore_index=True)
    assert ag.score_matrix(both, task=TASK).protocols["dnn default"][TASK] == ("h", "p1")
