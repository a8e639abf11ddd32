"""The one rollout loop: run seeded episodes of a registered env with a policy's `act`.

Everything that runs a policy in an environment goes through `rollout`: the harness's scoring
episodes, `experts.evaluate`, a random policy's reference return, the collection of expert
demonstrations and their replay for the Minari export and `transitions` (`pbvi_bench.collect`).

Episode i resets with seed `seed + i`. `act` maps a batch of observations to a batch of actions;
actions are clipped to the action space before stepping. An exception raised by `act`, an action
batch of the wrong shape or a NaN/infinite action ends the affected episodes as failed, with the
cause recorded (or raises, with `strict=True`).

The episodes are stepped in one of two ways:

- batched (default): the `episodes` envs run in lock-step as one synchronous vector env and `act`
  is called once per step on all of them, (episodes, obs_dim) -> (episodes, act_dim).
- sequential: episode i runs after episode i - 1 on a single env and `act` gets one observation at
  a time, (1, obs_dim). A network's batched forward pass rounds differently from its one-row pass,
  and a generator shared by all episodes draws in another order when they interleave. The
  committed demonstrations and the experts' recorded returns were made this way, so their bytes
  and numbers reproduce only sequentially.

An `act` with an `on_reset(seeds)` method (or the bound method of an object that has one, such
as a learner's `act`) is told the reset seeds of the rows of the calls that follow (all of them at once when batched, one when sequential): a sampler seeds per-episode
generators from them, and `Replay` picks the recorded episodes to replay.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from pbvi_bench.errors import PbviError
from pbvi_bench.protocol import EVAL_SEED

__all__ = [
    "EVAL_SEED",
    "Replay",
    "RolloutResult",
    "Trajectories",
    "action_space",
    "random_policy_returns",
    "rollout",
]


@dataclass(frozen=True)
class Trajectories:
    """Every step of a rollout's episodes, concatenated in episode order.

    Attributes:
        observations: (T, obs_dim) float64, the observation each action was chosen for.
        actions: (T, act_dim) float64, the action as `act` returned it, before clipping.
        rewards: (T,) float64.
        terminated: (T,) bool.
        truncated: (T,) bool.
        episode_ids: (T,) int64, the episode each step belongs to (0 .. episodes - 1).
        final_observations: (episodes, obs_dim) float64, each episode's observation after its
            last step (for a failed episode, the one its unusable action was for).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode_ids: np.ndarray
    final_observations: np.ndarray


@dataclass(frozen=True)
class RolloutResult:
    """Returns of seeded episodes.

    Attributes:
        returns: (episodes,) float64 undiscounted returns (a failed episode keeps what it earned).
        failed: (episodes,) bool, episodes ended because the policy's action was unusable.
        lengths: (episodes,) int64 steps taken.
        causes: per episode, why it failed (`NaN or infinite action`, `wrong action shape ...`,
            `act raised ...`), or None.
        steps: every step taken, with `record=True`; None otherwise.
    """

    returns: np.ndarray
    failed: np.ndarray
    lengths: np.ndarray
    causes: tuple[str | None, ...] = ()
    steps: Trajectories | None = None

    @property
    def first_failure(self) -> str | None:
        """`episode i, step t: cause` of the failure at the earliest step, or None."""
        failed = [i for i in range(len(self.failed)) if self.failed[i]]
        if not failed:
            return None
        first = min(failed, key=lambda i: (self.lengths[i], i))
        return f"episode {first}, step {int(self.lengths[first])}: {self.causes[first]}"


class Replay:
    """An `act` that replays recorded actions instead of choosing them.

    The episode that resets with seed s gets the rows of `actions[s]` one step after another. A
    step beyond its recording gets a NaN action, so an env that outlives the recording fails the
    episode (`NaN or infinite action`) instead of stepping on with made-up actions.

    Args:
        actions: per reset seed, the episode's actions (steps, act_dim), as they were chosen
            (the rollout clips them again, as it did when they were recorded).
    """

    def __init__(self, actions: Mapping[int, np.ndarray]) -> None:
        self.actions = {int(seed): np.asarray(rows, dtype=np.float64) for seed, rows in actions.items()}
        self._episodes: list[np.ndarray] = []
        self._step = 0

    def on_reset(self, seeds: Sequence[int]) -> None:
        """Start replaying the recordings of `seeds`, one per row, from their first step."""
        self._episodes = [self.actions[int(seed)] for seed in seeds]
        self._step = 0

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """The recorded actions of the current step, (rows, act_dim); the observations are unused."""
        step, self._step = self._step, self._step + 1
        return np.stack(
            [rows[step] if step < len(rows) else np.full(rows.shape[1], np.nan) for rows in self._episodes]
        )


