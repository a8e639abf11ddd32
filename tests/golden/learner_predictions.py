"""Regenerate the golden predictions of `dnn` and `mcdropout` (only after a deliberate change to them).

python tests/golden/learner_predictions.py

The committed file was made before the two learners shared `networks.MLPWithVariance`;
`tests/test_policies.py` checks that the same fits still predict it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pbvi_bench import policies
from pbvi_bench.datasets import Demonstrations

PATH = Path(__file__).with_name("learner_predictions.npz")
CONFIGS = {"dnn": {}, "mcdropout": {"num_passes": 5}}
SHARED = {"seed": 0, "epochs": 3, "hidden": [16, 16], "minibatches": 4}
NUM_PROBES = 20


def predictions() -> dict[str, np.ndarray]:
    """`{name}_means` and `{name}_variances`, (S, NUM_PROBES, 2) float64, of each learner in CONFIGS."""
    data = Demonstrations.synthetic(num_episodes=4, steps=100, obs_dim=3, act_dim=2, seed=0)
    arrays = {}
    for name, config in CONFIGS.items():
        policy = policies.make(name, **SHARED, **config).fit(data, progress=False)
        arrays[f"{name}_means"], arrays[f"{name}_variances"] = policy.predictive(
            data.observations[:NUM_PROBES]
        )
    return arrays


if __name__ == "__main__":
    np.savez_compressed(PATH, **predictions())
