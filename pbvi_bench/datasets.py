"""Expert demonstration datasets: collection from the committed experts, storage, loading.

Format (version 1): one folder per task under the data folder (`pbvi_bench/data/datasets`, or
`$PBVI_DATA_DIR`), holding `train.npz` and/or `validation.npz`, plus one `manifest.json` for all.
Each `.npz` is a deflate zip with fixed member timestamps, so the same data
gives the same bytes. Arrays are float32 (bool for flags, int64 for ids); per-episode arrays
(`episode_seeds`, `episode_returns`) sit beside the per-step ones. The manifest holds a SHA-256
per file, the dataset version, the task's spec, the expert's provenance and returns, a random
policy's return and the package versions that made the data. `export_minari` writes the same
data as a Minari dataset, and `transitions` as aligned transition arrays (for d3rlpy or PyTorch).
"""

from __future__ import annotations

import builtins
import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pbvi_bench.errors import ChecksumError, PbviError, check_choice, unknown_name

FORMAT_VERSION = 1
DATASET_VERSION = 0
SPLITS = ("train", "validation")
DEFAULT_DATA_DIR = Path(__file__).resolve().parent / "data" / "datasets"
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
SPLIT_SEEDS = {"train": 0, "validation": 100}
"""Episode i of a split resets with seed SPLIT_SEEDS[split] + i and samples actions from
np.random.default_rng([COLLECTION_SEED, reset seed])."""
COLLECTION_SEED = 20190
NUM_EPISODES = 10
ACTION_RECORDS = {
    "gaussian": "sampled from the expert's Gaussian policy, recorded unclipped, clipped when stepped",
    "tanh_gaussian": "sampled from the expert's Gaussian, squashed by tanh into the action bounds",
}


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


def data_dir() -> Path:
    """The data folder in use: `$PBVI_DATA_DIR` if set, else the one shipped in the package."""
    return Path(os.environ.get("PBVI_DATA_DIR") or DEFAULT_DATA_DIR)


def dataset_id(task_id: str) -> str:
    """Minari-style id of a task's expert data: `pbvi/SwimmerHeavy-v0` -> `pbvi/swimmerheavy/expert-v0`."""
    name = task_id.split("/", 1)[-1].rsplit("-v", 1)[0].lower()
    return f"pbvi/{name}/expert-v{DATASET_VERSION}"


def splits_for(task_id: str) -> tuple[str, ...]:
    """Nominal tasks ship train and validation splits; the paper's shifted tasks validation only."""
    from pbvi_bench.tasks import get_task

    role = get_task(task_id).role
    return SPLITS if role == "nominal" else ("validation",) if role == "paper-shift" else ()


def _task_folder(task_id: str) -> str:
    return task_id.split("/", 1)[-1]


def read_manifest(folder: Path | None = None) -> dict[str, Any]:
    """The manifest of a data folder (`{"format_version": 1, "datasets": {task_id: entry}}`).

    Args:
        folder: the data folder; None for the one in use (`data_dir()`).

    Returns:
        The parsed manifest; each entry of `datasets` is an object with a `files` object that maps
        a split to an object holding at least its `path` and `sha256` strings.

    Raises:
        PbviError: when the manifest is missing, unreadable, not UTF-8 JSON, of an unsupported
            `format_version`, or not of that shape; the message names the file.
    """
    path = (folder or data_dir()) / "manifest.json"
    if not path.exists():
        raise PbviError(
            f"no dataset manifest at {str(path)!r}; set PBVI_DATA_DIR to a pbvi-bench data folder"
        )
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as error:
        raise PbviError(
            f"dataset manifest {str(path)!r} cannot be read: {error.strerror or error}"
        ) from error
    except UnicodeDecodeError as error:
        raise PbviError(
            f"dataset manifest {str(path)!r} is not UTF-8 text (byte {error.start}); it must be a JSON object"
        ) from error
    except json.JSONDecodeError as error:
        raise PbviError(
            f"dataset manifest {str(path)!r} is not valid JSON: {error.msg} at line {error.lineno} "
            f"column {error.colno}"
        ) from error
    if not isinstance(manifest, dict):
        raise PbviError(
            f"dataset manifest {str(path)!r} must hold a JSON object, got a JSON {_json_kind(manifest)}"
        )
    if manifest.get("format_version") != FORMAT_VERSION:
        raise PbviError(
            f"{path}: unsupported dataset format_version {manifest.get('format_version')!r}; "
            f"supported: [{FORMAT_VERSION}]"
        )
    _check_manifest_shape(path, manifest)
    return manifest


