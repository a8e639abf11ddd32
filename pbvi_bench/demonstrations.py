"""Expert demonstrations as data: the `Demonstrations` container and the checksummed store.

Format (version 1): one folder per task under the data folder (`pbvi_bench/data/datasets`, or
`$PBVI_DATA_DIR`), holding `train.npz` and/or `validation.npz`, plus one `manifest.json` for all.
Each `.npz` is a deflate zip with fixed member timestamps, so the same data
gives the same bytes. Arrays are float32 (bool for flags, int64 for ids); per-episode arrays
(`episode_seeds`, `episode_returns`) sit beside the per-step ones. The manifest holds a SHA-256
per file, the dataset version, the task's spec, the expert's provenance and returns, a random
policy's return and the package versions that made the data.

This module reads and writes that store and needs neither Gymnasium nor stable-baselines3;
making the data (collection from the experts, replays, the Minari export, `transitions`) is in
`pbvi_bench.collect`. Users import both through `pbvi_bench.datasets`.
"""

from __future__ import annotations

import builtins
import hashlib
import io
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pbvi_bench.errors import ChecksumError, PbviError, unknown_name
from pbvi_bench.manifest import DEFAULT_DATA_DIR as DEFAULT_DATA_DIR
from pbvi_bench.manifest import FORMAT_VERSION as FORMAT_VERSION
from pbvi_bench.manifest import data_dir as data_dir
from pbvi_bench.manifest import read_manifest as read_manifest
from pbvi_bench.manifest import record_entry as record_entry
from pbvi_bench.tasks import get_task

DATASET_VERSION = 0
SPLITS = ("train", "validation")
CERTIFY_SPLIT = "certify"
"""An optional split of many fresh expert episodes for episode-level certificates: collected on
demand (`pbvi-bench datasets collect --split certify`), checksummed in the manifest, and not
shipped when large (the file is git-ignored; `verify` checks it only where it exists)."""
LOADABLE_SPLITS = (*SPLITS, CERTIFY_SPLIT)
TIME_FEATURE_SCALE = 1e-3
"""The time feature is the step within the episode times this (the original code's t·1e-3)."""
STEP_FIELDS = (
    "observations",
    "actions",
    "expert_mean",
    "expert_std",
    "rewards",
    "terminated",
    "truncated",
    "episode_ids",
)


