"""The scoring harness: fit a policy on a task's training split, evaluate it, make leaderboard rows.

For each seed: the policy is trained on the task's training demonstrations (or loaded from a
checkpoint), then evaluated on the task and on each shift:

- reward: `episodes` rollouts run as one vectorized env with batched policy calls; episode i
  resets with seed `EVAL_SEED + i` (the same initial states for every policy); actions are
  clipped to the action space; an action batch of the wrong shape, or NaN/infinite actions, ends
  the affected episodes, which are counted in `failed_episodes`.
- validation NLL on the env's held-out expert episodes, where it has any (`metrics`).
- bounds (policies with a posterior): the paper's heuristic bound and the certified bound, both
  computed on the training split (`bounds`), compared with held-out risk.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import random
import shutil
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from pbvi_bench import bounds, datasets, metrics
from pbvi_bench.datasets import Demonstrations
from pbvi_bench.errors import PbviError, UnknownNameError, unknown_name
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD, ScoreResult, append_rows, csv_path, read
from pbvi_bench.policies.identity import (
    IDENTITY_FILE,
    PolicyIdentity,
    checkpoint_identity,
    expert_identity,
    learner_identity,
    plugin_identity,
)
from pbvi_bench.protocol import QUICK, Protocol
from pbvi_bench.provenance import git_commit, package_versions
from pbvi_bench.tasks import TaskSpec, get_task, shifts_of

EVAL_SEED = 10_000
"""Reset seed of the first evaluation episode (episode i uses EVAL_SEED + i)."""
CERT_SEED = 777
"""Seed of the posterior samples drawn for the certificate (validation uses CERT_SEED + 1)."""


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines a run (one row per seed and evaluated env).

    Attributes:
        task_id: the nominal task trained on, e.g. `pbvi/Swimmer-v0`.
        policy: a registered learner (`bvi`, `dnn`, `mcdropout`, `ensemble`), `expert` (the task's
            committed SB3 expert) or a plug-in spec (`module:Class`, `file.py:Class`,
            `sb3:model.zip`); None with a checkpoint (its own policy is used).
        config: a named config of the learner's TOML (`C3`), a TOML file of overrides, or None.
        overrides: config keys set on top (`--set key=value`); for a plug-in, its constructor's
            keyword arguments.
        seeds: training seeds, distinct; each gives its own rows.
        episodes: reward rollouts per evaluated env.
        shifts: `default` (the task's paper shifts and ladder), `none`, or a list of ids.
        checkpoint: a saved policy folder to evaluate instead of training.
        out_dir: run artefacts go to `out_dir/<run_id>/`.
        leaderboard_dir: leaderboard folder the rows are appended to (None: write no rows).
        quick: a small real run (see `protocol.QUICK`).
        delta: confidence of the certified bound (1 - delta), split between its two steps.
        posterior_samples: posterior samples m for the certificate's Monte-Carlo risk estimate.
        loss: the bounded NLL the certificate speaks of.
        trace_points: how many epochs of training get a monitored bound in the trace.
        strict: a failed episode (unusable action) fails the run and no row is written.
        progress: show progress bars.
    """

    task_id: str
    policy: str | None
    config: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0,)
    episodes: int = 10
    shifts: str | tuple[str, ...] = "default"
    checkpoint: str | None = None
    out_dir: str = "runs"
    leaderboard_dir: str | None = DEFAULT_LEADERBOARD
    quick: bool = False
    delta: float = 0.05
    posterior_samples: int = 100
    loss: bounds.BoundedNLL = field(default_factory=bounds.BoundedNLL)
    trace_points: int = 100
    strict: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        task = get_task(self.task_id)
        if self.policy is None and self.checkpoint is None:
            raise PbviError("name a policy (--policy) or a checkpoint to evaluate (--checkpoint)")
        if task.role != "nominal" and not self.evaluates_only:
            raise PbviError(
                f"train on a nominal task, got {self.task_id!r}; its nominal task is {task.nominal!r} "
                "(a shifted task with demonstrations scores a checkpoint, an sb3: model or its expert)"
            )
        object.__setattr__(self, "seeds", tuple(self.seeds))
        if not self.seeds:
            raise PbviError("seeds must not be empty")
        for seed in self.seeds:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise PbviError(f"seeds must be integers >= 0, got {seed!r}")
        repeated = sorted({s for s in self.seeds if self.seeds.count(s) > 1})
        if repeated:
            raise PbviError(f"seeds must be distinct, got {list(self.seeds)!r} (repeated: {repeated})")
        for name in ("episodes", "posterior_samples", "trace_points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise PbviError(f"{name} must be a positive integer, got {value!r}")
        if not 0 < self.delta < 1:
            raise PbviError(f"delta must be in (0, 1), got {self.delta!r}")
        if self.quick:
            object.__setattr__(self, "episodes", min(self.episodes, QUICK["episodes"]))
            object.__setattr__(
                self, "posterior_samples", min(self.posterior_samples, QUICK["posterior_samples"])
            )
            object.__setattr__(self, "trace_points", min(self.trace_points, QUICK["trace_points"]))

    @property
    def evaluates_only(self) -> bool:
        """Whether the run only evaluates (a checkpoint, an `sb3:` model or the expert): no training split needed."""
        return bool(self.checkpoint) or self.policy == "expert" or str(self.policy).startswith("sb3:")

    def evaluated_envs(self) -> list[TaskSpec]:
        """The task itself, then its family: the nominal task's shifts (and, for a shifted task, the nominal one)."""
        task = get_task(self.task_id)
        if self.shifts == "none":
            return [task]
        if self.shifts == "default":
            family = [get_task(task.nominal), *shifts_of(task.nominal)]
            return [task, *(env for env in family if env.id != task.id)]
        return [task, *(get_task(env_id) for env_id in self.shifts if env_id != task.id)]


def identify(spec: RunSpec) -> PolicyIdentity:
    """What the run's rows will say produced them; validates the policy and its config.

    With a checkpoint, the identity is the checkpoint's: a `--policy`, `--config` or `--set`
    that contradicts it is an error.

    Raises:
        PbviError: an unknown policy, a bad config value, or a checkpoint that is not one, was
            trained for another task, or contradicts the spec.
    """
    from pbvi_bench import policies

    if spec.checkpoint:
        return _checkpoint_identity(spec)
    if spec.policy == "expert":
        return expert_identity(spec.task_id, spec.overrides)
    if spec.policy in policies.available():
        return learner_identity(spec.task_id, spec.policy, spec.config, spec.overrides, quick=spec.quick)
    if ":" not in spec.policy:
        raise unknown_name("policy", spec.policy, [*policies.available(), "expert"])
    if spec.config is not None:
        raise PbviError(f"--config applies to built-in learners; plug-in {spec.policy!r} takes --set values")
    return plugin_identity(spec.task_id, spec.policy, spec.overrides)


def _checkpoint_identity(spec: RunSpec) -> PolicyIdentity:
    folder = spec.checkpoint
    identity = checkpoint_identity(folder)
    if identity.task_id != spec.task_id:
        raise PbviError(f"checkpoint {folder!r} was trained on {identity.task_id!r}, not {spec.task_id!r}")
    if spec.policy is not None and spec.policy not in (identity.policy, identity.build):
        raise PbviError(
            f"--policy {spec.policy!r} contradicts checkpoint {folder!r}, which holds {identity.policy!r} "
            "(leave --policy out to use the checkpoint's)"
        )
    if spec.config is not None and spec.config != identity.config_name:
        raise PbviError(
            f"--config {spec.config!r} contradicts checkpoint {folder!r}, trained with config "
            f"{identity.config_name!r} (leave --config out)"
        )
    contradicting = {k: v for k, v in spec.overrides.items() if identity.config.get(k, object()) != v}
    if contradicting:
        raise PbviError(
            f"--set {contradicting!r} contradicts checkpoint {folder!r}, trained with config "
            f"{identity.config_name!r} and overrides {identity.overrides or 'none'!r} (leave --set out)"
        )
    return identity


def protocol_of(spec: RunSpec, identity: PolicyIdentity) -> Protocol:
    """The run's protocol: the identity's training overrides and the spec's evaluation settings."""
    deterministic = identity.config.get("deterministic", True)
    return Protocol(
        training=identity.overrides,
        deterministic=deterministic if isinstance(deterministic, bool) else True,
        quick=spec.quick,
        episodes=spec.episodes,
        envs=tuple(env.id for env in spec.evaluated_envs()),
        posterior_samples=spec.posterior_samples,
        delta=spec.delta,
        loss=(spec.loss.sigma_min, spec.loss.sigma_max, spec.loss.z_max),
        trace_points=spec.trace_points,
    )


# ---------------------------------------------------------------------------------------------
# Reward


@dataclass(frozen=True)
class RolloutResult:
    """Returns of seeded evaluation episodes.

    Attributes:
        returns: (episodes,) float64 undiscounted returns (a failed episode keeps what it earned).
        failed: (episodes,) bool, episodes ended because the policy's action was unusable.
        lengths: (episodes,) int64 steps taken.
        causes: per episode, why it failed (`NaN or infinite action`, `wrong action shape ...`,
            `act raised ...`), or None.
    """

    returns: np.ndarray
    failed: np.ndarray
    lengths: np.ndarray
    causes: tuple[str | None, ...] = ()

    @property
    def first_failure(self) -> str | None:
        """`episode i, step t: cause` of the failure at the earliest step, or None."""
        failed = [i for i in range(len(self.failed)) if self.failed[i]]
        if not failed:
            return None
        first = min(failed, key=lambda i: (self.lengths[i], i))
        return f"episode {first}, step {int(self.lengths[first])}: {self.causes[first]}"


def rollout(
    act: Callable[[np.ndarray], np.ndarray], env_id: str, *, episodes: int, seed: int = EVAL_SEED
) -> RolloutResult:
    """Run `episodes` episodes of `env_id` at once with batched calls of `act`.

    An exception raised by `act`, an action batch of the wrong shape or a NaN/infinite action
    ends the affected episodes (all of them for the first two), recorded in `causes`.

    Args:
        act: maps observations (episodes, obs_dim) float64 to actions (episodes, act_dim).
        env_id: a registered env id.
        episodes: number of episodes (and of vectorized envs).
        seed: episode i resets with `seed + i`.
    """
    envs = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="sync")
    low, high = envs.single_action_space.low, envs.single_action_space.high
    act_shape = (episodes, *envs.single_action_space.shape)
    obs, _ = envs.reset(seed=[seed + i for i in range(episodes)])
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, dtype=np.int64)
    failed = np.zeros(episodes, dtype=bool)
    causes: list[str | None] = [None] * episodes
    active = np.ones(episodes, dtype=bool)
    while active.any():
        cause = None
        try:
            actions = np.asarray(act(obs), dtype=np.float64)
            if actions.shape != act_shape:
                cause = f"wrong action shape {actions.shape}, expected {act_shape}"
        except Exception as error:  # a plug-in's bug must not lose the run: it fails the episodes
            cause = f"act raised {type(error).__name__}: {error}"
        if cause is not None:
            actions = np.full(act_shape, np.nan)
        bad = ~np.isfinite(actions).all(axis=1) & active
        for i in np.flatnonzero(bad):
            causes[i] = cause or "NaN or infinite action"
        failed |= bad
        active &= ~bad
        actions = np.where(np.isfinite(actions), actions, 0.0)
        obs, rewards, terminated, truncated, _ = envs.step(np.clip(actions, low, high).astype(np.float32))
        returns += np.where(active, rewards, 0.0)
        lengths += active
        active &= ~(terminated | truncated)
    envs.close()
    return RolloutResult(returns, failed, lengths, tuple(causes))


