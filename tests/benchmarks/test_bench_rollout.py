"""Scoring 100 episodes in lock-step against a bare `env.step` loop over the same steps, in the same run.

The reference protocol scores 100 episodes per evaluated env; the harness runs them as one batch
(one policy call per step for all of them). Target: at most 1.5x the CPU time of stepping one env
through the same number of steps with precomputed actions, policy call included (a fitted `dnn`,
the cheapest learner, so the rollout's own overhead is what is measured).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pbvi_bench  # noqa: F401
from pbvi_bench.datasets import load
from pbvi_bench.policies import make
from pbvi_bench.rollout import rollout

EPISODES = 100
STEPS = 200  # per episode: the ratio, not the episode length, is what is measured


@pytest.fixture(scope="module")
def fitted_dnn():
    return make("dnn", epochs=2).fit(load("pbvi/Swimmer-v0", "train"), progress=False)


def bare_loop(env_id: str):
    env = gym.make(env_id)
    actions = np.random.default_rng(0).uniform(-1, 1, (EPISODES * STEPS, *env.action_space.shape))
    actions = actions.astype(env.action_space.dtype)

    def run() -> None:
        for episode in range(EPISODES):
            env.reset(seed=episode)
            for action in actions[episode * STEPS : (episode + 1) * STEPS]:
                env.step(action)

    return run


@pytest.mark.parametrize("env_id", ["pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0"])
def test_a_hundred_lockstep_episodes_cost_at_most_one_and_a_half_bare_loops(speed_ratio, fitted_dnn, env_id):
    def scored() -> None:
        rollout(fitted_dnn.act, env_id, episodes=EPISODES, max_episode_steps=STEPS)

    ratio = speed_ratio(scored, bare_loop(env_id), rounds=2, blocks=3)
    assert ratio <= 1.5, f"100 lock-step episodes of {env_id} cost {ratio:.2f}x a bare env.step loop"