_MISSING = object()
"""Stands for a key that a manifest lacks."""


def _json_kind(value: object) -> str:
    """The JSON type name of a parsed value, for messages: object, array, string, number, ..."""
    if isinstance(value, dict):
        return "object"
    if isinstance(value, builtins.list):
        return "array"
    if isinstance(value, str):
        return "string"
    if isinstance(value, bool):
        return "boolean"
    if value is None:
        return "null"
    return "number"


def _check_manifest_shape(path: Path, manifest: dict[str, Any]) -> None:
    """A `PbviError` naming the manifest and the first key whose value has the wrong JSON type."""

    def expect(keys: tuple[str, ...], value: object, kind: str) -> None:
        if value is _MISSING or _json_kind(value) != kind:
            where = "".join(f"[{json.dumps(key)}]" for key in keys)
            found = "nothing" if value is _MISSING else f"a JSON {_json_kind(value)}"
            raise PbviError(f"dataset manifest {str(path)!r}: {where} must be a JSON {kind}, got {found}")

    entries = manifest.get("datasets", _MISSING)
    expect(("datasets",), entries, "object")
    for task_id, entry in entries.items():
        expect(("datasets", task_id), entry, "object")
        files = entry.get("files", _MISSING)
        expect(("datasets", task_id, "files"), files, "object")
        for split, file in files.items():
            expect(("datasets", task_id, "files", split), file, "object")
            for key in ("path", "sha256"):
                expect(("datasets", task_id, "files", split, key), file.get(key, _MISSING), "string")


def _write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    tmp = folder / f"manifest.json.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, folder / "manifest.json")


def sha256_of(path: Path) -> str:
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


def _entry(task_id: str, folder: Path) -> dict[str, Any]:
    entries = read_manifest(folder)["datasets"]
    if task_id not in entries:
        raise unknown_name("dataset task id", task_id, entries)
    return entries[task_id]


def load(task_id: str, split: Literal["train", "validation"] = "train") -> Demonstrations:
    """Load one split of a task's shipped demonstrations, after checking its SHA-256.

    Args:
        task_id: a pbvi task id with shipped data, e.g. `pbvi/Swimmer-v0` (see `list()`).
        split: `train` or `validation`.

    Returns:
        The split's `Demonstrations`; `metadata` is the task's manifest entry plus `split`.

    Raises:
        PbviError: unknown task or split (listing the available ones), or a missing, truncated
            or altered file (`ChecksumError`, naming the file and both checksums).
    """
    if split not in SPLITS:
        raise unknown_name("split", split, SPLITS)
    folder = data_dir()
    entry = _entry(task_id, folder)
    if split not in entry["files"]:
        raise unknown_name(f"split of {task_id}", split, entry["files"])
    file = entry["files"][split]
    path = verify_file(folder, file["path"], file["sha256"])
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in STEP_FIELDS}
    metadata = {**entry, "split": split, "sha256": file["sha256"]}
    return Demonstrations(**arrays, metadata=metadata)


def list() -> builtins.list[DatasetInfo]:  # noqa: A001  (the documented API name)
    """Every shipped split of every task, as recorded in the manifest (nothing is read but it)."""
    folder = data_dir()
    rows = []
    for task_id, entry in sorted(read_manifest(folder)["datasets"].items()):
        for split, file in entry["files"].items():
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
    """Check every file of the manifest; returns `(path, sha256)` pairs, raises on the first bad one."""
    folder = data_dir()
    checked = []
    for entry in read_manifest(folder)["datasets"].values():
        for file in entry["files"].values():
            checked.append((str(verify_file(folder, file["path"], file["sha256"])), file["sha256"]))
    return checked


def random_policy_return(task_id: str, *, num_episodes: int = 10, seed: int = 0) -> tuple[float, float]:
    """Mean and std of the return of uniform random actions (seeded) over `num_episodes` episodes."""
    import gymnasium as gym

    env = gym.make(task_id)
    env.action_space.seed(seed)
    returns = []
    for episode in range(num_episodes):
        env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns)), float(np.std(returns))


