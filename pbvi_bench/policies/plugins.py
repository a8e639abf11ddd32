"""Plug-in policies: a user's class (`module:Class`, `path/to/file.py:Class`) or an SB3 model (`sb3:path`).

A plug-in class is instantiated with the config as keyword arguments and must have `act`; every
other capability (`predictive`, `fit`, `kl_divergence`, ...) is discovered by the harness. A
class that loads files (weights, statistics) names them in `loaded_files`, so that their
content, not their path, is part of the rows' identity:

    class MyPolicy:
        def __init__(self, weights: str = "weights.pt") -> None: ...

        @classmethod
        def loaded_files(cls, weights: str = "weights.pt", **config) -> list[str]:
            return [weights]

`loaded_files` is called with the keyword arguments the class is built with (the `--set`
values) and returns the paths of the files the instance will read (relative paths are
relative to the working directory, as `open` takes them); it may also be a plain list or
tuple of paths as a class attribute. Each file must exist. Their SHA-256 joins the plug-in's
source in `policy_hash` (see `pbvi_bench.policies.identity`).

A stable-baselines3 model acts deterministically (`deterministic=False`: samples its policy); the
observation normalization beside the zip is applied first: the project's `normalization.npz`
(`pbvi_bench.experts.Normalization`), or SB3's own VecNormalize statistics as `VecNormalize.save`
writes them, under one of the names `VECNORMALIZE_NAMES` (`vecnormalize.pkl`,
`vec_normalize.pkl`, `<model stem>_vecnormalize.pkl`, `<model stem>_vec_normalize.pkl`); two
such files beside one model are refused. `--set normalization=PATH` names the statistics (a
`.npz` of `Normalization.save`, or a VecNormalize pickle) and the files beside the zip are
then not read.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import json
import shutil
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar

import numpy as np
import torch

from pbvi_bench.checks import check_flag
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.experts import SB3_ALGORITHMS, Normalization, infer_algorithm, preserved_global_rngs
from pbvi_bench.policies.learner import CONFIG_FILE, read_config_file

SB3_PREFIX = "sb3:"
NORMALIZATION_FILE = "normalization.npz"
VECNORMALIZE_FILE = "vecnormalize.pkl"
VECNORMALIZE_NAMES = (
    VECNORMALIZE_FILE,
    "vec_normalize.pkl",
    "{stem}_vecnormalize.pkl",
    "{stem}_vec_normalize.pkl",
)
"""The names SB3's VecNormalize statistics are looked for under, beside the model zip (`{stem}`: its stem)."""
SB3_CONFIG_KEYS = ("algorithm", "deterministic", "normalization")
MODEL_FILE = "model.zip"


def is_plugin_spec(name: str) -> bool:
    """Whether `name` has the form of a plug-in spec (`sb3:...`, `module:Class`, `file.py:Class`)."""
    return name.startswith(SB3_PREFIX) or ":" in name