# ---------------------------------------------------------------------------------------------
# Validation NLL and bounds


def nll_metrics(policy: Any, data: Demonstrations) -> dict[str, Any]:
    """Validation metrics of a policy's predictive on the demonstrator's executed actions."""
    means, variances = policy.predictive(data.observations)
    actions = data.actions.astype(np.float64)
    mean_actions = np.asarray(policy.act(data.observations), dtype=np.float64)
    return {
        "validation_steps": data.num_steps,
        "nll_gibbs": metrics.gibbs_nll(means, variances, actions),
        "nll_predictive": metrics.predictive_nll(means, variances, actions),
        "nll_gibbs_per_dim": _per_dim(metrics.gibbs_nll_per_dim(means, variances, actions)),
        "nll_predictive_per_dim": _per_dim(metrics.predictive_nll_per_dim(means, variances, actions)),
        "nll_expert": metrics.expert_nll(
            data.expert_mean, data.expert_std, actions, squash_bounds=data.squash_bounds
        ),
        "action_rmse": metrics.action_rmse(mean_actions, data.expert_actions),
        "coverage90": metrics.coverage(means, variances, actions, level=0.9),
    }


def _per_dim(values: np.ndarray) -> str:
    return ";".join(f"{v:.6g}" for v in values)


def has_posterior(policy: Any) -> bool:
    """Whether a policy offers what a PAC-Bayes certificate needs (a KL and posterior samples)."""
    return callable(getattr(policy, "kl_divergence", None)) and callable(
        getattr(policy, "posterior_predictive", None)
    )


