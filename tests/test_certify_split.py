"""The certify split: fresh expert episodes collected on demand, checksummed, not shipped."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from pbvi_bench import datasets
from pbvi_bench.cli import app
from pbvi_bench.collect import CERTIFY_FIRST_SEED, SPLIT_SEEDS
from pbvi_bench.demonstrations import DEFAULT_DATA_DIR
from pbvi_bench.errors import PbviError

TASK = "pbvi/Swimmer-v0"
runner = CliRunner()


@pytest.fixture
def swimmer_data(tmp_path, monkeypatch):
    folder = tmp_path / "data"
    folder.mkdir()
    manifest = json.loads((DEFAULT_DATA_DIR / "manifest.json").read_text())
    manifest["datasets"] = {TASK: manifest["datasets"][TASK]}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    shutil.copytree(DEFAULT_DATA_DIR / "Swimmer-v0", folder / "Swimmer-v0")
    monkeypatch.setenv("PBVI_DATA_DIR", str(folder))
    return folder


@pytest.fixture
def collected(swimmer_data):
    record = datasets.collect_certify(TASK, episodes=3, chunk=2, max_episode_steps=50)
    return swimmer_data, record


def test_a_certify_split_is_fresh_episodes_recorded_with_their_checksum(collected):
    folder, record = collected
    data = datasets.load(TASK, "certify")
    assert record["num_episodes"] == 3 and record["num_steps"] == data.num_steps == 150
    assert record["episode_seeds"] == [CERTIFY_FIRST_SEED + i for i in range(3)]
    assert not set(record["episode_seeds"]) & set(range(SPLIT_SEEDS["validation"] + 10))
    np.testing.assert_array_equal(np.unique(data.episode_ids), [0, 1, 2])
    assert data.metadata["files"]["certify"]["sha256"] == record["sha256"]
    assert (TASK, "certify") in [(i.task_id, i.split) for i in datasets.list()]
    assert str(folder / "Swimmer-v0" / "certify.npz") in [path for path, _ in datasets.verify()]
    # what its bytes depend on besides the seeds: the packages, the CPU and the thread count
    import torch

    from pbvi_bench.provenance import package_versions

    assert record["versions"] == package_versions()
    assert record["machine"]["torch_threads"] == str(torch.get_num_threads())
    assert record["machine"]["processor"] and record["machine"]["torch_cpu_capability"]
    # The expert's Gaussian is evaluated on the recorded observations.
    validation = datasets.load(TASK, "validation")
    assert data.expert_std.shape == data.actions.shape
    assert np.all(data.expert_std > 0) and np.allclose(
        data.expert_std.mean(), validation.expert_std.mean(), rtol=0.5
    )


def test_the_same_seed_gives_the_same_bytes(swimmer_data):
    first = datasets.collect_certify(TASK, episodes=2, chunk=2, max_episode_steps=30)
    second = datasets.collect_certify(TASK, episodes=2, chunk=2, max_episode_steps=30)
    assert first["sha256"] == second["sha256"]


def test_an_uncollected_certify_split_is_skipped_by_verify_and_named_by_load(collected):
    folder, _ = collected
    (folder / "Swimmer-v0" / "certify.npz").unlink()
    assert not any(path.endswith("certify.npz") for path, _ in datasets.verify())
    assert (TASK, "certify") not in [(i.task_id, i.split) for i in datasets.list()]
    with pytest.raises(
        PbviError,
        match=r"certify split of 'pbvi/Swimmer-v0' \(3 episodes\) is not shipped; collect it with `pbvi-bench datasets collect --task pbvi/Swimmer-v0 --split certify --episodes 3`",
    ):
        datasets.load(TASK, "certify")


def test_an_altered_certify_file_fails_verify(collected):
    folder, _ = collected
    path = folder / "Swimmer-v0" / "certify.npz"
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(PbviError, match="corrupted or altered"):
        datasets.verify()


@pytest.mark.parametrize("episodes", [0, -1, 2.5, True])
def test_bad_episode_counts_are_named(swimmer_data, episodes):
    with pytest.raises(PbviError, match=f"episodes must be a whole number of at least 1, got {episodes!r}"):
        datasets.collect_certify(TASK, episodes=episodes)


def test_a_ladder_task_has_no_certify_split(swimmer_data):
    with pytest.raises(PbviError, match="has no standard splits"):
        datasets.collect_certify("pbvi/SwimmerTorso2-v0", episodes=2)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--split", "certify"], "--split certify needs --episodes N"),
        (["--episodes", "5"], "--episodes applies to --split certify only"),
        (["--split", "test"], "unknown --split 'test'; allowed: standard, certify"),
        (["--threads", "0"], "--threads must be an integer >= 1, got 0"),
    ],
)
def test_the_cli_names_bad_split_options(swimmer_data, arguments, message):
    result = runner.invoke(app, ["datasets", "collect", "--task", TASK, *arguments])
    assert result.exit_code != 0
    assert message in result.output


def test_the_cli_collects_on_one_thread_unless_told(swimmer_data, monkeypatch):
    """The chaotic episodes' bytes depend on the thread count, so collection pins one by default."""
    import torch

    seen: list[tuple[str, int]] = []

    def record(split: str):
        def collect(*args, **kwargs):
            seen.append((split, torch.get_num_threads()))
            return (
                {"files": {}} if split == "standard" else {"num_episodes": 1, "num_steps": 1, "sha256": "0"}
            )

        return collect

    monkeypatch.setattr(datasets, "collect", record("standard"))
    monkeypatch.setattr(datasets, "collect_certify", record("certify"))
    before = torch.get_num_threads()
    torch.set_num_threads(3)  # neither the default nor the option's values: a missing pin shows
    try:
        for extra in ([], ["--threads", "2"], ["--split", "certify", "--episodes", "1"]):
            result = runner.invoke(app, ["datasets", "collect", "--task", TASK, *extra])
            assert result.exit_code == 0, result.output
    finally:
        torch.set_num_threads(before)
    assert seen == [("standard", 1), ("standard", 2), ("certify", 1)]


