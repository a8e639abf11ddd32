"""Datasets: every shipped split loads with the env's shapes, checksums catch damage, collection is seeded."""

from __future__ import annotations

import dataclasses
import json
import shutil
import warnings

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
    # a certify split (where collected here) has the episodes it was collected with
    episodes = data.metadata["files"][split].get("num_episodes", 10)
    assert data.num_episodes == episodes
    assert (data.expert_std > 0).all()
    ends = data.terminated | data.truncated
    assert ends.sum() == episodes and ends[-1]  # each episode ends exactly once, the last step last
    assert data.metadata["split"] == split and data.metadata["task_id"] == task_id


@pytest.mark.parametrize(("task_id", "split"), SHIPPED)
def test_manifest_returns_match_the_stored_rewards(task_id, split):
    data = datasets.load(task_id, split)
    recorded = data.metadata["files"][split]["episode_returns"]
    np.testing.assert_allclose(data.episode_returns(), recorded, rtol=1e-12)


GYMNASIUM_SHIPPED = [pair for pair in SHIPPED if not pair[0].startswith("pbvi/dmc-")]  # DMC: test_wave_expert


@pytest.mark.parametrize(("task_id", "split"), GYMNASIUM_SHIPPED)
def test_each_shipped_split_holds_its_committed_experts_draws(task_id, split):
    """The committed expert made the split: its Gaussian at the recorded observations is the recorded
    one, and each episode's first action is its first draw from the episode's noise stream.

    Only up to float32 rounding (the expert saw float64 observations, the split stores their casts;
    another CPU rounds the network's last bits otherwise): a retrained or swapped expert is off by
    orders of magnitude more, and replaying whole episodes would not test it, since the last bit of
    one action sends a chaotic episode elsewhere within tens of steps.
    """
    from pbvi_bench.collect import COLLECTION_SEED
    from pbvi_bench.experts import Expert, expert_name

    data = datasets.load(task_id, split)
    expert = Expert.load(EXPERTS_DIR / expert_name(task_id))
    mean, std = expert.distribution(data.observations.astype(np.float64))
    np.testing.assert_allclose(mean, data.expert_mean, rtol=0, atol=1e-4)
    np.testing.assert_allclose(std, data.expert_std, rtol=0, atol=1e-4)
    starts = np.flatnonzero(np.r_[True, (data.terminated | data.truncated)[:-1]])
    seeds = data.metadata["files"][split]["episode_seeds"]
    assert len(starts) == len(seeds)
    for start, seed in zip(starts, seeds, strict=True):
        noise = np.random.default_rng([COLLECTION_SEED, seed]).standard_normal(mean.shape[1])
        first = expert.to_action(mean[start : start + 1] + std[start : start + 1] * noise)[0]
        np.testing.assert_allclose(first, data.actions[start], rtol=0, atol=1e-5)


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


def test_collecting_without_an_expert_says_how_to_train_one_into_that_folder(tmp_path):
    missing = tmp_path / "no-expert"
    with pytest.raises(PbviError) as caught:
        datasets.collect("pbvi/Swimmer-v0", expert_dir=missing, folder=tmp_path / "data")
    # `experts train` writes under runs/experts/ unless told: the hint names the folder looked in
    assert f"pbvi-bench experts train --task pbvi/Swimmer-v0 --out {missing}" in str(caught.value)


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


MINARI_TASK = ("pbvi/Swimmer-v0", "validation")  # a PPO (Gaussian) expert: most samples lie out of bounds


@pytest.fixture(scope="module")
def minari_exports(tmp_path_factory):
    """Both Minari exports of MINARI_TASK (default and executed), and the warnings they emitted."""
    pytest.importorskip("minari", reason="minari is not installed (pip install 'pbvi-bench[minari]')")
    out = tmp_path_factory.mktemp("minari")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PBVI_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "model-cache"))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ids = {
                "default": datasets.export_minari(*MINARI_TASK, out),
                "executed": datasets.export_minari(*MINARI_TASK, out, actions="executed"),
            }
    return out, ids, caught


def _load_minari(out, minari_id, monkeypatch):
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    return minari.load_dataset(minari_id)


def _action_bounds(task_id):
    space = gym.make(task_id).action_space
    return space.low, space.high


def test_minari_export_emits_no_warnings(minari_exports):
    *_, caught = minari_exports
    assert [f"{w.category.__name__}: {w.message}" for w in caught] == []


