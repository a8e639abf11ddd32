"""The rows the report reads: loading a leaderboard folder, one protocol per cell, selections.

Everything here is read from the CSVs, except the shift axis of an env (its name, e.g. `torso
length`, and so which shifted envs share a panel of the generalization figure): no column holds
it, so `shift_axis` reads it from the task registry (`tasks.get_task`, package data).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pbvi_bench import leaderboard
from pbvi_bench.dmc import is_dmc
from pbvi_bench.errors import PbviError
from pbvi_bench.protocol import DEFAULT_EPISODES, VARIANT_PARTS, preference
from pbvi_bench.protocol import is_variant as protocol_is_variant
from pbvi_bench.report import paper
from pbvi_bench.tasks import get_task, shifts_of

__all__ = [
    "DMC",
    "GYMNASIUM",
    "LeftOut",
    "family_of",
    "in_family",
    "is_variant",
    "action_dims",
    "configs",
    "load",
    "nominal",
    "one_protocol",
    "original_or",
    "reference_rows",
    "select",
    "shift_axis",
    "shift_value",
    "variant_columns",
    "without_variant",
]


def load(folder: Path) -> pd.DataFrame:
    """Every row of a leaderboard folder, sorted, with empty configs, roles and overrides filled in.

    Raises:
        PbviError: a missing folder, a folder without rows or a malformed leaderboard file.
    """
    if not folder.is_dir():
        raise PbviError(
            f"leaderboard folder {str(folder)!r} does not exist (run `pbvi-bench run` to fill it)"
        )
    frame = leaderboard.fill_legacy(leaderboard.read(folder))
    if frame.empty:
        raise PbviError(
            f"leaderboard folder {str(folder)!r} has no rows: expected <Task>-v<N>.csv files written by `pbvi-bench run`"
        )
    frame = frame.copy()
    frame["config"] = frame["config"].fillna("default").astype(str)
    frame["env_role"] = frame["env_role"].fillna("").astype(str)
    frame["overrides"] = frame["overrides"].fillna("").astype(str)
    return frame.sort_values(
        ["task", "env", "policy", "config", "seed", "run_id"], kind="mergesort"
    ).reset_index(drop=True)


@dataclass(frozen=True)
class LeftOut:
    """A protocol of a (task, policy, config) that `one_protocol` left out of the report's cells.

    Attributes:
        task, policy, config: whose rows.
        overrides: the protocol's overrides (empty: the config's own values).
        protocol: the protocol's description.
        seeds: its number of seeds.
        same_overrides: whether the kept protocol has the same overrides (so only the protocol tells them apart).
    """

    task: str
    policy: str
    config: str
    overrides: str
    protocol: str
    seeds: int
    same_overrides: bool


def variant_columns(rows: pd.DataFrame) -> pd.DataFrame:
    """Each row's variant of the experiment, read from its protocol: `demos` (the first k training
    episodes; 0: all of them) and `inertia` (`recomputed`, the default, or `kept`)."""
    text = rows["protocol"].astype(str)
    demos = pd.to_numeric(text.str.extract(r";demos=(\d+)", expand=False), errors="coerce")
    inertia = text.str.extract(r";inertia=(\w+)", expand=False)
    return pd.DataFrame(
        {"demos": demos.fillna(0).astype(int), "inertia": inertia.fillna("recomputed")}, index=rows.index
    )


def without_variant(rows: pd.DataFrame) -> pd.Series:
    """Each row's protocol less its variant's values (`;demos=k`, `;inertia=...`): the protocol a variant's
    rows share with the reference rows they are paired with."""
    return rows["protocol"].astype(str).str.replace(VARIANT_PARTS, "", regex=True)


def reference_rows(
    rows: pd.DataFrame, *, demos: int | None = None, inertia: str | None = None
) -> pd.DataFrame:
    """The rows scored under the reference protocol's episodes (`protocol.DEFAULT_EPISODES`) with the
    config's own values (no overrides); of the variant `demos` and `inertia` (`variant_columns`) when given."""
    keep = (pd.to_numeric(rows["episodes"], errors="coerce") == DEFAULT_EPISODES) & (
        rows["overrides"].astype(str) == ""
    )
    variant = variant_columns(rows)
    if demos is not None:
        keep &= variant["demos"] == demos
    if inertia is not None:
        keep &= variant["inertia"] == inertia
    return rows[keep]


def is_variant(rows: pd.DataFrame) -> pd.Series:
    """Rows of a variant of the experiment (`demos=k` training, `inertia=kept` physics): never a default
    cell (`protocol.is_variant` of each row's protocol)."""
    return rows["protocol"].astype(str).map(protocol_is_variant).astype(bool)


