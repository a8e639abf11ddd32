"""Expert training: the recipe of an expert (`ExpertConfig`) and its resumable stable-baselines3
run (`train_expert`), PPO or SAC where PPO falls short (or, for swimmer6, `pbvi_bench.wave_expert`).

A run evaluates its stochastic policy every `eval_every` steps and keeps the best one as the
expert folder that `pbvi_bench.experts.Expert.load` reads. At each evaluation it also saves a
checkpoint of the whole training state, swapped in whole, so a run cut off mid-way (even while
saving) goes on with `resume=True`.
"""

from __future__ import annotations

import json
import shutil
import time
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.experts import (
    PACKAGE_DIR,
    Expert,
    Normalization,
    algorithm_class,
    evaluate,
    policy_kwargs,
    reference_episodes,
    save_expert,
)
from pbvi_bench.provenance import package_versions
from pbvi_bench.tasks import ID_PATTERN, get_task
from pbvi_bench.warm_start import WarmStartSAC, check_warmup

EXPERT_CONFIG_DIR = PACKAGE_DIR / "baseline_configs" / "experts"


@dataclass(frozen=True)
class ExpertConfig:
    """Training recipe of one expert (one TOML file under `baselines/experts/`)."""

    algorithm: str = "PPO"
    """stable-baselines3 algorithm: "PPO", or "SAC" for a task where PPO cannot reach its target; or
    "CMA-ES": a travelling-wave controller tuned by CMA-ES and distilled into a PPO policy
    (`pbvi_bench.wave_expert`, swimmer6), its settings in `hyperparameters`."""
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
    init_from: str = ""
    """a task id whose committed expert starts the run (its weights and observation normalization):
    fine-tuning the nominal expert on a changed body; empty: a fresh network."""
    warmup_actions: str = "random"
    """SAC: who acts during its `learning_starts` steps: "random" (uniform, SB3's own) or "expert" (the
    `init_from` expert, so a continued run's replay buffer first holds its own behaviour);
    see `pbvi_bench.warm_start`."""
    critic_warmup_steps: int = 0
    """SAC: steps after `learning_starts` during which only the critics learn (the actor and the
    entropy coefficient stay as they start)."""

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


def config_path_for(task_id: str) -> Path:
    """The committed expert config of a task: its own file under `baselines/experts/` (the task's
    name without the version, e.g. `dmc-cheetah-run-Light.toml`) if there is one, else its family's."""
    spec = get_task(task_id)
    own = EXPERT_CONFIG_DIR / f"{ID_PATTERN.match(spec.id)['name']}.toml"
    if own.exists():
        return own
    path = EXPERT_CONFIG_DIR / f"{spec.family}.toml"
    if not path.exists():
        available = sorted(p.stem for p in EXPERT_CONFIG_DIR.glob("*.toml"))
        raise unknown_name("expert config family", spec.family, available)
    return path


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
    # A recipe recorded before a key existed has that key's default (e.g. `init_from`).
    full = {**json.loads(json.dumps(asdict(ExpertConfig()))), **json.loads(json.dumps(config))}
    return {k: v for k, v in full.items() if k != "total_timesteps"}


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
    if config.init_from:
        return _fine_tune_start(algorithm, config, vec_env)
    return algorithm(
        "MlpPolicy",
        vec_env,
        seed=config.seed,
        device="cpu",
        policy_kwargs=policy_kwargs(config.policy, config.algorithm),
        verbose=0,
        **config.hyperparameters,
    )


def _fine_tune_start(algorithm: Any, config: ExpertConfig, vec_env: Any) -> Any:
    """A model starting from the committed expert of `config.init_from`, on `vec_env`.

    The expert's observation normalization seeds the env's running statistics (they go on
    adapting to the new body); the reward normalization starts afresh.

    Raises:
        PbviError: no committed expert for that task, another algorithm, or other spaces.
    """
    from pbvi_bench.experts import EXPERTS_DIR, expert_name, infer_algorithm

    folder = EXPERTS_DIR / expert_name(config.init_from)
    if not (folder / "model.zip").exists():
        raise PbviError(f"init_from={config.init_from!r}: no committed expert at {str(folder)!r}")
    found = infer_algorithm(folder / "model.zip")
    if found != config.algorithm:
        raise PbviError(
            f"init_from={config.init_from!r} is a {found} expert; this recipe trains {config.algorithm}"
        )
    try:
        model = algorithm.load(
            folder / "model.zip", env=vec_env, device="cpu", custom_objects=dict(config.hyperparameters)
        )
    except ValueError as error:  # SB3's message for an expert of other spaces
        raise PbviError(f"init_from={config.init_from!r} cannot start this task: {error}") from None
    model.set_random_seed(config.seed)
    norm_path = folder / "normalization.npz"
    if isinstance(vec_env, VecNormalize) and norm_path.exists():
        normalization = Normalization.load(norm_path)
        if normalization.mean.shape != vec_env.obs_rms.mean.shape:
            raise PbviError(
                f"init_from={config.init_from!r}: its observations have shape {normalization.mean.shape}, "
                f"this task's {vec_env.obs_rms.mean.shape}"
            )
        vec_env.obs_rms.mean, vec_env.obs_rms.var = normalization.mean.copy(), normalization.var.copy()
        vec_env.obs_rms.count = 1e4  # the statistics of many steps: new ones move them gradually
    return model


