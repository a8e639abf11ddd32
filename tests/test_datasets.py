"""Datasets: every shipped split loads with the env's shapes, checksums catch damage, collection is seeded."""

from __future__ import annotations

import dataclasses
import json
import shutil

import gymnasium as gym
import numpy as np
import pytest

import pbvi_bench  # noqa: F401
from pbvi_bench import datasets
from pbvi_bench.datasets import DEFAULT_DATA_DIR, ChecksumError, collect_episodes, read_manifest
from pbvi_bench.errors import PbviError, UnknownNameError
from pbvi_bench.experts import EXPERTS_DIR

SHIPPED = [(info.task_id, info.split) for info in datasets.list()]


def test_something_is_shipped():
    assert ("pbvi/Swimmer-v0", "train") in SHIPPED
    assert ("pbvi/Swimmer-v0", "validation") in SHIPPED


@pytest.mark.parametrize(("task_id", "split"), SHIPPED)
def test_every_split_loads_with_the_envs_shapes_and_dtypes(task_id, split):
    data = datasets.load(task_id, split)
    env = gym.make(task_id)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    assert data.observations.shape == (data.num_steps, obs_dim)
    for name in ("actions", "expert_mean", "expert_std"):
        assert getattr(data, name).shape == (data.num_steps, act_dim)
        assert getattr(data, name).dtype == np.float32
    assert data.observations.dtype == np.float32
    assert data.terminated.dtype == bool and data.truncated.dtype == bool
    assert data.episode_ids.dtype == np.int64
    assert data.num_episodes == 10
    assert (data.expert_std > 0).all()
    ends = data.terminated | data.truncated
    assert ends.sum() == 10 and ends[-1]  # each episode ends exactly once, the last step last
    assert data.metadata["split"] == split and data.metadata["task_id"] == task_id


@pytest.mark.parametrize(("task_id", "split"), SHIPPED)
def test_manifest_returns_match_the_stored_rewards(task_id, split):
    data = datasets.load(task_id, split)
    recorded = data.metadata["files"][split]["episode_returns"]
    np.testing.assert_allclose(data.episode_returns(), recorded, rtol=1e-12)


def test_train_and_validation_come_from_other_seeds():
    manifest = read_manifest()["datasets"]["pbvi/Swimmer-v0"]["files"]
    assert not set(manifest["train"]["episode_seeds"]) & set(manifest["validation"]["episode_seeds"])


def test_manifest_records_provenance():
    entry = read_manifest()["datasets"]["pbvi/Swimmer-v0"]
    assert entry["dataset_id"] == "pbvi/swimmer/expert-v0"
    for key in (
        "return_stochastic_mean",
        "return_stochastic_std",
        "return_deterministic_mean",
        "hyperparameters",
    ):
        assert key in entry["expert"]
    assert entry["random_return_mean"] < entry["expert"]["return_stochastic_mean"]
    assert {"gymnasium", "mujoco", "torch", "stable-baselines3"} <= set(entry["versions"])
    assert gym.envs.registration.EnvSpec.from_json(entry["env_spec"]).id == "pbvi/Swimmer-v0"


@pytest.fixture
def data_copy(tmp_path, monkeypatch):
    folder = tmp_path / "data"
    shutil.copytree(DEFAULT_DATA_DIR, folder)
    monkeypatch.setenv("PBVI_DATA_DIR", str(folder))
    return folder


def test_an_altered_file_names_itself_and_both_checksums(data_copy):
    path = data_copy / "Swimmer-v0" / "train.npz"
    expected = datasets.sha256_of(path)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ChecksumError, match=f"train.npz.*expected sha256 {expected}, found [0-9a-f]{{64}}"):
        datasets.load("pbvi/Swimmer-v0", "train")
    with pytest.raises(ChecksumError):
        datasets.verify()