def rollout(
    act: Callable[[np.ndarray], np.ndarray],
    env_id: str,
    *,
    episodes: int,
    seed: int = EVAL_SEED,
    sequential: bool = False,
    record: bool = False,
    strict: bool = False,
    max_episode_steps: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> RolloutResult:
    """Run `episodes` seeded episodes of `env_id` with `act`.

    Args:
        act: maps observations (rows, obs_dim) float64 to actions (rows, act_dim); rows is
            `episodes` when batched and 1 when sequential. It may have an `on_reset(seeds)` method
            (see the module docstring); a `Replay` replays recorded actions.
        env_id: a registered env id.
        episodes: number of episodes (and of vectorized envs when batched).
        seed: episode i resets with `seed + i`.
        sequential: run the episodes one after another with one-row calls of `act` (see the module
            docstring) instead of in lock-step with batched calls.
        record: keep every step in `RolloutResult.steps`.
        strict: raise on the first unusable action instead of failing its episode: an exception
            of `act` propagates unchanged, a misshaped or NaN/infinite action raises `PbviError`.
        max_episode_steps: truncate episodes after this many steps instead of the env's limit.
        env_kwargs: keyword arguments of every env's `gymnasium.make` (e.g. `inertia="kept"`).

    Returns:
        The episodes' returns, lengths and failures (and steps, with `record=True`).

    Raises:
        PbviError: with `strict=True`, an action batch of the wrong shape or a NaN/infinite action.
    """
    if episodes < 1:
        raise PbviError(f"episodes must be at least 1, got {episodes}")
    seeds = [seed + i for i in range(episodes)]
    limit = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    limit.update(env_kwargs or {})
    envs = gym.make_vec(env_id, num_envs=1 if sequential else episodes, vectorization_mode="sync", **limit)
    batches = [[s] for s in seeds] if sequential else [seeds]  # envs stepped together
    try:
        parts = [
            _lockstep(
                envs, act, batch, env_id=env_id, first_episode=batch[0] - seed, record=record, strict=strict
            )
            for batch in batches
        ]
    finally:
        envs.close()
    return parts[0] if len(parts) == 1 else _concatenate(parts)


def _lockstep(
    envs: Any,
    act: Callable[[np.ndarray], np.ndarray],
    seeds: list[int],
    *,
    env_id: str,
    first_episode: int,
    record: bool,
    strict: bool,
) -> RolloutResult:
    """One episode on each env of `envs` (a sync vector env of `len(seeds)` envs), all stepped
    together until every one has ended; they are episodes `first_episode`, `first_episode + 1`, ...
    in messages and `episode_ids`."""
    num = len(seeds)
    space = envs.single_action_space
    low, high = space.low, space.high
    act_shape = (num, *space.shape)
    on_reset = getattr(act, "on_reset", None) or getattr(getattr(act, "__self__", None), "on_reset", None)
    if on_reset is not None:
        on_reset(seeds)
    obs, _ = envs.reset(seed=seeds)
    returns = np.zeros(num)
    lengths = np.zeros(num, dtype=np.int64)
    failed = np.zeros(num, dtype=bool)
    causes: list[str | None] = [None] * num
    active = np.ones(num, dtype=bool)
    taken: list[tuple[np.ndarray, ...]] = []  # per step: the rows that stepped, then their step's fields
    final = obs.copy()
    while active.any():
        cause = None
        try:
            actions = np.asarray(act(obs), dtype=np.float64)
            if actions.shape != act_shape:
                cause = f"wrong action shape {actions.shape}, expected {act_shape}"
        except Exception as error:  # a plug-in's bug must not lose the run: it fails the episodes
            if strict:
                raise
            cause = f"act raised {type(error).__name__}: {error}"
        if cause is not None:
            actions = np.full(act_shape, np.nan)
        bad = ~np.isfinite(actions).all(axis=1) & active
        for i in np.flatnonzero(bad):
            causes[i] = cause or "NaN or infinite action"
            if strict:
                raise PbviError(f"{env_id}: episode {first_episode + i}, step {lengths[i]}: {causes[i]}")
        failed |= bad
        active &= ~bad
        actions = np.where(np.isfinite(actions), actions, 0.0)
        next_obs, rewards, terminated, truncated, _ = envs.step(
            np.clip(actions, low, high).astype(np.float32)
        )
        returns += np.where(active, rewards, 0.0)
        lengths += active
        if record:
            rows = np.flatnonzero(active)
            taken.append((rows, obs[rows], actions[rows], rewards[rows], terminated[rows], truncated[rows]))
            final[rows] = next_obs[rows]
        active &= ~(terminated | truncated)
        obs = next_obs
    steps = None
    if record:
        rows = np.concatenate([step[0] for step in taken])
        order = np.argsort(rows, kind="stable")  # steps were taken in time order: sort by episode only
        fields = [np.concatenate([step[k] for step in taken])[order] for k in range(1, 6)]
        steps = Trajectories(*fields, episode_ids=first_episode + rows[order], final_observations=final)
    return RolloutResult(returns, failed, lengths, tuple(causes), steps)


def _concatenate(parts: list[RolloutResult]) -> RolloutResult:
    """The results of consecutive episode batches as one result."""
    steps = None
    if parts[0].steps is not None:
        steps = Trajectories(
            **{
                name: np.concatenate([getattr(part.steps, name) for part in parts])
                for name in Trajectories.__dataclass_fields__
            }
        )
    return RolloutResult(
        returns=np.concatenate([part.returns for part in parts]),
        failed=np.concatenate([part.failed for part in parts]),
        lengths=np.concatenate([part.lengths for part in parts]),
        causes=tuple(cause for part in parts for cause in part.causes),
        steps=steps,
    )


def action_space(task_id: str) -> Any:
    """The task's action space (a `gymnasium.spaces.Box`)."""
    env = gym.make(task_id)
    space = env.action_space
    env.close()
    return space


def random_policy_returns(task_id: str, *, num_episodes: int, seed: int = 0) -> np.ndarray:
    """The returns of uniform random actions on `num_episodes` episodes, (num_episodes,) float64.

    Episode i resets with `seed + i`; the actions are one stream of `action_space.sample()`
    seeded with `seed`, drawn episode after episode.
    """
    space = action_space(task_id)
    space.seed(seed)

    def act(observations: np.ndarray) -> np.ndarray:
        return np.stack([space.sample() for _ in observations])

    return rollout(act, task_id, episodes=num_episodes, seed=seed, sequential=True, strict=True).returns
