"""The site's numbers: one `Method` per (source, task, policy, config, protocol) with its estimates.

The per-env statistics are `leaderboard.aggregate`'s, the function behind `pbvi-bench
leaderboard`, so a site cell and that command's output agree to the bit. What the command does
not show, the return over a method's shifted envs and its ratio to the nominal return, is the
report's `estimate` and `ratio_estimate` (one value per seed, the same bootstrap).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from pbvi_bench import leaderboard
from pbvi_bench.errors import PbviError
from pbvi_bench.report.stats import BOOTSTRAP_SEED, Estimate, estimate, from_aggregate, ratio_estimate
from pbvi_bench.stats import GROUP_KEYS, natural_key

__all__ = [
    "METHOD_KEYS",
    "METRICS",
    "REFERENCE_PREFIX",
    "Method",
    "method_rows",
    "methods",
    "read_rows",
]

REFERENCE_PREFIX = "reference:"
"""How `leaderboard.read_many` marks the `source` of a reference folder's rows."""

METHOD_KEYS = ["source", *(key for key in GROUP_KEYS if key != "env")]
"""What the rows of one method share: its folder, task, policy, config and both hashes."""

METRICS = {
    "return": "return_mean",
    "nll": "nll_gibbs",
    "certificate": "cert_bound",
    "heldout_risk": "cert_risk_val",
}
"""The site's name of each aggregated leaderboard column."""


@dataclass(frozen=True)
class Method:
    """One method of a task: a policy and config under one protocol, from one leaderboard folder.

    Attributes:
        source: the rows' `source` (`reference:<folder>` for the reference rows).
        task: the nominal task id, e.g. `pbvi/Swimmer-v0`.
        policy: the policy, e.g. `bvi`.
        config: the config's name, e.g. `C1` (`default` where the row has none).
        config_hash: the resolved config's hash.
        protocol_hash: the protocol's hash.
        protocol: the protocol's readable description.
        overrides: the training overrides (empty for the config's own values).
        seeds: the seeds with rows, sorted.
        envs: the evaluated envs, the nominal one first, then in natural order.
        env_returns: the return across seeds on each of `envs`, in that order (None without one).
        nominal_return: the return on the nominal env across seeds.
        shifted_return: the mean return over the shifted envs, one value per seed; None without any.
        retained: shifted over nominal return (ratio of means, seeds resampled independently).
        nll: the validation Gibbs NLL on the nominal env (nats per step, action units).
        certificate: the certified bound on the nominal env.
        heldout_risk: the held-out bounded risk on the nominal env.
        slug: the method page's file name, without `.html`.
    """

    source: str
    task: str
    policy: str
    config: str
    config_hash: str
    protocol_hash: str
    protocol: str
    overrides: str
    seeds: tuple[int, ...]
    envs: tuple[str, ...]
    env_returns: tuple[Estimate | None, ...]
    nominal_return: Estimate | None
    shifted_return: Estimate | None
    retained: Estimate | None
    nll: Estimate | None
    certificate: Estimate | None
    heldout_risk: Estimate | None
    slug: str

    @property
    def reference(self) -> bool:
        """Whether the rows are the reference folder's (not a user's `--against` rows)."""
        return self.source.startswith(REFERENCE_PREFIX)

    @property
    def key(self) -> tuple[str, ...]:
        """The values of `METHOD_KEYS`."""
        return (
            self.source,
            self.task,
            self.policy,
            self.config,
            self.config_hash,
            self.protocol_hash,
        )


def read_rows(reference: Path, against: Path | None = None) -> pd.DataFrame:
    """The rows of the reference folder and, optionally, a user's folder, each with its `source`.

    The reference rows get `source` = `reference:<folder>`, a user's the folder's path, as
    `leaderboard.read_many` marks them; the config, overrides and hashes are filled as text.

    Raises:
        PbviError: a missing folder or malformed file (from `leaderboard.read`), or no rows at all.
    """
    folders = [] if against is None else [against]
    frame = leaderboard.fill_legacy(leaderboard.read_many(folders, references=[reference]))
    if frame.empty:
        named = " or ".join(repr(str(f)) for f in [reference, *folders])
        raise PbviError(f"leaderboard folder {named} has no rows: expected <Task>-v<N>.csv files")
    frame = frame.copy()
    frame["config"] = frame["config"].fillna("default").astype(str)
    for column in ("overrides", "config_hash", "protocol_hash", "protocol", "env_role"):
        frame[column] = frame[column].fillna("").astype(str)
    return frame