def test_a_truncated_or_missing_file_is_named(data_copy):
    path = data_copy / "Swimmer-v0" / "validation.npz"
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ChecksumError, match="validation.npz.*corrupted"):
        datasets.load("pbvi/Swimmer-v0", "validation")
    path.unlink()
    with pytest.raises(ChecksumError, match="validation.npz' is missing"):
        datasets.load("pbvi/Swimmer-v0", "validation")


def test_unknown_task_and_split_list_what_is_available():
    with pytest.raises(UnknownNameError, match="unknown dataset task id 'pbvi/Swimer-v0'.*pbvi/Swimmer-v0"):
        datasets.load("pbvi/Swimer-v0")
    with pytest.raises(UnknownNameError, match="unknown split 'test'"):
        datasets.load("pbvi/Swimmer-v0", "test")
    with pytest.raises(UnknownNameError, match="unknown split of pbvi/SwimmerHeavy-v0 'train'"):
        datasets.load("pbvi/SwimmerHeavy-v0", "train")


def test_data_dir_follows_the_environment_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("PBVI_DATA_DIR", str(tmp_path))
    assert datasets.data_dir() == tmp_path
    with pytest.raises(PbviError, match="no dataset manifest"):
        datasets.list()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", r"is not valid JSON: Expecting value at line 1 column 1"),
        (b'{"format_version": 1, "datasets": {', r"is not valid JSON: .* at line 1 column 36"),
        (b"\x89PNG\r\n\x1a\n\x00\xff\xfe junk", r"is not UTF-8 text \(byte 0\)"),
        (b"[1, 2]", r"must hold a JSON object, got a JSON array"),
        (b'"manifest"', r"must hold a JSON object, got a JSON string"),
        (b'{"datasets": {}}', r"unsupported dataset format_version None"),
        (b'{"format_version": 1}', r'\["datasets"\] must be a JSON object, got nothing'),
        (b'{"format_version": 1, "datasets": []}', r'\["datasets"\] must be a JSON object, got a JSON array'),
        (
            b'{"format_version": 1, "datasets": {"pbvi/Swimmer-v0": 3}}',
            r'\["datasets"\]\["pbvi/Swimmer-v0"\] must be a JSON object, got a JSON number',
        ),
        (
            b'{"format_version": 1, "datasets": {"pbvi/Swimmer-v0": {"files": null}}}',
            r'\["pbvi/Swimmer-v0"\]\["files"\] must be a JSON object, got a JSON null',
        ),
        (
            b'{"format_version": 1, "datasets": {"pbvi/Swimmer-v0": {"files": {"train": {"path": "x"}}}}}',
            r'\["files"\]\["train"\]\["sha256"\] must be a JSON string, got nothing',
        ),
    ],
)
def test_a_garbage_manifest_is_a_one_line_error_naming_the_file(tmp_path, monkeypatch, content, message):
    monkeypatch.setenv("PBVI_DATA_DIR", str(tmp_path))
    manifest = tmp_path / "manifest.json"
    manifest.write_bytes(content)
    for call in (read_manifest, datasets.list, datasets.verify, lambda: datasets.load("pbvi/Swimmer-v0")):
        with pytest.raises(PbviError, match=message) as caught:
            call()
        text = str(caught.value)
        assert str(manifest) in text and "\n" not in text, text


def test_a_well_formed_manifest_passes_the_shape_check(tmp_path):
    entry = {"files": {"train": {"path": "Swimmer-v0/train.npz", "sha256": "0" * 64}}, "other": 1}
    (tmp_path / "manifest.json").write_text(
        json.dumps({"format_version": 1, "datasets": {"pbvi/Swimmer-v0": entry}})
    )
    assert read_manifest(tmp_path)["datasets"]["pbvi/Swimmer-v0"] == entry


def test_an_unreadable_manifest_is_named(tmp_path):
    (tmp_path / "manifest.json").mkdir()
    with pytest.raises(PbviError, match=r"manifest.json' cannot be read: Is a directory"):
        read_manifest(tmp_path)


