"""Making expert demonstrations: collection from the committed experts, a random policy's return.

`collect` rolls out a task's committed expert for each split and stores the splits and their
manifest entry (`pbvi_bench.demonstrations`), with a random policy's return as the lower score
reference. Collection reproduces the shipped bytes: episode i of a split resets with seed
`SPLIT_SEEDS[split] + i` and draws its actions from `np.random.default_rng([COLLECTION_SEED,
reset seed])`, and the episodes run one after another with one-row calls of the expert
(`pbvi_bench.rollout`, sequential mode). Exports of the shipped splits to other tools are in
`pbvi_bench.export`.

`pbvi_bench.experts` is imported where an expert is loaded, not at the top: it imports torch,
seconds of start-up that commands such as `pbvi-bench datasets list` (which import this module
through `pbvi_bench.datasets`) should not pay.
"""

from __future__ import annotations

import builtins
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from pbvi_bench.demonstrations import (
    CERTIFY_SPLIT,
    DATASET_VERSION,
    STEP_FIELDS,
    Demonstrations,
    data_dir,
    dataset_id,
    read_manifest,
    record_entry,
    splits_for,
    write_split,
)
from pbvi_bench.errors import PbviError
from pbvi_bench.provenance import machine, package_versions
from pbvi_bench.rollout import random_policy_returns, rollout
from pbvi_bench.tasks import get_task

if TYPE_CHECKING:
    from pbvi_bench.experts import Expert

SPLIT_SEEDS = {"train": 0, "validation": 100}
"""Episode i of a split resets with seed SPLIT_SEEDS[split] + i and samples actions from
np.random.default_rng([COLLECTION_SEED, reset seed])."""
COLLECTION_SEED = 20190
NUM_EPISODES = 10
CERTIFY_FIRST_SEED = 1_000_000
"""Episode i of a certify split resets with seed CERTIFY_FIRST_SEED + i: far from every other
split's and from the evaluation seeds, so certified episodes are fresh draws."""
CERTIFY_CHUNK = 50
"""Episodes of a certify split stepped together (batched expert calls)."""
CALIBRATION_FIRST_SEED = 5_000_000
"""Episode i of a loss calibration's fresh episodes (`calibration_episodes`) resets with seed
CALIBRATION_FIRST_SEED + i."""
RANDOM_EPISODES = 10
"""Episodes of the random policy's return, the lower score reference, unless
`pbvi_bench.experts.reference_episodes` says more for the task's family."""
ACTION_RECORDS = {
    "gaussian": "sampled from the expert's Gaussian policy, recorded unclipped, clipped when stepped",
    "tanh_gaussian": "sampled from the expert's Gaussian, squashed by tanh into the action bounds",
}


def random_policy_return(
    task_id: str, *, num_episodes: int = RANDOM_EPISODES, seed: int = 0
) -> tuple[float, float]:
    """Mean and std of `random_policy_returns`."""
    returns = random_policy_returns(task_id, num_episodes=num_episodes, seed=seed)
    return float(np.mean(returns)), float(np.std(returns))


class _ExpertSampler:
    """An `act` drawing from an expert's stochastic policy, keeping the Gaussian of every call.

    The episode that resets with seed s draws from `np.random.default_rng([COLLECTION_SEED, s])`.
    In a sequential strict rollout each call is one recorded step, so the rows of `means` and
    `stds`, concatenated, line up with the rollout's recorded steps.
    """

    def __init__(self, expert: Expert) -> None:
        self.expert = expert
        self.means: builtins.list[np.ndarray] = []
        self.stds: builtins.list[np.ndarray] = []
        self._rngs: builtins.list[np.random.Generator] = []

    def on_reset(self, seeds: builtins.list[int]) -> None:
        self._rngs = [np.random.default_rng([COLLECTION_SEED, seed]) for seed in seeds]

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        mean, std = self.expert.distribution(observations)
        noise = np.stack([rng.standard_normal(mean.shape[1]) for rng in self._rngs])
        self.means.append(mean)
        self.stds.append(std)
        return self.expert.to_action(mean + std * noise)


def collect_episodes(
    task_id: str, expert_dir: Path, *, first_seed: int, num_episodes: int, max_steps: int | None = None
) -> dict[str, np.ndarray]:
    """Roll out an expert's stochastic policy and record every step.

    Episode i resets with seed `first_seed + i`; its Gaussian draws come from
    `np.random.default_rng([COLLECTION_SEED, first_seed + i])`. A PPO expert's action is the draw,
    recorded unclipped and clipped to the action space when stepped; a SAC expert's is the draw
    squashed into the action bounds (`Expert.to_action`).

    Args:
        task_id: the registered task to roll out.
        expert_dir: the expert's folder (`model.zip`, `normalization.npz`).
        first_seed: reset seed of the first episode.
        num_episodes: number of episodes.
        max_steps: truncate episodes after this many steps (None: the task's limit).

    Returns:
        The step arrays of `Demonstrations` plus `episode_seeds` and `episode_returns` (num_episodes,).
    """
    from pbvi_bench.experts import Expert  # lazy: torch (see the module docstring)

    sampler = _ExpertSampler(Expert.load(expert_dir))
    outcome = rollout(
        sampler,
        task_id,
        episodes=num_episodes,
        seed=first_seed,
        sequential=True,
        record=True,
        strict=True,
        max_episode_steps=max_steps,
    )
    steps = outcome.steps
    assert steps is not None  # record=True
    return {
        "observations": steps.observations.astype(np.float32),
        "actions": steps.actions.astype(np.float32),
        "expert_mean": np.concatenate(sampler.means).astype(np.float32),
        "expert_std": np.concatenate(sampler.stds).astype(np.float32),
        "rewards": steps.rewards,
        "terminated": steps.terminated,
        "truncated": steps.truncated,
        "episode_ids": steps.episode_ids,
        "episode_seeds": np.arange(first_seed, first_seed + num_episodes, dtype=np.int64),
        "episode_returns": outcome.returns,
    }