@dataclass(frozen=True, repr=False)
class Demonstrations:
    """One split of expert demonstrations, steps of all episodes concatenated.

    Attributes:
        observations: (T, obs_dim) float32, the observation the expert acted on: the exact
            float32 cast of the environment's float64 observation (the env's `observation_space`
            stays v5's float64 `Box`; compare after the same cast).
        actions: (T, act_dim) float32, the action the expert sampled: a Gaussian's sample is
            stored unclipped (the environment clips it to the action space); this is the action
            the harness scores NLL against (Minari exports it by default, `actions="sampled"`).
        expert_mean: (T, act_dim) float32, the mean of the expert's Gaussian policy. For a SAC
            expert (`squash_bounds` is not None) it is the Gaussian before the tanh squash.
        expert_std: (T, act_dim) float32, its standard deviation.
        rewards: (T,) float64.
        terminated: (T,) bool.
        truncated: (T,) bool.
        episode_ids: (T,) int64, the episode each step belongs to (0 .. num_episodes-1).
        metadata: the dataset's manifest entry (task id, seeds, expert returns, checksums...).
    """

    observations: np.ndarray
    actions: np.ndarray
    expert_mean: np.ndarray
    expert_std: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode_ids: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        obs, act = self.observations, self.actions
        if obs.ndim != 2 or act.ndim != 2:
            raise PbviError(
                f"observations and actions must be 2-D (T, dim), got shapes {obs.shape} and {act.shape}"
            )
        num_steps = obs.shape[0]
        if num_steps == 0:
            raise PbviError("demonstrations are empty: 0 steps")
        for name in ("actions", "expert_mean", "expert_std"):
            shape = getattr(self, name).shape
            if shape != (num_steps, act.shape[1]):
                raise PbviError(f"{name} has shape {shape}, expected {(num_steps, act.shape[1])}")
        for name in ("rewards", "terminated", "truncated", "episode_ids"):
            shape = getattr(self, name).shape
            if shape != (num_steps,):
                raise PbviError(f"{name} has shape {shape}, expected {(num_steps,)}")
        for name in ("observations", "actions"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise PbviError(f"{name} contains NaN or infinite values")

    @property
    def squash_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(low, high) when the expert's actions are `low + (tanh(u) + 1) (high - low) / 2` with
        u ~ N(expert_mean, expert_std^2) (a SAC expert); None when its policy is the Gaussian itself."""
        expert = self.metadata.get("expert", {})
        if expert.get("distribution", "gaussian") == "gaussian":
            return None
        return np.asarray(expert["action_low"], np.float64), np.asarray(expert["action_high"], np.float64)

    @property
    def expert_actions(self) -> np.ndarray:
        """(T, act_dim) float64: the expert's deterministic action, in the environment's units."""
        mean = self.expert_mean.astype(np.float64)
        bounds = self.squash_bounds
        if bounds is None:
            return mean
        low, high = bounds
        return low + (np.tanh(mean) + 1.0) * (high - low) / 2.0

    @property
    def num_steps(self) -> int:
        """T, the number of steps."""
        return int(self.observations.shape[0])

    @property
    def num_episodes(self) -> int:
        """The number of distinct episodes."""
        return int(np.unique(self.episode_ids).size)

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    def episode_returns(self) -> np.ndarray:
        """(num_episodes,) float64: undiscounted return of each episode, in episode-id order."""
        ids, inverse = np.unique(self.episode_ids, return_inverse=True)
        return np.bincount(inverse, weights=self.rewards.astype(np.float64), minlength=ids.size)

    def first_episodes(self, count: int) -> Demonstrations:
        """The steps of the first `count` episodes by episode id, with `metadata["demos"] = count`.

        Raises:
            PbviError: `count` is not an integer in 1 .. num_episodes.
        """
        episodes = np.unique(self.episode_ids)
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= episodes.size:
            raise PbviError(
                f"demos must be an integer in 1..{episodes.size} (the split's episodes), got {count!r}"
            )
        return self.steps_where(np.isin(self.episode_ids, episodes[:count]), demos=count)

    def steps_where(self, mask: np.ndarray, **metadata: object) -> Demonstrations:
        """The steps where the (T,) bool `mask` is true, in their order, with `metadata` added to the split's."""
        arrays = {name: getattr(self, name)[mask] for name in STEP_FIELDS}
        return Demonstrations(**arrays, metadata={**self.metadata, **metadata})

    def with_time_feature(self) -> Demonstrations:
        """The steps with the time feature t·`TIME_FEATURE_SCALE` appended to each observation.

        t counts the steps of an episode from 0 at its reset (steps are stored in time order).
        The original code of the paper fed its learners this extra state feature. Idempotent:
        a split that has it (`metadata["time_feature"]`) is returned as it is.
        """
        if self.metadata.get("time_feature"):
            return self
        starts = np.r_[0, np.flatnonzero(np.diff(self.episode_ids)) + 1]
        lengths = np.diff(np.r_[starts, self.num_steps])
        steps = np.arange(self.num_steps) - np.repeat(starts, lengths)
        column = (steps * TIME_FEATURE_SCALE).astype(self.observations.dtype)[:, None]
        arrays = {name: getattr(self, name) for name in STEP_FIELDS}
        arrays["observations"] = np.hstack([self.observations, column])
        return Demonstrations(**arrays, metadata={**self.metadata, "time_feature": True})

    def __repr__(self) -> str:
        task = self.metadata.get("task_id", "?")
        split = self.metadata.get("split", "?")
        return (
            f"Demonstrations(task={task!r}, split={split!r}, episodes={self.num_episodes}, "
            f"observations={self.observations.shape}, actions={self.actions.shape})"
        )

    @classmethod
    def synthetic(
        cls, *, num_episodes: int = 2, steps: int = 50, obs_dim: int = 3, act_dim: int = 2, seed: int = 0
    ) -> Demonstrations:
        """A small linear-Gaussian dataset for tests and examples.

        actions = observations @ W + 0.1 * noise, with W drawn from the seed; the "expert" mean is
        observations @ W and its std is 0.1. The weight matrix is stored in `metadata["weights"]`.
        """
        rng = np.random.default_rng(seed)
        weights = rng.normal(size=(obs_dim, act_dim))
        total = num_episodes * steps
        observations = rng.normal(size=(total, obs_dim)).astype(np.float32)
        mean = (observations @ weights).astype(np.float32)
        std = np.full_like(mean, 0.1)
        actions = (mean + std * rng.standard_normal(mean.shape)).astype(np.float32)
        truncated = np.zeros(total, dtype=bool)
        truncated[steps - 1 :: steps] = True
        return cls(
            observations=observations,
            actions=actions,
            expert_mean=mean,
            expert_std=std,
            rewards=np.ones(total, dtype=np.float32),
            terminated=np.zeros(total, dtype=bool),
            truncated=truncated,
            episode_ids=np.repeat(np.arange(num_episodes), steps).astype(np.int64),
            metadata={"task_id": "synthetic", "split": "train", "seed": seed, "weights": weights.tolist()},
        )


@dataclass(frozen=True)
class DatasetInfo:
    """One row of `list()`: a split of a task's demonstrations as recorded in the manifest."""

    dataset_id: str
    task_id: str
    split: str
    num_episodes: int
    num_steps: int
    return_mean: float
    expert_return_mean: float
    size_bytes: int
    path: str


def dataset_id(task_id: str) -> str:
    """Minari-style id of a task's expert data: `pbvi/SwimmerHeavy-v0` -> `pbvi/swimmerheavy/expert-v0`."""
    name = task_id.split("/", 1)[-1].rsplit("-v", 1)[0].lower()
    return f"pbvi/{name}/expert-v{DATASET_VERSION}"


def splits_for(task_id: str) -> tuple[str, ...]:
    """Nominal tasks ship train and validation splits; the paper's shifted tasks validation only."""
    role = get_task(task_id).role
    return SPLITS if role == "nominal" else ("validation",) if role == "paper-shift" else ()


def task_folder(task_id: str) -> str:
    """The folder of a task's files under the data folder: `pbvi/Swimmer-v0` -> `Swimmer-v0`."""
    return task_id.split("/", 1)[-1]


def write_split(
    task_id: str, split: str, arrays: dict[str, np.ndarray], folder: Path | None = None
) -> dict[str, Any]:
    """Store one split's arrays as `<folder>/<task>/<split>.npz` (see `write_arrays`).

    Args:
        task_id: the task the data is of.
        split: `train` or `validation`.
        arrays: the step arrays of `Demonstrations` (`STEP_FIELDS`) plus the per-episode
            `episode_seeds` and `episode_returns`.
        folder: the data folder; None for the one in use (`data_dir()`).

    Returns:
        The split's record for the manifest's `files`: `path` (relative to the folder), `sha256`,
        `size_bytes`, `num_steps`, `episode_seeds` and `episode_returns`.
    """
    folder = folder or data_dir()
    relative = f"{task_folder(task_id)}/{split}.npz"
    (folder / relative).parent.mkdir(parents=True, exist_ok=True)
    write_arrays(folder / relative, arrays)
    return {
        "path": relative,
        "sha256": sha256_of(folder / relative),
        "size_bytes": (folder / relative).stat().st_size,
        "num_steps": int(arrays["observations"].shape[0]),
        "episode_seeds": arrays["episode_seeds"].tolist(),
        "episode_returns": arrays["episode_returns"].tolist(),
    }


def sha256_of(path: Path) -> str:
    """The SHA-256 hex digest of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write arrays as a deflate-compressed `.npz` whose bytes depend only on the arrays."""
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as archive:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, buffer.getvalue(), compresslevel=9)
    os.replace(tmp, path)