@pytest.fixture
def certify_run(swimmer_data, tmp_path):
    from pbvi_bench.harness import RunSpec

    datasets.collect_certify(TASK, episodes=4, chunk=4, max_episode_steps=40)

    def run(policy: str, config: str | None = None, episodes: int = 4, step: str = "kl"):
        from pbvi_bench.harness import run as run_harness

        spec = RunSpec(
            task_id=TASK, policy=policy, config=config, quick=True, shifts=("pbvi/SwimmerHeavy-v0",),
            out_dir=str(tmp_path / "runs"), leaderboard_dir=str(tmp_path / "board"), progress=False,
            certify_episodes=episodes, certify_step=step,
        )  # fmt: skip
        return run_harness(spec)

    return run


@pytest.mark.slow
def test_the_fresh_episode_certificate_fills_the_nominal_row_only(certify_run):
    from pbvi_bench import bounds

    nominal, shifted = certify_run("bvi", "C1")
    assert nominal.env == TASK and nominal.certify_episodes == 4
    assert 0 <= nominal.certify_risk <= nominal.certify_bound <= 1
    assert nominal.certify_bound == pytest.approx(bounds.test_set_bound(nominal.certify_risk, 4, 0.05))
    assert shifted.certify_episodes is None and shifted.certify_bound is None
    assert "certify_episodes=4" in nominal.protocol
    # the split's checksum is the run's: every row carries it, and it is in the protocol
    recorded = datasets.recorded_sha256(TASK, "certify")
    assert nominal.certify_sha256 == shifted.certify_sha256 == recorded
    assert nominal.protocol.endswith(f"certify_sha256={recorded[:12]}")


