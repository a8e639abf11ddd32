"""The front page's claims: the paper's claims with their verdicts on the reference rows, one line each.

The only module of the site that reads `report.claims`: it calls the public verdict functions
(`bound_always_holds`, `beats_dnn_everywhere`, `emphasis_learns_everywhere`) on the rows the
report judges (`frames.one_protocol`: per (task, policy, config) the protocol `protocol.preference` keeps)
and turns each `ClaimVerdict` into a `ClaimLine` from its fields alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pbvi_bench.report import claims, frames
from pbvi_bench.report.claims import ClaimVerdict, Evidence
from pbvi_bench.report.text import count, format_estimate, format_paired, short

__all__ = ["ClaimLine", "claim_lines"]


@dataclass(frozen=True)
class ClaimLine:
    """One claim as the front page shows it.

    Attributes:
        table: the paper's table that makes the claim.
        claim: the claim's words.
        where: where it was checked (a task or env, or `every task`).
        verdict: `held` or `did not hold` (Tables 1 and 3), `reproduced`, `contradicted` or
            `inconclusive` (Table 2), or `not tested`.
        evidence: the measurements behind it, as text.
        task: the nominal task it speaks of (its page is linked); None for every task.
    """

    table: int
    claim: str
    where: str
    verdict: str
    evidence: str
    task: str | None


def _evidence_text(item: Evidence) -> str:
    if item.estimate is not None:
        return f"{item.policy} {item.config} {item.column} {format_estimate(item.estimate)}"
    if item.rows:
        return f"{item.policy} {item.config}: {item.failed} of {count(item.rows, 'row')} failed"
    return f"{item.policy} {item.config}: no {item.column}"


def _line(verdict: ClaimVerdict) -> ClaimLine:
    scope = verdict.scope
    if scope.env is not None and scope.env != scope.task:
        where = short(scope.env)
    elif scope.task is not None:
        where = short(scope.task)
    else:
        where = "every task"
    if verdict.reason:
        # Table 2: the paired difference and why it decides what it decides
        difference = (
            f"bvi {scope.configs[0]} − dnn {format_paired(verdict.difference)}; "
            if verdict.difference
            else ""
        )
        evidence = difference + verdict.reason
    elif verdict.evidence:
        evidence = "; ".join(_evidence_text(item) for item in verdict.evidence)
    else:
        # a summing-up verdict: how its parts came out
        outcomes = sorted({part.verdict for part in verdict.parts})
        evidence = "; ".join(
            f"{sum(part.verdict == o for part in verdict.parts)} of {len(verdict.parts)} {o}"
            for o in outcomes
        )
    return ClaimLine(verdict.table, verdict.claim, where, verdict.verdict, evidence, scope.task)


def claim_lines(reference: Path) -> list[ClaimLine]:
    """The claims of the paper's Tables 1-3 checked on a reference folder's rows, in the report's order.

    Table 1's claim is one line over every task (with its parts' tally); Tables 2 and 3 give one
    line per modified env and per task.

    Raises:
        PbviError: a missing folder, a folder without rows or a malformed file.
    """
    frame, _ = frames.one_protocol(frames.load(reference))
    verdicts = [
        claims.bound_always_holds(frame),
        *claims.beats_dnn_everywhere(frame),
        *claims.emphasis_learns_everywhere(frame),
    ]
    return [_line(verdict) for verdict in verdicts]
