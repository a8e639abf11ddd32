"""pbb's candidate files: K counted from the file, every tried config listed, one-line errors naming file and key."""

from __future__ import annotations

import json
import math
import re
import tomllib

import pandas as pd
import pytest
from candidate_files import candidate_text

from pbvi_bench.bounded_loss import LOSSES
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import read
from pbvi_bench.policies.identity import learner_identity
from pbvi_bench.policies.pbb_candidates import CANDIDATES_DIR, candidates_path, read_candidates

BOARD = CANDIDATES_DIR.parent.parent / "leaderboard"
PBB_TASKS = [
    f"pbvi/{name}-v0" for name in ("Swimmer", "HalfCheetah", "Hopper", "Walker2d", "Ant", "Humanoid")
]
SIGMAS = (0.003, 0.03, 0.1)
TINY = {"prior_std": 0.003, "epochs": 2, "minibatches": 3, "hidden": [8]}


def _tried(task: str) -> set[tuple[str, str, str, str]]:
    """(config, overrides, loss name, Monte-Carlo step) of every pbb row of the committed leaderboard on `task`."""
    frame = read(BOARD, task)
    rows = frame[(frame["policy"] == "pbb") & (frame["env"] == task)]
    tried = set()
    for row in rows.itertuples():
        sigma_min, sigma_max, z_max = map(
            float, re.search(r"loss=sigma\[(.*?):(.*?)\]z([^;]*)", row.protocol).groups()
        )
        loss = next(n for n, v in LOSSES.items() if abs(v.sigma_min - sigma_min) < 1e-3 and v.z_max == z_max)
        step = "bernstein" if "monte_carlo=bernstein" in row.protocol else "kl"
        tried.add((row.config, "" if pd.isna(row.overrides) else row.overrides, loss, step))
    return tried


def test_every_task_with_pbb_rows_has_a_candidate_file():
    with_rows = [
        path.stem
        for path in BOARD.glob("*.csv")
        if (read(BOARD, f"pbvi/{path.stem}")["policy"] == "pbb").any()
    ]
    assert sorted(with_rows) == sorted(task.split("/")[1] for task in PBB_TASKS)
    assert sorted(path.stem for path in CANDIDATES_DIR.glob("*.toml")) == sorted(with_rows)


@pytest.mark.parametrize("task", PBB_TASKS)
def test_a_candidate_file_lists_every_config_tried_on_its_task_at_every_sigma_p(task):
    candidates = read_candidates(candidates_path(task), task)
    tried = _tried(task)
    assert tried
    for config, overrides, loss, step in tried:
        extra = {
            key: json.loads(value)
            for key, _, value in (item.partition("=") for item in overrides.split(";") if item)
        }
        for sigma in SIGMAS:
            resolved = learner_identity(
                task, "pbb", config, {**extra, "prior_std": sigma}, quick=False
            ).config
            assert candidates.index_of(resolved, LOSSES[loss], step) is not None, (
                config,
                overrides,
                loss,
                step,
                sigma,
            )


@pytest.mark.parametrize("task", PBB_TASKS)
def test_k_is_the_number_of_candidate_tables_counted_from_the_file(task):
    path = candidates_path(task)
    tables = len(tomllib.loads(path.read_text())["candidates"])
    candidates = read_candidates(path, task)
    assert (
        candidates.num_candidates
        == tables
        == len(re.findall(r"^\[\[candidates\]\]$", path.read_text(), re.MULTILINE))
    )
    assert "grid_size" not in path.read_text() and "num_candidates" not in path.read_text()
    assert candidates.union_kl == pytest.approx(math.log(tables), rel=1e-15)


def test_a_run_is_the_candidate_its_config_loss_and_step_resolve_to(tmp_path):
    path = tmp_path / "Swimmer-v0.toml"
    path.write_text(candidate_text("pbvi/Swimmer-v0", [
        ("f-quad", TINY, "default", "kl"),
        ("f-quad", {**TINY, "prior_std": 0.03}, "default", "kl"),
        ("f-quad", TINY, "expert-calibrated", "bernstein"),
    ]))  # fmt: skip
    candidates = read_candidates(path, "pbvi/Swimmer-v0")
    run = learner_identity("pbvi/Swimmer-v0", "pbb", "f-quad", {"epochs": 2, "minibatches": 3, "hidden": [8]},
                           quick=False).config  # fmt: skip
    assert candidates.index_of(run, LOSSES["default"], "kl") == 0
    assert candidates.index_of(run, LOSSES["expert-calibrated"], "bernstein") == 2
    assert candidates.index_of(run, LOSSES["expert-calibrated"], "kl") is None
    assert candidates.index_of({**run, "prior_std": 0.1}, LOSSES["default"], "kl") is None
    # --quick caps the run's epochs and the candidates' alike
    quick = learner_identity("pbvi/Swimmer-v0", "pbb", "f-quad-prior-50", {}, quick=True).config
    committed = read_candidates(candidates_path("pbvi/Swimmer-v0"), "pbvi/Swimmer-v0")
    calibrated = LOSSES["expert-calibrated"]
    assert committed.index_of(quick, calibrated, "bernstein", quick=True) == 0
    assert committed.index_of(quick, calibrated, "bernstein") is None
    assert candidates.sha256 != committed.sha256 and len(candidates.short_sha256) == 12