def test_minari_export_defaults_to_the_sampled_actions_the_harness_scores(minari_exports, monkeypatch):
    out, ids, _ = minari_exports
    assert ids["default"] == "pbvi/swimmer/expert-validation-v0"
    exported = _load_minari(out, ids["default"], monkeypatch)
    ours = datasets.load(*MINARI_TASK)
    low, high = _action_bounds(MINARI_TASK[0])
    assert exported.total_steps == ours.num_steps and exported.total_episodes == 10
    for k, episode in enumerate(exported):
        rows = ours.episode_ids == k
        np.testing.assert_array_equal(episode.observations[:-1], ours.observations[rows])
        np.testing.assert_array_equal(episode.actions, ours.actions[rows])
        np.testing.assert_array_equal(episode.rewards, ours.rewards[rows])
        np.testing.assert_array_equal(episode.infos["expert_mean"][:-1], ours.expert_mean[rows])
        executed = episode.infos["executed_action"]
        np.testing.assert_array_equal(executed[:-1], np.clip(ours.actions[rows], low, high))
        assert np.isnan(executed[-1]).all()
        assert "sampled_action" not in episode.infos
    metadata = exported.storage.metadata
    assert metadata["pbvi_actions"] == "sampled"
    assert "sampled actions" in metadata["algorithm_name"]
    assert "actions are the expert's sampled actions, unclipped" in metadata["description"]
    # PPO samples lie outside the Box: the recorded space is unbounded so that it holds them
    assert ((ours.actions < low) | (ours.actions > high)).any()
    assert np.isinf(exported.action_space.low).all() and np.isinf(exported.action_space.high).all()
    assert metadata["eval_env_spec"] and metadata["code_permalink"] and metadata["author_email"]


def test_minari_executed_actions_differ_from_sampled_exactly_where_clipping_applies(
    minari_exports, monkeypatch
):
    out, ids, _ = minari_exports
    assert ids["executed"] == "pbvi/swimmer/expert-validation-executed-v0" != ids["default"]
    executed = _load_minari(out, ids["executed"], monkeypatch)
    sampled = _load_minari(out, ids["default"], monkeypatch)
    low, high = _action_bounds(MINARI_TASK[0])
    clipped_anywhere = False
    for one, other in zip(executed, sampled, strict=True):
        np.testing.assert_array_equal(one.observations, other.observations)
        outside = (other.actions < low) | (other.actions > high)
        np.testing.assert_array_equal(one.actions != other.actions, outside)
        np.testing.assert_array_equal(one.actions, np.clip(other.actions, low, high))
        np.testing.assert_array_equal(one.infos["sampled_action"][:-1], other.actions)
        assert np.isnan(one.infos["sampled_action"][-1]).all()
        clipped_anywhere |= bool(outside.any())
    assert clipped_anywhere
    metadata = executed.storage.metadata
    assert metadata["pbvi_actions"] == "executed" and "executed actions" in metadata["algorithm_name"]
    assert "actions are the executed actions, clipped" in metadata["description"]
    assert executed.action_space == gym.spaces.Box(low, high)


def test_minari_declares_the_envs_float64_observation_space_over_float32_rows(minari_exports, monkeypatch):
    out, ids, _ = minari_exports
    env = gym.make(MINARI_TASK[0])
    observation, _ = env.reset(seed=0)
    for minari_id in ids.values():
        exported = _load_minari(out, minari_id, monkeypatch)
        space = exported.observation_space
        assert space == env.observation_space and space.dtype == np.float64
        episode = next(exported.iterate_episodes())
        assert episode.observations.dtype == np.float32
        assert all(space.contains(row) for row in episode.observations) and space.contains(observation)
        # a float32 space would hold the rows but refuse the env's own observations
        as_stored = gym.spaces.Box(-np.inf, np.inf, shape=space.shape, dtype=np.float32)
        assert as_stored.contains(episode.observations[0]) and not as_stored.contains(observation)


def test_minari_export_refuses_a_bad_actions_value_and_an_existing_dataset(minari_exports):
    out, ids, _ = minari_exports
    with pytest.raises(PbviError, match=r"actions must be one of \['sampled', 'executed'\], got 'clipped'"):
        datasets.export_minari(*MINARI_TASK, out, actions="clipped")
    with pytest.raises(PbviError, match="'pbvi/swimmer/expert-validation-v0' already exists under"):
        datasets.export_minari(*MINARI_TASK, out)


def test_cli_export_minari_takes_actions(minari_exports, tmp_path):
    from typer.testing import CliRunner

    from pbvi_bench.cli import app

    runner = CliRunner()
    command = ["datasets", "export-minari", "--task", MINARI_TASK[0], "--split", MINARI_TASK[1]]
    bad = runner.invoke(app, [*command, "--out", str(tmp_path), "--actions", "clipped"])
    assert bad.exit_code == 2
    message = bad.output.strip()
    assert "\n" not in message and "'clipped'" in message and "'sampled', 'executed'" in message, message
    good = runner.invoke(app, [*command, "--out", str(tmp_path), "--actions", "executed"])
    assert good.exit_code == 0, good.output
    assert "pbvi/swimmer/expert-validation-executed-v0" in good.output
    assert (tmp_path / "pbvi/swimmer/expert-validation-executed-v0").is_dir()


@pytest.fixture(scope="module")
def swimmer_transitions(tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PBVI_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "model-cache"))
        return {
            actions: datasets.transitions(*MINARI_TASK, actions=actions)
            for actions in ("sampled", "executed")
        }


