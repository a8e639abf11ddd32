"""`pbb`'s candidate files: every candidate a certificate on a task may be chosen from, committed.

A task's candidate file, `baselines/candidates/<task>.toml` (`candidates_path`), lists each
candidate as one `[[candidates]]` table: a named config of `baselines/policies/pbb.toml`, its
overrides `set` (σ_P, `prior_std`, always among them), and the bounded loss and Monte-Carlo step
it is certified with. K is the number of those tables, counted here (`CandidateFile.num_candidates`),
never written in the file; the objective and the certificate pay ln K, the union bound over all K.
The file's `seed` seeds the priors of the choice among the candidates (`pbb_select`).

    task = "pbvi/Swimmer-v0"
    seed = 0

    [[candidates]]
    config = "f-quad-prior-50"
    set = { prior_std = 0.003 }
    loss = "expert-calibrated"
    monte_carlo = "bernstein"

A run is a candidate when its config resolves to the candidate's (`PolicyIdentity.config`: the
named config with the overrides, `--quick`'s epochs applied to both) and its protocol's loss and
Monte-Carlo step are the candidate's (`CandidateFile.index_of`).
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pbvi_bench
from pbvi_bench import bounds
from pbvi_bench.bounded_loss import LOSSES, BoundedNLL
from pbvi_bench.checks import check_choice, check_integer
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.protocol import loss_text
from pbvi_bench.tasks import get_task

__all__ = ["CANDIDATES_DIR", "Candidate", "CandidateFile", "candidates_path", "loss_label", "read_candidates"]

CANDIDATES_DIR = (Path(pbvi_bench.__file__).parent / "baseline_configs").resolve() / "candidates"
"""The committed candidate files, one per task with pbb reference rows (`baselines/candidates/`)."""
FILE_KEYS = ("task", "seed", "candidates")
CANDIDATE_KEYS = ("config", "set", "loss", "monte_carlo")


def loss_label(loss: BoundedNLL) -> str:
    """A bounded loss's name in `LOSSES` (`expert-calibrated`), else its clamps as the protocol writes them."""
    for name, named in LOSSES.items():
        if named == loss:
            return name
    return loss_text((loss.sigma_min, loss.sigma_max, loss.z_max))


def candidates_path(task_id: str) -> Path:
    """`pbvi/Swimmer-v0` -> `baselines/candidates/Swimmer-v0.toml` (it may not exist)."""
    return CANDIDATES_DIR / f"{task_id.split('/', 1)[-1]}.toml"


@dataclass(frozen=True)
class Candidate:
    """One candidate: a pbb run's config and protocol choices, apart from its seed.

    Attributes:
        config: a named config of `baselines/policies/pbb.toml`.
        overrides: the config keys set on it (`set`), `prior_std` among them.
        loss: the bounded loss it is certified with, a name in `bounded_loss.LOSSES`.
        monte_carlo: the certificate's Monte-Carlo step, one of `bounds.MONTE_CARLO_STEPS`.
    """

    config: str
    overrides: dict[str, Any] = field(default_factory=dict)
    loss: str = "default"
    monte_carlo: str = "kl"

    def label(self) -> str:
        """`f-quad-prior-50 prior_std=0.003 posterior_lr=0.0001`: the config and its overrides, in file order."""
        return " ".join([self.config, *(f"{key}={value}" for key, value in self.overrides.items())])

    def run_arguments(self, task_id: str) -> list[str]:
        """The `pbvi-bench run` arguments that run this candidate on `task_id` (add the seeds and episodes)."""
        sets = [item for key, value in self.overrides.items() for item in ("--set", f"{key}={_text(value)}")]
        return [
            "--task", task_id, "--policy", "pbb", "--config", self.config, *sets,
            "--loss", self.loss, "--monte-carlo", self.monte_carlo,
        ]  # fmt: skip


def _text(value: Any) -> str:
    """A `--set` value as the command line parses it back (JSON for everything but plain strings)."""
    return value if isinstance(value, str) else json.dumps(value)


@dataclass(frozen=True)
class CandidateFile:
    """A parsed, checked candidate file.

    Attributes:
        path: the file.
        task_id: the task whose training episodes its certificates speak of.
        seed: the seed of the priors the choice among the candidates trains (`pbb_select`).
        candidates: the candidates, in file order (the choice's tie-break).
        sha256: the SHA-256 of the file's bytes (64 hex), comments included.
    """

    path: Path
    task_id: str
    seed: int
    candidates: tuple[Candidate, ...]
    sha256: str

    @property
    def num_candidates(self) -> int:
        """K: the number of candidates in the file."""
        return len(self.candidates)

    @property
    def union_kl(self) -> float:
        """ln K, what a certificate under this file adds to KL(Q ‖ P)."""
        return math.log(self.num_candidates)

    @property
    def short_sha256(self) -> str:
        """The first 12 hex digits of `sha256`: the protocol's `candidates`."""
        return self.sha256[:12]

    def resolved_configs(self, *, quick: bool = False) -> list[dict[str, Any]]:
        """Each candidate's config as a run's identity resolves it (`learner_identity`; `quick`: `--quick`'s epochs)."""
        return [_resolved(self.task_id, candidate, quick=quick) for candidate in self.candidates]

    def index_of(
        self, config: Mapping[str, Any], loss: BoundedNLL, monte_carlo: str, *, quick: bool = False
    ) -> int | None:
        """The position of the candidate a run is, or None when it is none of them.

        Args:
            config: the run's resolved config (`PolicyIdentity.config`, without the seed).
            loss: the run's bounded loss.
            monte_carlo: the run's Monte-Carlo step.
            quick: the run is `--quick` (its epochs, and the candidates', are capped alike).
        """
        wanted = _canonical(config)
        for index, resolved in enumerate(self.resolved_configs(quick=quick)):
            if _canonical(resolved) == wanted and self.matches_protocol(index, loss, monte_carlo):
                return index
        return None

    def matches_protocol(self, index: int, loss: BoundedNLL, monte_carlo: str) -> bool:
        """Whether candidate `index` is certified with this loss and Monte-Carlo step."""
        candidate = self.candidates[index]
        return LOSSES[candidate.loss] == loss and candidate.monte_carlo == monte_carlo


