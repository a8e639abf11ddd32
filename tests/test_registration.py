"""A pbb run's pre-registration: the candidate file's hash in the protocol, its K paid, cert_valid only for the rule's choice."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from pathlib import Path

import pytest
from candidate_files import candidate_text
from typer.testing import CliRunner

from pbvi_bench import bounds, datasets, harness, policies
from pbvi_bench.cli import app
from pbvi_bench.errors import PbviError
from pbvi_bench.harness import RunSpec, identify, protocol_of, registration
from pbvi_bench.harness.registration import checkpoint_reasons, register
from pbvi_bench.leaderboard import read
from pbvi_bench.policies.pbb_candidates import CANDIDATES_DIR, candidates_path, read_candidates
from pbvi_bench.protocol import Protocol

TASK = "pbvi/Swimmer-v0"
BOARD = Path(__file__).resolve().parents[1] / "leaderboard"
TINY = {"epochs": 2, "minibatches": 4, "hidden": [8], "certificate_samples": 10}
ENTRIES = [
    (
        "f-quad",
        {"prior_std": 0.003, **TINY},
        "default",
        "kl",
    ),  # 0: the rule's choice (ties with 1, listed first)
    ("f-quad", {"prior_std": 0.03, **TINY}, "default", "kl"),  # 1
    (
        "f-quad",
        {"prior_std": 0.003, "prior_fraction": 0.8, **TINY},
        "default",
        "kl",
    ),  # 2: 2000 certified steps
]


COMMITTED = CANDIDATES_DIR
"""The committed candidate files (the fixture `commit_candidates` puts a test's in their place)."""


def committed_k(task: str) -> int:
    """K of a committed candidate file, counted from its TOML here, not by the code under test."""
    return len(tomllib.loads((COMMITTED / f"{task.split('/')[1]}.toml").read_text())["candidates"])


@pytest.fixture(scope="module")
def train():
    return datasets.load(TASK, "train")


def spec_of(tmp_path, sets: dict, **fields) -> RunSpec:
    return RunSpec(TASK, "pbb", config="f-quad", overrides={**TINY, **sets}, shifts="none", episodes=1,
                   out_dir=str(tmp_path / "runs"), leaderboard_dir=None, progress=False, **fields)  # fmt: skip


def reasons(spec: RunSpec, train) -> tuple[str, ...]:
    return register(spec, identify(spec), train).reasons


def test_the_rules_choice_from_the_committed_file_is_pre_registered(tmp_path, commit_candidates, train):
    commit_candidates(TASK, ENTRIES)
    spec = spec_of(tmp_path, {"prior_std": 0.003})
    registered = register(spec, identify(spec), train)
    assert registered.reasons == () and registered.index == 0 and registered.selection.chosen == 0
    assert registered.num_candidates == 3


def test_a_config_that_is_not_the_rules_choice_is_not_valid(tmp_path, commit_candidates, train):
    # a config given by hand, e.g. the candidate whose own certificate came out lowest, is not the rule's choice
    commit_candidates(TASK, ENTRIES)
    for sets in ({"prior_std": 0.03}, {"prior_fraction": 0.8}):
        (reason,) = reasons(spec_of(tmp_path, sets), train)
        assert reason == "not the rule's choice on Swimmer-v0.toml: it chose candidates[0] " + (
            "f-quad prior_std=0.003 epochs=2 minibatches=4 hidden=[8] certificate_samples=10"
        )


def test_a_config_outside_the_file_is_not_valid(tmp_path, commit_candidates, train):
    commit_candidates(TASK, ENTRIES)
    assert reasons(spec_of(tmp_path, {"prior_std": 0.01}), train) == (
        "config f-quad with certificate_samples=10;epochs=2;hidden=[8];minibatches=4;prior_std=0.01".replace(
            ";", " "
        )
        + " on the default loss with the kl step is not a candidate of Swimmer-v0.toml",
    )
    assert (
        "not a candidate"
        in reasons(spec_of(tmp_path, {"prior_std": 0.003}, monte_carlo="bernstein"), train)[0]
    )


def test_a_changed_or_uncommitted_candidate_file_is_not_valid(
    tmp_path, commit_candidates, train, monkeypatch
):
    path = commit_candidates(TASK, ENTRIES)
    spec = spec_of(tmp_path, {"prior_std": 0.003})
    committed_sha = registration.candidate_file(spec, identify(spec)).short_sha256
    # edited in place after it was committed (a candidate added)
    added = candidate_text(TASK, [("f-quad", {"prior_std": 0.3, **TINY}, "default", "kl")]).split("\n", 2)[2]
    path.write_text(path.read_text() + added)
    (reason,) = reasons(spec, train)
    assert reason.startswith("candidate file Swimmer-v0.toml (sha256 ") and reason.endswith(
        f"is not the committed Swimmer-v0.toml (sha256 {committed_sha})"
    )
    # another file named on the command line, the same candidates in another order
    other = tmp_path / "mine.toml"
    text = commit_candidates(TASK, ENTRIES).read_text()
    other.write_text(text.replace("[[candidates]]", "\n[[candidates]]", 1))
    assert reasons(spec_of(tmp_path, {"prior_std": 0.003}, candidates=str(other)), train)[0].startswith(
        "candidate file mine.toml"
    )
    # never committed
    monkeypatch.setattr(registration, "committed_bytes", lambda path, root=None: None)
    assert reasons(spec, train) == (
        "Swimmer-v0.toml is not committed: a candidate file that is not was not pre-registered",
    )


def test_a_task_without_a_candidate_file_has_no_pre_registered_pbb_certificate(
    tmp_path, commit_candidates, train
):
    commit_candidates("pbvi/Hopper-v0", [("f-quad", {"prior_std": 0.003}, "default", "kl")])  # only Hopper's
    spec = spec_of(tmp_path, {"prior_std": 0.003})
    registered = register(spec, identify(spec), train)
    assert registered.num_candidates == 1 and registered.candidates is None
    assert registered.reasons == (
        "no candidate file for pbvi/Swimmer-v0 (baselines/candidates/): its config was not pre-registered",
    )
    assert protocol_of(spec, identify(spec)).candidates == ""


def test_the_candidate_files_hash_enters_the_protocol_and_changes_with_the_file(tmp_path, commit_candidates):
    path = commit_candidates(TASK, ENTRIES)
    spec = spec_of(tmp_path, {"prior_std": 0.003})
    first = protocol_of(spec, identify(spec))
    assert first.candidates == hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    assert f"candidates={first.candidates}" in first.describe()
    assert Protocol.parse(first.describe(), first.envs) == first
    path.write_text(path.read_text() + "# a comment changes the bytes, and so the hash\n")
    second = protocol_of(spec, identify(spec))
    assert second.candidates != first.candidates and second.hash != first.hash
    assert second == dataclasses.replace(first, candidates=second.candidates)
    # another policy's protocol names no candidate file, and a protocol without one keeps its old hash
    dnn = RunSpec(TASK, "dnn", shifts="none", episodes=1, leaderboard_dir=None)
    assert protocol_of(dnn, identify(dnn)).candidates == ""
    with pytest.raises(PbviError, match="names the candidates of a pbb certificate; 'dnn' is not pbb"):
        identify(RunSpec(TASK, "dnn", candidates=str(path), leaderboard_dir=None))


def test_the_committed_pbb_rows_keep_their_protocol_hashes():
    # rows before candidate files keep the hash they were written with; pre-registered rows name their file
    frame = read(BOARD, "pbvi/Walker2d-v0")
    rows = frame[frame["policy"] == "pbb"]
    before = 0
    for run_id, group in rows.groupby("run_id"):
        text, checksum = str(group["protocol"].iloc[0]), group["certify_sha256"].fillna("").iloc[0]
        protocol = Protocol.parse(text, list(group["env"]), certify_sha256=checksum)
        assert protocol.hash == group["protocol_hash"].iloc[0], run_id
        assert (protocol.candidates == "") == ("candidates=" not in text), run_id
        before += protocol.candidates == ""
    assert before >= 5  # the rows before candidate files are still there, under their own protocol


def test_the_rules_choice_is_kept_and_read_back_by_content(tmp_path, commit_candidates, train, monkeypatch):
    commit_candidates(TASK, ENTRIES)
    monkeypatch.setattr(registration, "git_commit", lambda: "0" * 40)  # a clean checkout
    spec = spec_of(tmp_path, {"prior_std": 0.003})
    first = register(spec, identify(spec), train).selection
    kept = list((tmp_path / "runs" / "selections").glob("Swimmer-v0-*.json"))
    assert len(kept) == 1

    def refuse(*args, **kwargs):
        raise AssertionError("the kept choice is read, not computed again")

    monkeypatch.setattr(registration, "select_candidate", refuse)
    assert register(spec, identify(spec), train).selection == first
    monkeypatch.setattr(
        registration, "git_commit", lambda: "0" * 40 + "+dirty"
    )  # changed code: computed again
    with pytest.raises(AssertionError, match="computed again"):
        register(spec, identify(spec), train)


def test_a_candidate_files_seed_may_not_be_the_monte_carlo_steps(tmp_path, commit_candidates, train):
    commit_candidates(TASK, ENTRIES, seed=harness.CERT_SEED)
    with pytest.raises(PbviError, match="seed = 777 is the seed of the certificate's Monte-Carlo networks"):
        reasons(spec_of(tmp_path, {"prior_std": 0.003}), train)


def test_a_checkpoint_that_pays_another_k_says_so(commit_candidates):
    class Loaded:
        num_candidates = 12

    registered = registration.Registration(candidates=read_candidates(commit_candidates(TASK, ENTRIES)))
    assert checkpoint_reasons(Loaded(), registered) == [
        "the checkpoint pays ln K for K = 12 but Swimmer-v0.toml has 3"
    ]
    Loaded.num_candidates = 3
    assert checkpoint_reasons(Loaded(), registered) == []


def test_the_committed_files_k_is_what_a_run_pays(tmp_path, train):
    for task in ("pbvi/Swimmer-v0", "pbvi/HalfCheetah-v0"):
        spec = RunSpec(task, "pbb", config="f-quad", leaderboard_dir=None, shifts="none")
        registered = register(spec, identify(spec), None)
        assert registered.num_candidates == committed_k(task) >= 12
        assert (
            registered.reasons[-1]
            == f"no training split for the rule's choice among the candidates of {task[5:]}.toml"
        )


def test_a_runs_certificate_pays_ln_k_of_its_file_and_is_valid_only_for_the_rules_choice(
    tmp_path, commit_candidates
):
    k = committed_k(TASK)  # the committed Swimmer file's K: 18
    sigmas = [
        0.003 * (1 + index) for index in range(k)
    ]  # K candidates sharing one prior: the first is the choice
    commit_candidates(TASK, [("f-quad", {"prior_std": sigma, **TINY}, "default", "kl") for sigma in sigmas])
    chosen = harness.run(spec_of(tmp_path, {"prior_std": sigmas[0]}))[0]
    assert (
        chosen.cert_valid is True
        and chosen.cert_invalid_reason is None
        and chosen.cert_bound_holds is not None
    )
    assert (
        f";candidates={hashlib.sha256(candidates_path(TASK).read_bytes()).hexdigest()[:12]}"
        in chosen.protocol
    )
    checkpoint = next((tmp_path / "runs").glob("*/seed0/checkpoint"))
    policy = policies.load(checkpoint)
    arrays = [values.detach().double().numpy() for values in (policy.model.means(), policy.model.stds(),
                                                              policy.model.prior_means())]  # fmt: skip
    closed_form = bounds.gaussian_kl(*arrays, sigmas[0])
    assert chosen.cert_kl == pytest.approx(
        closed_form + math.log(k), rel=1e-12
    )  # ln 18: not ln 3, not capped
    trace = policy.training_trace[-1]["kl"]
    assert trace == pytest.approx(
        float(policy.model.kl_divergence(sigmas[0]).detach()) + math.log(k), rel=1e-5
    )
    other = harness.run(spec_of(tmp_path, {"prior_std": sigmas[1]}))[0]
    assert other.cert_valid is False and other.cert_bound_holds is None
    assert other.cert_invalid_reason.startswith(
        "not the rule's choice on Swimmer-v0.toml: it chose candidates[0]"
    )


def test_certify_select_prints_every_score_and_the_choice(tmp_path, commit_candidates):
    commit_candidates(TASK, ENTRIES)
    result = CliRunner().invoke(app, ["certify", "select", "--task", TASK, "--out", str(tmp_path / "runs")])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert sum(line.strip().startswith(("0 ", "1 ", "2 ")) for line in lines) == 3
    assert any("chosen" in line and "prior_std=0.003" in line for line in lines)
    assert "tied: the first listed wins" in result.output
    assert "K = 3 candidates in" in result.output and "pays ln K = 1.0986" in result.output
    assert "chosen: candidates[0] f-quad prior_std=0.003" in result.output
    assert (
        "run it: pbvi-bench run --task pbvi/Swimmer-v0 --policy pbb --config f-quad --set prior_std=0.003"
        in result.output
    )
    bad = tmp_path / "bad.toml"
    bad.write_text('task = "pbvi/Swimmer-v0"\nseed = 0\n')
    refused = CliRunner().invoke(app, ["certify", "select", "--task", TASK, "--candidates", str(bad)])
    assert refused.exit_code == 2 and "has no 'candidates'" in refused.output
    assert len(refused.output.strip().splitlines()) == 1