def collect(task_id: str, *, expert_dir: Path | None = None, folder: Path | None = None) -> dict[str, Any]:
    """Collect a task's splits from its committed expert and record them in the manifest.

    Files are written to `folder` (default: the data folder in use); the manifest entry of the
    task is replaced.

    Args:
        task_id: a nominal or paper-shift task.
        expert_dir: the expert's folder; None for the committed one.
        folder: the data folder to write; None for the one in use (`data_dir()`).

    Returns:
        The new manifest entry.

    Raises:
        PbviError: a ladder task (it has no expert data) or no trained expert.
    """
    from pbvi_bench.experts import (  # lazy: torch (see the module docstring)
        EXPERTS_DIR,
        Expert,
        expert_name,
        reference_episodes,
    )

    spec = get_task(task_id)
    splits = splits_for(task_id)
    if not splits:
        raise PbviError(
            f"{task_id!r} is a ladder task: it has no expert data (only nominal and paper-shift tasks)"
        )
    expert_dir = expert_dir or EXPERTS_DIR / expert_name(task_id)
    if not (expert_dir / "expert.json").exists():
        raise PbviError(
            f"no trained expert for {task_id!r} at {str(expert_dir)!r}; train one there with "
            f"`pbvi-bench experts train --task {task_id} --out {expert_dir}`"
        )
    expert = json.loads((expert_dir / "expert.json").read_text())
    policy = Expert.load(expert_dir)
    distribution = policy.distribution_kind
    space = policy.model.action_space  # the bounds its squash maps into
    bounds = {"action_low": space.low.tolist(), "action_high": space.high.tolist()} if policy.squashed else {}
    folder = folder or data_dir()
    files = {}
    for split in splits:
        arrays = collect_episodes(
            task_id, expert_dir, first_seed=SPLIT_SEEDS[split], num_episodes=NUM_EPISODES
        )
        files[split] = write_split(task_id, split, arrays, folder)
    random_episodes = reference_episodes(task_id, RANDOM_EPISODES)
    random_mean, random_std = random_policy_return(task_id, num_episodes=random_episodes)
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
        "random_episodes": random_episodes,
        "files": files,
        "versions": package_versions(),
        "machine": machine(),
    }
    record_entry(task_id, entry, folder)
    return entry


def _check_counts(**counts: object) -> None:
    """Refuse any of `counts` (episodes, chunk) that is not a whole number of at least 1, by name."""
    for name, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise PbviError(f"{name} must be a whole number of at least 1, got {value!r}")


def _fresh_arrays(
    task_id: str,
    episodes: int,
    first_seed: int,
    expert_dir: Path | None,
    chunk: int,
    max_episode_steps: int | None,
    progress: bool,
    desc: str,
) -> dict[str, np.ndarray]:
    """A split's arrays of `episodes` fresh expert episodes, episode i reset with seed `first_seed + i`.

    Actions are drawn from `np.random.default_rng([COLLECTION_SEED, reset seed])`, as in the other
    splits; the episodes run `chunk` at a time with batched expert calls, and `expert_mean` and
    `expert_std` are the expert's Gaussian evaluated on the recorded observations afterwards.
    """
    from tqdm.auto import tqdm

    from pbvi_bench.experts import EXPERTS_DIR, Expert, expert_name  # lazy: torch

    expert = Expert.load(expert_dir or EXPERTS_DIR / expert_name(task_id))
    parts = []
    for start in tqdm(
        range(0, episodes, chunk), desc=f"{desc} {task_id}", unit="chunk", disable=not progress
    ):
        outcome = rollout(
            _ExpertSampler(expert),
            task_id,
            episodes=min(chunk, episodes - start),
            seed=first_seed + start,
            record=True,
            strict=True,
            max_episode_steps=max_episode_steps,
        )
        assert outcome.steps is not None  # record=True
        parts.append((start, outcome.steps, outcome.returns))
    observations = np.concatenate([steps.observations for _, steps, _ in parts])
    mean, std = expert.distribution(observations)
    return {
        "observations": observations.astype(np.float32),
        "actions": np.concatenate([steps.actions for _, steps, _ in parts]).astype(np.float32),
        "expert_mean": mean.astype(np.float32),
        "expert_std": std.astype(np.float32),
        "rewards": np.concatenate([steps.rewards for _, steps, _ in parts]),
        "terminated": np.concatenate([steps.terminated for _, steps, _ in parts]),
        "truncated": np.concatenate([steps.truncated for _, steps, _ in parts]),
        "episode_ids": np.concatenate([start + steps.episode_ids for start, steps, _ in parts]),
        "episode_seeds": np.arange(first_seed, first_seed + episodes, dtype=np.int64),
        "episode_returns": np.concatenate([returns for _, _, returns in parts]),
    }