def _aggregates(frame: pd.DataFrame) -> dict[str, dict[tuple[str, ...], Estimate]]:
    """Per site metric: (source, task, env, policy, config, config_hash, protocol_hash) -> estimate.

    The return on every env, the other metrics on the nominal env.
    """
    found: dict[str, dict[tuple[str, ...], Estimate]] = {}
    nominal = frame[frame["env"] == frame["task"]]
    for name, column in METRICS.items():
        # only the return is shown per env; the others on the nominal env (each env is its own group)
        rows = frame if name == "return" else nominal
        table = leaderboard.aggregate(rows, column, seed=BOOTSTRAP_SEED)
        found[name] = {}
        for row in table.to_dict("records"):
            value = from_aggregate(row["mean"], row["ci_low"], row["ci_high"], row["n"], row["seeds"])
            if value is not None:
                key = tuple(str(row[k]) for k in ("source", *GROUP_KEYS))
                found[name][key] = value
    return found


def _lookup(
    estimates: dict[str, dict[tuple[str, ...], Estimate]], name: str, key: tuple[str, ...], env: str
) -> Estimate | None:
    """The estimate of metric `name` on `env` of the method whose `METHOD_KEYS` values are `key`."""
    source, task, *rest = key
    return estimates[name].get((source, task, env, *rest))


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "_"


def _env_order(task: str, envs: pd.Series) -> tuple[str, ...]:
    others = sorted(set(envs) - {task}, key=natural_key)
    return (task, *others) if task in set(envs) else tuple(others)


def methods(frame: pd.DataFrame) -> list[Method]:
    """Every method of the rows, by task (natural order), reference first, then policy, config, protocol.

    Args:
        frame: rows from `read_rows`.

    Returns:
        One `Method` per group of `METHOD_KEYS`; a slug names its keys (`yours-` first for a user's rows).
    """
    estimates = _aggregates(frame)
    found = []
    for key, rows in frame.groupby(METHOD_KEYS, sort=True):
        names = tuple(str(k) for k in key)
        source, task, policy, config, config_hash, protocol_hash = names
        nominal = rows[rows["env"] == task]
        shifted = rows[rows["env"] != task]

        def at(name: str, env: str, names: tuple[str, ...] = names) -> Estimate | None:
            return _lookup(estimates, name, names, env)

        envs = _env_order(task, rows["env"])
        mine = "" if source.startswith(REFERENCE_PREFIX) else "yours-"
        found.append(
            Method(
                source=source,
                task=task,
                policy=policy,
                config=config,
                config_hash=config_hash,
                protocol_hash=protocol_hash,
                protocol=str(rows["protocol"].iloc[0]),
                overrides=str(rows["overrides"].iloc[0]),
                seeds=tuple(sorted(int(s) for s in rows["seed"].unique())),
                envs=envs,
                env_returns=tuple(at("return", env) for env in envs),
                nominal_return=at("return", task),
                shifted_return=estimate(shifted, "return_mean") if not shifted.empty else None,
                retained=ratio_estimate(shifted, nominal, "return_mean") if not shifted.empty else None,
                nll=at("nll", task),
                certificate=at("certificate", task),
                heldout_risk=at("heldout_risk", task),
                slug=_slug(f"{mine}{policy}-{config}-{config_hash}-{protocol_hash}"),
            )
        )
    found.sort(key=lambda m: (natural_key(m.task), not m.reference, m.source, m.policy, natural_key(m.config),
                              m.protocol_hash, m.config_hash))  # fmt: skip
    return found


def method_rows(frame: pd.DataFrame, method: Method) -> pd.DataFrame:
    """A method's rows, sorted by seed, then env in the method's order."""
    mask = pd.Series(True, index=frame.index)
    for column, value in zip(METHOD_KEYS, method.key, strict=True):
        mask &= frame[column].astype(str) == value
    rows = frame[mask]
    order = {env: index for index, env in enumerate(method.envs)}
    return (
        rows.assign(_env_order=rows["env"].map(order))
        .sort_values(["seed", "_env_order", "run_id"], kind="mergesort")
        .drop(columns="_env_order")
    )
