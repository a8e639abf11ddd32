"""Regenerate the golden training results of the built-in learners (only after a deliberate change).

The committed file holds what the training loop as it was before the lean training step
(`Learner.fit` building index tensors and a stats dict per minibatch, `torch.randn` allocating
the noise of every step, the default Adam; commit 13e6011's parent) computed on one machine, and
which of its cases the lean step does not reproduce bit for bit on that machine. To record them
on the machine at hand, with that code and then with this checkout's:

    git worktree add /tmp/before-lean 13e6011^
    PYTHONPATH=/tmp/before-lean python tests/golden/learner_training.py
    python tests/golden/learner_training.py --mark

`tests/test_policies.py` checks, on the machine recorded in the file (`environment`: torch's
version and CPU kernel set, and the CPU's vendor, family and model, since two CPUs with the same
kernel set can round apart), that the same seeds still train the same parameters, bit for bit
except the marked cases, which agree within float32 rounding.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pbvi_bench import datasets, policies
from pbvi_bench.datasets import Demonstrations
from pbvi_bench.provenance import cpu_identity

PATH = Path(__file__).with_name("learner_training.npz")
SWIMMER = "pbvi/Swimmer-v0"
SWIMMER_EPOCHS = 20
"""Epochs of the paper-config fits on the shipped Swimmer demonstrations."""
SMALL = {"epochs": 3, "hidden": [16, 16], "minibatches": 4}
SWIMMER_CASES: dict[str, dict[str, Any]] = {
    "swimmer-bvi": {"name": "bvi"},
    "swimmer-dnn": {"name": "dnn"},
    "swimmer-mcdropout": {"name": "mcdropout"},
    "swimmer-ensemble": {"name": "ensemble"},
}
"""Paper configs (each learner's defaults), `SWIMMER_EPOCHS` epochs on the Swimmer training split."""
SMALL_CASES: dict[str, dict[str, Any]] = {
    "small-bvi-closed-form-kl": {"name": "bvi", "closed_form_kl": True},
    "small-bvi-learned-variance": {
        "name": "bvi",
        "likelihood_weight": 1.0,
        "learn_variance": True,
        "closed_form_kl": True,
    },
    "small-bvi-local": {"name": "bvi", "closed_form_kl": True, "local_reparameterization": True},
    "small-bvi-original": {"name": "bvi", "independent_posteriors": True, "mean_init": "zeros"},
    "small-bvi-one-sample": {"name": "bvi", "num_samples": 1, "likelihood_weight": 1.0},
    "small-mcdropout-no-dropout": {"name": "mcdropout", "dropout": 0.0, "num_passes": 3},
    "small-ensemble-one-member": {"name": "ensemble", "num_members": 1},
}
"""The options beyond the paper config, on `small()`: 3 epochs of minibatches of 101 and 100 steps."""
NUM_PROBES = 50


def swimmer() -> Demonstrations:
    """The shipped Swimmer training split (10 episodes, 10000 steps)."""
    return datasets.load(SWIMMER, "train")


def small() -> Demonstrations:
    """402 synthetic steps, obs_dim 3, act_dim 2 (402 / 4 minibatches: sizes 101, 101, 100, 100)."""
    return Demonstrations.synthetic(num_episodes=6, steps=67, obs_dim=3, act_dim=2, seed=0)


def make_case(
    case: str, *, seed: int = 0, epochs: int | None = None
) -> tuple[policies.Learner, Demonstrations]:
    """The unfitted policy of `case` (a key of SWIMMER_CASES or SMALL_CASES) and its training data;
    `epochs` replaces the case's own (None: keep it)."""
    if case in SWIMMER_CASES:
        config = dict(SWIMMER_CASES[case])
        data, shared = swimmer(), {"epochs": SWIMMER_EPOCHS}
    else:
        config = dict(SMALL_CASES[case])
        data, shared = small(), dict(SMALL)
    if epochs is not None:
        shared["epochs"] = epochs
    name = config.pop("name")
    return policies.make(name, seed=seed, **shared, **config), data


def results(policy: policies.Learner, observations: np.ndarray) -> dict[str, np.ndarray]:
    """What a fit produced: every model tensor, the predictions at `observations`, the trace.

    Returns:
        `model.<key>` (the state dict, native dtypes), `means` and `variances` ((S, probes,
        act_dim) float64) and `trace.<key>` ((epochs,) float64) of each trace column.
    """
    arrays = {
        f"model.{key}": value.detach().numpy().copy() for key, value in policy.model.state_dict().items()
    }
    arrays["means"], arrays["variances"] = policy.predictive(observations[:NUM_PROBES])
    for key in policy.training_trace[0]:
        arrays[f"trace.{key}"] = np.array([record[key] for record in policy.training_trace], dtype=np.float64)
    return arrays


def environment() -> str:
    """The torch version, its CPU kernel set and the CPU the numbers depend on, e.g.
    `2.13.0+cpu AVX512 AuthenticAMD family 26 model 2`."""
    return f"{torch.__version__} {torch.backends.cpu.get_cpu_capability()} {cpu_identity()}"


def generate() -> dict[str, np.ndarray]:
    """`<case>/<result key>` for every case, `environment` (a 0-d string array) and an empty
    `rounds_apart` (`mark` fills it)."""
    torch.set_num_threads(1)
    arrays: dict[str, np.ndarray] = {
        "environment": np.array(environment()),
        "rounds_apart": np.array([], dtype=str),
    }
    for case in (*SWIMMER_CASES, *SMALL_CASES):
        policy, data = make_case(case)
        for key, value in results(policy.fit(data, progress=False), data.observations).items():
            arrays[f"{case}/{key}"] = value
    return arrays


def mark() -> dict[str, np.ndarray]:
    """The committed file with `rounds_apart`: the cases this checkout's training does not
    reproduce bit for bit here (on its own machine only)."""
    torch.set_num_threads(1)
    with np.load(PATH) as golden:
        arrays = {key: golden[key] for key in golden.files}
    if str(arrays["environment"]) != environment():
        raise SystemExit(
            f"recorded with {arrays['environment']}, this is {environment()}: regenerate here first"
        )
    apart = []
    for case in (*SWIMMER_CASES, *SMALL_CASES):
        policy, data = make_case(case)
        fitted = results(policy.fit(data, progress=False), data.observations)
        if any(value.tobytes() != arrays[f"{case}/{key}"].tobytes() for key, value in fitted.items()):
            apart.append(case)
    arrays["rounds_apart"] = np.array(apart, dtype=str)
    return arrays


if __name__ == "__main__":
    arrays = mark() if sys.argv[1:] == ["--mark"] else generate()
    np.savez_compressed(PATH, **arrays)
    print(f"wrote {PATH} ({environment()}; rounds apart: {', '.join(arrays['rounds_apart']) or 'none'})")