def _canonical(config: Mapping[str, Any]) -> str:
    """One text per config value set: `epochs=5000` equals 5000, a tuple its list (as identities compare)."""
    return json.dumps({k: v for k, v in config.items() if k != "seed"}, sort_keys=True, default=str)


def _resolved(task_id: str, candidate: Candidate, *, quick: bool) -> dict[str, Any]:
    from pbvi_bench.policies.identity import learner_identity  # identity imports the policies package

    return learner_identity(task_id, "pbb", candidate.config, dict(candidate.overrides), quick=quick).config


def _named_configs() -> list[str]:
    from pbvi_bench import policies  # the package imports this module's siblings

    return sorted(tomllib.loads(policies.config_path("pbb").read_text()).get("configs", {}))


def read_candidates(path: str | Path, task_id: str | None = None) -> CandidateFile:
    """Parse and check a candidate file; every error is one line naming the file and the key.

    Args:
        path: the TOML file.
        task_id: the run's task; the file must register that task's candidates.

    Returns:
        The `CandidateFile`.

    Raises:
        PbviError: a missing or unreadable file, an unknown or missing key, a bad value, a
            candidate whose config does not resolve, a repeated candidate, or a file of another task.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise PbviError(f"candidate file {name!r} does not exist")
    raw = path.read_bytes()
    try:
        values = tomllib.loads(raw.decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise PbviError(f"candidate file {name!r} is not valid TOML: {error}") from None
    for key in values:
        if key not in FILE_KEYS:
            raise unknown_name(f"key in candidate file {name!r}:", key, FILE_KEYS)
    for key in FILE_KEYS:
        if key not in values:
            raise PbviError(f"candidate file {name!r} has no {key!r}; it needs {', '.join(FILE_KEYS)}")
    file_task = values["task"]
    if not isinstance(file_task, str):
        raise PbviError(f"{name}: task must be a task id like 'pbvi/Swimmer-v0', got {file_task!r}")
    _prefixed(name, "task", lambda: get_task(file_task))
    if task_id is not None and file_task != task_id:
        raise PbviError(f"{name}: task is {file_task!r}, not the run's task {task_id!r}")
    seed = _prefixed(name, "seed", lambda: check_integer("seed", values["seed"], minimum=0))
    entries = values["candidates"]
    if not isinstance(entries, list) or not entries or not all(isinstance(e, dict) for e in entries):
        raise PbviError(
            f"{name}: candidates must be a non-empty array of tables ([[candidates]]), got {entries!r}"
        )
    candidates = tuple(_candidate(name, index, entry) for index, entry in enumerate(entries))
    checked = CandidateFile(path, file_task, seed, candidates, hashlib.sha256(raw).hexdigest())
    seen: dict[str, int] = {}
    for index, (candidate, resolved) in enumerate(zip(candidates, _all_resolved(name, checked), strict=True)):
        key = json.dumps([_canonical(resolved), candidate.loss, candidate.monte_carlo])
        if key in seen:
            raise PbviError(
                f"{name}: candidates[{index}] ({candidate.label()}) repeats candidates[{seen[key]}]; "
                "each candidate is listed once"
            )
        seen[key] = index
    return checked


def _all_resolved(name: str, candidates: CandidateFile) -> list[dict[str, Any]]:
    resolved = []
    for index, candidate in enumerate(candidates.candidates):
        where = f"candidates[{index}] ({candidate.config})"
        resolved.append(
            _prefixed(name, where, lambda c=candidate: _resolved(candidates.task_id, c, quick=False))
        )
    return resolved


def _candidate(name: str, index: int, entry: dict[str, Any]) -> Candidate:
    where = f"candidates[{index}]"
    for key in entry:
        if key not in CANDIDATE_KEYS:
            raise unknown_name(f"key in {name}: {where}:", key, CANDIDATE_KEYS)
    missing = [key for key in CANDIDATE_KEYS if key not in entry]
    if missing:
        raise PbviError(
            f"{name}: {where} has no {missing[0]!r}; each candidate names {', '.join(CANDIDATE_KEYS)}"
        )
    config = entry["config"]
    named = _named_configs()
    if config not in named:
        raise unknown_name(f"pbb config in {name}: {where}:", config, named)
    overrides = entry["set"]
    if not isinstance(overrides, dict) or "prior_std" not in overrides:
        raise PbviError(
            f"{name}: {where}.set must be a table of pbb config keys with prior_std (sigma_P), got {overrides!r}"
        )
    if "seed" in overrides:
        raise PbviError(
            f"{name}: {where}.set holds seed; a candidate is every seed of its config, so it sets none"
        )
    loss = _prefixed(name, f"{where}.loss", lambda: check_choice("loss", entry["loss"], LOSSES))
    monte_carlo = _prefixed(
        name,
        f"{where}.monte_carlo",
        lambda: check_choice("monte_carlo", entry["monte_carlo"], bounds.MONTE_CARLO_STEPS),
    )
    return Candidate(config=config, overrides=dict(overrides), loss=loss, monte_carlo=monte_carlo)


def _prefixed(name: str, where: str, check: Any) -> Any:
    """`check()`, its `PbviError` re-raised as one line that names the file and the key."""
    try:
        return check()
    except PbviError as error:
        raise type(error)(f"{name}: {where}: {error}") from None
