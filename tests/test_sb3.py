"""SB3 models as users save them: VecNormalize statistics, stochastic scoring, models of shifted tasks."""

from __future__ import annotations

import numpy as np
import pytest

from pbvi_bench import datasets, harness
from pbvi_bench.errors import PbviError
from pbvi_bench.harness import RunSpec
from pbvi_bench.policies import make


@pytest.fixture(scope="module")
def vecnormalized_model(tmp_path_factory):
    """An (untrained) SB3 PPO saved with `VecNormalize.save`, as SB3's docs do it."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import pbvi_bench  # noqa: F401

    folder = tmp_path_factory.mktemp("sb3")
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("pbvi/Swimmer-v0")]), norm_obs=True, clip_obs=5.0)
    model = PPO("MlpPolicy", venv, seed=0, device="cpu", n_steps=64, batch_size=64)
    model.learn(128)  # fills the running statistics
    model.save(folder / "model.zip")
    venv.save(str(folder / "vecnormalize.pkl"))
    return folder, model, venv


def test_vecnormalize_statistics_beside_the_zip_are_applied(vecnormalized_model):
    folder, model, venv = vecnormalized_model
    policy = make(f"sb3:{folder / 'model.zip'}")
    observations = np.random.default_rng(0).normal(size=(5, 8)) * 3
    expected, _ = model.predict(venv.normalize_obs(observations), deterministic=True)
    np.testing.assert_allclose(policy.act(observations), expected, rtol=1e-5, atol=1e-6)
    assert policy.normalization is not None and policy.normalization.clip == 5.0


def test_an_unreadable_vecnormalize_file_is_refused_by_name(vecnormalized_model, tmp_path):
    import shutil

    folder, *_ = vecnormalized_model
    shutil.copy(folder / "model.zip", tmp_path / "model.zip")
    (tmp_path / "vecnormalize.pkl").write_bytes(b"not a pickle")
    with pytest.raises(PbviError, match="cannot read .*vecnormalize.pkl.* as SB3's VecNormalize statistics"):
        make(f"sb3:{tmp_path / 'model.zip'}")


def _expert_rows(tmp_path, **kwargs):
    spec = RunSpec("pbvi/Swimmer-v0", "expert", episodes=2, shifts="none", out_dir=str(tmp_path),
                   leaderboard_dir=None, progress=False, **kwargs)  # fmt: skip
    return harness.run(spec)


def test_stochastic_scoring_is_its_own_protocol_and_seeded(tmp_path):
    [deterministic] = _expert_rows(tmp_path)
    first = _expert_rows(tmp_path, overrides={"deterministic": False}, seeds=(0, 1))
    again = _expert_rows(tmp_path, overrides={"deterministic": False}, seeds=(0,))
    assert "actions=stochastic" in first[0].protocol and "actions=deterministic" in deterministic.protocol
    assert first[0].protocol_hash != deterministic.protocol_hash
    assert first[0].config_hash != deterministic.config_hash
    assert first[0].returns == again[0].returns  # the same seed samples the same actions
    assert first[0].returns != first[1].returns and first[0].returns != deterministic.returns
    with pytest.raises(PbviError, match="deterministic must be true or false, got 'no'"):
        _expert_rows(tmp_path, overrides={"deterministic": "no"})


def test_a_shifted_task_scores_its_own_expert_and_its_family(tmp_path):
    rows = harness.run(RunSpec("pbvi/SwimmerHeavy-v0", "expert", episodes=1, out_dir=str(tmp_path),
                               leaderboard_dir=str(tmp_path / "b"), progress=False))  # fmt: skip
    envs = [row.env for row in rows]
    assert envs[:2] == ["pbvi/SwimmerHeavy-v0", "pbvi/Swimmer-v0"] and len(envs) == len(set(envs)) == 8
    assert all(row.task == "pbvi/SwimmerHeavy-v0" for row in rows)
    assert rows[0].nll_gibbs is not None and rows[0].cert_bound is None  # no training split: no bound
    assert (tmp_path / "b" / "SwimmerHeavy-v0.csv").exists()
    validation_sha = datasets.load("pbvi/SwimmerHeavy-v0", "validation").metadata["sha256"]
    assert {row.dataset_sha256 for row in rows} == {validation_sha}  # the data these rows speak of
    with pytest.raises(PbviError, match="train on a nominal task"):
        RunSpec("pbvi/SwimmerHeavy-v0", "dnn")


def test_loading_an_sb3_model_leaves_the_global_generators_as_they_were():
    import random

    import torch

    zip_path = "pbvi_bench/data/experts/Swimmer-v0/model.zip"

    def draws():
        return random.random(), float(np.random.rand()), float(torch.rand(1))

    for seed in (1, 2):
        random.seed(seed), np.random.seed(seed), torch.manual_seed(seed)
        expected = draws()
        random.seed(seed), np.random.seed(seed), torch.manual_seed(seed)
        make(f"sb3:{zip_path}")
        assert draws() == expected


def _model_folder(tmp_path, vecnormalized_model, name: str, statistics: str | None):
    """A copy of the fixture's model zip, its VecNormalize statistics saved as `statistics` (None: none)."""
    import shutil

    folder, *_ = vecnormalized_model
    target = tmp_path / name
    target.mkdir()
    shutil.copy(folder / "model.zip", target / "model.zip")
    if statistics is not None:
        shutil.copy(folder / "vecnormalize.pkl", target / statistics)
    return target / "model.zip"


