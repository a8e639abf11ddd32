"""Expert demonstrators: train with stable-baselines3 (PPO, or SAC where PPO falls short), save,
load, and act.

A PPO expert's policy is a diagonal Gaussian over actions; a SAC expert's is a diagonal Gaussian
squashed by tanh and rescaled to the action bounds (`Expert.squashed`). An expert is a folder
holding `model.zip` (the SB3 model), `normalization.npz` (the
observation-normalization statistics of its `VecNormalize` wrapper, stored as plain arrays
rather than a pickle) and `expert.json` (config, seed, training steps and evaluated returns).
"""

from __future__ import annotations

import json
import shutil
import time
import tomllib
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.provenance import package_versions
from pbvi_bench.rollout import rollout

PACKAGE_DIR = Path(__file__).resolve().parent
EXPERTS_DIR = PACKAGE_DIR / "data" / "experts"
EXPERT_CONFIG_DIR = PACKAGE_DIR / "baseline_configs" / "experts"


@dataclass(frozen=True)
class ExpertConfig:
    """Training recipe of one expert (one TOML file under `baselines/experts/`)."""

    algorithm: str = "PPO"
    """stable-baselines3 algorithm: "PPO", or "SAC" for a task where PPO cannot reach its target."""
    total_timesteps: int = 1_000_000
    """environment steps of training."""
    seed: int = 0
    """seed of the training run (networks, rollouts, environment resets)."""
    n_envs: int = 1
    """parallel training environments (vectorized in-process)."""
    normalize_observations: bool = True
    """wrap the training envs in VecNormalize (observations and rewards)."""
    eval_every: int = 50_000
    """environment steps between evaluations of the stochastic policy."""
    eval_episodes: int = 10
    """episodes per intermediate evaluation; the best checkpoint is kept."""
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    """keyword arguments of the SB3 algorithm."""
    policy: dict[str, Any] = field(default_factory=dict)
    """policy options: log_std_init, ortho_init (PPO only), activation ("relu"|"tanh"), net_arch."""

    @classmethod
    def from_toml(cls, path: str | Path) -> ExpertConfig:
        """Read a config file; unknown keys are an error."""
        data = tomllib.loads(Path(path).read_text())
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise PbviError(
                f"{path}: unknown expert config keys {sorted(unknown)!r}; allowed: {sorted(known)}"
            )
        return cls(**data)


def expert_name(task_id: str) -> str:
    """Folder name of a task's expert: `pbvi/SwimmerHeavy-v0` -> `SwimmerHeavy-v0`."""
    return task_id.split("/", 1)[-1]


def config_path_for(task_id: str) -> Path:
    """The committed expert config of a task: its base family's file under `baselines/experts/`."""
    from pbvi_bench.tasks import get_task

    family = get_task(task_id).family
    path = EXPERT_CONFIG_DIR / f"{family}.toml"
    if not path.exists():
        available = sorted(p.stem for p in EXPERT_CONFIG_DIR.glob("*.toml"))
        raise unknown_name("expert config family", family, available)
    return path


ALGORITHMS = ("PPO", "SAC")


def _algorithm_class(name: str) -> Any:
    import stable_baselines3

    if name not in ALGORITHMS:
        raise unknown_name("expert algorithm", name, ALGORITHMS)
    return getattr(stable_baselines3, name)


def _policy_kwargs(policy: dict[str, Any], algorithm: str) -> dict[str, Any]:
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


class Expert:
    """A trained SB3 expert (PPO or SAC) with its observation normalization.

    Args:
        model: the SB3 model.
        normalization: its observation normalization, or None when it was trained without.
    """

    def __init__(self, model: Any, normalization: Normalization | None) -> None:
        from stable_baselines3 import SAC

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
        model = _algorithm_class(infer_algorithm(model_path)).load(model_path, device="cpu")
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


def _normalization_of(vec_env: Any) -> Normalization | None:
    from stable_baselines3.common.vec_env import VecNormalize

    if not isinstance(vec_env, VecNormalize):
        return None
    rms = vec_env.obs_rms
    return Normalization(rms.mean.copy(), rms.var.copy(), float(vec_env.epsilon), float(vec_env.clip_obs))


