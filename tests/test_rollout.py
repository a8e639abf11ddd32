"""The one rollout loop: sequential and batched stepping agree, steps are recorded, replays replay."""

from __future__ import annotations

import numpy as np
import pytest

import pbvi_bench  # noqa: F401  (registers the pbvi ids)
from pbvi_bench.errors import PbviError
from pbvi_bench.rollout import Replay, rollout

TASK = "pbvi/Hopper-v0"  # terminates early, so episodes have different lengths


def _seeded_act(obs: np.ndarray) -> np.ndarray:
    """A deterministic policy of the observation alone, so both stepping modes see the same actions."""
    return np.tanh(obs[:, :3] * 3.0)


def test_sequential_and_batched_rollouts_take_the_same_steps():
    batched = rollout(_seeded_act, TASK, episodes=3, seed=7, record=True, max_episode_steps=60)
    calls = []

    def counting(obs):
        calls.append(obs.shape[0])
        return _seeded_act(obs)

    sequential = rollout(
        counting, TASK, episodes=3, seed=7, sequential=True, record=True, max_episode_steps=60
    )
    assert set(calls) == {1} and len(calls) == sequential.lengths.sum()
    np.testing.assert_array_equal(batched.lengths, sequential.lengths)
    np.testing.assert_allclose(batched.returns, sequential.returns, rtol=1e-12)
    for name in ("observations", "actions", "terminated", "truncated", "episode_ids", "final_observations"):
        np.testing.assert_array_equal(getattr(batched.steps, name), getattr(sequential.steps, name))


def test_recorded_steps_line_up_with_the_returns_and_lengths():
    result = rollout(_seeded_act, TASK, episodes=3, seed=7, record=True, max_episode_steps=60)
    steps = result.steps
    assert steps.observations.shape == (result.lengths.sum(), 11) and steps.actions.shape[1] == 3
    np.testing.assert_array_equal(np.bincount(steps.episode_ids), result.lengths)
    np.testing.assert_allclose(np.bincount(steps.episode_ids, weights=steps.rewards), result.returns)
    ends = steps.terminated | steps.truncated
    assert ends.sum() == 3 and ends[np.cumsum(result.lengths) - 1].all()
    assert rollout(_seeded_act, TASK, episodes=1, seed=7, max_episode_steps=5).steps is None


def test_a_replay_reproduces_the_recorded_episodes():
    first = rollout(_seeded_act, TASK, episodes=3, seed=7, record=True, max_episode_steps=60)
    recorded = {7 + k: first.steps.actions[first.steps.episode_ids == k] for k in range(3)}
    replayed = rollout(Replay(recorded), TASK, episodes=3, seed=7, record=True, max_episode_steps=60)
    np.testing.assert_array_equal(replayed.steps.observations, first.steps.observations)
    np.testing.assert_array_equal(replayed.steps.final_observations, first.steps.final_observations)
    shorter = {seed: actions[:-2] if seed == 8 else actions for seed, actions in recorded.items()}
    cut = rollout(Replay(shorter), TASK, episodes=3, seed=7, max_episode_steps=60)
    assert cut.failed.tolist() == [False, True, False]
    assert cut.causes[1] == "NaN or infinite action"


def test_strict_raises_instead_of_failing_the_episode():
    with pytest.raises(PbviError, match=r"pbvi/Hopper-v0: episode 0, step 0: NaN or infinite action"):
        rollout(lambda obs: np.full((obs.shape[0], 3), np.nan), TASK, episodes=1, strict=True)

    def raising(obs):
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        rollout(raising, TASK, episodes=2, sequential=True, strict=True)
    with pytest.raises(PbviError, match="episodes must be at least 1"):
        rollout(_seeded_act, TASK, episodes=0)


def test_a_networks_batched_and_one_row_rollouts_differ_only_by_rounding_on_the_first_steps():
    """A fitted network's batched forward pass may round differently from its one-row pass: on the
    first steps the two rollouts' actions agree to float32 rounding (later, dynamics may amplify it)."""
    from pbvi_bench.datasets import load
    from pbvi_bench.policies import make

    policy = make("dnn", epochs=2).fit(load("pbvi/Swimmer-v0", "train"), progress=False)
    kwargs = dict(episodes=4, seed=3, record=True, max_episode_steps=5)
    batched = rollout(policy.act, "pbvi/Swimmer-v0", **kwargs)
    sequential = rollout(policy.act, "pbvi/Swimmer-v0", sequential=True, **kwargs)
    np.testing.assert_array_equal(
        batched.steps.observations[::5], sequential.steps.observations[::5]
    )  # resets
    np.testing.assert_allclose(batched.steps.actions, sequential.steps.actions, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(batched.returns, sequential.returns, rtol=1e-4)
