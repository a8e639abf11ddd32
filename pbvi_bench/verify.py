"""Re-run a leaderboard row from what it records and say whether it reproduces.

A row records its task, policy, config, overrides, seed and protocol (`Protocol.describe`, with
`protocol_hash`): enough to rebuild the `RunSpec` that made it. `verify_run` rebuilds it, checks
that the rebuilt protocol has the recorded hash, runs it without writing rows, and compares every
env's scored columns with the recorded ones. A difference comes with what else differs between
then and now (the commit, the versions of the packages that step, train and score), the likely
reasons.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from pbvi_bench import bounded_loss
from pbvi_bench.errors import PbviError
from pbvi_bench.harness import RunSpec, identify, protocol_of
from pbvi_bench.harness import run as run_harness
from pbvi_bench.leaderboard import read
from pbvi_bench.protocol import Protocol, parse_overrides
from pbvi_bench.provenance import git_commit, machine_text, package_versions

__all__ = ["COMPARED", "Difference", "Verification", "spec_of", "verify_run"]

COMPARED = (
    "return_mean", "returns", "failed_episodes", "nll_gibbs", "nll_predictive", "action_rmse", "paper_bound",
    "cert_bound", "cert_effective_steps", "cert_risk_val", "heldout_bound",
)  # fmt: skip
"""The scored columns compared (those the recorded row has)."""
_VERSIONS = {"gymnasium": "gymnasium_version", "mujoco": "mujoco_version", "torch": "torch_version"}


@dataclass(frozen=True)
class Difference:
    """One scored column of one env that did not reproduce.

    Attributes:
        env: the evaluated env.
        column: the leaderboard column.
        recorded: its recorded value.
        reproduced: its value now.
        largest: the largest absolute difference (of the episodes, for `returns`).
    """

    env: str
    column: str
    recorded: Any
    reproduced: Any
    largest: float


@dataclass(frozen=True)
class Verification:
    """The outcome of re-running one (run, seed).

    Attributes:
        task, policy, config, seed, run_id: the rows re-run.
        envs: the evaluated envs.
        compared: the number of (env, column) values compared.
        differences: those that differ (empty: it reproduced exactly).
        reasons: what differs between the recorded run and this one (commit, package versions).
    """

    task: str
    policy: str
    config: str
    seed: int
    run_id: str
    envs: tuple[str, ...]
    compared: int
    differences: tuple[Difference, ...]
    reasons: tuple[str, ...]

    @property
    def exact(self) -> bool:
        """Whether every compared value reproduced bit for bit."""
        return not self.differences


def _overrides(text: object) -> dict[str, Any]:
    """The row's `overrides` (`k=v;k=v`) as typed values, `quick` left out (the protocol says it)."""
    values = parse_overrides(str(text or ""))
    values.pop("quick", None)
    return values


def _loss(protocol: Protocol, recorded_hash: str) -> bounded_loss.BoundedNLL:
    """The bounded loss of the protocol: a named one that reproduces the recorded hash, else the parsed values.

    The protocol text rounds the loss's settings, so a calibrated loss is found by its name.
    """
    for loss in bounded_loss.LOSSES.values():
        candidate = dataclasses.replace(protocol, loss=(loss.sigma_min, loss.sigma_max, loss.z_max))
        if candidate.hash == recorded_hash:
            return loss
    return bounded_loss.BoundedNLL(*protocol.loss)


def spec_of(rows: pd.DataFrame, *, out_dir: str) -> RunSpec:
    """The `RunSpec` that made the rows of one (run, seed), rebuilt from their columns.

    Raises:
        PbviError: rows of several runs or seeds, a protocol text that cannot be parsed, or a
            rebuilt protocol whose hash is not the recorded one.
    """
    if rows[["run_id", "seed"]].drop_duplicates().shape[0] != 1:
        raise PbviError("spec_of needs the rows of one (run, seed)")
    row = rows.iloc[0]
    envs = [str(env) for env in rows["env"]]
    checksum = row.get("certify_sha256")
    protocol = Protocol.parse(
        str(row["protocol"]), envs, certify_sha256="" if pd.isna(checksum) else str(checksum)
    )
    config = None if str(row["config"]) in ("", "default", "nan") else str(row["config"])
    spec = RunSpec(
        task_id=str(row["task"]),
        policy=str(row["policy"]),
        config=config,
        overrides=_overrides(row["overrides"]),
        seeds=(int(row["seed"]),),
        episodes=protocol.episodes,
        shifts=tuple(envs[1:]) if len(envs) > 1 else "none",
        out_dir=out_dir,
        leaderboard_dir=None,
        quick=protocol.quick,
        delta=protocol.delta,
        posterior_samples=protocol.posterior_samples,
        loss=_loss(protocol, str(row["protocol_hash"])),
        trace_points=protocol.trace_points,
        certify_episodes=protocol.certify_episodes,
        certify_step=protocol.certify_step,
        perturbed_certificate=protocol.perturbed_certificate,
        monte_carlo=protocol.monte_carlo,
        demos=protocol.demos,
        inertia=protocol.inertia,
        progress=False,
    )
    identity = identify(spec)
    now = protocol_of(spec, identity)
    if identity.build == "pbb" and not protocol.candidates and now.candidates:
        raise PbviError(
            f"the rows' protocol {row['protocol']!r} names no candidate file: they were made before candidate "
            f"files, when K was the config's prior_std_grid_size, which this version does not read; verify them "
            f"at their commit {row['git_commit']}"
        )
    if now.candidates != protocol.candidates:
        raise PbviError(
            f"the rows were made under candidate file {protocol.candidates}, the task's committed one now has "
            f"sha256 {now.candidates or 'none'}: this run cannot be rebuilt from its row"
        )
    rebuilt = now.hash
    if rebuilt != str(row["protocol_hash"]):
        raise PbviError(
            f"the rows' protocol {row['protocol']!r} rebuilds to hash {rebuilt}, not the recorded "
            f"{row['protocol_hash']}: this run cannot be rebuilt from its row"
        )
    return spec