def test_a_recollected_certify_split_gives_another_protocol(swimmer_data):
    from pbvi_bench.harness import RunSpec, identify, protocol_of

    spec = RunSpec(task_id=TASK, policy="dnn", shifts="none", certify_episodes=3)
    datasets.collect_certify(TASK, episodes=3, chunk=3, max_episode_steps=40)
    first = protocol_of(spec, identify(spec))
    datasets.collect_certify(TASK, episodes=3, chunk=3, max_episode_steps=30)  # other steps, other bytes
    second = protocol_of(spec, identify(spec))
    assert first.certify_sha256 != second.certify_sha256 and first.hash != second.hash


def test_each_certify_episode_gets_its_own_posterior_networks(swimmer_data):
    from pbvi_bench.harness import certify
    from pbvi_bench.harness.spec import RunSpec

    datasets.collect_certify(TASK, episodes=3, chunk=3, max_episode_steps=20)
    data = datasets.load(TASK, "certify")
    seeds = []

    class Recorder:
        def posterior_predictive(self, observations, num_samples, seed):
            seeds.append((len(observations), num_samples, seed))
            return np.zeros((num_samples, len(observations), 2)), np.ones((num_samples, len(observations), 2))

    spec = RunSpec(task_id=TASK, policy="dnn")
    risks = certify._posterior_episode_risks(Recorder(), data, spec)
    first = certify.CERTIFY_SEED
    assert seeds == [(20, certify.NETWORKS_PER_EPISODE, first + e) for e in range(3)]
    assert risks.shape == (3,) and np.all((risks >= 0) & (risks <= 1))


def test_a_point_predictor_gets_the_test_set_bound_of_its_episodes(certify_run):
    from pbvi_bench import bounds

    row = certify_run("dnn")[0]
    assert row.certify_bound == pytest.approx(bounds.test_set_bound(row.certify_risk, 4, 0.05))


def test_a_certify_split_of_another_size_fails_before_training(certify_run):
    with pytest.raises(
        PbviError,
        match=r"has 4 episodes, not 1000; collect 1000 with `pbvi-bench datasets collect --task pbvi/Swimmer-v0 --split certify --episodes 1000`",
    ):
        certify_run("dnn", episodes=1000)


def test_the_fresh_episode_bound_is_the_test_set_bound_of_the_episode_mean():
    from pbvi_bench import bounds

    risks = np.array([0.2, 0.25, 0.22, 0.3])
    assert bounds.fresh_episode_bound(risks, 0.05) == bounds.test_set_bound(float(risks.mean()), 4, 0.05)
    with pytest.raises(PbviError, match=r"must lie in \[0, 1\]"):
        bounds.fresh_episode_bound(np.array([0.2, 1.5]))


def test_the_fresh_episode_bound_covers_the_true_risk_and_is_tight():
    from pbvi_bench import bounds

    rng = np.random.default_rng(0)
    # 200 episodes whose losses are Bernoulli(0.3): with delta = 0.2 the bound must cover 0.3 in at
    # least 80% of draws; kl^-1 with ln(1/delta)/n is ~0.05 above the mean, while without its
    # ln(1/delta) term, with n inflated 100x or with a quarter of the gap it would be < 0.02
    misses, widths = 0, []
    for _ in range(400):
        risks = rng.binomial(1, 0.3, size=200).astype(float)
        bound = bounds.fresh_episode_bound(risks, delta=0.2)
        misses += bound < 0.3
        widths.append(bound - risks.mean())
    assert misses / 400 <= 0.2
    assert 0.035 < float(np.median(widths)) < 0.08


