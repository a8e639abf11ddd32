"""Expert demonstration datasets: the typed in-memory view (loading is added below)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pbvi_bench.errors import PbviError


@dataclass(frozen=True, repr=False)
class Demonstrations:
    """One split of expert demonstrations, steps of all episodes concatenated.

    Attributes:
        observations: (T, obs_dim) float32, the observation the expert acted on.
        actions: (T, act_dim) float32, the action executed: a sample of the expert's Gaussian
            (unclipped; the environment clips it to the action space).
        expert_mean: (T, act_dim) float32, the mean of the expert's Gaussian policy.
        expert_std: (T, act_dim) float32, its standard deviation.
        rewards: (T,) float32.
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