def _save_checkpoint(model: Any, run: _TrainingRun) -> None:
    """Save the full training state under `run.checkpoint`, swapped in whole (see `_write_checkpoint`)."""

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
        candidate = Expert(self.model, Normalization.from_vec_env(self.model.get_env()))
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
            save_expert(self.model, candidate.normalization, run.out_dir)
        _save_checkpoint(self.model, run)
        return True


def _final_returns(run: _TrainingRun, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """The kept expert's stochastic and deterministic returns on `episodes` episodes from `FINAL_SEED`."""
    expert = Expert.load(run.out_dir)
    return tuple(
        evaluate(expert, run.env_id, num_episodes=episodes, seed=FINAL_SEED, deterministic=deterministic)
        for deterministic in (False, True)
    )


def _expert_record(
    task_id: str, run: _TrainingRun, *, resumed: bool, returns: tuple[np.ndarray, np.ndarray]
) -> dict[str, Any]:
    """What `expert.json` records of the kept expert and its training, with its `_final_returns`."""
    stochastic, deterministic = returns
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
            f"{len(stochastic)} episodes, reset seeds {FINAL_SEED}+i, actions clipped to the action space"
        ),
        "train_seconds": round(run.seconds(), 1),
        "resumed": resumed,
        "versions": package_versions(),
    }


def _train_wave(
    task_id: str, config: ExpertConfig, out_dir: Path, env_id: str, *, progress: bool
) -> dict[str, Any]:
    """`train_expert` for the CMA-ES recipe (`pbvi_bench.wave_expert`): its run, then the record of any expert."""
    from pbvi_bench import wave_expert

    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    start = time.time()
    episodes = reference_episodes(env_id, FINAL_EPISODES)
    extra = wave_expert.train_wave_expert(
        config, out_dir, env_id, evaluation_seed=FINAL_SEED, evaluation_episodes=episodes, progress=progress
    )
    run = _TrainingRun(
        config, env_id, out_dir, {**_fresh_state(), "best_step": extra.pop("best_timesteps")}, start
    )
    returns = _final_returns(run, episodes)
    record = _expert_record(task_id, run, resumed=False, returns=returns)
    extra["judged"].update(
        expert_stochastic=wave_expert.summary(returns[0]),
        expert_deterministic=wave_expert.summary(returns[1]),
    )
    record.update(extra)
    (out_dir / "expert.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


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
        PbviError: an unknown algorithm or policy option, a warm-up the recipe cannot have
            (`pbvi_bench.warm_start.check_warmup`), a checkpoint to resume of another
            recipe or already finished, or no evaluation within `total_timesteps`.
    """
    import pbvi_bench  # noqa: F401  (registers the pbvi ids)
    from pbvi_bench import wave_expert

    out_dir = Path(out_dir)
    check_warmup(
        config.warmup_actions,
        config.critic_warmup_steps,
        algorithm=config.algorithm,
        init_from=config.init_from,
    )
    if config.algorithm == wave_expert.ALGORITHM:
        if resume:
            raise PbviError(
                f"a {wave_expert.ALGORITHM} expert run is not resumable; run it again without resume"
            )
        return _train_wave(task_id, config, out_dir, env_id or task_id, progress=progress)
    # SAC runs as `WarmStartSAC`, which is SAC itself under the default warm-up.
    algorithm = WarmStartSAC if config.algorithm == "SAC" else algorithm_class(config.algorithm)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    start = time.time()
    saved = _resumable_state(out_dir / CHECKPOINT_DIR, config) if resume else None
    resuming = saved is not None
    run = _TrainingRun(config, env_id or task_id, out_dir, saved or _fresh_state(), start)

    model = _build_model(algorithm, run, resuming=resuming)
    if isinstance(model, WarmStartSAC):
        model.configure(warmup_actions=config.warmup_actions, critic_warmup_steps=config.critic_warmup_steps)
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

    returns = _final_returns(run, reference_episodes(run.env_id, FINAL_EPISODES))
    record = _expert_record(task_id, run, resumed=resuming, returns=returns)
    (out_dir / "expert.json").write_text(json.dumps(record, indent=2) + "\n")
    if not keep_checkpoint:
        shutil.rmtree(run.checkpoint, ignore_errors=True)
    return record
