"""The report's compact tables: one per task (policy × the five numbers a reader asks for), and the deviations.

Rendering only, like `tables`: estimates from `stats.estimate`, retained fractions from
`claims.retained`, differences from `pbvi_bench.paired`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from pbvi_bench.errors import PbviError
from pbvi_bench.paired import paired_difference
from pbvi_bench.protocol import loss_name
from pbvi_bench.report import claims
from pbvi_bench.report.frames import paper_shifts, reference_rows, select, without_variant
from pbvi_bench.report.stats import BOOTSTRAP_SEED, Estimate, estimate
from pbvi_bench.report.text import (
    DASH,
    format_estimate,
    format_fraction,
    format_number,
    format_paired,
    markdown,
    short,
)
from pbvi_bench.stats import natural_key

__all__ = [
    "DEVIATIONS",
    "LADDER_METHODS",
    "Deviation",
    "Measure",
    "certificate_line",
    "certificate_table",
    "deviations_section",
    "ladder_lines",
    "task_tables",
]


def _modified_env(task: str) -> str | None:
    """The task's paper-shift env (the first, by id), else None."""
    shifted = paper_shifts(task)
    return shifted[0] if shifted else None


def _task_records(frame: pd.DataFrame, task: str, modified: str | None) -> list[dict[str, object]]:
    rows = select(frame, task=task)
    records = []
    groups = rows.groupby(["policy", "config"], sort=False)
    for policy, config in sorted(groups.groups, key=lambda key: (natural_key(key[0]), natural_key(key[1]))):
        group = select(rows, policy=policy, config=config)
        nominal = group[group["env"] == task]
        if nominal.empty:
            continue
        on_modified = group[group["env"] == modified] if modified else group.iloc[:0]
        certified = nominal[pd.to_numeric(nominal["cert_bound"], errors="coerce").notna()]
        records.append(
            {
                "policy": policy,
                "config": config,
                "seeds × episodes": f"{nominal['seed'].nunique()} × {_episodes(nominal)}",
                "nominal return": format_estimate(estimate(nominal, "return_mean")),
                "modified return": format_estimate(estimate(on_modified, "return_mean")),
                "retained": format_fraction(claims.retained(frame, task, modified, policy, config))
                if modified
                else DASH,
                "validation NLL": format_estimate(estimate(nominal, "nll_predictive")),
                "certificate / held-out risk": format_estimate(
                    None if certified.empty else _per_seed_ratio(certified)
                ),
            }
        )
    return records


def _episodes(rows: pd.DataFrame) -> str:
    """The rows' episodes per env (one protocol: one number), `–` where none is recorded."""
    values = pd.to_numeric(rows["episodes"], errors="coerce").dropna()
    return str(int(values.iloc[0])) if not values.empty else DASH


def _per_seed_ratio(rows: pd.DataFrame) -> Estimate | None:
    """The per-seed ratio cert_bound / cert_risk_val, as an estimate across seeds."""
    ratios = rows.assign(
        cert_ratio=pd.to_numeric(rows["cert_bound"], errors="coerce")
        / pd.to_numeric(rows["cert_risk_val"], errors="coerce")
    )
    return estimate(ratios, "cert_ratio")


def task_tables(frame: pd.DataFrame) -> list[str]:
    """One compact table per nominal task with rows: policy × {nominal return, modified return,
    retained fraction, validation NLL, certificate / held-out risk}, each across seeds with its interval."""
    lines = [
        "",
        "## Per task",
        "",
        "One row per (policy, config) under the protocol each cell keeps (the reference protocol, 100 paired "
        "episodes per env, where it has rows); the modified env is the task's paper shift. Retained: modified / "
        "nominal return, seeds paired. Certificate / held-out risk: the per-step certified bound over the "
        "bounded risk on the validation episodes (assumes i.i.d. steps).",
    ]
    for task in sorted(frame.loc[frame["env"] == frame["task"], "task"].unique(), key=natural_key):
        modified = _modified_env(task)
        records = _task_records(frame, task, modified)
        if not records:
            continue
        lines += ["", f"### {short(task)} (modified: {short(modified) if modified else DASH})", ""]
        lines.append(markdown(records, list(records[0])))
    return lines