def verify_file(folder: Path, relative: str, expected_sha256: str) -> Path:
    """Check one data file against its manifest checksum.

    Raises:
        ChecksumError: the file is missing or its SHA-256 differs; names the file and both sums.
    """
    path = folder / relative
    if not path.exists():
        raise ChecksumError(f"dataset file {str(path)!r} is missing (expected sha256 {expected_sha256})")
    found = sha256_of(path)
    if found != expected_sha256:
        raise ChecksumError(
            f"dataset file {str(path)!r} is corrupted or altered: expected sha256 {expected_sha256}, found {found}"
        )
    return path


def _uncollected(folder: Path, split: str, file: dict[str, Any]) -> bool:
    """Whether a manifest file is a certify split not collected here (not shipped, so not an error)."""
    return split == CERTIFY_SPLIT and not (folder / file["path"]).exists()


def _entry(task_id: str, folder: Path) -> dict[str, Any]:
    entries = read_manifest(folder)["datasets"]
    if task_id not in entries:
        raise unknown_name("dataset task id", task_id, entries)
    return entries[task_id]


def recorded_sha256(task_id: str, split: str) -> str:
    """The SHA-256 the manifest records for a task's split ('' when it records none, e.g. no certify split)."""
    try:
        entry = _entry(task_id, data_dir())
    except PbviError:
        return ""
    return entry["files"].get(split, {}).get("sha256", "")