def collect_episodes(
    task_id: str, expert_dir: Path, *, first_seed: int, num_episodes: int, max_steps: int | None = None
) -> dict[str, np.ndarray]:
    """Roll out an expert's stochastic policy and record every step.

    Episode i resets with seed `first_seed + i`; its Gaussian draws come from
    `np.random.default_rng([COLLECTION_SEED, first_seed + i])`. A PPO expert's action is the draw,
    recorded unclipped and clipped to the action space when stepped; a SAC expert's is the draw
    squashed into the action bounds (`Expert.to_action`).

    Returns:
        The step arrays of `Demonstrations` plus `episode_seeds` and `episode_returns` (num_episodes,).
    """
    import gymnasium as gym

    import pbvi_bench  # noqa: F401  (registers the pbvi ids)
    from pbvi_bench.experts import Expert

    expert = Expert.load(expert_dir)
    env = gym.make(task_id, max_episode_steps=max_steps) if max_steps else gym.make(task_id)
    low, high = env.action_space.low, env.action_space.high
    steps: dict[str, builtins.list[Any]] = {name: [] for name in STEP_FIELDS}
    seeds, returns = [], []
    for episode in range(num_episodes):
        seed = first_seed + episode
        rng = np.random.default_rng([COLLECTION_SEED, seed])
        obs, _ = env.reset(seed=seed)
        done, total = False, 0.0
        while not done:
            mean, std = expert.distribution(obs[None])
            action = expert.to_action(mean[0] + std[0] * rng.standard_normal(mean.shape[1]))
            next_obs, reward, terminated, truncated, _ = env.step(
                np.clip(action, low, high).astype(np.float32)
            )
            for name, value in zip(
                STEP_FIELDS,
                (obs, action, mean[0], std[0], reward, terminated, truncated, episode),
                strict=True,
            ):
                steps[name].append(value)
            total += float(reward)
            obs, done = next_obs, terminated or truncated
        seeds.append(seed)
        returns.append(total)
    env.close()
    dtypes = {"rewards": np.float64, "terminated": bool, "truncated": bool, "episode_ids": np.int64}
    arrays = {name: np.asarray(values, dtype=dtypes.get(name, np.float32)) for name, values in steps.items()}
    arrays["episode_seeds"] = np.asarray(seeds, dtype=np.int64)
    arrays["episode_returns"] = np.asarray(returns, dtype=np.float64)
    return arrays


