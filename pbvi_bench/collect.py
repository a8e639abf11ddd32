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
    DATASET_VERSION,
    data_dir,
    dataset_id,
    record_entry,
    splits_for,
    write_split,
)
from pbvi_bench.errors import PbviError
from pbvi_bench.provenance import package_versions
from pbvi_bench.rollout import rollout
from pbvi_bench.tasks import get_task

if TYPE_CHECKING:
    from pbvi_bench.experts import Expert

SPLIT_SEEDS = {"train": 0, "validation": 100}
"""Episode i of a split resets with seed SPLIT_SEEDS[split] + i and samples actions from
np.random.default_rng([COLLECTION_SEED, reset seed])."""
COLLECTION_SEED = 20190
NUM_EPISODES = 10
ACTION_RECORDS = {
    "gaussian": "sampled from the expert's Gaussian policy, recorded unclipped, clipped when stepped",
    "tanh_gaussian": "sampled from the expert's Gaussian, squashed by tanh into the action bounds",
}


def action_space(task_id: str) -> Any:
    """The task's action space (a `gymnasium.spaces.Box`)."""
    env = gym.make(task_id)
    space = env.action_space
    env.close()
    return space


def random_policy_return(task_id: str, *, num_episodes: int = 10, seed: int = 0) -> tuple[float, float]:
    """Mean and std of the return of uniform random actions over `num_episodes` episodes.

    Episode i resets with `seed + i`; the actions are one stream of `action_space.sample()`
    seeded with `seed`, drawn episode after episode.
    """
    space = action_space(task_id)
    space.seed(seed)

    def act(observations: np.ndarray) -> np.ndarray:
        return np.stack([space.sample() for _ in observations])

    outcome = rollout(act, task_id, episodes=num_episodes, seed=seed, sequential=True, strict=True)
    return float(np.mean(outcome.returns)), float(np.std(outcome.returns))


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
    from pbvi_bench.experts import EXPERTS_DIR, Expert, expert_name  # lazy: torch (see the module docstring)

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
    files = {}
    for split in splits:
        arrays = collect_episodes(
            task_id, expert_dir, first_seed=SPLIT_SEEDS[split], num_episodes=NUM_EPISODES
        )
        files[split] = write_split(task_id, split, arrays, folder)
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
    record_entry(task_id, entry, folder)
    return entry