@dataclass(frozen=True)
class Measure:
    """A variant's rows against the reference's: the same policy on `env`, seeds and episodes paired.

    Attributes:
        task: the nominal task.
        env: the modified env the effect is measured on.
        policy: the policy of both.
        config: the variant's config.
        reference_config: the reference's config.
        demos: the variant's `demos` (0: every training episode), as in `frames.variant_columns`.
        inertia: the variant's `inertia`.
    """

    task: str
    env: str
    policy: str
    config: str
    reference_config: str
    demos: int = 0
    inertia: str = "recomputed"


@dataclass(frozen=True)
class Deviation:
    """One way this benchmark's experiment differs from the paper's (or from its original code).

    Attributes:
        name: what differs.
        paper: what the paper (or its code) did.
        here: what the reference protocol does.
        disclosed: where the project says so.
        variant: how the paper's way is run here (a config, an option), or None.
        measure: the rows whose paired difference is the measured effect; None where nothing
            here measures it.
    """

    name: str
    paper: str
    here: str
    disclosed: str
    variant: str | None = None
    measure: Measure | None = None


DEVIATIONS = (
    Deviation(
        "Swimmer's mass change",
        "supplementary table: torso length 4 and a 28 kg mid segment; the code applied the length only",
        "SwimmerHeavy-v0 applies both, SwimmerLongTorso-v0 the length only",
        "tasks/SwimmerHeavy.toml, README (Environments)",
        "pbvi/SwimmerLongTorso-v0",
    ),
    Deviation(
        "M Monte-Carlo samples",
        "the code's M 'samples' were M separately parameterized posteriors (an ensemble)",
        "M samples of one posterior, as the paper's equations",
        "baseline_configs/policies/bvi.toml",
        "bvi config `original`",
        Measure("pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0", "bvi", "original", "C3"),
    ),
    Deviation(
        "Validation NLL",
        "at the learner's own states, labelled with the demonstrator's sampled actions",
        "at the demonstrator's states of held-out validation episodes",
        "README (Metrics)",
    ),
    Deviation(
        "Time feature",
        "the code appends t·1e-3 to the state of both learners",
        "no time feature",
        "baseline_configs/policies/bvi.toml",
        "dnn config `paper` (with the checkpoint below)",
        Measure("pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0", "dnn", "paper", "default"),
    ),
    Deviation(
        "Checkpoint",
        "the code restores the lowest-minibatch-MSE checkpoint",
        "the last epoch's weights",
        "this table",
        "dnn config `paper` (with the time feature above)",
        Measure("pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0", "dnn", "paper", "default"),
    ),
    Deviation(
        "Shifted bodies' inertia",
        "the code sets body_mass at run time: the inertia stays the nominal body's",
        "MuJoCo recomputes the inertia of an edited body",
        "pbvi_bench/envs.py",
        "`--inertia kept`",
        Measure(
            "pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0", "dnn", "default", "default", inertia="kept"
        ),
    ),
    Deviation(
        "Demonstrations",
        "the code's default (`-pbn`) trains on 1 episode",
        "10 training episodes",
        "README (Demonstrations)",
        "`--demos 1`",
        Measure("pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0", "dnn", "default", "default", demos=1),
    ),
    Deviation(
        "Evaluation episodes",
        "10 rollouts",
        "100 rollouts per env, the same resets for every policy",
        "this report's first screen",
    ),
)
"""The deviations a reader must know of, in the order of the experiment."""