def _import_file(path: Path) -> ModuleType:
    """Import a `.py` file as a module named after its resolved path (so it is imported once)."""
    resolved = path.resolve()
    digest = hashlib.sha256(str(resolved).encode()).hexdigest()[:12]
    module_name = f"pbvi_plugin_{resolved.stem}_{digest}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    spec = importlib.util.spec_from_file_location(module_name, resolved)
    if spec is None or spec.loader is None:
        raise PbviError(f"cannot import plug-in file {str(path)!r}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as error:
        del sys.modules[module_name]
        raise PbviError(
            f"importing plug-in file {str(path)!r} failed: {type(error).__name__}: {error}"
        ) from error
    return module


def resolve_class(spec: str) -> type:
    """The class named by `module:Class` or `path/to/file.py:Class`.

    Raises:
        PbviError: when the spec is malformed, the file or module is missing, the class is not
            there (the error lists the classes that are), or the class has no `act` method.
    """
    location, _, class_name = spec.rpartition(":")
    if not location or not class_name:
        raise PbviError(f"plug-in spec {spec!r} must be 'module:Class' or 'path/to/file.py:Class'")
    if location.endswith(".py") or "/" in location or "\\" in location:
        path = Path(location).expanduser()
        if not path.is_file():
            raise PbviError(f"plug-in file {str(path)!r} (from spec {spec!r}) does not exist")
        module = _import_file(path)
    else:
        try:
            module = importlib.import_module(location)
        except ImportError as error:
            raise PbviError(
                f"cannot import plug-in module {location!r} (from spec {spec!r}): {error}"
            ) from error
    cls = getattr(module, class_name, None)
    if not inspect.isclass(cls):
        classes = [
            name
            for name, value in vars(module).items()
            if inspect.isclass(value) and not name.startswith("_")
        ]
        raise unknown_name(f"class in plug-in {location!r}", class_name, classes)
    if not callable(getattr(cls, "act", None)):
        raise PbviError(
            f"plug-in class {spec!r} has no act(observations) method: a policy needs "
            "act(observations) -> actions, and predictive(observations) -> (means, variances) for NLL"
        )
    return cls


def make_plugin(spec: str, **config: Any) -> Any:
    """Instantiate the plug-in class of `spec` with `config` as keyword arguments."""
    if spec.startswith(SB3_PREFIX):
        for key in config:
            if key not in SB3_CONFIG_KEYS:
                raise unknown_name("sb3 plug-in config key", key, SB3_CONFIG_KEYS)
        check_flag("deterministic", config.get("deterministic", True))
        return Sb3Policy.from_path(spec[len(SB3_PREFIX) :], **config)
    cls = resolve_class(spec)
    try:
        return cls(**config)
    except TypeError as error:
        raise PbviError(f"plug-in {spec!r} cannot be built with config {config!r}: {error}") from error


def load_plugin(directory: Path, record: dict[str, Any]) -> Any:
    """Load a saved plug-in policy: `cls.load(directory)` when the class has it, else `cls(**config)`."""
    name = record["name"]
    if name == Sb3Policy.name or name.startswith(SB3_PREFIX):
        return Sb3Policy.load(directory)
    cls = resolve_class(name)
    loader = getattr(cls, "load", None)
    if callable(loader):
        try:
            return loader(directory)
        except PbviError:
            raise
        except Exception as error:
            raise PbviError(
                f"plug-in {name!r}: load({str(directory)!r}) raised {type(error).__name__}: {error}"
            ) from error
    return make_plugin(name, **record["config"])


@dataclass(frozen=True)
class Sb3Config:
    """Config of an SB3 plug-in."""

    path: str
    """the model zip (or a folder holding `model.zip`)."""
    algorithm: str | None = None
    """the SB3 algorithm class (PPO, A2C, SAC, TD3, DDPG, DQN); None infers it from the zip."""
    deterministic: bool = True
    """act with the policy's mode (True) or a sample of it (False; drawn from torch's global generator)."""
    normalization: str | None = None
    """the observation statistics (`.npz` or a VecNormalize pickle); None: those beside the zip."""


def model_file(path: str | Path) -> Path:
    """The model zip of an `sb3:` path: the zip itself, or `model.zip` in a folder.

    Raises:
        PbviError: when there is no such file.
    """
    model = Path(path).expanduser()
    if model.is_dir():
        model = model / MODEL_FILE
    if not model.is_file():
        raise PbviError(f"no stable-baselines3 model at {str(model)!r} (from 'sb3:{path}')")
    return model


def normalization_files(model: Path, normalization: str | Path | None = None) -> list[Path]:
    """The observation-normalization files a model is scored with: named, or found beside the zip.

    Beside the zip: `normalization.npz`, then the one VecNormalize pickle under a name of
    `VECNORMALIZE_NAMES`; empty when there is none (the model is scored on raw observations).

    Raises:
        PbviError: when the named file does not exist, or two VecNormalize pickles lie beside the zip.
    """
    if normalization is not None:
        named = Path(str(normalization)).expanduser()
        if not named.is_file():
            raise PbviError(
                f"normalization={str(normalization)!r}: no such file (a .npz of Normalization.save "
                "or a VecNormalize.save pickle)"
            )
        return [named]
    folder = model.parent
    names = dict.fromkeys(name.format(stem=model.stem) for name in VECNORMALIZE_NAMES)
    pickles = [folder / name for name in names if (folder / name).is_file()]
    if len(pickles) > 1:
        raise PbviError(
            f"{len(pickles)} VecNormalize statistics beside {str(model)!r}: "
            f"{', '.join(p.name for p in pickles)}; remove all but one, or name one with "
            "--set normalization=PATH"
        )
    npz = folder / NORMALIZATION_FILE
    return [npz, *pickles] if npz.is_file() else pickles


def load_normalization(files: list[Path]) -> Normalization | None:
    """The observation normalization of `normalization_files`: a `.npz`, a VecNormalize pickle, or both.

    Raises:
        PbviError: when a pickle cannot be read as a `VecNormalize` of flat observations, or a
            `.npz` and a pickle are both given and disagree.
    """
    npz = next((path for path in files if path.suffix == ".npz"), None)
    pkl = next((path for path in files if path.suffix != ".npz"), None)
    ours = _load_npz(npz) if npz is not None else None
    if pkl is None:
        return ours
    theirs = _from_vecnormalize(pkl)
    if ours is not None and (theirs is None or not _same_normalization(ours, theirs)):
        raise PbviError(
            f"{str(npz)!r} and {str(pkl)!r} disagree about the observation normalization; remove one"
        )
    return theirs


def _load_npz(path: Path) -> Normalization:
    try:
        return Normalization.load(path)
    except Exception as error:
        raise PbviError(
            f"cannot read {str(path)!r} as normalization statistics (a .npz with mean, var, epsilon, "
            f"clip): {type(error).__name__}: {error}"
        ) from None


def _from_vecnormalize(path: Path) -> Normalization | None:
    import pickle

    from stable_baselines3.common.vec_env import (
        VecNormalize,  # lazy: SB3 is slow to import, needed for sb3: only
    )

    try:
        with open(path, "rb") as handle:
            wrapper = pickle.load(handle)
    except Exception as error:
        raise PbviError(
            f"cannot read {str(path)!r} as SB3's VecNormalize statistics: {type(error).__name__}: {error}"
        ) from None
    if not isinstance(wrapper, VecNormalize):
        raise PbviError(f"{str(path)!r} holds a {type(wrapper).__name__}, not a VecNormalize")
    if not wrapper.norm_obs:
        return None
    stats = wrapper.obs_rms
    if isinstance(stats, dict):
        raise PbviError(
            f"{str(path)!r} normalizes dict observations; pbvi tasks have flat (Box) observations"
        )
    return Normalization(
        np.asarray(stats.mean, dtype=np.float64),
        np.asarray(stats.var, dtype=np.float64),
        float(wrapper.epsilon),
        float(wrapper.clip_obs),
    )


def _same_normalization(a: Normalization, b: Normalization) -> bool:
    return (
        np.array_equal(a.mean, b.mean)
        and np.array_equal(a.var, b.var)
        and (a.epsilon, a.clip) == (b.epsilon, b.clip)
    )


class Sb3Policy:
    """A stable-baselines3 model as a policy: deterministic actions, and its Gaussian where it has one.

    `predictive` exists only on models whose action distribution is an unsquashed diagonal
    Gaussian (PPO, A2C); a squashed or deterministic policy (SAC, TD3) only acts. Use
    `Sb3Policy.from_path`, which returns the right one.

    Args:
        model: the loaded SB3 model.
        normalization: the observation normalization applied before the model, or None.
        config: where it came from.
    """

    name: ClassVar[str] = "sb3"

    def __init__(self, model: Any, normalization: Normalization | None, config: Sb3Config) -> None:
        self.model = model
        self.normalization = normalization
        self.config = config
        self.obs_dim = int(np.prod(model.observation_space.shape))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(path={self.config.path!r}, algorithm={self.config.algorithm!r})"

    @classmethod
    def from_path(
        cls,
        path: str | Path,
        *,
        algorithm: str | None = None,
        deterministic: bool = True,
        normalization: str | Path | None = None,
    ) -> Sb3Policy:
        """Load `path` (a zip, or a folder with `model.zip`) and its normalization (`normalization_files`).

        Raises:
            PbviError: when the file is missing or not an SB3 zip, the algorithm is unknown, or the
                normalization is missing, unreadable or ambiguous.
        """
        import stable_baselines3  # lazy: SB3 is slow to import, needed for sb3: only
        from stable_baselines3.common.distributions import (
            DiagGaussianDistribution,
            StateDependentNoiseDistribution,
        )
        from stable_baselines3.common.policies import ActorCriticPolicy

        model_path = model_file(path)
        side_files = normalization_files(model_path, normalization)
        if algorithm is None:
            algorithm = infer_algorithm(model_path)
        if algorithm not in SB3_ALGORITHMS:
            raise unknown_name("SB3 algorithm", algorithm, SB3_ALGORITHMS)
        try:
            with preserved_global_rngs():
                model = getattr(stable_baselines3, algorithm).load(model_path, device="cpu")
        except Exception as error:
            raise PbviError(
                f"loading {str(model_path)!r} as {algorithm} failed: {type(error).__name__}: {error}"
            ) from error
        statistics = load_normalization(side_files)
        config = Sb3Config(
            path=str(model_path),
            algorithm=algorithm,
            deterministic=deterministic,
            normalization=None if normalization is None else str(normalization),
        )
        policy = model.policy
        gaussian = (
            isinstance(policy, ActorCriticPolicy)
            and not policy.squash_output
            and isinstance(policy.action_dist, DiagGaussianDistribution | StateDependentNoiseDistribution)
        )
        return (Sb3GaussianPolicy if gaussian else cls)(model, statistics, config)

    def _tensor(self, observations: np.ndarray) -> torch.Tensor:
        observations = np.asarray(observations, dtype=np.float64)
        if observations.ndim != 2 or observations.shape[1] != self.obs_dim:
            raise PbviError(f"observations must have shape (batch, {self.obs_dim}), got {observations.shape}")
        if self.normalization is not None:
            observations = self.normalization(observations)
        return torch.as_tensor(np.asarray(observations, dtype=np.float32))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The policy's actions (its mode, or a sample with `deterministic=False`), not clipped; squashed ones rescaled.

        Args:
            observations: (batch, obs_dim) float, raw observations.

        Returns:
            (batch, act_dim) float32.
        """
        policy = self.model.policy
        with torch.no_grad():
            actions = (
                policy._predict(self._tensor(observations), deterministic=self.config.deterministic)
                .double()
                .numpy()
            )
        if getattr(policy, "squash_output", False):
            actions = policy.unscale_action(actions)
        return np.asarray(actions, dtype=np.float32).reshape(len(actions), -1)

    def save(self, directory: str | Path) -> Path:
        """Copy the model zip (and normalization) into `directory` with a `config.json`."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        source = Path(self.config.path)
        if source.resolve() != (directory / MODEL_FILE).resolve():
            shutil.copyfile(source, directory / MODEL_FILE)
        if self.normalization is not None:
            self.normalization.save(directory / NORMALIZATION_FILE)
        config = asdict(self.config) | {"path": MODEL_FILE, "normalization": None}
        (directory / CONFIG_FILE).write_text(
            json.dumps({"name": self.name, "config": config}, indent=2) + "\n"
        )
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> Sb3Policy:
        """Load a folder written by `save` (its `path` is relative to the folder)."""
        directory = Path(directory)
        config = read_config_file(directory)["config"]
        return cls.from_path(
            directory / config.get("path", MODEL_FILE),
            algorithm=config.get("algorithm"),
            deterministic=config.get("deterministic", True),
        )


class Sb3GaussianPolicy(Sb3Policy):
    """An SB3 model with an unsquashed diagonal-Gaussian policy: it also gives `predictive` (S = 1)."""

    def predictive(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The policy's Gaussian at raw observations.

        Returns:
            means: (1, batch, act_dim) float64 in action units.
            variances: (1, batch, act_dim) float64.
        """
        with torch.no_grad():
            distribution = self.model.policy.get_distribution(self._tensor(observations)).distribution
            return distribution.mean.double().numpy()[None], distribution.variance.double().numpy()[None]
