"""Exports of a shipped split for other tools: aligned transitions (d3rlpy, PyTorch) and Minari.

Both replay each episode from its reset seed with the executed (clipped) actions to recover the
observation after its last step, which the `.npz` files do not hold; the replay must reproduce
every stored observation, or the export is refused. `actions` chooses which actions are the
data's: `sampled` (the expert's unclipped samples, what the harness scores NLL against) or
`executed` (clipped to the action space, what the environment ran).

`pbvi_bench.experts` is imported where an expert is loaded, not at the top: it imports torch,
seconds of start-up that `pbvi-bench datasets list` (which imports this module through
`pbvi_bench.datasets`) should not pay.
"""

from __future__ import annotations

import builtins
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np

from pbvi_bench import __version__
from pbvi_bench.checks import check_choice
from pbvi_bench.demonstrations import (
    Demonstrations,
    dataset_id,
    load,
)
from pbvi_bench.errors import PbviError
from pbvi_bench.provenance import git_commit
from pbvi_bench.rollout import Replay, action_space, rollout

if TYPE_CHECKING:
    pass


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
    """Each episode's observation after its last step, by replaying it from its reset seed with its
    stored actions (clipped when stepped, as at collection); the replay must reproduce every
    stored observation exactly.

    Raises:
        PbviError: the replay of an episode diverged from the stored observations.
    """
    seeds = data.metadata["files"][split]["episode_seeds"]
    if seeds != builtins.list(range(seeds[0], seeds[0] + len(seeds))):
        raise PbviError(f"{task_id} {split}: episode seeds {seeds} are not consecutive; cannot replay them")
    recorded = {seed: data.actions[data.episode_ids == episode] for episode, seed in enumerate(seeds)}
    outcome = rollout(Replay(recorded), task_id, episodes=len(seeds), seed=seeds[0], record=True)
    steps = outcome.steps
    assert steps is not None  # record=True
    for episode, seed in enumerate(seeds):
        replayed = steps.observations[steps.episode_ids == episode].astype(np.float32)
        if outcome.failed[episode] or not np.array_equal(
            replayed, data.observations[data.episode_ids == episode]
        ):
            raise PbviError(
                f"replaying episode {episode} (seed {seed}) of {task_id} {split} did not reproduce the "
                "stored observations (different MuJoCo build or CPU?); recovering the final observation "
                "needs an exact replay"
            )
    return builtins.list(steps.final_observations.astype(np.float32))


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
    Minari stores T + 1 observations per episode). d3rlpy 2.8.1 is not a dependency (it pins
    gymnasium 1.0.0, which pbvi-bench allows, so pip installs the two together; see the README)::

        t = transitions("pbvi/Swimmer-v0", "train")
        dataset = d3rlpy.dataset.MDPDataset(
            t["observations"], t["actions"], t["rewards"], t["terminals"], t["timeouts"]
        )

    `MDPDataset` takes no `next_observations`: d3rlpy reads step t's next observation from row
    t + 1 of its episode, so of an episode that ends by truncation (`timeouts`) it samples T - 1
    transitions, never the last step (observation, action, reward), which has no row after it;
    an episode that ends by termination (`terminals`) keeps all T, the last with a zero next
    observation. On Swimmer's train split (10 truncated episodes) that is 9,990 of 10,000 steps.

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
    chosen = data.actions if actions == "sampled" else _clip(data.actions, action_space(task_id))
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
    extra metadata field `pbvi_actions`.

    The recorded `observation_space` is the environment's, `Box(-inf, inf, (obs_dim,), float64)` as
    in v5, while the stored observations are the demonstrations' float32 casts: `contains` holds
    for those and for the environment's float64 observations alike (a float32 space would refuse
    the environment's), so Minari's `contains` checks pass on either. The recorded `action_space`
    holds every stored action: the task's Box, except for the sampled actions of a Gaussian (PPO)
    expert, which lie outside it (on Swimmer, 950 of the first validation episode's 1000 steps)
    and get an unbounded `Box(-inf, inf, (act_dim,), float32)`; the task's bounds stay in the
    environment (`recover_environment().action_space`). Minari's `create_dataset_from_buffers`
    does not check actions against the space, but its `DataCollector` warns on actions outside it,
    and `action_space.contains` would be False.

    Raises:
        PbviError: an unknown `actions` value, minari is not installed, the dataset already exists
            under `out_dir`, or the replay diverged from the stored data.
    """
    check_choice("actions", actions, ACTION_VARIANTS)
    try:  # lazy: minari is an optional extra
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError:
        raise PbviError(
            "the Minari export needs minari with HDF5: pip install 'pbvi-bench[minari]'"
        ) from None
    minari_id = minari_dataset_id(task_id, split, actions)
    out_dir = Path(out_dir).resolve()
    if (out_dir / minari_id).exists():
        raise PbviError(
            f"Minari dataset {minari_id!r} already exists under {str(out_dir)!r}; remove it or choose "
            "another output folder"
        )
    data = load(task_id, split)
    buffers = _episode_buffers(data, task_id, split, actions, EpisodeBuffer)
    space = action_space(task_id)
    if actions == "sampled" and data.squash_bounds is None:
        space = gym.spaces.Box(-np.inf, np.inf, shape=space.shape, dtype=np.float32)
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(out_dir)
    try:
        dataset = minari.create_dataset_from_buffers(
            dataset_id=minari_id,
            buffer=buffers,
            env=task_id,
            action_space=space,
            **_minari_metadata(data, task_id, split, actions),
        )
        dataset.storage.update_metadata({"pbvi_actions": actions})
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return minari_id


def _episode_buffers(
    data: Demonstrations, task_id: str, split: str, actions: str, episode_buffer: type
) -> list[Any]:
    """One Minari `EpisodeBuffer` per episode: T + 1 observations, the chosen actions, the rest in infos."""
    from pbvi_bench.experts import EXPERTS_DIR, Expert, expert_name  # lazy: torch (see the module docstring)

    finals = _replay_final_observations(data, task_id, split)
    expert = Expert.load(EXPERTS_DIR / expert_name(task_id))
    executed_all = _clip(data.actions, action_space(task_id))
    stored_name, other_name = ("sampled", "executed") if actions == "sampled" else ("executed", "sampled")
    nan_row = np.full((1, data.act_dim), np.nan, dtype=np.float32)
    buffers = []
    seeds = data.metadata["files"][split]["episode_seeds"]
    for episode, (seed, final) in enumerate(zip(seeds, finals, strict=True)):
        steps = data.episode_ids == episode
        variants = {"sampled": data.actions[steps], "executed": executed_all[steps]}
        final_mean, final_std = expert.distribution(final[None])
        buffers.append(
            episode_buffer(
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
    return buffers


def _minari_metadata(data: Demonstrations, task_id: str, split: str, actions: str) -> dict[str, Any]:
    """The metadata Minari asks for, the variant of the actions named in the description."""
    meaning = {
        "sampled": "the expert's sampled actions, unclipped (what pbvi-bench scores NLL against); "
        "infos['executed_action'] holds them clipped to the action space, as executed",
        "executed": "the executed actions, clipped to the action space; infos['sampled_action'] holds the "
        "expert's unclipped samples, which pbvi-bench scores NLL against",
    }[actions]
    return {
        "eval_env": task_id,
        "algorithm_name": f"stable-baselines3 {data.metadata['expert']['algorithm']} expert, {actions} actions",
        "author": "pbvi-bench",
        "author_email": MINARI_AUTHOR_EMAIL,
        "code_permalink": (
            f"pbvi-bench {__version__} (git commit {git_commit()}), "
            "pbvi_bench/export.py export_minari; see the pbvi-bench README"
        ),
        "ref_min_score": data.metadata["random_return_mean"],
        "ref_max_score": data.metadata["expert"]["return_stochastic_mean"],
        "description": (
            f"{task_id} {split} split of {dataset_id(task_id)} (sha256 {data.metadata['sha256']}); "
            f"actions are {meaning}"
        ),
        "data_format": "hdf5",
    }