def calibration_episodes(
    task_id: str, *, episodes: int, expert_dir: Path | None = None, progress: bool = False
) -> Demonstrations:
    """`episodes` fresh episodes of a task's expert for calibrating a bounded loss, held in memory.

    Episode i resets with seed `CALIBRATION_FIRST_SEED + i`, apart from every split's seeds, the
    evaluation seeds and the experts' own, so no learner trains, selects or certifies on them
    (`bounded_loss`'s "calibrated-apart" loss). `metadata` is the task's manifest entry (its
    expert's action distribution) with `split` = "calibration".

    Raises:
        PbviError: a bad `episodes`, or a task without expert data in the manifest.
    """
    _check_counts(episodes=episodes)
    entries = read_manifest(data_dir())["datasets"]
    if task_id not in entries:
        raise PbviError(f"{task_id!r} has no expert data in the manifest; calibrate on a task that has")
    from pbvi_bench.threads import pinned_threads  # lazy: torch (see the module docstring)

    # One thread: the bodies are chaotic, so a last-bit change in the expert's output (another
    # thread count) changes the episodes, and with them the loss's range in its third digit.
    with pinned_threads(1):
        arrays = _fresh_arrays(
            task_id,
            episodes,
            CALIBRATION_FIRST_SEED,
            expert_dir,
            CERTIFY_CHUNK,
            None,
            progress,
            "calibration",
        )
    steps = {name: arrays[name] for name in STEP_FIELDS}
    return Demonstrations(**steps, metadata={**entries[task_id], "split": "calibration"})


def collect_certify(
    task_id: str,
    *,
    episodes: int,
    expert_dir: Path | None = None,
    folder: Path | None = None,
    chunk: int = CERTIFY_CHUNK,
    max_episode_steps: int | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Collect a task's certify split: `episodes` fresh episodes of its expert, for certificates
    whose sample is episodes (i.i.d. across seeds) rather than steps.

    Episode i resets with seed `CERTIFY_FIRST_SEED + i` and draws its actions from
    `np.random.default_rng([COLLECTION_SEED, reset seed])`, as the other splits do; the episodes
    run `chunk` at a time with batched expert calls, and `expert_mean`/`expert_std` are the
    expert's Gaussian evaluated on the recorded observations afterwards. The file is recorded in
    the task's manifest entry (`files["certify"]`, with its SHA-256) and written as
    `<folder>/<task>/certify.npz`, which is not shipped (git-ignored).

    Args:
        task_id: a nominal or paper-shift task whose standard splits are in the manifest.
        episodes: number of episodes (at least 1).
        expert_dir: the expert's folder; None for the committed one.
        folder: the data folder; None for the one in use (`data_dir()`).
        chunk: episodes stepped together.
        max_episode_steps: truncate episodes after this many steps (None: the task's limit).
        progress: show a progress bar over the chunks.

    Returns:
        The split's manifest record.

    Raises:
        PbviError: a bad `episodes` or `chunk`, a ladder task, or a task without its standard
            splits in the manifest.
    """
    _check_counts(episodes=episodes, chunk=chunk)
    folder = folder or data_dir()
    entries = read_manifest(folder)["datasets"]
    if not splits_for(task_id) or task_id not in entries:
        raise PbviError(
            f"{task_id!r} has no standard splits in {str(folder)!r}; a certify split is collected for a task "
            f"with expert data (run `pbvi-bench datasets collect --task {task_id}` first)"
        )
    arrays = _fresh_arrays(
        task_id, episodes, CERTIFY_FIRST_SEED, expert_dir, chunk, max_episode_steps, progress, "certify"
    )
    record = write_split(task_id, CERTIFY_SPLIT, arrays, folder)
    record["num_episodes"] = episodes
    # its bytes depend on these (the committed experts' last float bits do)
    record["versions"] = package_versions()
    record["machine"] = machine()
    if max_episode_steps is not None:
        record["max_episode_steps"] = max_episode_steps
    entry = entries[task_id]
    entry["files"][CERTIFY_SPLIT] = record
    entry["collection"]["split_first_seeds"][CERTIFY_SPLIT] = CERTIFY_FIRST_SEED
    entry["collection"]["certify"] = (
        f"{episodes} episodes stepped {chunk} at a time with batched expert calls; expert_mean and "
        "expert_std evaluated on the recorded observations afterwards; not shipped (git-ignored)"
    )
    record_entry(task_id, entry, folder)
    return record