def collect(task_id: str, *, expert_dir: Path | None = None, folder: Path | None = None) -> dict[str, Any]:
    """Collect a task's splits from its committed expert and record them in the manifest.

    Files are written to `folder` (default: the data folder in use); the manifest entry of the
    task is replaced. Returns the new manifest entry.
    """
    import gymnasium as gym

    from pbvi_bench.experts import EXPERTS_DIR, Expert, expert_name
    from pbvi_bench.provenance import package_versions
    from pbvi_bench.tasks import get_task

    spec = get_task(task_id)
    splits = splits_for(task_id)
    if not splits:
        raise PbviError(
            f"{task_id!r} is a ladder task: it has no expert data (only nominal and paper-shift tasks)"
        )
    expert_dir = expert_dir or EXPERTS_DIR / expert_name(task_id)
    if not (expert_dir / "expert.json").exists():
        raise PbviError(
            f"no trained expert for {task_id!r} at {str(expert_dir)!r}; run `pbvi-bench experts train`"
        )
    expert = json.loads((expert_dir / "expert.json").read_text())
    policy = Expert.load(expert_dir)
    distribution = policy.distribution_kind
    space = policy.model.action_space  # the bounds its squash maps into
    bounds = {"action_low": space.low.tolist(), "action_high": space.high.tolist()} if policy.squashed else {}
    folder = folder or data_dir()
    (folder / _task_folder(task_id)).mkdir(parents=True, exist_ok=True)
    files = {}
    for split in splits:
        arrays = collect_episodes(
            task_id, expert_dir, first_seed=SPLIT_SEEDS[split], num_episodes=NUM_EPISODES
        )
        relative = f"{_task_folder(task_id)}/{split}.npz"
        write_arrays(folder / relative, arrays)
        files[split] = {
            "path": relative,
            "sha256": sha256_of(folder / relative),
            "size_bytes": (folder / relative).stat().st_size,
            "num_steps": int(arrays["observations"].shape[0]),
            "episode_seeds": arrays["episode_seeds"].tolist(),
            "episode_returns": arrays["episode_returns"].tolist(),
        }
    random_mean, random_std = random_policy_return(task_id)
    entry = {
        "dataset_id": dataset_id(task_id),
        "dataset_version": DATASET_VERSION,
        "task_id": task_id,
        "task_spec": json.loads(spec.to_json()),
        "env_spec": gym.spec(task_id).to_json(),
        "collection": {
            "seed": COLLECTION_SEED,
            "split_first_seeds": {s: SPLIT_SEEDS[s] for s in splits},
            "actions": ACTION_RECORDS[distribution],
        },
        "expert": {
            "algorithm": expert["config"]["algorithm"],
            "distribution": distribution,
            **bounds,
            "hyperparameters": expert["config"]["hyperparameters"],
            "policy": expert["config"]["policy"],
            "total_timesteps": expert["config"]["total_timesteps"],
            "best_timesteps": expert["best_timesteps"],
            "seed": expert["config"]["seed"],
            "trained_on": expert["env_id"],
            **{k: v for k, v in expert.items() if k.startswith("return_")},
        },
        "random_return_mean": random_mean,
        "random_return_std": random_std,
        "files": files,
        "versions": package_versions(),
    }
    try:
        manifest = read_manifest(folder)
    except PbviError:
        manifest = {"format_version": FORMAT_VERSION, "datasets": {}}
    manifest["datasets"][task_id] = entry
    _write_manifest(folder, manifest)
    return entry


ACTION_VARIANTS = ("sampled", "executed")
"""What a converted dataset's `actions` hold: `sampled`, the expert's draws as stored (unclipped
for a Gaussian expert; the harness scores NLL against these), or `executed`, those draws clipped
to the action space, as the environment ran them. For a tanh (SAC) expert the two are equal."""
MINARI_AUTHOR_EMAIL = "pbvi-bench maintainers (no e-mail published; see the pbvi-bench README)"


def minari_dataset_id(
    task_id: str, split: Literal["train", "validation"], actions: Literal["sampled", "executed"] = "sampled"
) -> str:
    """Minari id of an exported split: `pbvi/<task>/expert-<split>-v0` holds the sampled actions,
    `pbvi/<task>/expert-<split>-executed-v0` the executed ones, so the two never collide."""
    check_choice("actions", actions, ACTION_VARIANTS)
    suffix = "" if actions == "sampled" else "-executed"
    return dataset_id(task_id).replace("/expert-v", f"/expert-{split}{suffix}-v")


def _replay_final_observations(data: Demonstrations, task_id: str, split: str) -> builtins.list[np.ndarray]:
    """Each episode's observation after its last step, by replaying it from its reset seed with the
    executed (clipped) actions; the replay must reproduce every stored observation exactly.

    Raises:
        PbviError: the replay of an episode diverged from the stored observations.
    """
    import gymnasium as gym

    import pbvi_bench  # noqa: F401  (registers the pbvi ids)

    env = gym.make(task_id)
    executed = _clip(data.actions, env.action_space)
    finals = []
    try:
        for episode, seed in enumerate(data.metadata["files"][split]["episode_seeds"]):
            steps = data.episode_ids == episode
            obs, _ = env.reset(seed=seed)
            observations = [obs]
            for action in executed[steps]:
                obs, *_ = env.step(action)
                observations.append(obs)
            replayed = np.asarray(observations, dtype=np.float32)
            if not np.array_equal(replayed[:-1], data.observations[steps]):
                raise PbviError(
                    f"replaying episode {episode} (seed {seed}) of {task_id} {split} did not reproduce the "
                    "stored observations (different MuJoCo build or CPU?); recovering the final observation "
                    "needs an exact replay"
                )
            finals.append(replayed[-1])
    finally:
        env.close()
    return finals