CHECKPOINT_DIR = "checkpoint"
"""Subfolder of an expert's output folder holding the resumable training state."""
REPLAY_BUFFER = "replay_buffer.pkl"
_PARTIAL = ".partial"
_PREVIOUS = ".previous"


def _write_checkpoint(checkpoint: Path, write: Callable[[Path], None]) -> None:
    """Write a checkpoint beside the old one and swap it in whole.

    A run killed while saving (SAC's replay buffer takes seconds to write) keeps the previous
    complete checkpoint instead of a mix of new and half-written files.
    """
    partial = checkpoint.with_name(checkpoint.name + _PARTIAL)
    previous = checkpoint.with_name(checkpoint.name + _PREVIOUS)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    write(partial)
    shutil.rmtree(previous, ignore_errors=True)
    if checkpoint.exists():
        checkpoint.rename(previous)
    partial.rename(checkpoint)
    shutil.rmtree(previous, ignore_errors=True)


def _recover_checkpoint(checkpoint: Path) -> None:
    """Undo a swap cut off between its two renames; drop an unfinished write."""
    previous = checkpoint.with_name(checkpoint.name + _PREVIOUS)
    if not checkpoint.exists() and (previous / "state.json").exists():
        previous.rename(checkpoint)
    shutil.rmtree(checkpoint.with_name(checkpoint.name + _PARTIAL), ignore_errors=True)


def _recipe(config: dict[str, Any]) -> dict[str, Any]:
    """A config as JSON gives it back, without `total_timesteps`: the part a resumed run must share
    (only the length may differ, so a finished run kept with its checkpoint can be extended)."""
    return {k: v for k, v in json.loads(json.dumps(config)).items() if k != "total_timesteps"}


SELECTION_SEED = 1_000_000
"""Reset seed of the first episode of each intermediate evaluation (the one choosing the best checkpoint)."""
FINAL_SEED = 2_000_000
"""Reset seed of the first episode of the final evaluation recorded in `expert.json`."""
FINAL_EPISODES = 20
"""Episodes of each final evaluation (stochastic and deterministic)."""


@dataclass
class _TrainingRun:
    """What the steps of one `train_expert` call share.

    `state` is the run's resumable progress, as `checkpoint/state.json` holds it: `history` (one
    `{"timesteps", "return_mean"}` per evaluation), `best` and `best_step` (the kept expert's
    return and step), and `seconds` and `timesteps` as of the checkpoint resumed from (0 for a
    fresh run).
    """

    config: ExpertConfig
    env_id: str
    out_dir: Path
    state: dict[str, Any]
    start: float
    """`time.time()` when this call started."""

    @property
    def checkpoint(self) -> Path:
        return self.out_dir / CHECKPOINT_DIR

    @property
    def start_timesteps(self) -> int:
        """The step count this call starts from."""
        return int(self.state["timesteps"])

    def seconds(self) -> float:
        """Training seconds so far, earlier (resumed) calls included."""
        return self.state["seconds"] + time.time() - self.start


def _fresh_state() -> dict[str, Any]:
    return {"history": [], "best": -np.inf, "best_step": 0, "seconds": 0.0, "timesteps": 0}


def _resumable_state(checkpoint: Path, config: ExpertConfig) -> dict[str, Any] | None:
    """The saved progress of the run at `checkpoint`, or None when there is none (start afresh).

    First repairs a checkpoint whose save was cut off (see `_recover_checkpoint`).

    Raises:
        PbviError: the checkpoint was trained with another recipe, or has already reached
            `config.total_timesteps`.
    """
    _recover_checkpoint(checkpoint)
    if not (checkpoint / "state.json").exists():
        return None
    state = json.loads((checkpoint / "state.json").read_text())
    if _recipe(state["config"]) != _recipe(asdict(config)):
        raise PbviError(
            f"checkpoint {str(checkpoint)!r} was trained with another config; "
            "remove it or pass the config it was started with"
        )
    if state["timesteps"] >= config.total_timesteps:
        raise PbviError(
            f"checkpoint {str(checkpoint)!r} is at {state['timesteps']} steps, "
            f"not below total_timesteps={config.total_timesteps}; nothing to resume"
        )
    return state


