"""What a run is: the `RunSpec`, the identity its rows will carry, and its protocol."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pbvi_bench import bounds, datasets, policies
from pbvi_bench.checks import check_choice, check_folder, check_seeds
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD
from pbvi_bench.policies.base import HasPointNetworks
from pbvi_bench.policies.identity import (
    PolicyIdentity,
    checkpoint_identity,
    expert_identity,
    learner_identity,
    plugin_identity,
)
from pbvi_bench.policies.pbb_candidates import CandidateFile, candidates_path, read_candidates
from pbvi_bench.policies.plugins import SB3_PREFIX, resolve_class
from pbvi_bench.protocol import DEFAULT_EPISODES, INERTIA, QUICK, Protocol
from pbvi_bench.tasks import TaskSpec, get_task, shifts_of


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines a run (one row per seed and evaluated env).

    Attributes:
        task_id: the nominal task trained on, e.g. `pbvi/Swimmer-v0`.
        policy: a registered learner (`bvi`, `dnn`, `mcdropout`, `ensemble`, `pbb`), `expert` (the task's
            committed SB3 expert) or a plug-in spec (`module:Class`, `file.py:Class`,
            `sb3:model.zip`); None with a checkpoint (its own policy is used).
        config: a named config of the learner's TOML (`C3`), a TOML file of overrides, or None.
        overrides: config keys set on top (`--set key=value`); for a plug-in, its constructor's
            keyword arguments.
        seeds: training seeds, distinct; each gives its own rows.
        episodes: reward rollouts per evaluated env (the reference protocol: `DEFAULT_EPISODES`).
        shifts: `default` (the task's paper shifts and ladder), `none`, or a list of ids.
        checkpoint: a saved policy folder to evaluate instead of training.
        out_dir: run artefacts go to `out_dir/<run_id>/`.
        leaderboard_dir: leaderboard folder the rows are appended to (None: write no rows).
        quick: a small real run (see `protocol.QUICK`).
        delta: confidence of the certified bound (1 - delta), split between its two steps.
        posterior_samples: posterior samples m for the certificate's Monte-Carlo risk estimate.
        loss: the bounded NLL the certificates speak of (`bounded_loss.LOSSES` names two); a
            policy whose `fit` takes `loss` is trained on it.
        trace_points: how many epochs of training get a monitored bound in the trace.
        certify_episodes: score the fresh-episode certificate on this many episodes of the task's
            certify split (`pbvi-bench datasets collect --split certify`); 0: none.
        certify_step: the fresh-episode certificate's bound, "kl" or "bernstein"
            (`bounds.fresh_episode_bound`).
        monte_carlo: the certificates' Monte-Carlo step, "kl" or "bernstein" (`bounds.certified_bound`).
        perturbed_certificate: m, networks of the perturbed-network certificate's Monte-Carlo
            step, for a policy with `point_networks` (`harness.perturbed`); 0: none.
        demos: train on the first `demos` episodes of the training split (0: all); the
            bounds then speak of those episodes only.
        inertia: the shifted envs' physics, "recomputed" or "kept" (`protocol.INERTIA`,
            `envs.make_env`).
        candidates: a pbb run's candidate file (`policies.pbb_candidates`), whose K its
            certificate pays and whose SHA-256 enters the protocol; None: the task's committed
            `baselines/candidates/<task>.toml`, where it has one. Only for pbb.
        strict: a failed episode (unusable action) fails the run and no row is written.
        progress: show progress bars.
    """

    task_id: str
    policy: str | None
    config: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0,)
    episodes: int = DEFAULT_EPISODES
    shifts: str | tuple[str, ...] = "default"
    checkpoint: str | None = None
    out_dir: str = "runs"
    leaderboard_dir: str | None = DEFAULT_LEADERBOARD
    quick: bool = False
    delta: float = 0.05
    posterior_samples: int = 100
    loss: bounds.BoundedNLL = field(default_factory=bounds.BoundedNLL)
    trace_points: int = 100
    certify_episodes: int = 0
    certify_step: str = "kl"
    perturbed_certificate: int = 0
    monte_carlo: str = "kl"
    demos: int = 0
    inertia: str = "recomputed"
    candidates: str | None = None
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
        object.__setattr__(self, "seeds", check_seeds("seeds", self.seeds))
        for name in ("episodes", "posterior_samples", "trace_points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise PbviError(f"{name} must be a positive integer, got {value!r}")
        if not 0 < self.delta < 1:
            raise PbviError(f"delta must be in (0, 1), got {self.delta!r}")
        for name in ("certify_episodes", "perturbed_certificate", "demos"):
            count = getattr(self, name)
            if isinstance(count, bool) or not isinstance(count, int) or count < 0:
                raise PbviError(f"{name} must be an integer >= 0, got {count!r}")
        check_choice("monte_carlo", self.monte_carlo, bounds.MONTE_CARLO_STEPS)
        check_choice("certify_step", self.certify_step, bounds.FRESH_EPISODE_STEPS)
        if self.certify_step != "kl" and not self.certify_episodes:
            raise PbviError(
                f"certify_step={self.certify_step!r} is the fresh-episode certificate's bound; set "
                "certify_episodes (e.g. 1000) too"
            )
        check_choice("inertia", self.inertia, INERTIA)
        check_folder("--out", self.out_dir)  # a file there fails now, not after training
        if self.leaderboard_dir is not None:
            check_folder("--leaderboard", self.leaderboard_dir)
        if self.demos and self.evaluates_only:
            raise PbviError(f"demos={self.demos} selects training episodes; this run trains nothing")
        self.evaluated_envs()  # an unknown shift or one of another task family fails here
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
        """The task itself, then its family: the nominal task's shifts (and, for a shifted task, the nominal one).

        Raises:
            PbviError: for an unknown id, or a shift of another family (another nominal task).
        """
        task = get_task(self.task_id)
        if self.shifts == "none":
            return [task]
        if self.shifts == "default":
            return default_envs(self.task_id)
        envs = [get_task(env_id) for env_id in self.shifts if env_id != task.id]
        for env in envs:
            if env.nominal != task.nominal:
                allowed = [task.nominal, *(t.id for t in shifts_of(task.nominal))]
                raise PbviError(
                    f"shift {env.id!r} is of the {env.family} family (nominal {env.nominal!r}), not the "
                    f"{task.family} family of {self.task_id!r}; allowed: {', '.join(allowed)}"
                )
        return [task, *envs]


def default_envs(task_id: str) -> list[TaskSpec]:
    """The envs `--shifts default` evaluates: the task, then its family (the nominal task and its shifts)."""
    task = get_task(task_id)
    family = [get_task(task.nominal), *shifts_of(task.nominal)]
    return [task, *(env for env in family if env.id != task.id)]


def identify(spec: RunSpec) -> PolicyIdentity:
    """What the run's rows will say produced them; validates the policy and its config.

    With a checkpoint, the identity is the checkpoint's: a `--policy`, `--config` or `--set`
    that contradicts it is an error.

    Raises:
        PbviError: an unknown policy, a bad config value, or a checkpoint that is not one, was
            trained for another task, or contradicts the spec; a perturbed-network certificate
            for a policy without `point_networks` or that is not trained.
    """
    identity = _identity(spec)
    _check_perturbed(spec, identity)
    if spec.candidates is not None and identity.build != "pbb":
        raise PbviError(
            f"candidates={spec.candidates!r} names the candidates of a pbb certificate; {identity.policy!r} is not pbb"
        )
    return identity


def _identity(spec: RunSpec) -> PolicyIdentity:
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


def _check_perturbed(spec: RunSpec, identity: PolicyIdentity) -> None:
    """Refuse `perturbed_certificate` for a policy that has no `point_networks` or is not trained.

    The certificate perturbs the policy's point networks and refits it on part of the training
    episodes for its prior (`harness.perturbed`); without either, the run would score nothing
    of it, yet its protocol would say it did.
    """
    if not spec.perturbed_certificate:
        return
    networked = [
        name for name in policies.available() if issubclass(policies.LEARNERS[name], HasPointNetworks)
    ]
    allowed = f"{', '.join(networked)}, or a plug-in class with point_networks() and fit()"
    build = identity.build
    if build in policies.LEARNERS:
        cls: type | None = policies.LEARNERS[build]
    else:
        cls = None if build.startswith(SB3_PREFIX) else resolve_class(build)
    if cls is None or not issubclass(cls, HasPointNetworks):
        raise PbviError(
            f"perturbed_certificate={spec.perturbed_certificate} perturbs a policy's point networks; "
            f"{identity.policy!r} has no point_networks(). Policies that have: {allowed}"
        )
    if not identity.trained:
        raise PbviError(
            f"perturbed_certificate={spec.perturbed_certificate} refits the policy on part of the training "
            f"episodes for its prior; {identity.policy!r} has no fit(). Policies that have both: {allowed}"
        )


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
    built = identity.build_arguments
    contradicting = {k: v for k, v in spec.overrides.items() if built.get(k, object()) != v}
    if contradicting:
        raise PbviError(
            f"--set {contradicting!r} contradicts checkpoint {folder!r}, trained with config "
            f"{identity.config_name!r} and overrides {identity.overrides or 'none'!r} (leave --set out)"
        )
    return identity


def candidate_file(spec: RunSpec, identity: PolicyIdentity) -> CandidateFile | None:
    """A pbb run's candidate file: `spec.candidates`, else the task's committed one; None for other policies.

    None too for a pbb run on a task without a committed file (its certificate is then not
    pre-registered, `harness.registration`).

    Raises:
        PbviError: a file that `read_candidates` refuses, or one of another task.
    """
    if identity.build != "pbb":
        return None
    if spec.candidates is None:
        path = candidates_path(spec.task_id)
        return read_candidates(path, spec.task_id) if path.is_file() else None
    return read_candidates(spec.candidates, spec.task_id)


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
        certify_episodes=spec.certify_episodes,
        certify_step=spec.certify_step,
        perturbed_certificate=spec.perturbed_certificate,
        monte_carlo=spec.monte_carlo,
        certify_sha256=datasets.recorded_sha256(spec.task_id, "certify") if spec.certify_episodes else "",
        demos=spec.demos,
        inertia=spec.inertia,
        candidates=candidates.short_sha256 if (candidates := candidate_file(spec, identity)) else "",
    )
