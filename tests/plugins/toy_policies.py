"""Plug-in policies for tests: loaded by the harness as `tests/plugins/toy_policies.py:Class`."""

from __future__ import annotations

import numpy as np


class ZeroPolicy:
    """Acts only: always the zero action (Swimmer: 2 dims)."""

    act_dim = 2

    def act(self, observations: np.ndarray) -> np.ndarray:
        return np.zeros((observations.shape[0], self.act_dim), dtype=np.float32)


class SometimesNaNPolicy(ZeroPolicy):
    """Returns NaN actions for the first observation of every batch."""

    def act(self, observations: np.ndarray) -> np.ndarray:
        actions = super().act(observations)
        actions[0] = np.nan
        return actions


class WrongShapePolicy(ZeroPolicy):
    """Returns one action dimension too many."""

    def act(self, observations: np.ndarray) -> np.ndarray:
        return np.zeros((observations.shape[0], self.act_dim + 1), dtype=np.float32)


class SlowZeroPolicy(ZeroPolicy):
    """Zero actions, slowly: gives a test time to kill the run mid-rollout."""

    def act(self, observations: np.ndarray) -> np.ndarray:
        import time

        time.sleep(0.01)
        return super().act(observations)


class EpisodeRecorder(ZeroPolicy):
    """Zero actions; `fit` writes the episode ids and the step count it was given to `record`."""

    def __init__(self, record: str) -> None:
        self.record = record

    def fit(self, demonstrations) -> None:
        import json

        episodes = sorted({int(e) for e in demonstrations.episode_ids})
        with open(self.record, "w") as handle:
            json.dump({"episodes": episodes, "steps": int(demonstrations.num_steps)}, handle)


class RaisingInit(ZeroPolicy):
    """A constructor that refuses its argument."""

    def __init__(self, width: int = 3) -> None:
        raise ValueError(f"width must be even, got {width}")


class PointNetworksOnly(ZeroPolicy):
    """Has `point_networks` but no `fit`: nothing trains a prior for the perturbed certificate."""

    def point_networks(self):
        raise AssertionError("never called: the run is refused first")
