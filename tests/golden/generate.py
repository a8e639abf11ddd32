"""Regenerate the golden trajectories (only after a deliberate physics change, with a version bump).

python tests/golden/generate.py
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

import pbvi_bench  # noqa: F401

GOLDEN_IDS = (
    "pbvi/Swimmer-v0",
    "pbvi/SwimmerHeavy-v0",
    "pbvi/SwimmerLongTorso-v0",
    "pbvi/SwimmerTorso10-v0",
    "pbvi/HalfCheetah-v0",
    "pbvi/HalfCheetahLight-v0",
    "pbvi/HalfCheetahBackLeg0.1-v0",
    "pbvi/Hopper-v0",
)
NUM_STEPS = 50


def fixed_actions(env: gym.Env) -> np.ndarray:
    """(NUM_STEPS, act_dim) float32: a deterministic sinusoidal action sequence."""
    dim = env.action_space.shape[0]
    phases = np.arange(NUM_STEPS)[:, None] * 0.3 + np.arange(dim)[None, :]
    return (0.8 * np.sin(phases)).astype(np.float32)


def rollout(task_id: str) -> np.ndarray:
    """(NUM_STEPS + 1, obs_dim) float64 observations from reset(seed=7) under `fixed_actions`."""
    env = gym.make(task_id)
    obs, _ = env.reset(seed=7)
    observations = [obs]
    for action in fixed_actions(env):
        obs, *_ = env.step(action)
        observations.append(obs)
    env.close()
    return np.asarray(observations, dtype=np.float64)


if __name__ == "__main__":
    out = Path(__file__).parent / "trajectories.npz"
    np.savez(out, **{task_id: rollout(task_id) for task_id in GOLDEN_IDS})
    print(f"wrote {out}")