def test_collection_is_deterministic_on_a_short_episode():
    kwargs = {"first_seed": 5, "num_episodes": 2, "max_steps": 20}
    first = collect_episodes("pbvi/Swimmer-v0", EXPERTS_DIR / "Swimmer-v0", **kwargs)
    second = collect_episodes("pbvi/Swimmer-v0", EXPERTS_DIR / "Swimmer-v0", **kwargs)
    assert first["observations"].shape == (40, 8)
    for name in first:
        np.testing.assert_array_equal(first[name], second[name])
    other = collect_episodes("pbvi/Swimmer-v0", EXPERTS_DIR / "Swimmer-v0", **{**kwargs, "first_seed": 6})
    assert not np.array_equal(first["actions"], other["actions"])


def test_written_files_are_byte_identical(tmp_path):
    arrays = {"a": np.arange(5, dtype=np.float32), "b": np.ones((2, 2), dtype=bool)}
    datasets.write_arrays(tmp_path / "one.npz", arrays)
    datasets.write_arrays(tmp_path / "two.npz", arrays)
    assert (tmp_path / "one.npz").read_bytes() == (tmp_path / "two.npz").read_bytes()
    with np.load(tmp_path / "one.npz") as loaded:
        np.testing.assert_array_equal(loaded["a"], arrays["a"])


def test_demonstrations_refuse_bad_shapes():
    data = datasets.Demonstrations.synthetic()
    with pytest.raises(PbviError, match=r"expert_mean has shape \(100, 1\), expected \(100, 2\)"):
        datasets.Demonstrations(**{**_arrays(data), "expert_mean": data.expert_mean[:, :1]})
    with pytest.raises(PbviError, match="rewards has shape"):
        datasets.Demonstrations(**{**_arrays(data), "rewards": data.rewards[:-1]})
    with pytest.raises(PbviError, match="0 steps"):
        datasets.Demonstrations(**{k: v[:0] for k, v in _arrays(data).items()})


def _arrays(data):
    return {name: getattr(data, name) for name in datasets.STEP_FIELDS}


def test_minari_export_reads_back_with_minari(tmp_path, monkeypatch):
    minari = pytest.importorskip(
        "minari", reason="minari is not installed (pip install 'pbvi-bench[minari]')"
    )
    minari_id = datasets.export_minari("pbvi/Swimmer-v0", "validation", tmp_path)
    assert minari_id == "pbvi/swimmer/expert-validation-v0"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    exported = minari.load_dataset(minari_id)
    ours = datasets.load("pbvi/Swimmer-v0", "validation")
    assert exported.total_steps == ours.num_steps and exported.total_episodes == 10
    episode = exported[0]
    first = ours.episode_ids == 0
    np.testing.assert_array_equal(episode.observations[:-1], ours.observations[first])
    np.testing.assert_array_equal(episode.infos["expert_mean"][:-1], ours.expert_mean[first])
    np.testing.assert_array_equal(episode.rewards, ours.rewards[first])
    assert np.isnan(episode.infos["sampled_action"][-1]).all()


def test_squash_bounds_and_expert_actions_follow_the_expert_distribution():
    gaussian = datasets.Demonstrations.synthetic()
    assert gaussian.squash_bounds is None
    np.testing.assert_array_equal(gaussian.expert_actions, gaussian.expert_mean.astype(np.float64))
    expert = {"distribution": "tanh_gaussian", "action_low": [-0.4, -1.0], "action_high": [0.4, 3.0]}
    squashed = dataclasses.replace(gaussian, metadata={**gaussian.metadata, "expert": expert})
    low, high = squashed.squash_bounds
    np.testing.assert_array_equal(low, [-0.4, -1.0])
    mean = squashed.expert_mean.astype(np.float64)
    np.testing.assert_allclose(squashed.expert_actions, low + (np.tanh(mean) + 1.0) * (high - low) / 2.0)
    assert np.all((squashed.expert_actions >= low) & (squashed.expert_actions <= high))
