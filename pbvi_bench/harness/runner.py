"""A run: every seed's policy built (or loaded) and fitted, scored on each env, its rows appended."""

from __future__ import annotations

import dataclasses
import inspect
import json
import random
import shutil
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from pbvi_bench import datasets, policies
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.harness.certify import certify_columns, certify_split
from pbvi_bench.harness.perturbed import (
    PRIOR_FRACTION,
    PerturbedCertificate,
    perturbed_certificate,
    perturbed_columns,
)
from pbvi_bench.harness.registration import Registration, checkpoint_reasons, register
from pbvi_bench.harness.scoring import (
    Certificate,
    certificate,
    env_columns,
    has_posterior,
    paper_terms,
    validation_split,
)
from pbvi_bench.harness.spec import RunSpec, identify, protocol_of
from pbvi_bench.harness.trace import (
    finish_trace,
    publish_traces,
    save_trace,
    trace_callback,
    trace_correlations,
)
from pbvi_bench.leaderboard import ScoreResult, append_rows, csv_path, read
from pbvi_bench.policies.base import HasPointNetworks, Policy, Saveable
from pbvi_bench.policies.identity import (
    IDENTITY_FILE,
    PolicyIdentity,
)
from pbvi_bench.policies.pbb import split_episodes
from pbvi_bench.protocol import Protocol
from pbvi_bench.provenance import git_commit, machine_text, package_versions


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
    spec: RunSpec,
    identity: PolicyIdentity,
    seed: int,
    train: Demonstrations | None,
    seed_dir: Path,
    registration: Registration | None = None,
) -> Any:
    """The seed's policy: loaded from the checkpoint, or built and fitted, the global RNGs seeded first.

    A built-in learner gets `seed` in its config; a plug-in is called as `Class(**overrides)`
    and its `fit(demonstrations, ...)` gets those of `on_epoch`, `progress`, `seed` it accepts;
    pbb also gets its candidate file's K (`registration`). A fitted policy with `save` is saved
    to `seed_dir/checkpoint` with its identity.
    """
    _seed_everything(seed)
    if spec.checkpoint:
        return policies.load(spec.checkpoint)
    if not identity.trained:
        return _make(identity, seed)
    candidates = registration.num_candidates if registration is not None and identity.build == "pbb" else None
    policy = _fit(identity, seed, train, spec, traced=True, num_candidates=candidates)
    if isinstance(policy, Saveable):
        checkpoint = seed_dir / "checkpoint"
        policy.save(checkpoint)
        if not (checkpoint / "config.json").exists():
            (checkpoint / "config.json").write_text(
                json.dumps(
                    {"name": identity.build, "config": identity.build_arguments}, indent=2, default=str
                )
                + "\n"
            )
        (checkpoint / IDENTITY_FILE).write_text(json.dumps(identity.record(), indent=2, default=str) + "\n")
    return policy


def _make(identity: PolicyIdentity, seed: int) -> Any:
    """A fresh policy of the identity's build and config (a built-in learner gets `seed`).

    Raises:
        PbviError: also when a plug-in's constructor raises (named with the plug-in and the error).
    """
    config = identity.build_arguments
    if identity.build in policies.available():
        config["seed"] = seed
        return policies.make(identity.build, **config)
    try:
        return policies.make(identity.build, **config)
    except PbviError:
        raise
    except Exception as error:
        raise PbviError(
            f"plug-in {identity.policy!r}: __init__ raised {type(error).__name__}: {error}"
        ) from error


def _fit(
    identity: PolicyIdentity,
    seed: int,
    data: Demonstrations,
    spec: RunSpec,
    *,
    traced: bool,
    num_candidates: int | None = None,
) -> Any:
    """A fresh policy fitted on `data`; with `traced`, its training trace is recorded; pbb pays ln `num_candidates`."""
    policy = _make(identity, seed)
    epochs = int(identity.config.get("epochs", 1))
    offered = {
        "on_epoch": trace_callback(policy, data, spec, epochs) if traced else None,
        "progress": spec.progress,
        "seed": seed,
        "loss": spec.loss,
    }
    if num_candidates is not None:
        offered["num_candidates"] = num_candidates
    try:
        policy.fit(data, **_fit_keywords(policy.fit, offered))
    except PbviError:
        raise
    except Exception as error:
        if identity.build in policies.available():
            raise
        raise PbviError(f"plug-in {identity.policy!r}: fit raised {type(error).__name__}: {error}") from error
    return policy


def perturbed_of(
    policy: Any, spec: RunSpec, identity: PolicyIdentity, seed: int, train: Demonstrations | None
) -> PerturbedCertificate | None:
    """The perturbed-network certificate of a trained policy with `point_networks`, when the protocol asks.

    The prior is the same build, config and seed fitted on the first `PRIOR_FRACTION` of the
    training episodes (`harness.perturbed`); the certificate is on the rest.
    """
    if not spec.perturbed_certificate or train is None or not identity.trained:
        return None
    if not isinstance(policy, HasPointNetworks):
        return None
    prior, certified = _fit_prior(identity, seed, train, spec)
    return perturbed_certificate(policy.point_networks(), prior.point_networks(), certified, spec)