def _largest(column: str, recorded: Any, now: Any) -> float | None:
    """The largest absolute difference, 0.0 when equal, None when either side is missing."""
    if column == "returns":
        if pd.isna(recorded) or now is None:
            return None
        before = [float(v) for v in str(recorded).split(";")]
        after = [float(v) for v in str(now).split(";")]
        if len(before) != len(after):
            return math.inf
        return max(abs(a - b) for a, b in zip(before, after, strict=True))
    if recorded is None or now is None or pd.isna(recorded) or pd.isna(now):
        return None
    return abs(float(now) - float(recorded))


_PREDICTIONS = ("nll_gibbs", "nll_predictive", "action_rmse")
"""Columns computed on stored states alone: they isolate the policy's arithmetic from the dynamics."""


def _diagnosis(row: pd.Series, differences: list[Difference]) -> str | None:
    """What the columns computed on stored states say of where a rollout's difference starts."""
    returns = [d for d in differences if d.column in ("return_mean", "returns")]
    predicted = [d for d in differences if d.column in _PREDICTIONS]
    if not returns:
        return None
    if not predicted and any(pd.notna(row.get(column)) for column in _PREDICTIONS):
        return "the policy's predictions on stored states are identical: the physics or the rollout differs"
    nlls = [d for d in predicted if d.column.startswith("nll")]  # an RMSE can be ~0: no relative scale
    relative = max((d.largest / max(abs(float(d.recorded)), 1e-12) for d in nlls), default=math.nan)
    if relative <= 1e-4:
        return (
            f"the policy's predictions on stored states differ only by rounding (relative {relative:.1g}): "
            "another machine's floating-point kernels, or another order of the same operations at the "
            "recorded commit; each episode's dynamics amplify an action's last bits over its steps"
        )
    return None


def _reasons(row: pd.Series, differences: list[Difference]) -> tuple[str, ...]:
    reasons = []
    diagnosis = _diagnosis(row, differences)
    if diagnosis:
        reasons.append(diagnosis)
    commit = git_commit()
    if str(row.get("git_commit")) != commit:
        reasons.append(f"recorded at commit {row.get('git_commit')}, re-run at {commit}")
    versions = package_versions()
    for package, column in _VERSIONS.items():
        if column in row and str(row[column]) != versions.get(package):
            reasons.append(f"{package} {row[column]} then, {versions.get(package)} now")
    recorded, here = row.get("machine"), machine_text()
    nothing_else = len(reasons) == (1 if diagnosis else 0)
    if pd.isna(recorded):  # `read` leaves an empty cell NaN
        reasons.append(
            "the row does not record its machine (schema < 6)"
            + (
                ": with the same commit and package versions, another machine (CPU, BLAS) is what is left"
                if nothing_else
                else ""
            )
        )
    elif str(recorded) != here:
        reasons.append(f"made on {recorded}, re-run on {here}")
    elif nothing_else:
        reasons.append(
            "same commit, package versions and machine: another order of the same operations "
            "(e.g. a library picking its kernel by load) is what is left"
        )
    return tuple(reasons)


def verify_run(leaderboard_dir: str | Path, task: str, run_id: str, seed: int) -> Verification:
    """Re-run the rows of (run, seed) in a leaderboard folder and compare them with the recorded ones.

    Raises:
        PbviError: no such rows, or rows that cannot be rebuilt (see `spec_of`).
    """
    frame = read(leaderboard_dir, task)
    rows = frame[(frame["run_id"].astype(str) == run_id) & (frame["seed"] == seed)]
    if rows.empty:
        runs = sorted(frame["run_id"].astype(str).unique())
        raise PbviError(
            f"no rows of run {run_id!r} seed {seed} in {str(leaderboard_dir)!r} for {task!r} "
            f"({len(runs)} runs there, e.g. {', '.join(runs[-3:])})"
        )
    with tempfile.TemporaryDirectory() as out_dir:
        spec = spec_of(rows, out_dir=out_dir)
        again = {result.env: result for result in run_harness(spec)}
    differences, compared = [], 0
    for _, row in rows.iterrows():
        now = again[str(row["env"])]
        for column in COMPARED:
            if column not in row or (column != "returns" and pd.isna(row[column])):
                continue
            largest = _largest(column, row[column], getattr(now, column))
            if largest is None:
                continue
            compared += 1
            if largest != 0.0:
                differences.append(
                    Difference(str(row["env"]), column, row[column], getattr(now, column), largest)
                )
    first = rows.iloc[0]
    return Verification(
        task=task,
        policy=str(first["policy"]),
        config=str(first["config"]),
        seed=seed,
        run_id=run_id,
        envs=tuple(str(env) for env in rows["env"]),
        compared=compared,
        differences=tuple(differences),
        reasons=() if not differences else _reasons(first, differences),
    )
