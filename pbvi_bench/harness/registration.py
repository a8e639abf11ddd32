"""A pbb run's pre-registration: its candidate file, the K it pays, and whether its config is the rule's choice.

A pbb run names a candidate file (`RunSpec.candidates`; default: the task's committed
`baselines/candidates/<task>.toml`). Its SHA-256 enters the run's protocol (`candidates=`) and
its K the objective and the certificate (`num_candidates`). The row's certificate is valid only
when all of these hold; otherwise `cert_valid` is false and `cert_invalid_reason` says which:

- the task has a candidate file, and the run's is the task's committed one, byte for byte (the
  file at the checkout's HEAD; outside a git checkout, the installed file is the release's);
- the run's config (with its `--set` values), loss and Monte-Carlo step are one of its candidates;
- that candidate is the rule's choice on the run's training split (`pbb_select.select_candidate`).
  A config given by hand is valid when it equals the rule's choice: it is then the same run. One
  picked otherwise, by its own certificate or another row's, is not.

The rule's choice is computed once per candidate file, training data, protocol and commit, and
kept in `<out>/selections/` (not for a checkout with uncommitted changes).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pbvi_bench import __version__
from pbvi_bench.bounded_loss import BoundedNLL
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.harness.scoring import CERT_SEED
from pbvi_bench.harness.spec import RunSpec, candidate_file
from pbvi_bench.policies.identity import PolicyIdentity
from pbvi_bench.policies.pbb_candidates import CandidateFile, candidates_path, loss_label
from pbvi_bench.policies.pbb_select import Selection, select_candidate
from pbvi_bench.provenance import committed_bytes, git_commit

__all__ = [
    "SELECTIONS_FOLDER",
    "Registration",
    "changed_reason",
    "checkpoint_reasons",
    "register",
    "rule_choice",
]

SELECTIONS_FOLDER = "selections"
"""The rule's choices, under a run's `out_dir`, one JSON file per content key."""


@dataclass(frozen=True)
class Registration:
    """What a run's pbb certificate was chosen from, and why it is not pre-registered where it is not.

    Attributes:
        candidates: the run's candidate file; None for other policies and for a task without one.
        index: the candidate the run is (its position in the file); None when it is none of them.
        selection: the rule's choice on the run's training split; None where it was not needed.
        reasons: why the certificate is not pre-registered, one line each without commas or
            semicolons (`cert_invalid_reason` joins them); empty when it is.
    """

    candidates: CandidateFile | None = None
    index: int | None = None
    selection: Selection | None = None
    reasons: tuple[str, ...] = ()

    @property
    def num_candidates(self) -> int:
        """K, the candidates the certificate pays ln K for: the file's, 1 without one."""
        return 1 if self.candidates is None else self.candidates.num_candidates

    def record(self) -> dict[str, Any] | None:
        """The `run.json` / `metrics.json` record: the file, its hash and K, the candidate, the choice, the reasons."""
        if self.candidates is None and not self.reasons:
            return None
        candidates = self.candidates
        return {
            "candidates": None if candidates is None else str(candidates.path),
            "sha256": None if candidates is None else candidates.sha256,
            "num_candidates": self.num_candidates,
            "index": self.index,
            "selection": None if self.selection is None else self.selection.to_dict(),
            "reasons": list(self.reasons),
        }


def register(spec: RunSpec, identity: PolicyIdentity, train: Demonstrations | None) -> Registration:
    """The registration of a run: its candidate file and K, and why its certificate is not pre-registered.

    For a policy other than pbb: an empty `Registration` (nothing to pay, nothing to say).

    Raises:
        PbviError: a candidate file that `read_candidates` refuses, or whose `seed` is the
            certificate's Monte-Carlo seed `CERT_SEED`.
    """
    if identity.build != "pbb":
        return Registration()
    candidates = candidate_file(spec, identity)
    if candidates is None:
        return Registration(
            reasons=(
                f"no candidate file for {spec.task_id} (baselines/candidates/): its config was not pre-registered",
            )
        )
    if candidates.seed == CERT_SEED:
        raise PbviError(
            f"{candidates.path}: seed = {CERT_SEED} is the seed of the certificate's Monte-Carlo networks; the "
            "choice's priors must draw from another"
        )
    reasons = []
    changed = changed_reason(spec.task_id, candidates)
    if changed:
        reasons.append(changed)
    index = candidates.index_of(identity.config, spec.loss, spec.monte_carlo, quick=spec.quick)
    name = candidates.path.name
    if index is None:
        reasons.append(f"{_run_label(identity, spec.loss, spec.monte_carlo)} is not a candidate of {name}")
    if train is None:
        reasons.append(f"no training split for the rule's choice among the candidates of {name}")
    if reasons:
        return Registration(candidates, index, None, tuple(reasons))
    selection = rule_choice(
        candidates, train, spec.loss, spec.monte_carlo, quick=spec.quick, demos=spec.demos,
        out_dir=Path(spec.out_dir), progress=spec.progress,
    )  # fmt: skip
    if selection.chosen != index:
        chosen = candidates.candidates[selection.chosen].label()
        reasons.append(f"not the rule's choice on {name}: it chose candidates[{selection.chosen}] {chosen}")
    return Registration(candidates, index, selection, tuple(reasons))