def sample_risks(
    policy: Any, data: Demonstrations, loss: bounds.BoundedNLL, *, num_samples: int, seed: int
) -> np.ndarray:
    """(num_samples, T) bounded losses of `num_samples` posterior networks at every step of `data`."""
    means, variances = policy.posterior_predictive(data.observations, num_samples, seed)
    return loss(means, variances, data.actions.astype(np.float64))


def episode_means(losses: np.ndarray, episode_ids: np.ndarray) -> np.ndarray:
    """(m, T) step losses -> (m, num_episodes) mean loss of each episode."""
    _, inverse, counts = np.unique(episode_ids, return_inverse=True, return_counts=True)
    sums = np.zeros((losses.shape[0], counts.size))
    np.add.at(sums, (slice(None), inverse), losses)
    return sums / counts


def certificate(
    policy: Any, train: Demonstrations, spec: RunSpec
) -> tuple[bounds.BoundResult, bounds.BoundResult]:
    """The certified bound with n = training steps, and with n = training episodes.

    Both use the closed-form KL of the posterior to the prior and `spec.posterior_samples`
    networks; the episode version treats each episode's mean bounded loss as one i.i.d. draw.
    """
    kl = float(policy.kl_divergence())
    losses = sample_risks(policy, train, spec.loss, num_samples=spec.posterior_samples, seed=CERT_SEED)
    description = spec.loss.describe()
    per_step = bounds.certified_bound(
        losses.mean(axis=1), kl, train.num_steps, delta=spec.delta, loss_description=description
    )
    per_episode_losses = episode_means(losses, train.episode_ids)
    per_episode = bounds.certified_bound(
        per_episode_losses.mean(axis=1),
        kl,
        train.num_episodes,
        delta=spec.delta,
        loss_description=description + "; unit: one episode's mean loss, episodes i.i.d.",
    )
    return per_step, per_episode