def _scored(model, tmp_path, **overrides):
    from pbvi_bench.harness import identify

    spec = RunSpec("pbvi/Swimmer-v0", f"sb3:{model}", overrides=overrides, episodes=1, shifts="none",
                   out_dir=str(tmp_path / "runs"), leaderboard_dir=None, progress=False)  # fmt: skip
    [row] = harness.run(spec)
    return row, identify(spec)


@pytest.mark.parametrize("name", ["vec_normalize.pkl", "model_vecnormalize.pkl"])
def test_statistics_under_a_common_name_are_applied_as_under_the_canonical_one(
    vecnormalized_model, tmp_path, name
):
    canonical = _model_folder(tmp_path, vecnormalized_model, "canonical", "vecnormalize.pkl")
    common = _model_folder(tmp_path, vecnormalized_model, "common", name)
    found, known = make(f"sb3:{common}").normalization, make(f"sb3:{canonical}").normalization
    assert found is not None and found.clip == known.clip == 5.0
    np.testing.assert_array_equal(found.mean, known.mean), np.testing.assert_array_equal(found.var, known.var)
    (expected, known), (row, identity) = _scored(canonical, tmp_path), _scored(common, tmp_path)
    assert row.returns == expected.returns and row.return_mean == expected.return_mean
    assert identity.policy_hash == known.policy_hash and row.config_hash == expected.config_hash
    assert identity.warnings == ()
    bare = _model_folder(tmp_path, vecnormalized_model, "bare", None)
    assert _scored(bare, tmp_path)[0].returns != expected.returns  # the statistics matter


def test_two_candidate_statistics_are_refused_and_one_can_be_named(vecnormalized_model, tmp_path):
    import shutil

    model = _model_folder(tmp_path, vecnormalized_model, "two", "vecnormalize.pkl")
    shutil.copy(model.parent / "vecnormalize.pkl", model.parent / "vec_normalize.pkl")
    with pytest.raises(
        PbviError, match="2 VecNormalize statistics beside .*vecnormalize.pkl, vec_normalize.pkl"
    ):
        make(f"sb3:{model}")
    bare = _model_folder(tmp_path, vecnormalized_model, "bare", None)
    elsewhere = tmp_path / "stats" / "running.pkl"
    elsewhere.parent.mkdir()
    shutil.copy(model.parent / "vecnormalize.pkl", elsewhere)
    named, identity = _scored(bare, tmp_path, normalization=str(elsewhere))
    beside, known = _scored(_model_folder(tmp_path, vecnormalized_model, "one", "vecnormalize.pkl"), tmp_path)
    assert named.returns == beside.returns and named.config_hash == beside.config_hash
    assert identity.policy_hash == known.policy_hash and named.overrides == ""  # the path is not identity
    with pytest.raises(PbviError, match="normalization='missing.pkl': no such file"):
        make(f"sb3:{bare}", normalization="missing.pkl")


def test_a_model_scored_without_statistics_says_so(vecnormalized_model, tmp_path):
    from typer.testing import CliRunner

    from pbvi_bench.cli import app
    from pbvi_bench.harness import identify

    bare = _model_folder(tmp_path, vecnormalized_model, "bare", None)
    args = ["run", "--task", "pbvi/Swimmer-v0", "--policy", f"sb3:{bare}", "--episodes", "1", "--shifts", "none",
            "--out", str(tmp_path / "runs"), "--leaderboard", str(tmp_path / "b")]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "was scored on raw observations" in result.output and "--set normalization=PATH" in result.output
    with_statistics = _model_folder(tmp_path, vecnormalized_model, "kept", "vec_normalize.pkl")
    result = CliRunner().invoke(app, [*args[:4], f"sb3:{with_statistics}", *args[5:]])
    assert result.exit_code == 0 and "raw observations" not in result.output
    # the committed experts trained on raw observations (expert.json says so) are not warned about
    assert identify(RunSpec("pbvi/Hopper-v0", "expert")).warnings == ()
    assert identify(RunSpec("pbvi/Swimmer-v0", "expert")).warnings == ()