def checkpoint_reasons(policy: Any, registration: Registration) -> list[str]:
    """Why a loaded pbb checkpoint's certificate is not its run's: it pays ln K for another K."""
    paid = getattr(policy, "num_candidates", None)
    if registration.candidates is None or paid is None or paid == registration.num_candidates:
        return []
    return [
        f"the checkpoint pays ln K for K = {paid} but {registration.candidates.path.name} has {registration.num_candidates}"
    ]


def rule_choice(
    candidates: CandidateFile,
    train: Demonstrations,
    loss: BoundedNLL,
    monte_carlo: str,
    *,
    quick: bool,
    demos: int,
    out_dir: Path,
    progress: bool,
) -> Selection:
    """`select_candidate` on the run's training split, kept in `out_dir/selections/` by content.

    The key is the candidate file's and the training data's SHA-256, the protocol's loss,
    Monte-Carlo step, `--quick` and `--demos`, and the commit and version: a checkout with
    uncommitted changes, or data without a recorded checksum, computes the choice every time.
    """
    path = _cache_path(candidates, train, loss, monte_carlo, quick=quick, demos=demos, out_dir=out_dir)
    if path is not None and path.is_file():
        try:
            return Selection.from_dict(json.loads(path.read_text()))
        except (json.JSONDecodeError, KeyError, TypeError):
            pass  # a damaged file is computed again and replaced
    selection = select_candidate(candidates, train, loss, monte_carlo, quick=quick, progress=progress)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        partial.write_text(json.dumps(selection.to_dict(), indent=2) + "\n")
        partial.replace(path)
    return selection


def _cache_path(
    candidates: CandidateFile,
    train: Demonstrations,
    loss: BoundedNLL,
    monte_carlo: str,
    *,
    quick: bool,
    demos: int,
    out_dir: Path,
) -> Path | None:
    commit = git_commit()
    data = train.metadata.get("sha256")
    if commit.endswith("+dirty") or not data:
        return None
    key = {
        "candidates": candidates.sha256, "data": data, "demos": demos, "quick": quick, "monte_carlo": monte_carlo,
        "loss": [loss.sigma_min, loss.sigma_max, loss.z_max], "commit": commit, "version": __version__,
    }  # fmt: skip
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return out_dir / SELECTIONS_FOLDER / f"{candidates.task_id.split('/', 1)[-1]}-{digest}.json"


def changed_reason(task_id: str, candidates: CandidateFile) -> str | None:
    """Why a candidate file is not the task's committed one (one line); None when it is, byte for byte."""
    committed = candidates_path(task_id)
    if not committed.is_file():
        return f"{task_id} has no committed candidate file: {candidates.path.name} was not pre-registered"
    if git_commit() == "unknown":
        expected = committed.read_bytes()  # an installed release: its file is the registered one
    else:
        expected = committed_bytes(committed)
        if expected is None:
            return f"{committed.name} is not committed: a candidate file that is not was not pre-registered"
    sha256 = hashlib.sha256(expected).hexdigest()
    if sha256 != candidates.sha256:
        return (
            f"candidate file {candidates.path.name} (sha256 {candidates.short_sha256}) is not the committed "
            f"{committed.name} (sha256 {sha256[:12]})"
        )
    return None


def _run_label(identity: PolicyIdentity, loss: BoundedNLL, monte_carlo: str) -> str:
    overrides = identity.overrides.replace(";", " ")
    config = identity.config_name + (f" with {overrides}" if overrides else "")
    return f"config {config} on the {loss_label(loss)} loss with the {monte_carlo} step"