def _variant_effect(everything: pd.DataFrame, measure: Measure) -> str:
    """The paired difference on the modified env: the variant's rows minus the reference's, both under the
    reference protocol (`frames.reference_rows`: its episodes, no overrides) and the same protocol but for
    the variant's own values (`frames.without_variant`), or `no rows yet`."""
    rows = select(everything, task=measure.task, env=measure.env, policy=measure.policy)
    ours = reference_rows(rows, demos=measure.demos, inertia=measure.inertia)
    ours = ours[ours["config"] == measure.config]
    reference = reference_rows(rows, demos=0, inertia="recomputed")
    reference = reference[reference["config"] == measure.reference_config]
    ours_base, reference_base = without_variant(ours), without_variant(reference)
    for protocol in sorted(set(ours_base) & set(reference_base)):
        pair = claims.on_common_seeds(
            claims.returns_matrix(ours[ours_base == protocol]),
            claims.returns_matrix(reference[reference_base == protocol]),
        )
        if pair is not None:
            effect = paired_difference(*pair, seed=BOOTSTRAP_SEED)
            return f"{format_paired(effect)} on {short(measure.env)} ({effect.seeds} × {effect.episodes})"
    return "no rows yet"


def deviations_section(everything: pd.DataFrame) -> list[str]:
    """The deviations table: paper vs here, where it is disclosed, and its measured effect where rows measure it."""
    records = [
        {
            "what": item.name,
            "paper (or its code)": item.paper,
            "here": item.here,
            "disclosed in": item.disclosed,
            "the paper's way, here": item.variant or DASH,
            "measured effect on the return": _variant_effect(everything, item.measure)
            if item.measure
            else DASH,
        }
        for item in DEVIATIONS
    ]
    return [
        "",
        "## Deviations from the paper",
        "",
        "Each difference between this experiment and the paper's (or its original code's), and its effect where "
        "rows measure it: the variant's return minus the reference's on the modified env, same policy, seeds and "
        "episodes paired.",
        "",
        markdown(records, list(records[0])),
    ]


LADDER_METHODS = ("bvi C3", "dnn default", "expert default")
"""The methods whose aggregate over a family's shifts the first screen gives (the headline's pair and the expert)."""


def ladder_lines(frame: pd.DataFrame, tasks: Sequence[str]) -> list[str]:
    """Per task, over all its shifted envs (paper shifts and ladder levels): the IQM of the
    expert-normalized score of bvi C3, dnn and the expert, and P(bvi C3 > dnn), each with rliable's
    stratified-bootstrap 95% interval (`pbvi_bench.aggregates`)."""
    from pbvi_bench.aggregates import (
        iqm,
        probability_of_improvement,
        probability_of_improvement_ci,
        score_matrix,
        stratified_bootstrap_ci,
    )

    lines = []
    for task in tasks:
        try:
            scores = score_matrix(frame, metric="normalized_score", over="shifts", task=task)
        except PbviError:
            continue
        cells = []
        for method in LADDER_METHODS:
            if method in scores:
                low, high = stratified_bootstrap_ci(scores[method], iqm, seed=BOOTSTRAP_SEED)
                cells.append(
                    f"{method} {format_number(iqm(scores[method]))} [{format_number(low)}, {format_number(high)}]"
                )
        if not cells:
            continue
        text = (
            f"- {short(task)}, over its {len(scores.columns)} shifted envs: IQM of the normalized score "
            + ", ".join(cells)
        )
        if {"bvi C3", "dnn default"} <= set(scores):
            ours, theirs = scores["bvi C3"], scores["dnn default"]
            low, high = probability_of_improvement_ci(ours, theirs, seed=BOOTSTRAP_SEED)
            text += (
                f"; P(bvi C3 > dnn) {probability_of_improvement(ours, theirs):.2f} [{low:.2f}, {high:.2f}]"
            )
        lines.append(text + ".")
    return lines


FRESH_CERTIFICATE_TARGET = 1.15
"""The headline certificate's target: fresh-episode bound ≤ this many times the held-out risk."""


CERTIFICATE_POLICY_ORDER = ("dnn", "bvi", "mcdropout", "ensemble", "pbb")
"""The headline certificate table's columns, left to right; other policies follow by name."""