def _action_space(task_id: str) -> Any:
    """The task's action space (a `gymnasium.spaces.Box`)."""
    import gymnasium as gym

    import pbvi_bench  # noqa: F401  (registers the pbvi ids)

    env = gym.make(task_id)
    space = env.action_space
    env.close()
    return space


def _clip(actions: np.ndarray, space: Any) -> np.ndarray:
    """(T, act_dim) float32: stored actions clipped to a Box action space, as they were stepped."""
    return np.clip(actions.astype(np.float64), space.low, space.high).astype(np.float32)


def transitions(
    task_id: str,
    split: Literal["train", "validation"] = "train",
    *,
    actions: Literal["sampled", "executed"] = "sampled",
) -> dict[str, np.ndarray]:
    """One shipped split as aligned transitions, for d3rlpy or plain PyTorch.

    Row t is the transition (observations[t], actions[t], rewards[t], next_observations[t]);
    within an episode next_observations[t] == observations[t + 1], and at an episode's last step it
    is the final observation, recovered by replaying the episode (see `export_minari`). Episodes are
    never shifted against each other (d3rlpy's `get_minari` shifts episode k by k steps, because
    Minari stores T + 1 observations per episode). d3rlpy 2.x pins gymnasium 1.0.0, so it is not a
    dependency; in an environment that has it::

        t = transitions("pbvi/Swimmer-v0", "train")
        dataset = d3rlpy.dataset.MDPDataset(
            t["observations"], t["actions"], t["rewards"], t["terminals"], t["timeouts"]
        )

    Args:
        task_id: a pbvi task id with shipped data, e.g. `pbvi/Swimmer-v0`.
        split: `train` or `validation`.
        actions: `sampled` (default: the expert's draws, unclipped, the actions the harness scores
            NLL against) or `executed` (clipped to the action space, as the environment ran them).

    Returns:
        `observations` (T, obs_dim) float32, `actions` (T, act_dim) float32, `rewards` (T,) float64,
        `next_observations` (T, obs_dim) float32, `terminals` and `timeouts` (T,) bool (the
        environment's terminated and truncated flags: one of them is set exactly at each episode's
        last step) and `episode_ids` (T,) int64.

    Raises:
        PbviError: an unknown task, split or `actions` value, a damaged file, or a replay that
            diverged from the stored data.
    """
    check_choice("actions", actions, ACTION_VARIANTS)
    data = load(task_id, split)
    finals = _replay_final_observations(data, task_id, split)
    next_observations = np.empty_like(data.observations)
    for episode, final in enumerate(finals):
        rows = np.flatnonzero(data.episode_ids == episode)
        next_observations[rows[:-1]] = data.observations[rows[1:]]
        next_observations[rows[-1]] = final
    chosen = data.actions if actions == "sampled" else _clip(data.actions, _action_space(task_id))
    return {
        "observations": data.observations.copy(),
        "actions": np.array(chosen, dtype=np.float32),
        "rewards": data.rewards.astype(np.float64),
        "next_observations": next_observations,
        "terminals": data.terminated.copy(),
        "timeouts": data.truncated.copy(),
        "episode_ids": data.episode_ids.copy(),
    }


