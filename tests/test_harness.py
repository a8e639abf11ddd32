"""Harness: rollouts, each metric against a hand computation, certificates, bad input, end to end."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pbvi_bench import bounds, datasets, harness
from pbvi_bench.cli import app
from pbvi_bench.datasets import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.harness import RunSpec, certificate, nll_metrics, rollout, scoring
from pbvi_bench.harness import trace as trace_module
from pbvi_bench.leaderboard import read
from pbvi_bench.policies import BviConfig, BviPolicy, caveats

PLUGINS = "tests/plugins/toy_policies.py"


class LinearGaussianPolicy:
    """a ~ N(x @ W, s²): a point-estimate policy with a known predictive."""

    def __init__(self, weights: np.ndarray, std: float) -> None:
        self.weights, self.std = weights, std

    def act(self, observations):
        return (observations @ self.weights).astype(np.float32)

    def predictive(self, observations):
        means = (observations.astype(np.float64) @ self.weights)[None]
        return means, np.full_like(means, self.std**2)


class GaussianPosteriorPolicy(LinearGaussianPolicy):
    """W ~ N(W0, t² I) under prior N(0, I): a posterior with a closed-form KL."""

    def __init__(self, weights, std, weight_std):
        super().__init__(weights, std)
        self.weight_std = weight_std

    def kl_divergence(self):
        return bounds.gaussian_kl(self.weights, self.weight_std, 0.0, 1.0)

    def posterior_predictive(self, observations, num_samples, seed):
        rng = np.random.default_rng(seed)
        draws = self.weights + self.weight_std * rng.standard_normal((num_samples, *self.weights.shape))
        means = np.einsum("bi,sio->sbo", observations.astype(np.float64), draws)
        return means, np.full_like(means, self.std**2)


@pytest.fixture
def data() -> Demonstrations:
    return Demonstrations.synthetic(num_episodes=4, steps=100, obs_dim=3, act_dim=2, seed=1)


def test_nll_metrics_match_a_hand_computation(data):
    weights = np.asarray(data.metadata["weights"])
    policy = LinearGaussianPolicy(weights, std=0.2)
    result = nll_metrics(policy, data)
    errors = data.actions.astype(np.float64) - data.observations.astype(np.float64) @ weights
    per_step = (0.5 * np.log(2 * np.pi * 0.04) + 0.5 * errors**2 / 0.04).sum(axis=1)
    assert result["nll_gibbs"] == pytest.approx(per_step.mean(), rel=1e-9)
    assert result["nll_predictive"] == pytest.approx(per_step.mean(), rel=1e-9)  # S = 1
    expert = (0.5 * np.log(2 * np.pi * 0.01) + 0.5 * errors**2 / 0.01).sum(axis=1).mean()
    assert result["nll_expert"] == pytest.approx(expert, rel=1e-5)
    assert result["action_rmse"] == pytest.approx(0.0, abs=1e-5)
    inside = np.abs(errors) <= 1.6448536 * 0.2
    assert result["coverage90"] == pytest.approx(inside.mean(), abs=1e-9)
    assert [float(v) for v in result["nll_gibbs_per_dim"].split(";")] == pytest.approx(
        (0.5 * np.log(2 * np.pi * 0.04) + 0.5 * errors**2 / 0.04).mean(axis=0), rel=1e-5
    )


def test_certificate_bounds_the_training_risk_and_names_its_assumption(data):
    policy = GaussianPosteriorPolicy(np.asarray(data.metadata["weights"]), std=0.2, weight_std=0.05)
    spec = RunSpec("pbvi/Swimmer-v0", "dnn", posterior_samples=50)
    per_step, per_episode, effective = certificate(policy, data, spec)
    assert 0 <= per_step.empirical_risk <= per_step.risk_upper <= per_step.bound <= 1
    assert per_episode.n == 4 and per_step.n == 400
    assert per_episode.bound > per_step.bound  # 4 episodes certify less than 400 steps
    assert per_step.kl == pytest.approx(policy.kl_divergence())
    assert "i.i.d." in per_step.assumption
    assert per_step.delta == 0.05
    # the effective sample size is that of the sampled networks' mean loss at each step
    losses = scoring.sample_risks(policy, data, spec.loss, num_samples=50, seed=scoring.CERT_SEED)
    assert effective == bounds.effective_sample_size(losses.mean(axis=0), data.episode_ids)
    assert 0 < effective <= 1.5 * per_step.n


class DataFreePosteriorPolicy(GaussianPosteriorPolicy):
    """A posterior whose predictor uses the training data through Q alone: it declares no caveats."""

    def __init__(self, weights, std, weight_std, declared=()):
        super().__init__(weights, std, weight_std)
        self.declared = declared

    def certificate_caveats(self):
        return self.declared


def _certificate_columns(policy, data):
    spec = RunSpec("pbvi/Swimmer-v0", "dnn", posterior_samples=20)
    return scoring.certificate_columns(policy, data, spec, certificate(policy, data, spec))


def test_a_policy_declaring_no_caveats_has_a_valid_certificate(data):
    weights = np.asarray(data.metadata["weights"])
    columns = _certificate_columns(DataFreePosteriorPolicy(weights, std=0.2, weight_std=0.05), data)
    assert columns["cert_valid"] is True and columns["cert_invalid_reason"] is None
    assert columns["cert_bound_holds"] == (columns["cert_risk_val"] <= columns["cert_bound"])


def test_a_certificate_whose_predictor_uses_the_data_leaves_holds_empty(data):
    weights = np.asarray(data.metadata["weights"])
    declared = ["noise variance fitted on the certified split", "inputs whitened on it"]
    columns = _certificate_columns(DataFreePosteriorPolicy(weights, 0.2, 0.05, declared), data)
    assert columns["cert_valid"] is False and columns["cert_bound_holds"] is None
    assert (
        columns["cert_invalid_reason"]
        == "noise variance fitted on the certified split; inputs whitened on it"
    )
    assert 0 <= columns["cert_bound"] <= 1 and columns["cert_gap"] is not None  # the numbers stay
    # a plug-in that says nothing: unknown, so not valid either
    undeclared = _certificate_columns(GaussianPosteriorPolicy(weights, std=0.2, weight_std=0.05), data)
    assert undeclared["cert_valid"] is False and undeclared["cert_bound_holds"] is None
    assert undeclared["cert_invalid_reason"] == caveats.UNKNOWN_CAVEAT


@pytest.mark.parametrize(
    ("declared", "message"),
    [
        ("z-scoring", r"must return a list of strings, got 'z-scoring'"),
        (
            ["fitted on the split, and more"],
            r"gave 'fitted on the split, and more': a caveat is one line without commas",
        ),
        ([""], r"must return non-empty strings, got ''"),
    ],
)
def test_bad_declared_caveats_are_named(data, declared, message):
    policy = DataFreePosteriorPolicy(np.asarray(data.metadata["weights"]), 0.2, 0.05, declared)
    with pytest.raises(PbviError, match=message):
        caveats.caveats_of(policy)


def test_the_built_in_learners_name_what_their_certificate_does_not_pay_for():
    fixed = caveats.caveats_of(BviPolicy(BviConfig(likelihood_weight=1e6)))
    assert fixed == [caveats.Z_SCORING, caveats.TRAINING_ACTION_VARIANCE]
    learned = caveats.caveats_of(
        BviPolicy(BviConfig(likelihood_weight=1.0, learn_variance=True, closed_form_kl=True))
    )
    assert learned == [caveats.Z_SCORING, caveats.LOG_VARIANCE_POINT_ESTIMATE]
    assert all("," not in c and ";" not in c for c in fixed + learned)


def test_paper_bound_columns_compare_lambda_times_the_nll():
    # z-scored units equal action units at unit action std; the bound is λ-scaled
    paper = {"bound": 6.9434e6, "action_std": np.ones(2), "likelihood_weight": 1e6}
    columns = scoring.paper_bound_columns(6.44, paper)
    assert columns["paper_bound_lambda"] == 1e6 and columns["paper_bound_holds"] is True
    assert columns["paper_bound_margin"] == pytest.approx(0.5034)
    above = scoring.paper_bound_columns(7.0, paper)  # 7 <= 6.9e6, but 7e6 > 6.9434e6
    assert above["paper_bound_holds"] is False and above["paper_bound_margin"] == pytest.approx(-0.0566)
    unit = scoring.paper_bound_columns(6.44, {**paper, "bound": 56.96, "likelihood_weight": 1.0})
    assert unit["paper_bound_margin"] == 56.96 - 6.44  # λ = 1: bound − NLL, as before


def test_the_trace_records_a_monitor_and_reads_an_old_trace_s_name():
    new = [{"epoch": e, "elbo": -100.0 + e, "cert_monitor": 0.9 - 0.1 * e} for e in range(1, 5)]
    assert trace_module.trace_correlations(new)["trace_r_cert"] == pytest.approx(1.0)

    class Loaded:  # a checkpoint trained before the rename
        training_trace = [{"epoch": e, "loss": 1.0, "cert_bound": 0.5} for e in range(1, 3)]

    renamed = trace_module.finish_trace(Loaded(), None)
    assert [sorted(record) for record in renamed] == [["cert_monitor", "epoch", "loss"]] * 2


def test_rollouts_are_seeded_and_batched():
    calls = []

    def act(obs):
        calls.append(obs.shape)
        return np.zeros((obs.shape[0], 2))

    first = rollout(act, "pbvi/Swimmer-v0", episodes=3)
    second = rollout(act, "pbvi/Swimmer-v0", episodes=3)
    np.testing.assert_array_equal(first.returns, second.returns)
    assert set(calls) == {(3, 8)}
    assert first.lengths.tolist() == [1000, 1000, 1000]
    assert not first.failed.any()


def test_nan_or_misshaped_actions_end_episodes_as_failed():
    def nan_first(obs):
        actions = np.zeros((obs.shape[0], 2))
        actions[0] = np.nan
        return actions

    result = rollout(nan_first, "pbvi/Swimmer-v0", episodes=3)
    assert result.failed.tolist() == [True, False, False]
    assert result.lengths.tolist() == [0, 1000, 1000]
    wrong = rollout(lambda obs: np.zeros((obs.shape[0], 3)), "pbvi/Swimmer-v0", episodes=2)
    assert wrong.failed.all()


runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_a_nan_plugin_is_counted_as_failed_and_the_run_goes_on(tmp_path):
    result = invoke("run", "--task", "pbvi/Swimmer-v0", "--policy", f"{PLUGINS}:SometimesNaNPolicy",
                    "--episodes", "2", "--shifts", "pbvi/SwimmerHeavy-v0", "--leaderboard", str(tmp_path / "b"),
                    "--out", str(tmp_path / "runs"))  # fmt: skip
    assert result.exit_code == 0, result.output
    frame = read(tmp_path / "b", "pbvi/Swimmer-v0")
    assert frame["failed_episodes"].tolist() == [1, 1]
    assert frame["env"].tolist() == ["pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0"]
    assert frame["nll_gibbs"].isna().all()  # an act-only policy has no NLL
    assert frame["cert_bound"].isna().all()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--task", "pbvi/Swimer-v0", "--policy", "dnn"], "unknown task id 'pbvi/Swimer-v0'"),
        (["--task", "pbvi/Swimmer-v0", "--policy", "gp"], "unknown policy 'gp'"),
        (["--task", "pbvi/Swimmer-v0", "--policy", "dnn", "--set", "widht=3"], "widht"),
        (["--task", "pbvi/Swimmer-v0", "--policy", "bvi", "--config", "C9"], "C9"),
        (["--task", "pbvi/SwimmerHeavy-v0", "--policy", "dnn"], "train on a nominal task"),
        (["--task", "pbvi/Swimmer-v0", "--policy", "dnn", "--seeds", "a,b"], "--seeds expects"),
    ],
)
def test_bad_input_is_one_line_and_writes_no_row(tmp_path, args, message):
    result = runner.invoke(
        app, ["run", *args, "--leaderboard", str(tmp_path / "b"), "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2
    assert message in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "b").exists()


def test_a_missing_dataset_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("PBVI_DATA_DIR", str(tmp_path / "nowhere"))
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", "dnn", "--leaderboard",
                                 str(tmp_path / "b")])  # fmt: skip
    assert result.exit_code == 2
    assert "no dataset manifest" in result.output


@pytest.mark.slow
def test_quick_bvi_run_end_to_end_and_checkpoint_reuse(tmp_path):
    board, out = tmp_path / "board", tmp_path / "runs"
    result = invoke("run", "--task", "pbvi/Swimmer-v0", "--policy", "bvi", "--config", "C3", "--quick",
                    "--shifts", "pbvi/SwimmerHeavy-v0,pbvi/SwimmerTorso2-v0", "--set", "epochs=3",
                    "--leaderboard", str(board), "--out", str(out))  # fmt: skip
    assert result.exit_code == 0, result.output
    frame = read(board, "pbvi/Swimmer-v0")
    assert frame["env"].tolist() == ["pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0", "pbvi/SwimmerTorso2-v0"]
    assert frame["overrides"].unique().tolist() == ["epochs=3"]
    assert frame["protocol_hash"].nunique() == 1  # one protocol per run, never pooled with full runs
    assert (
        frame["protocol"].iloc[0].startswith("train[epochs=3];quick;episodes=2;envs=3;posterior_samples=20")
    )
    nominal = frame.iloc[0]
    assert 0 <= nominal["cert_risk_train"] <= nominal["cert_bound"] <= 1
    # bvi z-scores on the certified split: its certificate is not valid, and says why
    assert nominal["cert_valid"] == False and pd.isna(nominal["cert_bound_holds"])  # noqa: E712
    assert nominal["cert_invalid_reason"] == f"{caveats.Z_SCORING}; {caveats.TRAINING_ACTION_VARIANCE}"
    assert math.isclose(nominal["cert_gap"], nominal["cert_bound"] - nominal["cert_risk_val"])
    weight = nominal["paper_bound_lambda"]
    assert weight == 1e12 and nominal["paper_bound"] > 1e12  # C3's bound, as the paper prints it
    assert nominal["paper_bound_holds"] == (weight * nominal["nll_paper_units"] <= nominal["paper_bound"])
    assert nominal["paper_bound_margin"] == pytest.approx(
        (nominal["paper_bound"] - weight * nominal["nll_paper_units"]) / weight, abs=1e-9
    )
    assert nominal["nll_expert"] < nominal["nll_gibbs"]
    assert "i.i.d." in nominal["cert_assumption"]
    assert frame.iloc[2][["nll_gibbs", "cert_risk_val"]].isna().all()  # a ladder env has no validation data
    run_dir = next(out.iterdir())
    metrics = json.loads((run_dir / "seed0" / "metrics.json").read_text())
    assert metrics["certificate"][0]["n"] == 10_000
    assert "cert_monitor" in (run_dir / "seed0" / "trace.csv").read_text().splitlines()[0].split(",")

    again = invoke("run", "--task", "pbvi/Swimmer-v0", "--policy", "bvi", "--config", "C3", "--quick",
                   "--shifts", "none", "--checkpoint", str(run_dir / "seed0" / "checkpoint"),
                   "--leaderboard", str(board), "--out", str(out))  # fmt: skip
    assert again.exit_code == 0, again.output
    reloaded = read(board, "pbvi/Swimmer-v0").iloc[-1]
    assert reloaded["nll_gibbs"] == pytest.approx(nominal["nll_gibbs"], rel=1e-12)
    wrong = runner.invoke(app, ["run", "--task", "pbvi/HalfCheetah-v0", "--policy", "bvi", "--checkpoint",
                                str(run_dir / "seed0" / "checkpoint"), "--leaderboard", str(board)])  # fmt: skip
    assert wrong.exit_code == 2
    assert "was trained on 'pbvi/Swimmer-v0'" in wrong.output


def test_the_same_seed_gives_an_identical_score(tmp_path):
    spec = RunSpec("pbvi/Swimmer-v0", "dnn", overrides={"epochs": 2}, shifts="none", episodes=1,
                   out_dir=str(tmp_path), leaderboard_dir=None, progress=False)  # fmt: skip
    first, second = harness.run(spec), harness.run(spec)
    volatile = {"run_id", "time", "wall_seconds"}
    strip = [{k: v for k, v in dataclasses.asdict(r).items() if k not in volatile} for r in (*first, *second)]
    assert strip[0] == strip[1]


def test_demos_trains_on_exactly_the_first_k_training_episodes(tmp_path):
    record = tmp_path / "fitted.json"
    spec = RunSpec("pbvi/Swimmer-v0", f"{PLUGINS}:EpisodeRecorder", overrides={"record": str(record)},
                   shifts="none", episodes=1, demos=2, out_dir=str(tmp_path), leaderboard_dir=None,
                   progress=False)  # fmt: skip
    [row] = harness.run(spec)
    train = datasets.load("pbvi/Swimmer-v0", "train")
    first_two = np.isin(train.episode_ids, np.unique(train.episode_ids)[:2])
    assert json.loads(record.read_text()) == {"episodes": [0, 1], "steps": int(first_two.sum())}
    assert (
        ";demos=2" in row.protocol
        and row.protocol_hash
        != harness.protocol_of(dataclasses.replace(spec, demos=0), harness.identify(spec)).hash
    )
    with pytest.raises(
        PbviError, match=r"demos must be an integer in 1\.\.10 \(the split's episodes\), got 11"
    ):
        harness.run(dataclasses.replace(spec, demos=11))
    with pytest.raises(PbviError, match="trains nothing"):
        RunSpec("pbvi/Swimmer-v0", "expert", demos=1)


def test_the_original_codes_dnn_is_scored_with_its_time_feature_and_reloads(tmp_path):
    spec = RunSpec("pbvi/Swimmer-v0", "dnn", config="paper", overrides={"epochs": 3},
                   shifts=("pbvi/SwimmerHeavy-v0",), episodes=2, out_dir=str(tmp_path),
                   leaderboard_dir=str(tmp_path / "board"), progress=False)  # fmt: skip
    rows = harness.run(spec)
    assert [row.config for row in rows] == ["paper", "paper"]
    assert all(math.isfinite(row.nll_gibbs) for row in rows)  # validation steps carry their t column
    [checkpoint] = tmp_path.glob("*/seed0/checkpoint")
    again = harness.run(dataclasses.replace(spec, policy=None, config=None, overrides={},
                                            checkpoint=str(checkpoint), leaderboard_dir=None))  # fmt: skip
    assert [row.returns for row in again] == [row.returns for row in rows]
    assert [row.nll_gibbs for row in again] == pytest.approx([row.nll_gibbs for row in rows], rel=1e-12)


def test_kept_inertia_is_the_evaluated_physics_and_enters_the_protocol(tmp_path):
    kwargs = dict(shifts=("pbvi/HalfCheetahLight-v0",), episodes=2, out_dir=str(tmp_path),
                  leaderboard_dir=None, progress=False)  # fmt: skip
    recomputed = harness.run(RunSpec("pbvi/HalfCheetah-v0", "expert", **kwargs))
    kept = harness.run(RunSpec("pbvi/HalfCheetah-v0", "expert", inertia="kept", **kwargs))
    assert recomputed[0].returns == kept[0].returns  # the nominal body has no mass change
    assert recomputed[1].returns != kept[1].returns
    assert kept[1].protocol.endswith(";inertia=kept") and kept[1].protocol_hash != recomputed[1].protocol_hash
    with pytest.raises(PbviError, match="inertia must be one of"):
        RunSpec("pbvi/HalfCheetah-v0", "expert", inertia="nominal")


def test_runspec_validates_its_numbers():
    with pytest.raises(PbviError, match="episodes must be a positive integer, got 0"):
        RunSpec("pbvi/Swimmer-v0", "dnn", episodes=0)
    with pytest.raises(PbviError, match="delta must be in"):
        RunSpec("pbvi/Swimmer-v0", "dnn", delta=1.5)


# --- failures are visible, interruptions keep finished work -------------------------------------


def test_a_failure_names_its_cause_and_first_step():
    def raising(obs):
        raise RuntimeError("boom")

    result = rollout(raising, "pbvi/Swimmer-v0", episodes=2)
    assert result.failed.all() and result.first_failure == "episode 0, step 0: act raised RuntimeError: boom"

    def nan_late(obs):
        actions = np.zeros((obs.shape[0], 2))
        if nan_late.calls == 5:
            actions[1] = np.nan
        nan_late.calls += 1
        return actions

    nan_late.calls = 0
    late = rollout(nan_late, "pbvi/Swimmer-v0", episodes=2)
    assert late.failed.tolist() == [False, True]
    assert late.first_failure == "episode 1, step 5: NaN or infinite action"
    wrong = rollout(lambda obs: np.zeros((obs.shape[0], 3)), "pbvi/Swimmer-v0", episodes=1)
    assert wrong.first_failure == "episode 0, step 0: wrong action shape (1, 3), expected (1, 2)"


def test_failed_episodes_warn_and_strict_writes_no_row(tmp_path):
    args = ["run", "--task", "pbvi/Swimmer-v0", "--policy", f"{PLUGINS}:SometimesNaNPolicy", "--episodes", "2",
            "--shifts", "none", "--out", str(tmp_path / "runs")]  # fmt: skip
    loose = runner.invoke(app, [*args, "--leaderboard", str(tmp_path / "loose")])
    assert loose.exit_code == 0
    assert "warning: pbvi/Swimmer-v0 seed 0: 1 of 2 episodes failed" in loose.output
    assert "episode 0, step 0: NaN or infinite action" in loose.output
    row = read(tmp_path / "loose", "pbvi/Swimmer-v0").iloc[0]
    assert row["failure"] == "episode 0, step 0: NaN or infinite action"
    assert [float(v) for v in row["returns"].split(";")][0] == 0.0
    strict = runner.invoke(app, [*args, "--leaderboard", str(tmp_path / "strict"), "--strict"])
    assert strict.exit_code == 1 and "--strict" in strict.output and "no rows written" in strict.output
    assert not (tmp_path / "strict").exists()


def test_per_episode_returns_are_stored_in_the_row_and_metrics_json(tmp_path):
    spec = RunSpec("pbvi/Swimmer-v0", "expert", episodes=3, shifts="none", out_dir=str(tmp_path),
                   leaderboard_dir=str(tmp_path / "b"), progress=False)  # fmt: skip
    [row] = harness.run(spec)
    returns = [float(v) for v in row.returns.split(";")]
    assert len(returns) == 3 and np.mean(returns) == pytest.approx(row.return_mean, rel=1e-12)
    metrics = json.loads(next(tmp_path.glob("*/seed0/metrics.json")).read_text())
    assert metrics["returns"]["pbvi/Swimmer-v0"] == returns
    assert metrics["protocol"]["episodes"] == 3 and metrics["identity"]["policy"] == "expert"


@pytest.mark.slow
def test_ctrl_c_after_seed_0_keeps_its_rows_and_leaves_no_stray_files(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    board, out = tmp_path / "board", tmp_path / "runs"
    command = [sys.executable, "-m", "pbvi_bench", "run", "--task", "pbvi/Swimmer-v0", "--policy",
               f"{PLUGINS}:SlowZeroPolicy", "--seeds", "0,1", "--episodes", "1", "--shifts", "none",
               "--leaderboard", str(board), "--out", str(out)]  # fmt: skip
    # the run stands for one in a terminal: a test run started in the background (`cmd &` in a
    # script) passes its children an ignored SIGINT, and Python then installs no Ctrl-C handler
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    csv = board / "Swimmer-v0.csv"
    deadline = time.monotonic() + 300  # only bounds a hang: the test waits for seed 1 to start, not a time
    while not list(out.glob("*/seed1")) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert csv.exists() and list(out.glob("*/seed1")), process.communicate()[0]
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 130, output
    assert "interrupted during seed 1: kept 1 rows of seeds [0]" in output
    assert read(board, "pbvi/Swimmer-v0")["seed"].tolist() == [0]
    assert sorted(p.name for p in board.iterdir()) == ["Swimmer-v0.csv"]  # no .tmp, no .lock
    [run_dir] = list(out.iterdir())
    assert sorted(p.name for p in run_dir.iterdir()) == ["run.json", "seed0"]
    assert os.listdir(run_dir / "seed0")


def test_a_run_interrupted_in_its_first_seed_leaves_no_run_folder(tmp_path, monkeypatch):
    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(scoring, "rollout", interrupt)
    spec = RunSpec("pbvi/Swimmer-v0", "expert", episodes=1, shifts="none", out_dir=str(tmp_path / "runs"),
                   leaderboard_dir=str(tmp_path / "b"), progress=False)  # fmt: skip
    with pytest.raises(harness.RunInterrupted, match="interrupted during seed 0: kept 0 rows"):
        harness.run(spec)
    assert not list((tmp_path / "runs").iterdir()) and not (tmp_path / "b").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "epochs=abc"], "epochs must be an integer >= 1, got 'abc'"),
        (["--set", "epochs=2.5"], "epochs must be an integer >= 1, got 2.5"),
        (["--set", "epochs=2", "--set", "epochs=3"], "--set epochs is given twice"),
        (["--seeds", "0,0"], "--seeds lists seed 0 more than once"),
        (["--seeds", "1.0"], "--seeds expects comma-separated integers >= 0"),
        (["--seeds", "-1"], "--seeds expects comma-separated integers >= 0"),
        (["--threads", "0"], "--threads must be an integer >= 1, got 0"),
        (["--config", "C9"], "unknown dnn config 'C9'. Allowed: paper"),
    ],
)
def test_bad_values_get_one_line_errors(tmp_path, args, message):
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", "dnn", *args,
                                 "--leaderboard", str(tmp_path / "b"), "--out", str(tmp_path / "r")])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "b").exists() and not (tmp_path / "r").exists()


def test_run_pins_one_torch_thread_by_default(tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(torch, "set_num_threads", lambda n: calls.append(n))
    calls: list[int] = []
    for extra in ([], ["--threads", "2"]):
        runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", "expert", "--episodes", "1",
                            "--shifts", "none", "--leaderboard", str(tmp_path / "b"), "--out", str(tmp_path),
                            *extra])  # fmt: skip
    assert calls == [1, 2]


@pytest.mark.slow
def test_the_monte_carlo_step_is_the_protocols_and_bernstein_is_tighter_at_many_samples(tmp_path):
    from pbvi_bench.harness import RunSpec, run

    def spec(step: str) -> RunSpec:
        return RunSpec(
            task_id="pbvi/Swimmer-v0", policy="bvi", config="C1", quick=True, shifts="none", posterior_samples=20,
            monte_carlo=step, out_dir=str(tmp_path / "runs"), leaderboard_dir=None, progress=False,
        )  # fmt: skip

    (kl_row,) = run(spec("kl"))
    (bernstein_row,) = run(spec("bernstein"))
    assert (
        kl_row.protocol_hash != bernstein_row.protocol_hash
        and "monte_carlo=bernstein" in bernstein_row.protocol
    )
    assert bernstein_row.cert_risk_train == kl_row.cert_risk_train  # the same networks, another step
    assert (
        "empirical Bernstein" in bernstein_row.cert_assumption and "Bernstein" not in kl_row.cert_assumption
    )
    with pytest.raises(PbviError, match="monte_carlo must be one of"):
        spec("hoeffding")


def _saved_dnn_checkpoint(folder):
    """A one-epoch dnn on Swimmer-shaped synthetic data, saved with its identity as a run checkpoint."""
    from pbvi_bench import policies
    from pbvi_bench.policies.identity import IDENTITY_FILE, learner_identity

    data = Demonstrations.synthetic(num_episodes=2, steps=20, obs_dim=8, act_dim=2, seed=0)
    policies.make("dnn", epochs=1, hidden=[4]).fit(data, progress=False).save(folder)
    identity = learner_identity("pbvi/Swimmer-v0", "dnn", None, {"epochs": 1, "hidden": [4]}, quick=False)
    (folder / IDENTITY_FILE).write_text(json.dumps(identity.record()))
    return folder


@pytest.mark.parametrize("damage", ["truncated", "random bytes"])
def test_a_damaged_checkpoint_state_is_one_line_naming_the_file(tmp_path, damage):
    checkpoint = _saved_dnn_checkpoint(tmp_path / "checkpoint")
    state = checkpoint / "state.pt"
    content = state.read_bytes()
    state.write_bytes(
        content[: len(content) // 2] if damage == "truncated" else np.random.default_rng(0).bytes(500)
    )
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--checkpoint", str(checkpoint),
                                 "--episodes", "1", "--shifts", "none", "--leaderboard", str(tmp_path / "b"),
                                 "--out", str(tmp_path / "r")])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert f"cannot read the policy state {str(state)!r}" in " ".join(result.output.split())
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


def test_a_plugin_whose_constructor_raises_is_one_line(tmp_path):
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", f"{PLUGINS}:RaisingInit",
                                 "--set", "width=5", "--episodes", "1", "--shifts", "none",
                                 "--leaderboard", str(tmp_path / "b"), "--out", str(tmp_path / "r")])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert "plug-in 'toy_policies.py:RaisingInit': __init__ raised ValueError: width must be even, got 5" in (
        result.output
    )
    assert "Traceback" not in result.output
    assert not (tmp_path / "b").exists() and not list((tmp_path / "r").glob("*"))


@pytest.mark.parametrize("option", ["--leaderboard", "--out"])
@pytest.mark.parametrize("under", [False, True])
def test_a_file_given_as_leaderboard_or_out_folder_is_refused_before_training(tmp_path, option, under):
    taken = tmp_path / "taken.txt"
    taken.write_text("not a folder\n")
    folder = taken / "sub" if under else taken
    record = tmp_path / "record.json"  # EpisodeRecorder.fit writes it: its absence says no training ran
    paths = {"--leaderboard": str(tmp_path / "b"), "--out": str(tmp_path / "r"), option: str(folder)}
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", f"{PLUGINS}:EpisodeRecorder",
                                 "--set", f"record={record}", "--episodes", "1", "--shifts", "none",
                                 *(item for pair in paths.items() for item in pair)])  # fmt: skip
    assert result.exit_code == 2, result.output
    where = f"lies under the file {str(taken)!r}" if under else "is a file"
    assert f"{option} {str(folder)!r} {where}; it must be a folder" in " ".join(result.output.split())
    assert "Traceback" not in result.output
    assert not record.exists() and not (tmp_path / "b").exists() and not (tmp_path / "r").exists()


@pytest.mark.parametrize("shift", ["pbvi/HalfCheetahLight-v0", "pbvi/dmc-swimmer6-Heavy-v0"])
def test_a_shift_of_another_task_family_is_refused_before_training(tmp_path, shift):
    family = "halfcheetah" if "Cheetah" in shift else "dmc-swimmer6"
    message = f"shift {shift!r} is of the {family} family"
    with pytest.raises(
        PbviError, match=message + r".* not the swimmer family of 'pbvi/Swimmer-v0'; allowed: "
    ):
        RunSpec("pbvi/Swimmer-v0", "dnn", shifts=("pbvi/SwimmerHeavy-v0", shift))
    record = tmp_path / "record.json"
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", f"{PLUGINS}:EpisodeRecorder",
                                 "--set", f"record={record}", "--episodes", "1", "--shifts", shift,
                                 "--leaderboard", str(tmp_path / "b"), "--out", str(tmp_path / "r")])  # fmt: skip
    assert result.exit_code == 2, result.output
    output = " ".join(result.output.split())
    assert message in output and "pbvi/SwimmerTorso10-v0" in output and "Traceback" not in output
    assert not record.exists() and not (tmp_path / "b").exists()


def test_a_perturbed_certificate_for_a_plugin_without_point_networks_is_one_line(tmp_path):
    record = tmp_path / "record.json"
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", f"{PLUGINS}:EpisodeRecorder",
                                 "--set", f"record={record}", "--episodes", "1", "--shifts", "none",
                                 "--perturbed-certificate", "8", "--leaderboard", str(tmp_path / "b"),
                                 "--out", str(tmp_path / "r")])  # fmt: skip
    assert result.exit_code == 2, result.output
    output = " ".join(result.output.split())
    assert (
        "'toy_policies.py:EpisodeRecorder' has no point_networks(). Policies that have: dnn, ensemble"
        in output
    )
    assert "Traceback" not in output and not record.exists() and not (tmp_path / "b").exists()