def _fit_prior(
    identity: PolicyIdentity, seed: int, train: Demonstrations, spec: RunSpec
) -> tuple[Any, Demonstrations]:
    """The perturbed-network prior: the learner fitted, after seeding, on the first `PRIOR_FRACTION`
    of `train`'s episodes; and the rest, the split its certificate is on."""
    _seed_everything(seed)
    prior_split, certified = split_episodes(train, PRIOR_FRACTION)
    return _fit(identity, seed, prior_split, spec, traced=False), certified


def fit_with_prior(spec: RunSpec, seed: int) -> tuple[Any, Any, Demonstrations]:
    """A point-network learner fitted on the whole training split and, as its perturbed-network
    prior, on the first `PRIOR_FRACTION` of it, each after seeding with `seed`; and the rest.

    Both are fitted untraced, so they can differ from a run's seed by what its trace draws.

    Raises:
        PbviError: a policy that is not a trained learner with `point_networks`, or a task without
            a training split.
    """
    identity = identify(spec)
    if not identity.trained:
        raise PbviError(f"{spec.policy!r} is not trained: there is no network and no prior to fit")
    if "train" not in datasets.splits_for(spec.task_id):
        raise PbviError(f"{spec.task_id!r} has no training split")
    train = datasets.load(spec.task_id, "train")
    if spec.demos:
        train = train.first_episodes(spec.demos)
    if identity.config.get("time_feature") is True:
        train = train.with_time_feature()
    _seed_everything(seed)
    policy = _fit(identity, seed, train, spec, traced=False)
    if not isinstance(policy, HasPointNetworks):
        raise PbviError(
            f"{identity.policy!r} has no point_networks(): only dnn, mcdropout, ensemble or a plug-in with them"
        )
    prior, certified = _fit_prior(identity, seed, train, spec)
    return policy, prior, certified


def _data_sha256(data: Demonstrations | None) -> str:
    return data.metadata.get("sha256", "") if data is not None else ""


def _provenance(spec: RunSpec, identity: PolicyIdentity, protocol: Protocol, data_sha256: str) -> dict:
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
        "machine": machine_text(),
        "dataset_sha256": data_sha256,
        "certify_sha256": protocol.certify_sha256 or None,
    }


def score_seed(
    spec: RunSpec,
    seed: int,
    run_id: str,
    run_dir: Path,
    train: Demonstrations | None,
    identity: PolicyIdentity | None = None,
    data_sha256: str | None = None,
    certify: Demonstrations | None = None,
    registration: Registration | None = None,
) -> list[ScoreResult]:
    """Train (or load) one seed's policy and evaluate it on every env of the run.

    The training-split bounds (the paper's, the certificate) are computed once; each env's row is
    its metric groups: reward, then, on envs with validation episodes, NLL, paper bound and
    certificate (`env_columns`). `data_sha256` is the rows' `dataset_sha256` (None: the training
    split's). `certify` is the task's certify split when the run scores the fresh-episode
    certificate (`spec.certify_episodes`), loaded once for all seeds. `registration` is the
    run's pre-registration (`harness.registration.register`, once for all seeds; None: made here).
    """
    start = time.time()
    identity = identity or identify(spec)
    protocol = protocol_of(spec, identity)
    registration = registration or register(spec, identity, train)
    seed_dir = run_dir / f"seed{seed}"
    seed_dir.mkdir(parents=True, exist_ok=True)
    # a learner with the time feature reads stored steps with their t column (rollouts: its clock)
    featured = identity.config.get("time_feature") is True
    if featured and train is not None:
        train = train.with_time_feature()
    if featured and certify is not None:
        certify = certify.with_time_feature()
    policy = build_policy(spec, identity, seed, train, seed_dir, registration)
    unregistered = [*registration.reasons, *checkpoint_reasons(policy, registration)]
    trace = finish_trace(policy, train)
    save_trace(trace, seed_dir)
    # the bounds speak of the data the policy was trained on: without a training split, none
    paper = paper_terms(policy, train) if train is not None else None
    cert = certificate(policy, train, spec) if train is not None and has_posterior(policy) else None
    fresh = (
        certify_columns(policy, certify, spec) if certify is not None and isinstance(policy, Policy) else {}
    )
    perturbed = perturbed_of(policy, spec, identity, seed, train)
    common = {
        "run_id": run_id,
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seed": seed,
        **_provenance(spec, identity, protocol, _data_sha256(train) if data_sha256 is None else data_sha256),
        **trace_correlations(trace),
    }
    results = []
    envs = spec.evaluated_envs()
    for env in tqdm(envs, desc=f"evaluate seed {seed}", unit="env", disable=not spec.progress):
        # loaded (and checksum-verified) once per env, for every metric group that reads it
        validation = validation_split(env) if isinstance(policy, Policy) else None
        if featured and validation is not None:
            validation = validation.with_time_feature()
        row = {
            **common,
            **env_columns(policy, env, spec, paper, cert, validation, unregistered),
            **(fresh if env.id == spec.task_id else {}),
        }
        if perturbed is not None:
            row.update(perturbed_columns(perturbed, env.id, validation, spec))
        results.append(ScoreResult(**row, wall_seconds=round(time.time() - start, 2)))
    _write_metrics(seed_dir, results, cert, identity, protocol, registration)
    return results


