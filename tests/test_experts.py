"""Expert training: short PPO and SAC runs, their checkpoints, resuming and extending them."""

import dataclasses
import json

import numpy as np
import pytest

from pbvi_bench.errors import PbviError
from pbvi_bench.expert_training import (
    CHECKPOINT_DIR,
    REPLAY_BUFFER,
    ExpertConfig,
    config_path_for,
    train_expert,
)
from pbvi_bench.experts import EXPERTS_DIR, Expert

TINY = ExpertConfig(
    total_timesteps=256,
    eval_every=128,
    eval_episodes=1,
    hyperparameters={"n_steps": 128, "batch_size": 64, "n_epochs": 1},
    policy={"net_arch": [16, 16]},
)


@pytest.fixture(scope="module")
def kept_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("expert")
    record = train_expert("pbvi/Swimmer-v0", TINY, out, progress=False, keep_checkpoint=True)
    return out, record


@pytest.mark.slow
def test_training_writes_an_expert_and_a_resumable_checkpoint(kept_run):
    out, record = kept_run
    assert [entry["timesteps"] for entry in record["eval_history"]] == [128, 256]
    assert record["best_timesteps"] in (128, 256)
    assert record["resumed"] is False
    state = json.loads((out / CHECKPOINT_DIR / "state.json").read_text())
    assert state["timesteps"] == 256
    mean, std = Expert.load(out).distribution(np.zeros((3, 8)))
    assert mean.shape == std.shape == (3, 2)
    assert (std > 0).all()


@pytest.mark.slow
def test_resume_extends_a_kept_run_and_removes_its_checkpoint(kept_run, tmp_path):
    import shutil

    out, _ = kept_run
    copy = tmp_path / "expert"
    shutil.copytree(out, copy)
    longer = dataclasses.replace(TINY, total_timesteps=512)
    record = train_expert("pbvi/Swimmer-v0", longer, copy, progress=False, resume=True)
    assert [entry["timesteps"] for entry in record["eval_history"]] == [128, 256, 384, 512]
    assert record["resumed"] is True
    assert not (copy / CHECKPOINT_DIR).exists()


@pytest.mark.slow
def test_a_run_killed_while_saving_resumes_from_the_last_complete_checkpoint(kept_run, tmp_path):
    import shutil

    out, _ = kept_run
    copy = tmp_path / "expert"
    shutil.copytree(out, copy)
    # Killed mid-write: a half-written next checkpoint beside the complete one.
    partial = copy / (CHECKPOINT_DIR + ".partial")
    partial.mkdir()
    (partial / "model.zip").write_bytes(b"PK\x03\x04 truncated")
    longer = dataclasses.replace(TINY, total_timesteps=384)
    record = train_expert("pbvi/Swimmer-v0", longer, copy, progress=False, resume=True, keep_checkpoint=True)
    assert record["resumed"] is True
    assert [entry["timesteps"] for entry in record["eval_history"]] == [128, 256, 384]
    assert sorted(p.name for p in copy.iterdir() if p.is_dir()) == [CHECKPOINT_DIR]
    # Killed between the swap's two renames: only the previous checkpoint is on disk.
    (copy / CHECKPOINT_DIR).rename(copy / (CHECKPOINT_DIR + ".previous"))
    record = train_expert(
        "pbvi/Swimmer-v0", dataclasses.replace(TINY, total_timesteps=512), copy, progress=False, resume=True
    )
    assert record["resumed"] is True
    assert [entry["timesteps"] for entry in record["eval_history"]] == [128, 256, 384, 512]


@pytest.mark.slow
def test_resume_refuses_a_checkpoint_of_another_recipe(kept_run):
    out, _ = kept_run
    other = dataclasses.replace(
        TINY, total_timesteps=512, hyperparameters={**TINY.hyperparameters, "n_epochs": 2}
    )
    with pytest.raises(PbviError, match="another config"):
        train_expert("pbvi/Swimmer-v0", other, out, progress=False, resume=True)


@pytest.mark.slow
def test_resume_refuses_a_finished_checkpoint(kept_run):
    out, _ = kept_run
    with pytest.raises(PbviError, match="nothing to resume"):
        train_expert("pbvi/Swimmer-v0", TINY, out, progress=False, resume=True)


SAC_TINY = ExpertConfig(
    algorithm="SAC",
    total_timesteps=200,
    eval_every=100,
    eval_episodes=1,
    normalize_observations=False,
    hyperparameters={"learning_starts": 50, "buffer_size": 1000, "batch_size": 16},
    policy={"net_arch": [16, 16]},
)