def test_the_bernstein_episode_bound_by_hand_below_one():
    from pbvi_bench import bounds

    # 200 episodes whose mean losses alternate 0.08 and 0.10: the bound lies far below 1 and a
    # wrong log term, variance or range term moves it by more than the tolerance
    risks = np.tile([0.08, 0.10], 100)
    n, delta = 200, 0.05
    variance = 0.01**2 * n / (n - 1)  # each lies 0.01 from the mean 0.09; ddof 1
    log_term = math.log(2 / delta)
    expected = 0.09 + math.sqrt(2 * variance * log_term / n) + 7 * log_term / (3 * (n - 1))
    assert expected < 0.2
    assert bounds.fresh_episode_bound(risks, delta, "bernstein") == pytest.approx(expected, rel=1e-12)
    assert bounds.fresh_episode_bound(risks, delta, "bernstein") == bounds.empirical_bernstein_risk_bound(
        risks, delta
    )
    with pytest.raises(PbviError, match="needs at least 2 episodes, got 1"):
        bounds.fresh_episode_bound(np.array([0.1]), step="bernstein")
    with pytest.raises(PbviError, match=r"step must be one of \['kl', 'bernstein'\], got 'hoeffding'"):
        bounds.fresh_episode_bound(risks, step="hoeffding")


def test_the_bernstein_episode_bound_covers_and_beats_kl_where_episodes_hardly_vary():
    from pbvi_bench import bounds

    rng = np.random.default_rng(1)
    # 1000 episodes whose mean losses are Beta with mean 0.09 and sd 0.01 (the spread of real
    # episode means): at delta = 0.2 it must cover 0.09 in >= 80% of draws, and it should lie
    # nearer the mean than kl^-1, which treats each episode as if its loss were 0 or 1
    a, b = 0.09 * 818, 0.91 * 818
    misses, gaps = 0, []
    for _ in range(300):
        risks = rng.beta(a, b, size=1000)
        bound = bounds.fresh_episode_bound(risks, 0.2, "bernstein")
        misses += bound < 0.09
        gaps.append((bound - risks.mean(), bounds.fresh_episode_bound(risks, 0.2) - risks.mean()))
    bernstein, kl = np.median(np.array(gaps), axis=0)
    assert misses / 300 <= 0.2
    assert bernstein < kl / 2
    # at the reference delta and 1000 episodes the ratio to the risk is what the note measured
    risks = rng.beta(a, b, size=1000)
    assert bounds.fresh_episode_bound(risks, 0.05, "bernstein") / risks.mean() < 1.15
    assert bounds.fresh_episode_bound(risks, 0.05) / risks.mean() > 1.2


def test_the_episode_step_enters_the_protocol_only_when_not_kl():
    from pbvi_bench.protocol import Protocol

    envs = (TASK,)
    kl = Protocol(envs=envs, certify_episodes=1000)
    assert Protocol(envs=envs, certify_episodes=1000, certify_step="kl").hash == kl.hash
    bernstein = Protocol(envs=envs, certify_episodes=1000, certify_step="bernstein")
    assert bernstein.hash != kl.hash
    assert ";certify_episodes=1000;certify_step=bernstein" in bernstein.describe()
    assert Protocol.parse(bernstein.describe(), envs) == bernstein
    assert Protocol.parse(kl.describe(), envs) == kl


def test_the_episode_step_is_checked_and_needs_certify_episodes():
    from pbvi_bench.harness import RunSpec

    with pytest.raises(PbviError, match=r"certify_step must be one of \['kl', 'bernstein'\], got 'exact'"):
        RunSpec(task_id=TASK, policy="dnn", certify_episodes=10, certify_step="exact")
    with pytest.raises(PbviError, match="certify_step='bernstein' is the fresh-episode certificate's bound"):
        RunSpec(task_id=TASK, policy="dnn", certify_step="bernstein")


def test_a_bernstein_run_bounds_its_episodes_by_the_bernstein_step(certify_run):
    from pbvi_bench import bounds

    row = certify_run("dnn", step="bernstein")[0]
    assert "certify_step=bernstein" in row.protocol
    # on 4 episodes the Bernstein step's range term alone, 7 ln(2/δ)/9 = 2.9, makes it vacuous,
    # where the kl step of the same mean is not: the row took the run's step
    assert bounds.test_set_bound(row.certify_risk, 4, 0.05) < 0.9
    assert row.certify_bound == 1.0