def export_minari(
    task_id: str,
    split: Literal["train", "validation"],
    out_dir: str | Path,
    *,
    actions: Literal["sampled", "executed"] = "sampled",
) -> str:
    """Write one shipped split as a Minari dataset (HDF5) under `out_dir`; returns its id.

    `minari.load_dataset(id)` reads it with `MINARI_DATASETS_PATH=out_dir`. Minari stores T + 1
    observations per episode, so each episode is replayed from its reset seed with the executed
    (clipped) actions to recover the final observation; the replay must reproduce every stored
    observation, or the export is refused.

    Minari's `actions` are the `actions` variant (see `ACTION_VARIANTS`): `sampled` (default, id
    `pbvi/<task>/expert-<split>-v0`) or `executed` (id `pbvi/<task>/expert-<split>-executed-v0`).
    The other variant is kept in `infos` (`executed_action` or `sampled_action`), beside
    `expert_mean` and `expert_std`; infos have T + 1 rows, the action ones NaN at the final
    observation (no action was taken there) and the expert ones computed there with the committed
    expert. The variant is named in the dataset's `description`, its `algorithm_name` and the
    extra metadata field `pbvi_actions`. The recorded `action_space` holds every stored action: the
    task's Box, except for the sampled actions of a Gaussian (PPO) expert, which are unbounded
    (`Box(-inf, inf)`); the task's bounds stay in the environment (`recover_environment()`).
    Minari's `create_dataset_from_buffers` does not check actions against the space, but its
    `DataCollector` warns on actions outside it, and `action_space.contains` would be False.

    Raises:
        PbviError: an unknown `actions` value, minari is not installed, the dataset already exists
            under `out_dir`, or the replay diverged from the stored data.
    """
    check_choice("actions", actions, ACTION_VARIANTS)
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError:
        raise PbviError(
            "the Minari export needs minari with HDF5: pip install 'pbvi-bench[minari]'"
        ) from None
    import gymnasium as gym

    from pbvi_bench import __version__
    from pbvi_bench.experts import EXPERTS_DIR, Expert, expert_name
    from pbvi_bench.provenance import git_commit

    minari_id = minari_dataset_id(task_id, split, actions)
    out_dir = Path(out_dir).resolve()
    if (out_dir / minari_id).exists():
        raise PbviError(
            f"Minari dataset {minari_id!r} already exists under {str(out_dir)!r}; remove it or choose "
            "another output folder"
        )
    data = load(task_id, split)
    finals = _replay_final_observations(data, task_id, split)
    expert = Expert.load(EXPERTS_DIR / expert_name(task_id))
    executed_all = _clip(data.actions, _action_space(task_id))
    stored_name, other_name = ("sampled", "executed") if actions == "sampled" else ("executed", "sampled")
    nan_row = np.full((1, data.act_dim), np.nan, dtype=np.float32)
    buffers = []
    seeds = data.metadata["files"][split]["episode_seeds"]
    for episode, (seed, final) in enumerate(zip(seeds, finals, strict=True)):
        steps = data.episode_ids == episode
        variants = {"sampled": data.actions[steps], "executed": executed_all[steps]}
        final_mean, final_std = expert.distribution(final[None])
        buffers.append(
            EpisodeBuffer(
                id=episode,
                seed=int(seed),
                observations=np.concatenate([data.observations[steps], final[None]]),
                actions=variants[stored_name],
                rewards=data.rewards[steps].tolist(),
                terminations=data.terminated[steps].tolist(),
                truncations=data.truncated[steps].tolist(),
                infos={
                    f"{other_name}_action": np.concatenate([variants[other_name], nan_row]),
                    "expert_mean": np.concatenate([data.expert_mean[steps], final_mean.astype(np.float32)]),
                    "expert_std": np.concatenate([data.expert_std[steps], final_std.astype(np.float32)]),
                },
            )
        )
    space = _action_space(task_id)
    if actions == "sampled" and data.squash_bounds is None:
        space = gym.spaces.Box(-np.inf, np.inf, shape=space.shape, dtype=np.float32)
    meaning = {
        "sampled": "the expert's sampled actions, unclipped (what pbvi-bench scores NLL against); "
        "infos['executed_action'] holds them clipped to the action space, as executed",
        "executed": "the executed actions, clipped to the action space; infos['sampled_action'] holds the "
        "expert's unclipped samples, which pbvi-bench scores NLL against",
    }[actions]
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(out_dir)
    try:
        dataset = minari.create_dataset_from_buffers(
            dataset_id=minari_id,
            buffer=buffers,
            env=task_id,
            eval_env=task_id,
            algorithm_name=(
                f"stable-baselines3 {data.metadata['expert']['algorithm']} expert, {stored_name} actions"
            ),
            author="pbvi-bench",
            author_email=MINARI_AUTHOR_EMAIL,
            code_permalink=(
                f"pbvi-bench {__version__} (git commit {git_commit()}), "
                "pbvi_bench/datasets.py export_minari; see the pbvi-bench README"
            ),
            action_space=space,
            ref_min_score=data.metadata["random_return_mean"],
            ref_max_score=data.metadata["expert"]["return_stochastic_mean"],
            description=(
                f"{task_id} {split} split of {dataset_id(task_id)} (sha256 {data.metadata['sha256']}); "
                f"actions are {meaning}"
            ),
            data_format="hdf5",
        )
        dataset.storage.update_metadata({"pbvi_actions": actions})
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return minari_id
