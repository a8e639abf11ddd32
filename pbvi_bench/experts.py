"""Trained expert demonstrators: load a stable-baselines3 expert (PPO or SAC), normalize its
observations, act, and evaluate it.

A PPO expert's policy is a diagonal Gaussian over actions; a SAC expert's is a diagonal Gaussian
squashed by tanh and rescaled to the action bounds (`Expert.squashed`). An expert is a folder
holding `model.zip` (the SB3 model), `normalization.npz` (the
observation-normalization statistics of its `VecNormalize` wrapper, stored as plain arrays
rather than a pickle) and `expert.json` (config, seed, training steps and evaluated returns).
Training one, resumably, is `pbvi_bench.expert_training`.
"""

from __future__ import annotations

import json
import random
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.rollout import rollout
from pbvi_bench.tasks import get_task

PACKAGE_DIR = Path(__file__).resolve().parent
EXPERTS_DIR = PACKAGE_DIR / "data" / "experts"


def expert_name(task_id: str) -> str:
    """Folder name of a task's expert: `pbvi/SwimmerHeavy-v0` -> `SwimmerHeavy-v0`."""
    return task_id.split("/", 1)[-1]


ALGORITHMS = ("PPO", "SAC")
"""The stable-baselines3 algorithms an expert is trained with."""


def algorithm_class(name: str) -> Any:
    """The stable-baselines3 class of an expert algorithm in `ALGORITHMS`."""
    import stable_baselines3  # lazy: ~1 s to import, and only loading a model needs it

    if name not in ALGORITHMS:
        raise unknown_name("expert algorithm", name, ALGORITHMS)
    return getattr(stable_baselines3, name)


@dataclass(frozen=True)
class Normalization:
    """Observation normalization of an SB3 `VecNormalize` wrapper.

    normalized = clip((obs - mean) / sqrt(var + epsilon), -clip, clip)
    """

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip: float

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Normalize `observations: (batch, obs_dim)`; returns float32 of the same shape."""
        scaled = (observations - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def save(self, path: Path) -> None:
        np.savez(path, mean=self.mean, var=self.var, epsilon=self.epsilon, clip=self.clip)

    @classmethod
    def load(cls, path: Path) -> Normalization:
        with np.load(path) as data:
            return cls(data["mean"], data["var"], float(data["epsilon"]), float(data["clip"]))

    @classmethod
    def from_vec_env(cls, vec_env: Any) -> Normalization | None:
        """The current statistics of an SB3 `VecNormalize` env; None for any other env."""
        from stable_baselines3.common.vec_env import VecNormalize  # lazy: see algorithm_class

        if not isinstance(vec_env, VecNormalize):
            return None
        rms = vec_env.obs_rms
        return cls(rms.mean.copy(), rms.var.copy(), float(vec_env.epsilon), float(vec_env.clip_obs))


@contextmanager
def preserved_global_rngs() -> Iterator[None]:
    """Leave Python's, numpy's and torch's global generators as they were around the block.

    SB3's `load` re-seeds all three with the seed saved in the model; loading a model must not
    change what the caller (a seeded run) draws next.
    """
    state = random.getstate(), np.random.get_state(), torch.random.get_rng_state()
    try:
        yield
    finally:
        random.setstate(state[0])
        np.random.set_state(state[1])
        torch.random.set_rng_state(state[2])


SB3_ALGORITHMS = ("A2C", "DDPG", "DQN", "PPO", "SAC", "TD3")
"""The stable-baselines3 algorithms a model zip can be loaded as."""


def infer_algorithm(model_path: Path) -> str:
    """The SB3 algorithm of a saved model, from the policy class recorded in its zip."""
    try:
        with zipfile.ZipFile(model_path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as error:
        raise PbviError(f"{str(model_path)!r} is not a stable-baselines3 model zip: {error}") from error
    module = str(data.get("policy_class", {}).get("__module__", ""))
    parts = module.split(".")
    if len(parts) >= 2 and parts[0] == "stable_baselines3" and parts[1].upper() in SB3_ALGORITHMS:
        return parts[1].upper()
    if module == "stable_baselines3.common.policies":
        return "PPO" if "clip_range" in data else "A2C"
    raise PbviError(
        f"cannot tell the SB3 algorithm of {str(model_path)!r} (policy module {module!r}); "
        f"pass algorithm= one of {', '.join(SB3_ALGORITHMS)}"
    )


REFERENCE_EPISODES_BY_FAMILY = {"dmc-swimmer6": 100}
"""Episodes a family's score references are judged over where the usual counts (an expert's 20,
random actions' 10) are too few: swimmer6's return depends on where its random target lands (a
fifth of resets put it near the nose; random actions return 4-999 over resets 0-19)."""


def reference_episodes(task_id: str, usual: int) -> int:
    """Episodes a score reference of `task_id` (its expert's returns, random actions') is judged over:
    `REFERENCE_EPISODES_BY_FAMILY` for its family, else `usual`."""
    return REFERENCE_EPISODES_BY_FAMILY.get(get_task(task_id).family, usual)


POLICY_OPTIONS = ("log_std_init", "ortho_init", "activation", "net_arch")
"""The options a recipe's `[policy]` table may set."""


