"""Table 2 under the original code's ways, alone and together: which of them bring the paper's result back.

Each `Way` is one variant of the experiment (its training demonstrations, the shifted bodies'
inertia, the bvi and dnn configs compared); its rows are judged on each modified env of Table 2 by
`claims.judged`, the headline's rule: bvi − dnn paired seed by seed and episode by episode, under
one protocol, against the paper's difference. Only rows of the reference protocol's episodes
(`protocol.DEFAULT_EPISODES`) and without overrides count. The expert, which no way trains, gives
its retained fraction on the way's physics to the ways with fewer demonstrations too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from pbvi_bench.report import claims, paper
from pbvi_bench.report.claims import ClaimVerdict
from pbvi_bench.report.frames import reference_rows
from pbvi_bench.report.sentences import retained_cells
from pbvi_bench.report.text import DASH, format_paired, markdown, short

__all__ = ["WAYS", "Way", "bringing_back", "judge_ways", "variants_line", "variants_section", "way_verdicts"]


@dataclass(frozen=True)
class Way:
    """One variant of Table 2's experiment.

    Attributes:
        name: what it changes, as the report says it.
        demos: training demonstrations (the first k episodes; 0: all 10).
        inertia: the shifted bodies' inertia, `recomputed` (here) or `kept` (the original code).
        bvi: the bvi config compared.
        dnn: the dnn config it is compared with.
    """

    name: str
    demos: int = 0
    inertia: str = "recomputed"
    bvi: str = claims.HEADLINE_CONFIG
    dnn: str = "default"


WAYS = (
    Way("as here (the headline)"),
    Way("the code's posterior (bvi original)", bvi="original"),
    Way("the code's DNN (dnn paper)", dnn="paper"),
    Way("1 demonstration", demos=1),
    Way("kept inertia", inertia="kept"),
    Way("kept inertia, 1 demonstration", demos=1, inertia="kept"),
    Way("kept inertia, 1 demonstration, the code's posterior", demos=1, inertia="kept", bvi="original"),
    Way(
        "kept inertia, 1 demonstration, the code's posterior and DNN",
        demos=1,
        inertia="kept",
        bvi="original",
        dnn="paper",
    ),
)
"""The ways judged, the headline first; the last is every one of the original code's ways run here."""


def way_verdicts(everything: pd.DataFrame, way: Way) -> list[ClaimVerdict]:
    """`way`'s verdict on each modified env of Table 2, in the paper's order.

    Args:
        everything: every leaderboard row (`frames.load`), variants included.
        way: the variant judged.
    """
    rows = reference_rows(everything, demos=way.demos, inertia=way.inertia)
    if way.demos:
        # the expert is not trained, so fewer demonstrations do not change it: its retained fraction
        # is that of its rows on the way's physics
        on_physics = reference_rows(everything, demos=0, inertia=way.inertia)
        rows = pd.concat([rows, on_physics[on_physics["policy"] == "expert"]])
    against = ("dnn", way.dnn)
    return [
        claims.judged(rows, row.task, env.env, way.bvi, row.effect, against=against)
        for row in paper.TABLE2
        for env in row.modified_envs
    ]


def judge_ways(everything: pd.DataFrame, ways: Sequence[Way] = WAYS) -> dict[Way, list[ClaimVerdict]]:
    """Each way's verdicts (`way_verdicts`), in the order of `ways`."""
    return {way: way_verdicts(everything, way) for way in ways}


def bringing_back(judged: dict[Way, list[ClaimVerdict]]) -> list[Way]:
    """The ways whose verdict is *reproduced* on every modified env of Table 2."""
    return [way for way, verdicts in judged.items() if all(v.verdict == "reproduced" for v in verdicts)]


def variants_section(judged: dict[Way, list[ClaimVerdict]]) -> list[str]:
    """The report's section: Table 2's verdict under each way, env by env, with the retained fractions."""
    records = []
    for way, verdicts in judged.items():
        for verdict in verdicts:
            d = verdict.difference
            records.append(
                {
                    "way": way.name,
                    "compared": f"bvi {way.bvi} − dnn {way.dnn}",
                    "where": short(str(verdict.scope.env)),
                    "paper": f"{verdict.paper_effect:+g}" if verdict.paper_effect is not None else DASH,
                    "here (seeds × episodes)": f"{format_paired(d)} ({d.seeds} × {d.episodes})"
                    if d
                    else DASH,
                    "verdict": verdict.verdict,
                    "retained (modified / nominal)": retained_cells(verdict) or DASH,
                }
            )
    return [
        "",
        "## The original code's ways, alone and together",
        "",
        "Table 2's claim under each of the original code's ways that differ from this experiment: its "
        "demonstrations (`--demos 1`), its physics on the shifted bodies (`--inertia kept`), its posterior "
        "(bvi `original`) and its DNN (dnn `paper`: the time feature and the lowest-minibatch-MSE weights). The "
        "rule is the headline's: bvi − dnn paired by seed and episode under one protocol, against the paper's "
        "difference. `not tested`: the way's rows are not in the leaderboard yet.",
        "",
        markdown(records, list(records[0])),
        "",
        variants_line(judged),
    ]


def variants_line(judged: dict[Way, list[ClaimVerdict]]) -> str:
    """One line for the first screen: which ways bring Table 2 back on every modified env, and where else one does."""
    tested = {way: verdicts for way, verdicts in judged.items() if any(v.difference for v in verdicts)}
    if not tested:
        return "- The original code's ways: no rows yet."
    back = bringing_back(tested)
    text = f"- The original code's ways, alone and together ({len(tested)} of {len(judged)} with rows): "
    if back:
        text += "Table 2 reproduced on every env under " + "; ".join(way.name for way in back)
    else:
        text += "none reproduces Table 2 on every env"
    partly = [
        f"{way.name} ({', '.join(short(str(v.scope.env)) for v in verdicts if v.verdict == 'reproduced')})"
        for way, verdicts in tested.items()
        if way not in back and any(v.verdict == "reproduced" for v in verdicts)
    ]
    if partly:
        text += "; reproduced on some envs under " + "; ".join(partly)
    return text + "."