def paper_shifts(task: str) -> list[str]:
    """The task's paper shifts (its modified tasks of the paper, `role == "paper-shift"`), by id."""
    return sorted(env.id for env in shifts_of(task) if env.role == "paper-shift")


def _preference(item: tuple[object, pd.DataFrame]) -> tuple:
    """`protocol.preference` of one protocol's rows: it covers the task's paper shifts (a certificate's
    grid scores the nominal env alone: it must not stand in for the one whose cells hold the modified
    return), its seeds are all it has; on a full tie, by its (config hash, protocol hash)."""
    key, rows = item
    return (
        *preference(
            str(rows["protocol"].iloc[0]),
            covers=set(paper_shifts(str(rows["task"].iloc[0]))) <= set(rows["env"]),
            seeds=int(rows["seed"].nunique()),
            episodes=pd.to_numeric(rows["episodes"], errors="coerce").tolist(),
            overrides=str(rows["overrides"].iloc[0]),
        ),
        str(key),
    )


def one_protocol(frame: pd.DataFrame) -> tuple[pd.DataFrame, list[LeftOut]]:
    """Keep one protocol (config hash and protocol hash) per (task, policy, config), so no cell pools two.

    The kept one is first by `protocol.preference`, the rule the score matrices keep theirs by: a
    variant's rows (`is_variant`) only where nothing else is; then one that scores the task's paper
    shifts (a nominal-only grid, a certificate's, keeps no cell of the modified env from the rows
    that have one); then the reference protocol's where it has rows, else the one with most seeds.

    Returns:
        The kept rows, in their order, and the protocols left out, by (task, policy, config).
    """
    kept, left_out = [], []
    for (task, policy, config), rows in frame.groupby(["task", "policy", "config"], sort=True):
        protocols = sorted(
            rows.groupby(["config_hash", "protocol_hash"], sort=True, dropna=False), key=_preference
        )
        best = protocols[0][1]
        kept.append(best)
        for _, dropped in protocols[1:]:
            overrides = dropped["overrides"].iloc[0]
            left_out.append(
                LeftOut(
                    task=task,
                    policy=policy,
                    config=config,
                    overrides=overrides,
                    protocol=str(dropped["protocol"].iloc[0]),
                    seeds=int(dropped["seed"].nunique()),
                    same_overrides=overrides == best["overrides"].iloc[0],
                )
            )
    return pd.concat(kept).sort_index(), left_out


def select(frame: pd.DataFrame, **equal: object) -> pd.DataFrame:
    """The rows whose columns equal the given values, e.g. `select(frame, policy="bvi")`."""
    mask = np.ones(len(frame), dtype=bool)
    for column, value in equal.items():
        mask &= (frame[column] == value).to_numpy()
    return frame[mask]


def configs(frame: pd.DataFrame, policy: str) -> list[str]:
    """The configs of `policy` among the rows, sorted."""
    return sorted(select(frame, policy=policy)["config"].unique())


def original_or(frame: pd.DataFrame, task: str, env: str) -> pd.DataFrame:
    """The rows of `task` on its nominal env or on the modified env `env`."""
    return frame[(frame["task"] == task) & frame["env"].isin([task, env])]


def nominal(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows evaluated on their task's nominal env."""
    return frame[frame["env"] == frame["task"]]


def action_dims(frame: pd.DataFrame, task: str) -> int | None:
    """The action dims of a task: the most common length of its rows' `nll_gibbs_per_dim`, else `paper.ACTION_DIMS`."""
    lengths = Counter(
        len(str(text).split(";")) for text in select(frame, task=task)["nll_gibbs_per_dim"].dropna()
    )
    if lengths:
        return sorted(lengths.items(), key=lambda item: (-item[1], item[0]))[0][0]
    return paper.ACTION_DIMS.get(task)


def shift_axis(env: str, task: str) -> str | None:
    """The registered shift axis of an env; None for the nominal env or an env unknown to the registry."""
    if env == task:
        return None
    try:
        return get_task(env).shift_axis or None
    except PbviError:
        return None


def shift_value(rows: pd.DataFrame) -> float:
    """The rows' `shift_value` (a column of every row); 1, the nominal value, where it is empty."""
    values = rows["shift_value"].dropna()
    return float(values.iloc[0]) if not values.empty else 1.0


GYMNASIUM = "Gymnasium MuJoCo"
DMC = "DeepMind Control Suite"


def family_of(task: str) -> str:
    """`GYMNASIUM` or `DMC`: the physics family of a task (read from the task registry)."""
    try:
        return DMC if is_dmc(get_task(task).base_env) else GYMNASIUM
    except PbviError:
        return GYMNASIUM


def in_family(frame: pd.DataFrame, family: str) -> pd.DataFrame:
    """The rows whose task belongs to `family`."""
    return frame[np.array([family_of(task) == family for task in frame["task"]], dtype=bool)]