@pytest.mark.slow
def test_sac_expert_is_squashed_into_the_bounds_and_resumes_with_its_replay_buffer(tmp_path):
    record = train_expert("pbvi/Swimmer-v0", SAC_TINY, tmp_path, progress=False, keep_checkpoint=True)
    assert [entry["timesteps"] for entry in record["eval_history"]] == [100, 200]
    assert (tmp_path / CHECKPOINT_DIR / REPLAY_BUFFER).exists()
    expert = Expert.load(tmp_path)
    assert expert.squashed and expert.distribution_kind == "tanh_gaussian"
    mean, std = expert.distribution(np.zeros((4, 8)))
    assert mean.shape == std.shape == (4, 2) and (std > 0).all()
    actions = expert.to_action(mean + 50.0 * std)
    assert np.all(np.abs(actions) <= 1.0) and np.allclose(np.abs(actions), 1.0, atol=1e-3)
    longer = dataclasses.replace(SAC_TINY, total_timesteps=300)
    record = train_expert("pbvi/Swimmer-v0", longer, tmp_path, progress=False, resume=True)
    assert [entry["timesteps"] for entry in record["eval_history"]] == [100, 200, 300]
    assert record["resumed"] is True


def test_ppo_only_options_and_unknown_algorithms_are_refused(tmp_path):
    with pytest.raises(PbviError, match="ortho_init exists only for PPO, not SAC"):
        train_expert(
            "pbvi/Swimmer-v0",
            dataclasses.replace(SAC_TINY, policy={"ortho_init": True}),
            tmp_path,
            progress=False,
        )
    with pytest.raises(PbviError, match="'TD3'"):
        train_expert(
            "pbvi/Swimmer-v0", dataclasses.replace(SAC_TINY, algorithm="TD3"), tmp_path, progress=False
        )


@pytest.mark.slow
def test_fine_tuning_starts_from_the_committed_expert(tmp_path):
    config = dataclasses.replace(
        TINY,
        init_from="pbvi/Swimmer-v0",
        policy={},
        hyperparameters={"n_steps": 128, "batch_size": 64, "n_epochs": 1, "learning_rate": 1e-12},
    )
    train_expert("pbvi/SwimmerHeavy-v0", config, tmp_path, progress=False)
    start, tuned = Expert.load(EXPERTS_DIR / "Swimmer-v0"), Expert.load(tmp_path)
    observations = np.random.default_rng(0).normal(size=(5, 8))
    # a learning rate of 1e-12 leaves the weights where the committed expert had them
    np.testing.assert_allclose(
        tuned.distribution(observations)[1], start.distribution(observations)[1], rtol=1e-6
    )
    assert json.loads((tmp_path / "expert.json").read_text())["config"]["init_from"] == "pbvi/Swimmer-v0"


def test_fine_tuning_needs_a_committed_expert_of_the_same_algorithm(tmp_path):
    with pytest.raises(PbviError, match="init_from='pbvi/Hopper-v0'"):
        train_expert(
            "pbvi/SwimmerHeavy-v0",
            dataclasses.replace(TINY, init_from="pbvi/Hopper-v0"),
            tmp_path,
            progress=False,
        )
    with pytest.raises(PbviError, match="is a PPO expert; this recipe trains SAC"):
        train_expert(
            "pbvi/SwimmerHeavy-v0",
            dataclasses.replace(SAC_TINY, init_from="pbvi/Swimmer-v0"),
            tmp_path,
            progress=False,
        )


def test_a_task_with_its_own_recipe_uses_it():
    assert config_path_for("pbvi/dmc-cheetah-run-Light-v0").name == "dmc-cheetah-run-Light.toml"
    assert config_path_for("pbvi/dmc-cheetah-run-BackLeg2-v0").name == "dmc-cheetah.toml"


@pytest.mark.parametrize("folder", sorted(p.name for p in EXPERTS_DIR.iterdir() if p.is_dir()))
def test_each_shipped_expert_was_trained_with_its_committed_recipe(folder):
    record = json.loads((EXPERTS_DIR / folder / "expert.json").read_text())
    recipe = ExpertConfig.from_toml(config_path_for(record["task_id"]))
    assert ExpertConfig(**record["config"]) == recipe  # a key recorded before it existed has its default
    assert Expert.load(EXPERTS_DIR / folder).distribution_kind == (
        "tanh_gaussian" if recipe.algorithm == "SAC" else "gaussian"
    )