def _headline_certificate_rows(everything: pd.DataFrame) -> pd.DataFrame:
    """Rows with the headline certificate (the Bernstein step over fresh certify episodes) on the
    task's nominal env under the config's own training, with their `tightness` (bound / risk)."""
    text = everything["protocol"].astype(str)
    rows = everything[
        text.str.contains(";certify_step=bernstein", regex=False)
        & (everything["env"] == everything["task"])
        & (everything["overrides"].astype(str) == "")
    ]
    return rows.assign(
        tightness=pd.to_numeric(rows["certify_bound"], errors="coerce")
        / pd.to_numeric(rows["certify_risk"], errors="coerce")
    )


def certificate_line(everything: pd.DataFrame) -> str:
    """The first screen's line on the headline certificate: the fresh-episode bound of the Bernstein
    step over the certify episodes' own risk, its largest value over every row with one and whether
    that meets `FRESH_CERTIFICATE_TARGET`; `certificate_table` gives it per task and policy."""
    rows = _headline_certificate_rows(everything)
    head = (
        "- The headline certificate (fresh expert episodes of each task that no policy trained on, the "
        "empirical Bernstein bound over their losses; it assumes only i.i.d. episodes): bound / the certify "
        f"episodes' own risk, target ≤ {FRESH_CERTIFICATE_TARGET:g}"
    )
    if rows.empty:
        return head + ": no rows yet."
    episodes = sorted({int(n) for n in pd.to_numeric(rows["certify_episodes"], errors="coerce").dropna()})
    worst = float(rows["tightness"].max())
    met = "met" if worst <= FRESH_CERTIFICATE_TARGET else "not met"
    return (
        f"{head}, on {' or '.join(str(n) for n in episodes)} episodes: the largest of {len(rows)} rows "
        f"{format_number(worst)}, {met}; per task and policy in the table below."
    )


def _certificate_column_order(column: tuple[str, str]) -> tuple[bool, int, str, str]:
    """A (policy, loss name) column's place: default-loss columns first, in `CERTIFICATE_POLICY_ORDER`,
    then by name."""
    policy, loss = column
    known = CERTIFICATE_POLICY_ORDER
    return (loss != "default", known.index(policy) if policy in known else len(known), policy, loss)


def certificate_table(everything: pd.DataFrame) -> list[str]:
    """The headline certificate per task (rows) and policy (columns, one per bounded loss).

    Each cell gives the config (unless `default`), the mean of bound / risk over seeds, the seeds
    and, over several seeds, the largest. One cell per protocol: rows of another loss, or of any
    other protocol value, never pool. Empty without rows.
    """
    rows = _headline_certificate_rows(everything)
    cells: dict[tuple[str, tuple[str, str]], list[str]] = {}
    for (task, policy, config, description), group in rows.groupby(["task", "policy", "config", "protocol"]):
        seeds = group["seed"].nunique()
        text = format_number(group["tightness"].mean())
        if config != "default":
            text = f"{config} {text}"
        if seeds > 1:
            text += f" ({seeds} seeds, largest {format_number(group['tightness'].max())})"
        else:
            text += " (1 seed)"
        cells.setdefault((short(task), (policy, loss_name(str(description)))), []).append(text)
    if not cells:
        return []
    columns = sorted({column for _, column in cells}, key=_certificate_column_order)
    labels = {
        column: column[0] if column[1] == "default" else f"{column[0]} ({column[1]} loss)"
        for column in columns
    }
    records = [
        {"task": task, **{labels[column]: "; ".join(cells.get((task, column), [DASH])) for column in columns}}
        for task in sorted({task for task, _ in cells}, key=natural_key)
    ]
    return [
        "The headline certificate per task and policy: bound / the certify episodes' own risk, the mean over "
        f"seeds; the target ≤ {FRESH_CERTIFICATE_TARGET:g} is for every row.",
        "",
        markdown(records, ["task", *labels.values()]),
    ]