def paper_terms(policy: Any, train: Demonstrations) -> dict[str, float] | None:
    """The paper's equation 9 on the training split, or None for a policy it does not apply to.

    Needs a posterior and the config's `likelihood_variance` (β) and `likelihood_weight` (λ).
    The training NLL is the Gibbs NLL in z-scored action units (the paper's).
    """
    config = getattr(policy, "config", None)
    if not has_posterior(policy) or not hasattr(config, "likelihood_variance"):
        return None
    means, variances = policy.predictive(train.observations)
    action_std = train.actions.astype(np.float64).std(axis=0)
    nll = metrics.gibbs_nll(means, variances, train.actions.astype(np.float64))
    train_nll = metrics.nll_to_standardized_units(nll, action_std)
    bound = bounds.paper_bound(
        float(policy.kl_divergence()),
        train_nll,
        train.num_steps,
        likelihood_weight=float(config.likelihood_weight),
        likelihood_variance=float(config.likelihood_variance),
    )
    return {"bound": bound, "train_nll": train_nll, "action_std": action_std}


# ---------------------------------------------------------------------------------------------
# Training trace


def trace_callback(
    policy: Any, train: Demonstrations, spec: RunSpec, epochs: int
) -> Callable[[int], dict[str, float] | None]:
    """An `on_epoch` hook recording a certified bound (few posterior samples) at `trace_points` epochs."""
    every = max(1, epochs // spec.trace_points)
    subset = _subsample(train, 2000)

    def on_epoch(epoch: int) -> dict[str, float] | None:
        if not has_posterior(policy) or (epoch % every and epoch != epochs):
            return None
        losses = sample_risks(policy, subset, spec.loss, num_samples=10, seed=CERT_SEED)
        result = bounds.certified_bound(
            losses.mean(axis=1), float(policy.kl_divergence()), train.num_steps, delta=spec.delta
        )
        return {"cert_bound": result.bound}

    return on_epoch


def _subsample(data: Demonstrations, size: int) -> Demonstrations:
    if data.num_steps <= size:
        return data
    index = np.linspace(0, data.num_steps - 1, size).astype(int)
    arrays = {f.name: getattr(data, f.name)[index] for f in dataclasses.fields(data) if f.name != "metadata"}
    return Demonstrations(**arrays, metadata=data.metadata)


def finish_trace(policy: Any, train: Demonstrations | None) -> list[dict[str, float]]:
    """The policy's per-epoch trace with the paper's bound added where the trace has its terms."""
    trace = [dict(record) for record in getattr(policy, "training_trace", []) or []]
    config = getattr(policy, "config", None)
    if not trace or train is None or not hasattr(config, "likelihood_variance"):
        return trace
    for record in trace:
        if "kl" in record and "nll_train" in record:
            record["paper_bound"] = bounds.paper_bound(
                max(float(record["kl"]), 0.0),
                float(record["nll_train"]),
                train.num_steps,
                likelihood_weight=float(config.likelihood_weight),
                likelihood_variance=float(config.likelihood_variance),
            )
    return trace


def trace_correlations(trace: Sequence[dict[str, float]]) -> dict[str, float | None]:
    """Pearson r of the training loss (-ELBO) with each bound, over the epochs that have both."""
    result: dict[str, float | None] = {}
    for key, column in (("paper_bound", "trace_r_paper"), ("cert_bound", "trace_r_cert")):
        pairs = [(-r["elbo"], r[key]) for r in trace if "elbo" in r and key in r]
        result[column] = metrics.pearson_r(*zip(*pairs, strict=True)) if len(pairs) >= 3 else None
    return result


def save_trace(trace: Sequence[dict[str, float]], folder: Path) -> None:
    """`trace.csv` and, where there is an ELBO, `trace.png` (the paper's ELBO-vs-bound figure)."""
    import pandas as pd

    if not trace:
        return
    frame = pd.DataFrame(trace)
    frame.to_csv(folder / "trace.csv", index=False)
    if "elbo" not in frame:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3 if "cert_bound" in frame else 2, figsize=(12, 3.5))
    axes[0].plot(frame["epoch"], -frame["elbo"], color="tab:blue")
    axes[0].set(title="-ELBO (training loss)", xlabel="epoch")
    if "paper_bound" in frame:
        axes[1].plot(frame["epoch"], frame["paper_bound"], color="tab:orange")
        axes[1].set(title="paper bound (heuristic, eq. 9)", xlabel="epoch")
    if "cert_bound" in frame:
        points = frame.dropna(subset=["cert_bound"])
        axes[-1].plot(points["epoch"], points["cert_bound"], "o-", color="tab:green")
        axes[-1].set(title="certified bound (bounded NLL)", xlabel="epoch", ylim=(0, 1))
    fig.tight_layout()
    fig.savefig(folder / "trace.png", dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# A run


def _references(env: TaskSpec) -> tuple[float, float, str] | None:
    """(random return, expert return, reference task) for the normalized score of an env."""
    try:
        entries = datasets.read_manifest()["datasets"]
    except PbviError:
        return None
    for task_id in (env.id, env.nominal):
        if task_id in entries:
            entry = entries[task_id]
            return entry["random_return_mean"], entry["expert"]["return_stochastic_mean"], task_id
    return None


def _validation(env: TaskSpec) -> Demonstrations | None:
    if "validation" not in datasets.splits_for(env.id):
        return None
    try:
        return datasets.load(env.id, "validation")
    except UnknownNameError:
        return None


def _seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators (what an unseeded plug-in draws from)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _fit_keywords(fit: Callable[..., Any], offered: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of `offered` that `fit`'s signature accepts (all of them with **kwargs)."""
    try:
        parameters = inspect.signature(fit).parameters.values()
    except (TypeError, ValueError):
        return {}
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return offered
    names = {p.name for p in parameters if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}
    return {key: value for key, value in offered.items() if key in names}


def build_policy(
    spec: RunSpec, identity: PolicyIdentity, seed: int, train: Demonstrations | None, seed_dir: Path
) -> Any:
    """The seed's policy: loaded from the checkpoint, or built (RNGs seeded before and after) and fitted.

    A built-in learner gets `seed` in its config; a plug-in is called as `Class(**overrides)`
    and its `fit(demonstrations, ...)` gets those of `on_epoch`, `progress`, `seed` it accepts.
    A fitted policy with `save` is saved to `seed_dir/checkpoint` with its identity.
    """
    from pbvi_bench import policies

    if spec.checkpoint:
        policy = policies.load(spec.checkpoint)
        _seed_everything(seed)
        return policy
    _seed_everything(seed)
    config = dict(identity.config)
    if identity.build in policies.available():
        config["seed"] = seed
    policy = policies.make(identity.build, **config)
    _seed_everything(seed)  # again: loading an SB3 model re-seeds torch with the model's own seed
    if not identity.trained:
        return policy
    epochs = int(config.get("epochs", 1))
    offered = {
        "on_epoch": trace_callback(policy, train, spec, epochs),
        "progress": spec.progress,
        "seed": seed,
    }
    try:
        policy.fit(train, **_fit_keywords(policy.fit, offered))
    except PbviError:
        raise
    except Exception as error:
        if identity.build in policies.available():
            raise
        raise PbviError(f"plug-in {identity.policy!r}: fit raised {type(error).__name__}: {error}") from error
    if callable(getattr(policy, "save", None)):
        checkpoint = seed_dir / "checkpoint"
        policy.save(checkpoint)
        if not (checkpoint / "config.json").exists():
            (checkpoint / "config.json").write_text(
                json.dumps({"name": identity.build, "config": identity.config}, indent=2, default=str) + "\n"
            )
        (checkpoint / IDENTITY_FILE).write_text(json.dumps(identity.record(), indent=2, default=str) + "\n")
    return policy


def _provenance(
    spec: RunSpec, identity: PolicyIdentity, protocol: Protocol, train: Demonstrations | None
) -> dict:
    versions = package_versions()
    return {
        "task": spec.task_id,
        "policy": identity.policy,
        "config": identity.config_name,
        "overrides": identity.overrides,
        "config_hash": identity.config_hash,
        "policy_hash": identity.policy_hash,
        "trained": identity.trained,
        "protocol": protocol.describe(),
        "protocol_hash": protocol.hash,
        "pbvi_bench_version": versions["pbvi-bench"],
        "git_commit": git_commit(),
        "gymnasium_version": versions["gymnasium"],
        "mujoco_version": versions["mujoco"],
        "torch_version": versions["torch"],
        "dataset_sha256": (train or datasets.load(spec.task_id, "validation")).metadata.get("sha256", ""),
    }


def reward_columns(policy: Any, env: TaskSpec, episodes: int) -> tuple[dict[str, Any], RolloutResult]:
    """Rollout columns of one evaluated env: returns, failures, normalized score."""
    outcome = rollout(policy.act, env.id, episodes=episodes)
    references = _references(env)
    mean = float(outcome.returns.mean())
    columns = {
        "env": env.id,
        "env_role": env.role,
        "shift_value": env.shift_value,
        "episodes": episodes,
        "failed_episodes": int(outcome.failed.sum()),
        "failure": outcome.first_failure,
        "return_mean": mean,
        "return_std": float(outcome.returns.std()),
        "returns": ";".join(repr(float(r)) for r in outcome.returns),
        "normalized_score": metrics.normalized_score(mean, references[0], references[1])
        if references
        else None,
        "score_reference": references[2] if references else None,
    }
    return columns, outcome


def bound_columns(
    policy: Any,
    validation: Demonstrations,
    spec: RunSpec,
    paper: dict[str, Any] | None,
    cert: tuple[bounds.BoundResult, bounds.BoundResult] | None,
) -> dict[str, Any]:
    """Validation NLL, the held-out test-set bound, the paper's bound and the certificate's columns."""
    columns = nll_metrics(policy, validation)
    columns["heldout_bound"] = _heldout_bound(policy, validation, spec)
    if paper is not None:
        nll_paper = metrics.nll_to_standardized_units(columns["nll_gibbs"], paper["action_std"])
        columns.update(
            nll_paper_units=nll_paper,
            paper_bound=paper["bound"],
            paper_bound_holds=bool(nll_paper <= paper["bound"]),
            paper_bound_margin=paper["bound"] - nll_paper,
        )
    if cert is not None:
        per_step, per_episode = cert
        risk_val = float(
            sample_risks(
                policy, validation, spec.loss, num_samples=spec.posterior_samples, seed=CERT_SEED + 1
            ).mean()
        )
        columns.update(
            cert_bound=per_step.bound,
            cert_bound_episodes=per_episode.bound,
            cert_risk_train=per_step.empirical_risk,
            cert_risk_val=risk_val,
            cert_bound_holds=bool(risk_val <= per_step.bound),
            cert_gap=per_step.bound - risk_val,
            cert_kl=per_step.kl,
            cert_assumption=per_step.assumption,
        )
    return columns


def score_seed(
    spec: RunSpec,
    seed: int,
    run_id: str,
    run_dir: Path,
    train: Demonstrations | None,
    identity: PolicyIdentity | None = None,
) -> list[ScoreResult]:
    """Train (or load) one seed's policy and evaluate it on every env of the run."""
    start = time.time()
    identity = identity or identify(spec)
    protocol = protocol_of(spec, identity)
    seed_dir = run_dir / f"seed{seed}"
    seed_dir.mkdir(parents=True, exist_ok=True)
    policy = build_policy(spec, identity, seed, train, seed_dir)
    trace = finish_trace(policy, train)
    save_trace(trace, seed_dir)
    can_predict = callable(getattr(policy, "predictive", None))
    # the bounds speak of the data the policy was trained on: without a training split, none
    paper = paper_terms(policy, train) if can_predict and train is not None else None
    cert = (
        certificate(policy, train, spec)
        if can_predict and train is not None and has_posterior(policy)
        else None
    )
    common = {
        "run_id": run_id,
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seed": seed,
        **_provenance(spec, identity, protocol, train),
    }
    results = []
    for env in tqdm(
        spec.evaluated_envs(), desc=f"evaluate seed {seed}", unit="env", disable=not spec.progress
    ):
        row, _ = reward_columns(policy, env, spec.episodes)
        row.update(common)
        validation = _validation(env) if can_predict else None
        if validation is not None:
            row.update(bound_columns(policy, validation, spec, paper, cert))
        row.update(trace_correlations(trace))
        row["wall_seconds"] = round(time.time() - start, 2)
        results.append(ScoreResult(**row))
    (seed_dir / "metrics.json").write_text(
        json.dumps(
            {
                "rows": [r.to_dict() for r in results],
                "returns": {r.env: [float(v) for v in r.returns.split(";")] for r in results},
                "certificate": [c.to_dict() for c in cert] if cert else None,
                "identity": identity.record(),
                "protocol": protocol.to_dict(),
                "versions": package_versions(),
            },
            indent=2,
            default=str,
        )
        + "\n"
    )
    return results


def _heldout_bound(policy: Any, validation: Demonstrations, spec: RunSpec) -> float:
    """kl⁻¹ test-set bound on the bounded Gibbs risk from the validation steps (any policy).

    Assumes the validation steps are i.i.d. draws (they are not: steps of an episode depend on
    each other), like the per-step certificate.
    """
    means, variances = policy.predictive(validation.observations)
    risk = float(spec.loss(means, variances, validation.actions.astype(np.float64)).mean())
    return bounds.test_set_bound(risk, validation.num_steps, spec.delta)


class RunInterrupted(PbviError):
    """A run stopped by Ctrl-C; `kept` are the rows of the seeds that finished (already appended)."""

    def __init__(self, kept: list[ScoreResult], lost_seed: int | None, run_dir: Path) -> None:
        self.kept, self.lost_seed, self.run_dir = kept, lost_seed, run_dir
        seeds = sorted({row.seed for row in kept})
        super().__init__(
            f"interrupted during seed {lost_seed}: kept {len(kept)} rows of seeds {seeds or 'none'}"
            + (f", artefacts in {run_dir}" if run_dir.exists() else "")
        )


class RunFailed(PbviError):
    """A `--strict` run in which some episode failed; no row was written."""


def failures_of(rows: Sequence[ScoreResult]) -> list[str]:
    """`env seed k: N failed episodes (first: episode i, step t: cause)` for each row with failures."""
    return [
        f"{row.env} seed {row.seed}: {row.failed_episodes} of {row.episodes} episodes failed ({row.failure})"
        for row in rows
        if row.failed_episodes
    ]


def run(spec: RunSpec) -> list[ScoreResult]:
    """Run every seed; each finished seed's rows are appended to the leaderboard at once.

    With `spec.strict`, rows are appended only after every seed finished without a failed
    episode; a failure raises `RunFailed` and writes none. A Ctrl-C raises `RunInterrupted`
    after removing the unfinished seed's folder (and the run folder when nothing was kept).

    Returns:
        The rows, one per (seed, evaluated env).
    """
    identity = identify(spec)  # fails on a bad policy, config or checkpoint before any training
    spec.evaluated_envs()
    splits = datasets.splits_for(spec.task_id)
    if not splits:
        raise PbviError(f"{spec.task_id!r} has no demonstrations (a ladder task): score on its nominal task")
    train = datasets.load(spec.task_id, "train") if "train" in splits else None
    if train is None:
        datasets.load(spec.task_id, splits[0])  # checks the data is there before any rollout
    if spec.leaderboard_dir is not None and csv_path(spec.leaderboard_dir, spec.task_id).exists():
        read(spec.leaderboard_dir, spec.task_id)  # a malformed leaderboard fails now, not after training
    run_id = time.strftime("%Y%m%d-%H%M%S") + "-" + uuid.uuid4().hex[:6]
    run_dir = Path(spec.out_dir) / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "run.json").write_text(
        json.dumps(
            {
                "spec": dataclasses.asdict(spec),
                "identity": identity.record(),
                "protocol": protocol_of(spec, identity).to_dict(),
                "versions": package_versions(),
                "git_commit": git_commit(),
            },
            indent=2,
            default=str,
        )
        + "\n"
    )
    results: list[ScoreResult] = []
    seed: int | None = None
    try:
        for seed in spec.seeds:
            rows = score_seed(spec, seed, run_id, run_dir, train, identity)
            if spec.strict and failures_of(rows):
                raise RunFailed(f"--strict: {'; '.join(failures_of(rows))}; no rows written")
            if spec.leaderboard_dir is not None and not spec.strict:
                append_rows(spec.leaderboard_dir, spec.task_id, rows)
                publish_traces(run_dir, Path(spec.leaderboard_dir), seeds=[seed])
            results.extend(rows)
        seed = None
    except KeyboardInterrupt:
        _discard(run_dir, seed, keep_run=bool(results) and not spec.strict)
        raise RunInterrupted([] if spec.strict else results, seed, run_dir) from None
    except BaseException:
        _discard(run_dir, seed, keep_run=bool(results) and not spec.strict)
        raise
    if spec.leaderboard_dir is not None and spec.strict:
        append_rows(spec.leaderboard_dir, spec.task_id, results)
        publish_traces(run_dir, Path(spec.leaderboard_dir), seeds=list(spec.seeds))
    return results


def _discard(run_dir: Path, seed: int | None, *, keep_run: bool) -> None:
    """Remove an unfinished seed's folder, and the whole run folder when none of it is kept."""
    if not keep_run:
        shutil.rmtree(run_dir, ignore_errors=True)
    elif seed is not None:
        shutil.rmtree(run_dir / f"seed{seed}", ignore_errors=True)


def publish_traces(run_dir: Path, leaderboard_dir: Path, seeds: Sequence[int] | None = None) -> None:
    """Copy each seed's `trace.csv` to `<leaderboard>/traces/<run_id>-seed<k>.csv` (for the report)."""
    for trace in sorted(run_dir.glob("seed*/trace.csv")):
        if seeds is not None and trace.parent.name not in {f"seed{s}" for s in seeds}:
            continue
        target = leaderboard_dir / "traces" / f"{run_dir.name}-{trace.parent.name}.csv"
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(trace, target)