def test_transitions_are_aligned_within_and_across_episodes(swimmer_transitions):
    t = swimmer_transitions["sampled"]
    ours = datasets.load(*MINARI_TASK)
    num_steps = ours.num_steps
    for name, width in (("observations", 8), ("next_observations", 8), ("actions", 2)):
        assert t[name].shape == (num_steps, width) and t[name].dtype == np.float32
    for name in ("rewards", "terminals", "timeouts", "episode_ids"):
        assert t[name].shape == (num_steps,)
    np.testing.assert_array_equal(t["observations"], ours.observations)  # episode k is not shifted
    np.testing.assert_array_equal(t["actions"], ours.actions)
    np.testing.assert_array_equal(t["episode_ids"], ours.episode_ids)
    last = np.r_[t["episode_ids"][1:] != t["episode_ids"][:-1], True]
    assert last.sum() == 10
    np.testing.assert_array_equal(t["terminals"] | t["timeouts"], last)
    np.testing.assert_array_equal(t["terminals"], ours.terminated)
    np.testing.assert_array_equal(t["timeouts"], ours.truncated)
    np.testing.assert_array_equal(t["next_observations"][~last], t["observations"][1:][~last[:-1]])
    assert not np.array_equal(t["next_observations"][last], t["observations"][last])
    low, high = _action_bounds(MINARI_TASK[0])
    executed = swimmer_transitions["executed"]
    np.testing.assert_array_equal(executed["actions"], np.clip(ours.actions, low, high))
    for name in ("observations", "next_observations", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(executed[name], t[name])


def test_transitions_match_the_minari_export_episode_by_episode(
    swimmer_transitions, minari_exports, monkeypatch
):
    out, ids, _ = minari_exports
    for actions, minari_id in (("sampled", ids["default"]), ("executed", ids["executed"])):
        t = swimmer_transitions[actions]
        exported = list(_load_minari(out, minari_id, monkeypatch))
        for k, episode in enumerate(exported):
            rows = t["episode_ids"] == k
            np.testing.assert_array_equal(episode.observations[:-1], t["observations"][rows])
            np.testing.assert_array_equal(episode.observations[1:], t["next_observations"][rows])
            np.testing.assert_array_equal(episode.actions, t["actions"][rows])
            np.testing.assert_array_equal(episode.terminations, t["terminals"][rows])
            np.testing.assert_array_equal(episode.truncations, t["timeouts"][rows])
        # what d3rlpy's get_minari does: concatenating the T + 1 observations of each episode
        # against T actions shifts episode k by k steps
        naive = np.concatenate([episode.observations for episode in exported])[: len(t["actions"])]
        start = np.flatnonzero(t["episode_ids"] == 3)[0]
        np.testing.assert_array_equal(naive[start + 3 : start + 13], t["observations"][start : start + 10])
        assert not np.array_equal(naive[start : start + 10], t["observations"][start : start + 10])


def test_transitions_refuse_a_bad_actions_value():
    with pytest.raises(PbviError, match=r"actions must be one of \['sampled', 'executed'\], got 'mean'"):
        datasets.transitions("pbvi/Swimmer-v0", "train", actions="mean")


def test_transitions_build_a_d3rlpy_dataset_with_the_right_episodes(swimmer_transitions):
    d3rlpy = pytest.importorskip("d3rlpy", reason="d3rlpy is not installed (it pins gymnasium 1.0.0)")
    t = swimmer_transitions["sampled"]
    dataset = d3rlpy.dataset.MDPDataset(
        t["observations"], t["actions"], t["rewards"], t["terminals"], t["timeouts"]
    )
    assert len(dataset.episodes) == 10
    for k, episode in enumerate(dataset.episodes):
        rows = t["episode_ids"] == k
        np.testing.assert_array_equal(episode.observations, t["observations"][rows])
        np.testing.assert_array_equal(episode.actions, t["actions"][rows])


def test_d3rlpy_samples_all_but_the_last_step_of_each_truncated_episode(swimmer_transitions):
    d3rlpy = pytest.importorskip("d3rlpy", reason="d3rlpy is not installed (it pins gymnasium 1.0.0)")
    t = swimmer_transitions["sampled"]
    dataset = d3rlpy.dataset.MDPDataset(
        t["observations"], t["actions"], t["rewards"], t["terminals"], t["timeouts"]
    )
    assert not t["terminals"].any() and t["timeouts"].sum() == 10  # Swimmer never terminates
    assert dataset.transition_count == len(t["actions"]) - 10  # 9,990 of 10,000, as on the train split
    picker = d3rlpy.dataset.BasicTransitionPicker()
    for k, episode in enumerate(dataset.episodes):
        rows = np.flatnonzero(t["episode_ids"] == k)
        assert episode.transition_count == len(rows) - 1
        before_last = picker(episode, episode.transition_count - 1)
        np.testing.assert_array_equal(before_last.next_observation, t["next_observations"][rows[-2]])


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