def policy_kwargs(policy: dict[str, Any], algorithm: str) -> dict[str, Any]:
    """SB3 `policy_kwargs` of a recipe's `[policy]` options (log_std_init, ortho_init for PPO, activation, net_arch).

    Raises:
        PbviError: an option outside `POLICY_OPTIONS`, or ortho_init for an algorithm other than PPO.
    """
    unknown = sorted(set(policy) - set(POLICY_OPTIONS))
    if unknown:
        raise PbviError(f"unknown expert policy options {unknown!r}; allowed: {list(POLICY_OPTIONS)}")
    kwargs: dict[str, Any] = {}
    if "log_std_init" in policy:
        kwargs["log_std_init"] = float(policy["log_std_init"])
    if "ortho_init" in policy:
        if algorithm != "PPO":
            raise PbviError(f"policy option ortho_init exists only for PPO, not {algorithm}")
        kwargs["ortho_init"] = bool(policy["ortho_init"])
    if "activation" in policy:
        activations = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}
        if policy["activation"] not in activations:
            raise unknown_name("activation", policy["activation"], activations)
        kwargs["activation_fn"] = activations[policy["activation"]]
    if "net_arch" in policy:
        arch = list(policy["net_arch"])
        kwargs["net_arch"] = {"pi": arch, "vf": arch} if algorithm == "PPO" else {"pi": arch, "qf": arch}
    return kwargs


def save_expert(model: Any, normalization: Normalization | None, out_dir: Path) -> None:
    """Write `model.zip` and `normalization.npz` of the expert folder `out_dir`.

    Each is written under a temporary name and renamed, so a kill mid-write leaves the previous
    best expert whole.
    """
    model.save(out_dir / "model.partial.zip")
    if normalization is not None:
        normalization.save(out_dir / "normalization.partial.npz")
        (out_dir / "normalization.partial.npz").replace(out_dir / "normalization.npz")
    (out_dir / "model.partial.zip").replace(out_dir / "model.zip")


class Expert:
    """A trained SB3 expert (PPO or SAC) with its observation normalization.

    Args:
        model: the SB3 model.
        normalization: its observation normalization, or None when it was trained without.
    """

    def __init__(self, model: Any, normalization: Normalization | None) -> None:
        from stable_baselines3 import SAC  # lazy: see algorithm_class

        self.model = model
        self.normalization = normalization
        self.squashed = isinstance(model, SAC)
        """whether actions are tanh(Gaussian sample), rescaled to the action bounds (SAC)."""

    @classmethod
    def load(cls, folder: str | Path) -> Expert:
        """Load an expert folder (`model.zip`, optional `normalization.npz`)."""
        folder = Path(folder)
        model_path = folder / "model.zip"
        if not model_path.exists():
            raise PbviError(f"no expert model at {str(model_path)!r}")
        with preserved_global_rngs():
            model = algorithm_class(infer_algorithm(model_path)).load(model_path, device="cpu")
        norm_path = folder / "normalization.npz"
        return cls(model, Normalization.load(norm_path) if norm_path.exists() else None)

    @property
    def distribution_kind(self) -> str:
        """`gaussian` (PPO) or `tanh_gaussian` (SAC): how `distribution` maps to actions."""
        return "tanh_gaussian" if self.squashed else "gaussian"

    def distribution(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian of the policy at raw observations.

        For a PPO expert it is the action distribution itself, in the action's own units
        (unclipped). For a SAC expert it is the Gaussian before the tanh squash: an action is
        `to_action(mean + std * noise)`.

        Args:
            observations: (batch, obs_dim) raw environment observations.

        Returns:
            mean, std: each (batch, act_dim) float64.
        """
        obs = np.asarray(observations, dtype=np.float64)
        if self.normalization is not None:
            obs = self.normalization(obs)
        with torch.no_grad():
            tensor = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            if self.squashed:
                mean, log_std, _ = self.model.policy.actor.get_action_dist_params(tensor)
                return mean.double().numpy(), log_std.exp().double().numpy()
            dist = self.model.policy.get_distribution(tensor).distribution
            return dist.mean.double().numpy(), dist.stddev.double().numpy()

    def to_action(self, gaussian: np.ndarray) -> np.ndarray:
        """Map a draw (or the mean) of `distribution` to an action in the environment's units.

        The identity for a PPO expert; tanh and a rescale to the action bounds for a SAC expert.
        """
        if not self.squashed:
            return gaussian
        return np.asarray(self.model.policy.unscale_action(np.tanh(gaussian)), dtype=np.float64)


def evaluate(expert: Expert, env_id: str, *, num_episodes: int, seed: int, deterministic: bool) -> np.ndarray:
    """Undiscounted returns of `num_episodes` seeded episodes.

    Episode i resets with `seed + i`; stochastic actions come from `np.random.default_rng(seed)`,
    drawn episode after episode. Actions are clipped to the action space before stepping. The
    episodes run sequentially with one observation per forward pass (see `pbvi_bench.rollout`),
    so the returns recorded in `expert.json` reproduce exactly.

    Returns:
        returns: (num_episodes,) float64.

    Raises:
        PbviError: the expert's action was NaN or infinite.
    """
    rng = np.random.default_rng(seed)

    def act(observations: np.ndarray) -> np.ndarray:
        mean, std = expert.distribution(observations)
        return expert.to_action(mean if deterministic else mean + std * rng.standard_normal(mean.shape))

    return rollout(act, env_id, episodes=num_episodes, seed=seed, sequential=True, strict=True).returns