def _write_metrics(
    seed_dir: Path,
    results: list[ScoreResult],
    cert: Certificate | None,
    identity: PolicyIdentity,
    protocol: Protocol,
    registration: Registration,
) -> None:
    """`metrics.json`: the seed's rows, per-episode returns, certificate, registration, identity, protocol, versions."""
    record = {
        "rows": [r.to_dict() for r in results],
        "returns": {r.env: [float(v) for v in r.returns.split(";")] for r in results},
        "certificate": [cert.per_step.to_dict(), cert.per_episode.to_dict()] if cert else None,
        "certificate_effective_steps": cert.effective_steps if cert else None,
        "registration": registration.record(),
        "identity": identity.record(),
        "protocol": protocol.to_dict(),
        "versions": package_versions(),
    }
    (seed_dir / "metrics.json").write_text(json.dumps(record, indent=2, default=str) + "\n")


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
    for env in spec.evaluated_envs():
        # an env this machine cannot build (a DMC task without the `dmc` extra) fails now, not after training
        gym.make(env.id).close()
    splits = datasets.splits_for(spec.task_id)
    if not splits:
        raise PbviError(f"{spec.task_id!r} has no demonstrations (a ladder task): score on its nominal task")
    train = datasets.load(spec.task_id, "train") if "train" in splits else None
    if spec.demos:
        if train is None:
            raise PbviError(f"demos={spec.demos}: {spec.task_id!r} has no training split")
        train = train.first_episodes(spec.demos)  # every bound speaks of these episodes only
    # a missing or other-sized certify split fails before any training
    certify = certify_split(spec.task_id, spec.certify_episodes) if spec.certify_episodes else None
    # the rows' data: the training split, else (an evaluation-only run on a shifted task) its
    # validation split, loaded now so missing data fails before any rollout
    data_sha256 = _data_sha256(train if train is not None else datasets.load(spec.task_id, splits[0]))
    if spec.leaderboard_dir is not None and csv_path(spec.leaderboard_dir, spec.task_id).exists():
        read(spec.leaderboard_dir, spec.task_id)  # a malformed leaderboard fails now, not after training
    registration = register(spec, identity, train)  # a bad candidate file fails before any training
    run_id = time.strftime("%Y%m%d-%H%M%S") + "-" + uuid.uuid4().hex[:6]
    run_dir = Path(spec.out_dir) / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "run.json").write_text(
        json.dumps(
            {
                "spec": dataclasses.asdict(spec),
                "identity": identity.record(),
                "protocol": protocol_of(spec, identity).to_dict(),
                "registration": registration.record(),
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
            rows = score_seed(
                spec, seed, run_id, run_dir, train, identity, data_sha256, certify, registration
            )
            if spec.strict and failures_of(rows):
                raise RunFailed(f"--strict: {'; '.join(failures_of(rows))}; no rows written")
            if spec.leaderboard_dir is not None and not spec.strict:
                append_rows(spec.leaderboard_dir, spec.task_id, rows)
                # the rows are in the leaderboard from here on: an interrupt now keeps them and the seed's folder
                results.extend(rows)
                publish_traces(run_dir, Path(spec.leaderboard_dir), seeds=[seed])
            else:
                results.extend(rows)
        seed = None
    except KeyboardInterrupt:
        _discard(run_dir, _unkept(seed, results), keep_run=bool(results) and not spec.strict)
        raise RunInterrupted([] if spec.strict else results, seed, run_dir) from None
    except BaseException:
        _discard(run_dir, _unkept(seed, results), keep_run=bool(results) and not spec.strict)
        raise
    if spec.leaderboard_dir is not None and spec.strict:
        append_rows(spec.leaderboard_dir, spec.task_id, results)
        publish_traces(run_dir, Path(spec.leaderboard_dir), seeds=list(spec.seeds))
    return results


def _unkept(seed: int | None, results: list[ScoreResult]) -> int | None:
    """The seed a stop cut short, unless its rows are already kept (stopped while publishing its traces)."""
    return None if seed is None or any(row.seed == seed for row in results) else seed


def _discard(run_dir: Path, seed: int | None, *, keep_run: bool) -> None:
    """Remove an unfinished seed's folder, and the whole run folder when none of it is kept."""
    if not keep_run:
        shutil.rmtree(run_dir, ignore_errors=True)
    elif seed is not None:
        shutil.rmtree(run_dir / f"seed{seed}", ignore_errors=True)