def _build_model(algorithm: Any, run: _TrainingRun, *, resuming: bool) -> Any:
    """The SB3 model on new training envs: restored from the checkpoint when resuming, else fresh."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    config, checkpoint = run.config, run.checkpoint
    # A resumed run reseeds its environments from the step count so it does not replay the
    # first episodes of the original run.
    env_seed = config.seed + run.start_timesteps
    vec_env = make_vec_env(run.env_id, n_envs=config.n_envs, seed=env_seed)
    if resuming:
        if (checkpoint / "vecnormalize.pkl").exists():
            vec_env = VecNormalize.load(str(checkpoint / "vecnormalize.pkl"), vec_env)
        model = algorithm.load(checkpoint / "model.zip", env=vec_env, device="cpu")
        if (checkpoint / REPLAY_BUFFER).exists():
            model.load_replay_buffer(checkpoint / REPLAY_BUFFER)
        model.set_random_seed(env_seed)
        return model
    if config.normalize_observations:
        vec_env = VecNormalize(vec_env, gamma=config.hyperparameters.get("gamma", 0.99))
    return algorithm(
        "MlpPolicy",
        vec_env,
        seed=config.seed,
        device="cpu",
        policy_kwargs=_policy_kwargs(config.policy, config.algorithm),
        verbose=0,
        **config.hyperparameters,
    )


def _save_checkpoint(model: Any, run: _TrainingRun) -> None:
    """Save the full training state under `run.checkpoint`, swapped in whole (see `_write_checkpoint`)."""
    from stable_baselines3.common.vec_env import VecNormalize

    def write(folder: Path) -> None:
        model.save(folder / "model.zip")
        if hasattr(model, "replay_buffer"):
            model.save_replay_buffer(folder / REPLAY_BUFFER)
        env = model.get_env()
        if isinstance(env, VecNormalize):
            env.save(str(folder / "vecnormalize.pkl"))
        record = {
            **run.state,
            "config": asdict(run.config),
            "timesteps": int(model.num_timesteps),
            "seconds": run.seconds(),
        }
        (folder / "state.json").write_text(json.dumps(record, indent=2) + "\n")

    _write_checkpoint(run.checkpoint, write)


def _save_expert(model: Any, normalization: Normalization | None, out_dir: Path) -> None:
    """Write `model.zip` and `normalization.npz` of the expert folder `out_dir`.

    Each is written under a temporary name and renamed, so a kill mid-write leaves the previous
    best expert whole.
    """
    model.save(out_dir / "model.partial.zip")
    if normalization is not None:
        normalization.save(out_dir / "normalization.partial.npz")
        (out_dir / "normalization.partial.npz").replace(out_dir / "normalization.npz")
    (out_dir / "model.partial.zip").replace(out_dir / "model.zip")


class _KeepBest(BaseCallback):
    """Every `eval_every` steps: evaluate the stochastic policy, keep it as the expert when its mean
    return is the best so far, and checkpoint the run.

    Args:
        run: the training run; its `state` records each evaluation and the best one.
    """

    def __init__(self, run: _TrainingRun) -> None:
        super().__init__()
        self.run = run
        every = run.config.eval_every
        self.next_eval = (run.start_timesteps // every + 1) * every

    def _on_step(self) -> bool:
        if self.num_timesteps < self.next_eval:
            return True
        run, state = self.run, self.run.state
        self.next_eval += run.config.eval_every
        candidate = Expert(self.model, _normalization_of(self.model.get_env()))
        returns = evaluate(
            candidate,
            run.env_id,
            num_episodes=run.config.eval_episodes,
            seed=SELECTION_SEED,
            deterministic=False,
        )
        state["history"].append({"timesteps": self.num_timesteps, "return_mean": float(returns.mean())})
        if returns.mean() > state["best"]:
            state["best"] = float(returns.mean())
            state["best_step"] = int(self.num_timesteps)
            _save_expert(self.model, candidate.normalization, run.out_dir)
        _save_checkpoint(self.model, run)
        return True


def _expert_record(task_id: str, run: _TrainingRun, *, resumed: bool) -> dict[str, Any]:
    """Evaluate the kept expert and return what `expert.json` records of it and its training."""
    expert = Expert.load(run.out_dir)
    stochastic = evaluate(
        expert, run.env_id, num_episodes=FINAL_EPISODES, seed=FINAL_SEED, deterministic=False
    )
    deterministic = evaluate(
        expert, run.env_id, num_episodes=FINAL_EPISODES, seed=FINAL_SEED, deterministic=True
    )
    return {
        "task_id": task_id,
        "env_id": run.env_id,
        "config": asdict(run.config),
        "best_timesteps": int(run.state["best_step"]),
        "eval_history": run.state["history"],
        "return_stochastic_mean": float(stochastic.mean()),
        "return_stochastic_std": float(stochastic.std()),
        "return_deterministic_mean": float(deterministic.mean()),
        "return_deterministic_std": float(deterministic.std()),
        "evaluation": (
            f"{FINAL_EPISODES} episodes, reset seeds {FINAL_SEED}+i, actions clipped to the action space"
        ),
        "train_seconds": round(run.seconds(), 1),
        "resumed": resumed,
        "versions": package_versions(),
    }


def train_expert(
    task_id: str,
    config: ExpertConfig,
    out_dir: str | Path,
    *,
    env_id: str | None = None,
    progress: bool = True,
    resume: bool = False,
    keep_checkpoint: bool = False,
) -> dict[str, Any]:
    """Train an expert, keep the best checkpoint by stochastic return, and evaluate it.

    At every evaluation the full training state (model, `VecNormalize` statistics, SAC's replay
    buffer, evaluation history, best return) is saved under `out_dir/checkpoint/`, written beside
    it and swapped in whole, so a run cut off mid-way, even while saving, goes on with
    `resume=True`. A resumed run reaches the same step count and keeps the same best checkpoint
    rule, but is not bitwise identical to an uninterrupted one: the rollout RNG and the
    environments restart from a fresh seed derived from the step count.

    Args:
        task_id: the pbvi task the expert is for (recorded in `expert.json`).
        config: the training recipe.
        out_dir: folder written with `model.zip`, `normalization.npz` and `expert.json`.
        env_id: environment to train on; defaults to `task_id`.
        progress: show SB3's progress bar (steps, rate, ETA).
        resume: continue from `out_dir/checkpoint/` when it exists (else start afresh).
        keep_checkpoint: keep `out_dir/checkpoint/` after training (to extend it later with a
            larger `total_timesteps`); by default it is removed so the expert folder stays small.

    Returns:
        The contents of `expert.json`.

    Raises:
        PbviError: an unknown algorithm or policy option, a checkpoint to resume of another
            recipe or already finished, or no evaluation within `total_timesteps`.
    """
    import pbvi_bench  # noqa: F401  (registers the pbvi ids)

    algorithm = _algorithm_class(config.algorithm)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    start = time.time()
    saved = _resumable_state(out_dir / CHECKPOINT_DIR, config) if resume else None
    resuming = saved is not None
    run = _TrainingRun(config, env_id or task_id, out_dir, saved or _fresh_state(), start)

    model = _build_model(algorithm, run, resuming=resuming)
    model.learn(
        total_timesteps=config.total_timesteps - run.start_timesteps,
        callback=_KeepBest(run),
        progress_bar=progress,
        reset_num_timesteps=not resuming,
    )
    if not (out_dir / "model.zip").exists():
        raise PbviError(
            f"no evaluation happened in {config.total_timesteps} steps (eval_every={config.eval_every})"
        )

    record = _expert_record(task_id, run, resumed=resuming)
    (out_dir / "expert.json").write_text(json.dumps(record, indent=2) + "\n")
    if not keep_checkpoint:
        shutil.rmtree(run.checkpoint, ignore_errors=True)
    return record