def test_a_candidates_run_arguments_run_that_candidate():
    from pbvi_bench.cli.common import _parse_sets

    committed = read_candidates(candidates_path("pbvi/Hopper-v0"), "pbvi/Hopper-v0")
    for index, candidate in enumerate(committed.candidates):
        arguments = candidate.run_arguments("pbvi/Hopper-v0")
        values = dict(zip(arguments[::2], arguments[1::2], strict=True))
        sets = _parse_sets([arguments[i + 1] for i, word in enumerate(arguments) if word == "--set"])
        config = learner_identity("pbvi/Hopper-v0", "pbb", values["--config"], sets, quick=False).config
        assert committed.index_of(config, LOSSES[values["--loss"]], values["--monte-carlo"]) == index


GOOD = candidate_text("pbvi/Swimmer-v0", [("f-quad", TINY, "default", "kl")])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD.replace("task =", "tsk ="), "unknown key in candidate file '{path}': 'tsk'. Did you mean 'task'?"),
        (GOOD.replace("seed = 0\n", ""), "candidate file '{path}' has no 'seed'; it needs task, seed, candidates"),
        (GOOD.replace("seed = 0", "seed = -1"), "{path}: seed: seed must be an integer >= 0, got -1"),
        (GOOD.replace("pbvi/Swimmer-v0", "pbvi/Hopper-v0"), "{path}: task is 'pbvi/Hopper-v0', not the run's task"),
        (GOOD.replace("pbvi/Swimmer-v0", "pbvi/Swimer-v0"), "{path}: task: unknown task id 'pbvi/Swimer-v0'"),
        ('task = "pbvi/Swimmer-v0"\nseed = 0\ncandidates = []\n', "{path}: candidates must be a non-empty array"),
        (GOOD.replace("monte_carlo =", "montecarlo ="), "unknown key in {path}: candidates[0]: 'montecarlo'"),
        (GOOD.replace('loss = "default"\n', ""), "{path}: candidates[0] has no 'loss'; each candidate names"),
        (GOOD.replace('config = "f-quad"', 'config = "f-qud"'), "unknown pbb config in {path}: candidates[0]: 'f-qud'"),
        (GOOD.replace("prior_std = 0.003, ", ""), "{path}: candidates[0].set must be a table of pbb config keys with prior_std"),
        (GOOD.replace("prior_std = 0.003", "prior_std = 0.003, seed = 1"), "{path}: candidates[0].set holds seed"),
        (GOOD.replace("epochs =", "epoch ="), "{path}: candidates[0] (f-quad): unknown pbb config key 'epoch'. Did you mean"),
        (GOOD.replace("prior_std = 0.003", "prior_std = -1"), "{path}: candidates[0] (f-quad): prior_std must be > 0, got -1"),
        (GOOD.replace('loss = "default"', 'loss = "wide"'), "{path}: candidates[0].loss: loss must be one of"),
        (GOOD.replace('"kl"', '"hoeffding"'), "{path}: candidates[0].monte_carlo: monte_carlo must be one of"),
        (GOOD + GOOD.split("\n\n", 1)[1], "{path}: candidates[1] (f-quad prior_std=0.003 epochs=2 minibatches=3 hidden=[8]) repeats candidates[0]"),
        (GOOD.replace("seed = 0", "seed = "), "candidate file '{path}' is not valid TOML"),
    ],
)  # fmt: skip
def test_a_bad_candidate_file_is_one_line_naming_the_file_and_the_key(tmp_path, text, message):
    path = tmp_path / "Swimmer-v0.toml"
    path.write_text(text)
    with pytest.raises(PbviError) as error:
        read_candidates(path, "pbvi/Swimmer-v0")
    assert message.format(path=path) in str(error.value)
    assert "\n" not in str(error.value) and str(path) in str(error.value)


def test_a_missing_candidate_file_is_named(tmp_path):
    with pytest.raises(PbviError, match="candidate file '.*nowhere.toml' does not exist"):
        read_candidates(tmp_path / "nowhere.toml")