def load(task_id: str, split: Literal["train", "validation", "certify"] = "train") -> Demonstrations:
    """Load one split of a task's shipped demonstrations, after checking its SHA-256.

    Args:
        task_id: a pbvi task id with shipped data, e.g. `pbvi/Swimmer-v0` (see `list()`).
        split: `train`, `validation`, or `certify` where it has been collected.

    Returns:
        The split's `Demonstrations`; `metadata` is the task's manifest entry plus `split`.

    Raises:
        PbviError: unknown task or split (listing the available ones), or a missing, truncated
            or altered file (`ChecksumError`, naming the file and both checksums).
    """
    if split not in LOADABLE_SPLITS:
        raise unknown_name("split", split, LOADABLE_SPLITS)
    folder = data_dir()
    entry = _entry(task_id, folder)
    if split not in entry["files"]:
        if split == CERTIFY_SPLIT:
            raise PbviError(
                f"{task_id!r} has no certify split; collect one with `pbvi-bench datasets collect "
                f"--task {task_id} --split certify --episodes 1000`"
            )
        raise unknown_name(f"split of {task_id}", split, entry["files"])
    file = entry["files"][split]
    if _uncollected(folder, split, file):
        raise PbviError(
            f"the certify split of {task_id!r} ({file['num_episodes']} episodes) is not shipped; collect it "
            f"with `pbvi-bench datasets collect --task {task_id} --split certify --episodes {file['num_episodes']}`"
        )
    path = verify_file(folder, file["path"], file["sha256"])
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in STEP_FIELDS}
    metadata = {**entry, "split": split, "sha256": file["sha256"]}
    return Demonstrations(**arrays, metadata=metadata)


def list() -> builtins.list[DatasetInfo]:  # noqa: A001  (the documented API name)
    """Every split of every task, as recorded in the manifest (nothing else is read), except a
    certify split that has not been collected here."""
    folder = data_dir()
    rows = []
    for task_id, entry in sorted(read_manifest(folder)["datasets"].items()):
        for split, file in entry["files"].items():
            if _uncollected(folder, split, file):
                continue
            rows.append(
                DatasetInfo(
                    dataset_id=entry["dataset_id"],
                    task_id=task_id,
                    split=split,
                    num_episodes=len(file["episode_returns"]),
                    num_steps=file["num_steps"],
                    return_mean=float(np.mean(file["episode_returns"])),
                    expert_return_mean=entry["expert"]["return_stochastic_mean"],
                    size_bytes=file["size_bytes"],
                    path=str(folder / file["path"]),
                )
            )
    return rows


def verify() -> builtins.list[tuple[str, str]]:
    """Check every file of the manifest; returns `(path, sha256)` pairs, raises on the first bad one.

    A certify split that has not been collected here is skipped (it is not shipped); one that
    exists is checked like any other file.
    """
    folder = data_dir()
    checked = []
    for entry in read_manifest(folder)["datasets"].values():
        for split, file in entry["files"].items():
            if _uncollected(folder, split, file):
                continue
            checked.append((str(verify_file(folder, file["path"], file["sha256"])), file["sha256"]))
    return checked
