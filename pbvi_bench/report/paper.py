"""The paper's numbers (Thakur et al., CoRL 2019, Tables 1-3), read from `paper.toml`.

Each row records the table and the row of the paper it came from. The paper's fixed likelihood
variance and its number of epochs are the defaults of the bvi config, read from there rather
than repeated.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from pbvi_bench.errors import PbviError
from pbvi_bench.policies import load_config

__all__ = [
    "ACTION_DIMS",
    "EMPHASIS_CONFIGS",
    "EPOCHS",
    "LIKELIHOOD_VARIANCE",
    "MARGIN_CONFIGS",
    "NLL_CONSTANT_PER_DIM",
    "PAPER_FILE",
    "TABLE1",
    "TABLE2",
    "table2_effect",
    "TABLE3",
    "BoundRow",
    "EmphasisRow",
    "ModifiedEnv",
    "PrintedBound",
    "ShiftRow",
    "likelihood_weight",
]

PAPER_FILE = Path(__file__).resolve().parent / "paper.toml"
"""The data file holding the paper's tables (package data)."""


@dataclass(frozen=True)
class PrintedBound:
    """The risk and the bound of one task under one config, as the paper prints them.

    Attributes:
        risk: l_X, λ times the validation NLL per step (z-scored actions); the NLL itself at λ = 1.
        bound: the bound (equation 8), which carries λ.
    """

    risk: float
    bound: float


@dataclass(frozen=True)
class BoundRow:
    """A row of Table 1: the validation NLL and the bound (equation 8) of one task.

    Attributes:
        table: the paper's table, `Table 1`.
        row: the row's name in that table, e.g. `Ant`.
        task: the pbvi task compared with it, e.g. `pbvi/Ant-v0`.
        nll: validation NLL per step (z-scored actions).
        bound: the paper's bound.
        c2: the supplementary material's values under C2 (λ = 10⁶), None if not printed.
        c3: the same under C3 (λ = 10¹²).
    """

    table: str
    row: str
    task: str
    nll: float
    bound: float
    c2: PrintedBound | None = None
    c3: PrintedBound | None = None

    def printed(self, config: str) -> PrintedBound | None:
        """The values printed for a config: Table 1's for C1 (its supplementary table repeats them)."""
        if config == "C1":
            return PrintedBound(self.nll, self.bound)
        return {"C2": self.c2, "C3": self.c3}.get(config)


@dataclass(frozen=True)
class ModifiedEnv:
    """A modified task the paper's Table 2 numbers are set beside, and why (ours, not the paper's)."""

    env: str
    label: str


@dataclass(frozen=True)
class ShiftRow:
    """A row of Table 2: reward of ours and of a DNN on the original and the modified task."""

    table: str
    row: str
    task: str
    modified_envs: tuple[ModifiedEnv, ...]
    ours_original: float
    ours_modified: float
    dnn_original: float
    dnn_modified: float

    @property
    def effect(self) -> float:
        """The paper's difference on the modified task: ours − DNN."""
        return self.ours_modified - self.dnn_modified

    def retained(self, policy: str) -> float:
        """The paper's modified / original return of `ours` or `dnn`."""
        if policy == "ours":
            return self.ours_modified / self.ours_original
        return self.dnn_modified / self.dnn_original


@dataclass(frozen=True)
class EmphasisRow:
    """A row of Table 3: reward under the likelihood emphases, in the order of `EMPHASIS_CONFIGS`."""

    table: str
    row: str
    task: str
    rewards: tuple[float, ...]


def _rows(data: dict[str, Any], key: str) -> list[dict[str, Any]]:
    """The rows of `[key]` (e.g. `table1`), each with its `table` (e.g. `Table 1`)."""
    table = f"Table {key.removeprefix('table')}"
    return [{"table": table, **row} for row in data[key]["rows"]]


def _bound_row(row: dict[str, Any]) -> BoundRow:
    printed = {key: PrintedBound(**row[key]) for key in ("c2", "c3") if key in row}
    return BoundRow(**{**row, **printed})


_DATA = tomllib.loads(PAPER_FILE.read_text(encoding="utf-8"))
TABLE1 = tuple(_bound_row(row) for row in _rows(_DATA, "table1"))
"""Table 1, in the paper's row order, with the supplementary material's C2 and C3 values."""
MARGIN_CONFIGS: tuple[str, ...] = tuple(_DATA["table1"]["margin_configs"])
"""The configs whose printed values have the digits for a margin (bound − l_X)/λ: C1 and C2."""
TABLE2 = tuple(
    ShiftRow(**{**row, "modified_envs": tuple(ModifiedEnv(**env) for env in row["modified_envs"])})
    for row in _rows(_DATA, "table2")
)
"""Table 2, in the paper's row order."""
TABLE3 = tuple(EmphasisRow(**{**row, "rewards": tuple(row["rewards"])}) for row in _rows(_DATA, "table3"))
"""Table 3, in the paper's row order."""
EMPHASIS_CONFIGS: tuple[str, ...] = tuple(_DATA["table3"]["configs"])
"""The bvi configs of Table 3's columns: C1, C2, C3."""
ACTION_DIMS = MappingProxyType(dict(_DATA["action_dims"]))
"""Action dims d of the paper's tasks (used where no row records `nll_gibbs_per_dim`)."""

_BVI = load_config("bvi")
LIKELIHOOD_VARIANCE = float(_BVI["likelihood_variance"])
"""The paper's fixed likelihood variance beta (z-scored actions): the bvi config's default."""
EPOCHS = int(_BVI["epochs"])
"""The paper's number of training epochs: the bvi config's default."""
NLL_CONSTANT_PER_DIM = 0.5 * math.log(2.0 * math.pi * LIKELIHOOD_VARIANCE)
"""½·ln(2π·beta) (≈ 3.2215 nats at beta = 100): the NLL per action dim of N(a | f(x), beta) at a = f(x)."""


def table2_effect(task: str) -> float | None:
    """The paper's Table 2 difference (ours − DNN on the modified task) of `task`; None for a task it did not run."""
    return next((row.effect for row in TABLE2 if row.task == task), None)


def likelihood_weight(config: str) -> float | None:
    """λ of a named bvi config (C1: 1, C2: 10⁶, C3: 10¹²), from the bvi config file; None for another name."""
    try:
        return float(load_config("bvi", None if config == "default" else config)["likelihood_weight"])
    except PbviError:
        return None
