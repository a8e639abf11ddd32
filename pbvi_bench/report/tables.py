"""The report's tables: the paper's Tables 1-3 beside ours, the certified bound, a leaderboard per task.

Rendering only: the numbers come from `stats.estimate` (or `pbvi_bench.stats.aggregate`), the verdicts
from `claims`, their sentences from `sentences`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

from pbvi_bench.report import paper, sentences
from pbvi_bench.report.claims import BEATS_DNN, EMPHASIS, FAILS_BELOW, LEARNS_ABOVE, ClaimVerdict
from pbvi_bench.report.frames import action_dims, configs, nominal, original_or, select
from pbvi_bench.report.stats import BOOTSTRAP_SEED, estimate, from_aggregate, ratio_estimate
from pbvi_bench.report.text import DASH, count, format_estimate, format_number, format_paper, markdown, short
from pbvi_bench.stats import GROUP_KEYS, aggregate
from pbvi_bench.tasks import shifts_of

__all__ = [
    "PBB_RETURN_TARGET", "PBB_TIGHTNESS_TARGET", "certificate_protocols_section", "certificate_section",
    "dmc_section", "leaderboard_section", "pbb_targets_section", "table1", "table2", "table3",
]  # fmt: skip

_OTHER_POLICIES = ("expert", "mcdropout", "ensemble")
_BETA = f"{paper.LIKELIHOOD_VARIANCE:g}"
_CONSTANT_COLUMN = f"d·½ln(2π·{_BETA})"


def _fraction(rows: pd.DataFrame, column: str) -> str:
    """`k/n`: rows where a boolean column is true, of those where it is set; `–` if none is."""
    values = rows[column].dropna()
    if values.empty:
        return DASH
    return f"{int(sum(bool(v) for v in values))}/{len(values)}"


_SUPERSCRIPTS = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _format_weight(value: float) -> str:
    """λ as the paper writes it: `1`, `10⁶`, `10¹²`; other values as `format_number` does."""
    exponent = round(math.log10(value)) if value > 0 else 0
    if exponent and value == 10.0**exponent:
        return "10" + str(exponent).translate(_SUPERSCRIPTS)
    return format_number(value)


def _weights(rows: pd.DataFrame, config: str) -> str:
    """λ of a config's rows (`paper_bound_lambda`), else of the named config; `–` if neither knows it."""
    values = sorted({float(v) for v in rows["paper_bound_lambda"].dropna()}) if not rows.empty else []
    if not values:
        weight = paper.likelihood_weight(config)
        values = [weight] if weight is not None else []
    return " / ".join(_format_weight(v) for v in values) or DASH


def _paper_margin(printed: paper.PrintedBound | None, config: str) -> float | None:
    """(bound − l_X)/λ from the paper's printed values, where they have the digits for it."""
    weight = paper.likelihood_weight(config)
    if printed is None or weight is None or config not in paper.MARGIN_CONFIGS:
        return None
    return (printed.bound - printed.risk) / weight


def _table1_records(frame: pd.DataFrame, row: paper.BoundRow) -> list[dict[str, object]]:
    """One record per config: the paper's C1-C3 (dashes for ours without rows), then our other bvi configs."""
    rows = select(nominal(frame), policy="bvi", task=row.task)
    dims = action_dims(frame, row.task)
    base = {
        "task": row.row,
        "d": dims if dims is not None else DASH,
        _CONSTANT_COLUMN: format_number(dims * paper.NLL_CONSTANT_PER_DIM) if dims is not None else DASH,
    }
    ours = configs(rows, "bvi")
    names = [*paper.EMPHASIS_CONFIGS, *(c for c in ours if c not in paper.EMPHASIS_CONFIGS)]
    records = []
    for config in names:
        group = select(rows, config=config)
        printed = row.printed(config)
        record = {
            **base,
            "config": config,
            "λ": _weights(group, config),
            "paper λ·NLL": format_paper(printed.risk if printed else None),
            "paper bound": format_paper(printed.bound if printed else None),
            "paper margin": format_number(_paper_margin(printed, config)),
        }
        if group.empty:
            record.update(dict.fromkeys(("seeds", "our NLL", "our bound", "our margin", "bound holds"), DASH))
        else:
            record.update(
                {
                    "seeds": int(group["seed"].nunique()),
                    "our NLL": format_estimate(estimate(group, "nll_paper_units")),
                    "our bound": format_estimate(estimate(group, "paper_bound")),
                    "our margin": format_estimate(estimate(group, "paper_bound_margin")),
                    "bound holds": _fraction(group, "paper_bound_holds"),
                }
            )
        records.append(record)
    return records


_TABLE1_COLUMNS = [
    "task", "config", "λ", "paper λ·NLL", "paper bound", "paper margin", "seeds", "our NLL", "our bound",
    "our margin", "bound holds", "d", _CONSTANT_COLUMN,
]  # fmt: skip


def table1(frame: pd.DataFrame, verdict: ClaimVerdict) -> list[str]:
    """Table 1 (validation NLL and the paper's bound, per config) beside ours, and its claim's verdict."""
    records = [record for row in paper.TABLE1 for record in _table1_records(frame, row)]
    beta = paper.LIKELIHOOD_VARIANCE
    above = [
        f"{row.row} {config}"
        for row in paper.TABLE1
        for config in paper.MARGIN_CONFIGS
        if (margin := _paper_margin(row.printed(config), config)) is not None and margin < 0
    ]
    own = (
        f" In the paper's own tables λ·NLL exceeds the bound for {', '.join(above)} (a negative paper margin)."
        if above
        else ""
    )
    line = (
        f'The claim "the bound always holds": {sentences.bound_always_holds(verdict)}. It is uninformative: '
        f"with the fixed likelihood variance {_BETA} the NLL is nearly the constant d·½·ln(2π·{_BETA}) = "
        f"{paper.NLL_CONSTANT_PER_DIM:.4f}·d nats (last column; the errors (a − f(x))²/{2 * beta:g} add little), "
        f"and the bound is λ times the training NLL plus s²/2 = ({_BETA} + λ)/2 plus (KL + ln(1/δ))/N, so its "
        f"margin is the training NLL minus the validation NLL plus ½ + {beta / 2:g}/λ + (KL + ln(1/δ))/(λN) "
        f"nats: over {beta / 2:g} at λ = 1 and about ½ for large λ, for almost any network whose errors are "
        f"small against a standard deviation of {math.sqrt(beta):g} z-score units."
    )
    return [
        "",
        "## Table 1: validation NLL and the paper's bound",
        "",
        "The paper's bound (equation 8, computed on the training split) for `bvi` on each nominal task, per "
        "config, as the paper prints it: it carries the likelihood weight λ (λ·NLL_train + (β + λ)/2 + "
        "(KL + ln(1/δ))/N), so the paper sets it beside λ times the validation NLL (`paper λ·NLL`: Table 1 "
        "for C1, the supplementary material's tables for C2 and C3). `our NLL` is the validation NLL per "
        "step (z-scored actions, the paper's units), `our bound` the bound as printed, `bound holds` counts "
        "rows with λ·NLL ≤ bound, and each margin is (bound − λ·NLL)/λ, nats per step: the bound's room "
        "above the NLL in the NLL's own units (at λ = 1, bound − NLL). The paper's C3 values have too few "
        "digits for a margin (`–`)." + own,
        "",
        markdown(records, _TABLE1_COLUMNS),
        "",
        line,
    ]


def _table2_records(frame: pd.DataFrame, row: paper.ShiftRow, modified: paper.ModifiedEnv) -> list[dict]:
    """bvi's configs and dnn's beside the paper's numbers (a dash config without rows), then other policies."""
    task, env = row.task, modified.env
    relevant = original_or(frame, task, env)
    pairs = set(zip(relevant["policy"], relevant["config"], strict=True))
    others = sorted(
        (pair for pair in pairs if pair[0] not in ("bvi", "dnn")),
        key=lambda pair: (pair[0] not in _OTHER_POLICIES, pair),
    )
    entries: list[tuple[str, str | None, float | None, float | None]] = []
    entries += [("bvi", c, row.ours_original, row.ours_modified) for c in configs(relevant, "bvi") or [None]]
    entries += [("dnn", c, row.dnn_original, row.dnn_modified) for c in configs(relevant, "dnn") or [None]]
    entries += [(p, c, None, None) for p, c in others]
    records = []
    for policy, config, paper_original, paper_modified in entries:
        cells = {e: select(frame, task=task, env=e, policy=policy, config=config) for e in (task, env)}
        original = estimate(cells[task], "return_mean") if config is not None else None
        shifted = estimate(cells[env], "return_mean") if config is not None else None
        records.append(
            {
                "task": row.row,
                "modified task": f"{short(env)} ({modified.label})",
                "policy": "ours (bvi)" if policy == "bvi" else policy,
                "config": config or DASH,
                "paper original": format_paper(paper_original),
                "ours original": format_estimate(original),
                "paper modified": format_paper(paper_modified),
                "ours modified": format_estimate(shifted),
            }
        )
    return records


def table2(frame: pd.DataFrame, verdicts: Sequence[ClaimVerdict]) -> list[str]:
    """Table 2 (reward on the original and the modified task) beside ours, and a verdict per modified env."""
    by_env = {(v.scope.task, v.scope.env): v for v in verdicts}
    records, lines_after = [], []
    for row in paper.TABLE2:
        for modified in row.modified_envs:
            records += _table2_records(frame, row, modified)
            verdict = sentences.beats_dnn(by_env[(row.task, modified.env)])
            lines_after.append(
                f"- {short(row.task)} → {short(modified.env)} ({modified.label}), "
                f'"ours beats DNN on the modified task": {verdict}.'
            )
    columns = ["task", "modified task", "policy", "config", "paper original", "ours original", "paper modified",
               "ours modified"]  # fmt: skip
    return [
        "",
        "## Table 2: reward on the original and the modified task",
        "",
        "Undiscounted episode return of `bvi` (the paper's technique, each config) and `dnn`, trained on the "
        "nominal task and evaluated on it (original) and on the modified task; other policies are extra rows. "
        "The paper reports one modified Swimmer; `SwimmerHeavy-v0` is the task of its supplementary table, "
        "`SwimmerLongTorso-v0` what its original code ran, so the paper's numbers stand beside both.",
        "",
        markdown(records, columns),
        "",
        *lines_after,
    ]


def table3(frame: pd.DataFrame, verdicts: Sequence[ClaimVerdict]) -> list[str]:
    """Table 3 (reward under the likelihood emphases) beside ours, and its claim's verdict."""
    by_task = {v.scope.task: v for v in verdicts}
    bvi = select(nominal(frame), policy="bvi")
    records = []
    for row in paper.TABLE3:
        record: dict[str, object] = {"task": row.row}
        for config, paper_value in zip(paper.EMPHASIS_CONFIGS, row.rewards, strict=True):
            ours = estimate(select(bvi, task=row.task, config=config), "return_mean")
            record[f"paper {config}"] = format_paper(paper_value)
            record[f"ours {config}"] = format_estimate(ours)
        scores = [item.estimate for item in by_task[row.task].evidence]
        record["normalized C1 / C2 / C3"] = " / ".join(format_number(s.mean if s else None) for s in scores)
        records.append(record)
    columns = [
        "task",
        *(f"{kind} {c}" for c in paper.EMPHASIS_CONFIGS for kind in ("paper", "ours")),
        "normalized C1 / C2 / C3",
    ]
    return [
        "",
        "## Table 3: reward under the likelihood emphases C1–C3",
        "",
        "Undiscounted episode return of `bvi` on each nominal task with likelihood weight λ = 1 (C1), 10⁶ (C2) "
        "and 10¹² (C3) (rows whose config is named C1, C2 or C3); the last column is our expert-normalized score "
        "(0 = random policy, 100 = expert).",
        "",
        markdown(records, columns),
        "",
        f'The claim "C1 fails to learn, C2 and C3 learn" (normalized score of C1 < {FAILS_BELOW:g}, of C2 and '
        f"C3 > {LEARNS_ABOVE:g}, by their means): {sentences.emphasis_learns(verdicts)}.",
    ]


def _family_verdict(verdicts: Sequence[ClaimVerdict]) -> str:
    """One verdict for a claim checked in several places: the common one, `mixed`, or `not tested`."""
    tested = {v.verdict for v in verdicts if v.verdict != "not tested"}
    if not tested:
        return "not tested"
    return tested.pop() if len(tested) == 1 else "mixed"


def dmc_section(
    frame: pd.DataFrame,
    gymnasium: tuple[Sequence[ClaimVerdict], Sequence[ClaimVerdict]],
    dmc: tuple[Sequence[ClaimVerdict], Sequence[ClaimVerdict]],
) -> list[str]:
    """The paper's claims of Tables 2 and 3 on the DeepMind Control Suite family beside the Gymnasium family.

    Args:
        frame: the report's rows.
        gymnasium: the Gymnasium family's (Table 2, Table 3) verdicts.
        dmc: the DMC family's (modified-env, emphasis) verdicts, by the same rules.
    """
    records = []
    for claim, index in ((BEATS_DNN, 0), (EMPHASIS, 1)):
        records.append(
            {
                "claim": claim,
                "Gymnasium MuJoCo": _family_verdict(gymnasium[index]),
                "DeepMind Control Suite": _family_verdict(dmc[index]),
            }
        )
    lines = [
        "",
        "## The claims on the DeepMind Control Suite family",
        "",
        "The paper's modified bodies mapped onto DMC's cheetah-run and swimmer6 (see `tasks/dmc-*.toml`), with the "
        "suite's own rewards (per step in [0, 1], no termination), trained and scored under the same protocol and "
        "checked with the same verdict rules as Tables 2 and 3 (a claim checked in several places is `mixed` when "
        "its places disagree).",
        "",
        markdown(records, ["claim", "Gymnasium MuJoCo", "DeepMind Control Suite"]),
        "",
    ]
    for verdict in dmc[0]:
        lines.append(
            f"- {short(str(verdict.scope.task))} → {short(str(verdict.scope.env))}, "
            f'"ours beats DNN on the modified task": {sentences.beats_dnn(verdict)}.'
        )
    for verdict in dmc[1]:
        scores = [item.estimate for item in verdict.evidence]
        rewards = [estimate(select(nominal(frame), policy="bvi", task=verdict.scope.task, config=c), "return_mean")
                   for c in paper.EMPHASIS_CONFIGS]  # fmt: skip
        lines.append(
            f'- {short(str(verdict.scope.task))}, "{EMPHASIS}": {verdict.verdict} (return C1 / C2 / C3: '
            + " / ".join(format_estimate(r) for r in rewards)
            + "; normalized: "
            + " / ".join(format_number(s.mean if s else None) for s in scores)
            + ")."
        )
    return lines


_CERT_COLUMNS = (
    "cert_bound",
    "cert_bound_episodes",
    "cert_risk_val",
    "paper_bound",
    "nll_paper_units",
    "heldout_bound",
    "certify_bound",
)
_CERT_ESTIMATES = {
    "cert bound (steps)": "cert_bound",
    "effective steps": "cert_effective_steps",
    "cert bound (episodes)": "cert_bound_episodes",
    "held-out risk": "cert_risk_val",
    "gap": "cert_gap",
    "tightness": "cert_tightness",
}
_FRESH_ESTIMATES = {
    "fresh-episode bound": "certify_bound",
    "fresh-episode risk": "certify_risk",
}
_BOUND_ESTIMATES = {
    "held-out test-set bound": "heldout_bound",
    "paper bound": "paper_bound",
    "NLL (paper units)": "nll_paper_units",
    "paper margin (per λ)": "paper_bound_margin",
}


def _estimates(rows: pd.DataFrame, columns: dict[str, str]) -> dict[str, str]:
    """Table cell name -> the formatted estimate of its leaderboard column."""
    return {name: format_estimate(estimate(rows, column)) for name, column in columns.items()}


def _certificate_records(frame: pd.DataFrame, envs: set[tuple[str, str]]) -> list[dict[str, object]]:
    """One record per (task, env, policy, config) on an env where some row has a bound."""
    records = []
    for (task, env, policy, config), group in frame.groupby(["task", "env", "policy", "config"], sort=True):
        if (task, env) not in envs:
            continue
        bound = pd.to_numeric(group["cert_bound"], errors="coerce")
        group = group.assign(cert_tightness=bound / pd.to_numeric(group["cert_risk_val"], errors="coerce"))
        if not group["cert_bound"].notna().any():
            within = DASH
        else:
            within = "yes" if env == task else "no (shifted env)"
        records.append(
            {
                "task": short(task),
                "env": short(env),
                "policy": policy,
                "config": config,
                "seeds": int(group["seed"].nunique()),
                **_estimates(group, _CERT_ESTIMATES),
                "cert valid": _fraction(group, "cert_valid"),
                "cert holds": _fraction(group, "cert_bound_holds"),
                **_estimates(group, _FRESH_ESTIMATES),
                **_estimates(group, _BOUND_ESTIMATES),
                "within the assumption": within,
            }
        )
    return records


def _assumption(frame: pd.DataFrame) -> str:
    """The certificate's assumption, quoted from a nominal row's `cert_assumption`."""
    assumptions = sorted({str(a) for a in frame["cert_assumption"].dropna()})
    if not assumptions:
        return "No row has a certified bound."
    first = nominal(frame)["cert_assumption"].dropna()
    quoted = str(first.iloc[0]) if not first.empty else assumptions[0]
    varies = " (the numbers of steps and samples differ between runs)" if len(assumptions) > 1 else ""
    return f'The certificate assumes{varies}: "{quoted}".'


def _validity(frame: pd.DataFrame) -> str:
    """How many certificates are valid, and why the others are not (`cert_invalid_reason`, with counts)."""
    rows = frame[frame["cert_bound"].notna()]
    if rows.empty:
        return "No row has a certified bound."
    valid = int(sum(v is True for v in rows["cert_valid"]))
    reasons = rows["cert_invalid_reason"].dropna().astype(str).value_counts().sort_index()
    unknown = int(rows["cert_valid"].isna().sum())
    text = (
        "A certificate is valid only if its prior was fixed before the training split it certifies and "
        "the predictor uses that split only through the posterior Q, whose KL the bound pays for. Of the "
        f"{len(rows)} rows with a certified bound, {valid or 'none'} {'has' if valid in (0, 1) else 'have'} "
        "a valid one (`cert valid`)"
    )
    if len(reasons):
        listed = "; ".join(f'"{reason}" ({count(int(n), "row")})' for reason, n in reasons.items())
        text += (
            f"; the others' predictors depend on the certified data in ways the bound does not pay for: {listed}. "
            "Their `cert holds` is empty (`–`): their numbers stay, as diagnostics, not as certificates"
        )
    if unknown:
        text += f"; {count(unknown, 'row')} do not say (written before validity was recorded)"
    return text + "."


def certificate_section(frame: pd.DataFrame) -> list[str]:
    """The certified bound beside the paper's heuristic bound and the held-out test-set bound."""
    has_bound = frame[list(_CERT_COLUMNS)].notna().any(axis=1)
    envs = set(zip(frame.loc[has_bound, "task"], frame.loc[has_bound, "env"], strict=True))
    lines = ["", "## The certified bound beside the paper's heuristic bound", ""]
    if not envs:
        return [*lines, "No rows have a bound or a validation NLL: nothing to show."]
    records = _certificate_records(frame, envs)
    return [
        *lines,
        "The certified bound (Maurer/Seeger kl⁻¹ bound with a Monte-Carlo estimate of the posterior's risk, "
        "confidence 1 − δ) bounds the expected bounded NLL, a loss in [0, 1]; `held-out risk` is the same loss "
        "on the held-out episodes, `gap` = bound − held-out risk, `cert valid` counts rows whose certificate "
        "is valid, `cert holds` rows with a valid certificate and held-out risk ≤ bound, `tightness` = bound / "
        "held-out risk (1 would be exact). The steps bound assumes i.i.d. steps; `effective steps` is how many "
        "i.i.d. steps its certified steps are worth, n/τ with τ the integrated autocorrelation time of the "
        "posterior's per-step loss within episodes (`–`: a row made before it was recorded). The `episodes` "
        "variant counts each training episode's mean loss as one draw. The fresh-episode bound (runs with `--certify-episodes N`) bounds the same loss from N fresh "
        "certify episodes, each episode's mean loss one draw under networks drawn for it alone (a bound on the "
        "mean of i.i.d. values in [0, 1], kl⁻¹ or empirical Bernstein, of the Gibbs risk): it assumes i.i.d. episodes only, and holds whatever the predictor fitted on "
        "the training split. Beside it: the held-out test-set bound "
        "(kl⁻¹ on the validation loss, any policy with a predictive) and the paper's heuristic bound as the "
        "paper prints it (it carries λ), the validation NLL in its units and the bound's margin per λ, "
        "(bound − λ·NLL)/λ (Table 1). Policies without a posterior (a point estimate or dropout) have no "
        "finite KL to the prior and get no certificate (`–`).",
        "",
        _validity(frame),
        "",
        _assumption(frame),
        "",
        "Rows on a shifted env (env ≠ task) are outside that assumption: their held-out data come from a "
        "different body, hence a different distribution than the training data, and the certificate says "
        "nothing about them (`within the assumption` = no).",
        "",
        "The held-out test-set bound assumes the validation steps are i.i.d. draws from the data distribution "
        "(they are not: steps within an episode depend on each other), as the per-step certificate assumes of "
        "the training steps. It needs no prior, so it stands whatever the predictor took from the training "
        "split; only the validation episodes must be unseen in training.",
        "",
        markdown(records, list(records[0])),
    ]


_PROTOCOL_ESTIMATES = {
    "return": "return_mean",
    "held-out risk": "cert_risk_val",
    "cert bound": "cert_bound",
    "cert tightness": "cert_tightness",
    "fresh-episode risk": "certify_risk",
    "fresh-episode bound": "certify_bound",
    "fresh-episode tightness": "certify_tightness",
    "perturbed return": "perturbed_return_mean",
    "perturbed held-out risk": "perturbed_risk_val",
    "perturbed bound": "perturbed_bound",
    "perturbed tightness": "perturbed_tightness",
    "perturbed KL": "perturbed_kl",
}


def _protocol_records(rows: pd.DataFrame) -> list[dict[str, object]]:
    """One record per (task, policy, config, protocol) of nominal rows with a fresh-episode or perturbed bound."""
    records = []
    keys = ["task", "policy", "config", "protocol_hash"]
    for (task, policy, config, protocol_hash), group in rows.groupby(keys, sort=True):
        group = group.assign(
            cert_tightness=pd.to_numeric(group["cert_bound"], errors="coerce")
            / pd.to_numeric(group["cert_risk_val"], errors="coerce"),
            perturbed_tightness=pd.to_numeric(group["perturbed_bound"], errors="coerce")
            / pd.to_numeric(group["perturbed_risk_val"], errors="coerce"),
            certify_tightness=pd.to_numeric(group["certify_bound"], errors="coerce")
            / pd.to_numeric(group["certify_risk"], errors="coerce"),
        )
        description = str(group["protocol"].iloc[0])
        loss = description.split("loss=", 1)[1].split(";", 1)[0]
        records.append(
            {
                "task": short(task),
                "policy": policy,
                "config": config,
                "protocol": protocol_hash,
                "loss": loss,
                "Monte Carlo": "bernstein" if ";monte_carlo=bernstein" in description else "kl",
                "episode step": _episode_step(description),
                "seeds": int(group["seed"].nunique()),
                **_estimates(group, _PROTOCOL_ESTIMATES),
                "cert valid": _fraction(group, "cert_valid"),
                "perturbed holds": _fraction(group, "perturbed_bound_holds"),
            }
        )
    return records


def _episode_step(description: str) -> str:
    """The fresh-episode certificate's bound in a protocol description (`–` without one)."""
    if ";certify_episodes=" not in description:
        return "–"
    return "bernstein" if ";certify_step=bernstein" in description else "kl"


def certificate_protocols_section(everything: pd.DataFrame) -> list[str]:
    """Every valid certificate, fresh-episode and perturbed-network bound, one line per protocol.

    Built from all rows, not from the one protocol per (task, policy, config) the other tables
    keep: the runs of a certificate's own protocol (another loss or Monte-Carlo step, fresh
    episodes, perturbed networks) are the ones that choice leaves out.
    """
    certified = (
        everything["certify_bound"].notna()
        | everything["perturbed_bound"].notna()
        | everything["cert_valid"].map(lambda value: value is True)
    )
    own_training = everything["overrides"].fillna("").astype(str) == ""
    rows = nominal(everything[certified & own_training])
    lines = ["", "## Valid certificates, every protocol: pbb, fresh episodes and perturbed networks", ""]
    if rows.empty:
        return [*lines, "No run has a valid, a fresh-episode or a perturbed-network certificate."]
    records = _protocol_records(rows)
    return [
        *lines,
        "Every run with a valid certificate (`pbb`), a fresh-episode (`--certify-episodes N`) or a "
        "perturbed-network certificate (`--perturbed-certificate M`), each protocol on its own line whatever "
        "the other tables keep; nominal envs and each config's own training (no overrides) only (`protocol` is its hash, `loss` its bounded loss's σ range "
        "and z_max, `Monte Carlo` the certificate's Monte-Carlo step). The fresh-episode bound bounds the mean "
        "loss of N fresh certify episodes (i.i.d. episodes its only assumption) by its `episode step`: kl⁻¹, "
        "the test-set bound, or the empirical Bernstein bound, which the episodes' small spread makes tighter; "
        "its tightness is bound / the certify episodes' own risk, the held-out risk on the most episodes a "
        "row has. The perturbed bound "
        "certifies the Gaussian-perturbed policy around a point network (Dziugaite & Roy 2017), not the "
        "policy itself: the prior is the same learner refitted on the first half of the training "
        "episodes, the bound is on the other half's steps (i.i.d. steps assumed), `perturbed return` "
        "and `perturbed held-out risk` are that perturbed policy's; tightness = bound / held-out risk.",
        "",
        markdown(records, list(records[0])),
    ]


PBB_TIGHTNESS_TARGET = 1.25
"""pbb's target: certificate ≤ this many times the held-out bounded risk, in every seed."""
PBB_RETURN_TARGET = 0.9
"""pbb's target: mean nominal return ≥ this share of dnn's (the dnn rows the report keeps)."""
PBB_TARGET_SEEDS = 5
"""pbb's targets are judged on the lowest this many seeds of pbb's rows and of dnn's."""
PREREGISTERED = ";candidates="
"""The protocol part of a pbb row made under a candidate file (`policies.pbb_candidates`)."""


def _target_seeds(rows: pd.DataFrame) -> pd.DataFrame:
    """The rows of the `PBB_TARGET_SEEDS` lowest seeds among `rows`.

    Seeds run later, e.g. to see how noisy a near miss was, are shown beside the verdict and never
    change it: extending only the runs that missed would be optional stopping.
    """
    seeds = pd.to_numeric(rows["seed"])
    return rows[seeds.isin(sorted(seeds.unique())[:PBB_TARGET_SEEDS])]


def _all_seeds_share(rows: pd.DataFrame, dnn: pd.DataFrame) -> str:
    """`return / dnn` over every seed of `rows` and `dnn`, with both seed counts; `–` without a ratio."""
    share = ratio_estimate(rows, dnn, "return_mean")
    if share is None:
        return DASH
    return f"{format_estimate(share)} ({rows['seed'].nunique()} and {dnn['seed'].nunique()} seeds)"


def _pbb_target_record(task: str, config: str, pbb: pd.DataFrame, dnn_all: pd.DataFrame) -> dict[str, object]:
    """One task and config of pbb against its targets (nominal rows of one protocol, one per seed)."""
    rows, dnn = _target_seeds(pbb), _target_seeds(dnn_all)
    tightness = pd.to_numeric(rows["cert_bound"], errors="coerce") / pd.to_numeric(
        rows["cert_risk_val"], errors="coerce"
    )
    returns, dnn_return = estimate(rows, "return_mean"), estimate(dnn, "return_mean")
    share = ratio_estimate(rows, dnn, "return_mean")
    ratio = share.mean if share else math.nan
    tight = int((tightness <= PBB_TIGHTNESS_TARGET).sum())
    holds = [value is True for value in rows["cert_bound_holds"]]
    valid = [value is True for value in rows["cert_valid"]]
    missed = []
    if tight < len(rows) or not tightness.notna().all():
        missed.append("tightness")
    if not (all(holds) and all(valid)):
        missed.append("holds")
    if not ratio >= PBB_RETURN_TARGET:
        missed.append("return")
    return {
        "task": short(task),
        "config": config,
        "protocol": str(rows["protocol_hash"].iloc[0]),
        "pre-registered": "yes" if PREREGISTERED in str(rows["protocol"].iloc[0]) else "no",
        "seeds": int(rows["seed"].nunique()),
        "tightness": format_estimate(estimate(rows.assign(tightness=tightness), "tightness")),
        "worst tightness": format_number(float(tightness.max())),
        f"seeds ≤ {PBB_TIGHTNESS_TARGET:g}×": f"{tight}/{len(rows)}",
        "valid and holds": f"{sum(h and v for h, v in zip(holds, valid, strict=True))}/{len(rows)}",
        "return": format_estimate(returns),
        "dnn return": format_estimate(dnn_return),
        "return / dnn": format_estimate(share),
        "targets": "met" if not missed else "missed: " + ", ".join(missed),
        "return / dnn, all seeds": (
            _all_seeds_share(pbb, dnn_all) if len(rows) < len(pbb) or len(dnn) < len(dnn_all) else DASH
        ),
    }


def pbb_targets_section(frame: pd.DataFrame) -> list[str]:
    """pbb's certificate and return against its targets, per task and config (the rows the report keeps)."""
    rows = nominal(frame)
    pbb = rows[rows["policy"] == "pbb"]
    lines = ["", "## pbb against its targets", ""]
    if pbb.empty:
        return [*lines, "No pbb rows."]
    records = [
        _pbb_target_record(task, config, group, select(rows, task=task, policy="dnn", config="default"))
        for (task, config), group in pbb.groupby(["task", "config"], sort=True)
    ]
    return [
        *lines,
        f"Targets: the certificate at most {PBB_TIGHTNESS_TARGET:g}× the held-out bounded risk "
        "(`tightness` = cert_bound / cert_risk_val) in every seed, valid and holding on the held-out "
        f"episodes in every seed, and a mean nominal return of at least {PBB_RETURN_TARGET:.0%} of dnn's "
        "(`dnn return`: the dnn rows the tables above keep). Each line is the one protocol the report "
        "keeps for that task and config (the certificate section lists the others). `return / dnn` is "
        "the ratio of the mean returns; its interval is the 95% percentile bootstrap with pbb's and "
        "dnn's seeds resampled independently (the target is judged on the ratio itself). The targets "
        f"are judged on the {PBB_TARGET_SEEDS} lowest seeds of pbb and of dnn (`seeds` counts pbb's); "
        "where either has more, `return / dnn, all seeds` gives the ratio over all of them, beside the "
        "verdict and not in it: seeds added to a near miss must not decide it. `pre-registered`: the "
        "rows' protocol names the task's candidate file (`candidates=`, `baselines/candidates/`), whose K "
        "candidates the certificate pays ln K for and whose rule, on the prior splits' held-out episodes, "
        "chose the config (`pbvi-bench certify select`). Rows without one were made before candidate files: "
        "their configs, σ_P and variants were chosen after certificates on the same training episodes had "
        "been seen, and they paid ln K for a grid of what might be tried, not for what was, so their 95% "
        "does not hold as stated; they stay under their own protocol.",
        "",
        markdown(records, list(records[0])),
    ]


def _leaderboard_records(group: pd.DataFrame) -> list[dict[str, object]]:
    records = []
    for row in group.itertuples(index=False):
        seeds = row.seeds_return if not pd.isna(row.seeds_return) else row.seeds_nll
        returns = from_aggregate(row.mean_return, row.ci_low_return, row.ci_high_return, row.n_return, seeds)
        nlls = from_aggregate(row.mean_nll, row.ci_low_nll, row.ci_high_nll, row.n_nll, row.seeds_nll)
        records.append(
            {
                "env": short(row.env),
                "policy": row.policy,
                "config": row.config,
                "overrides": row.overrides or DASH,
                "seeds": int(seeds),
                "return": format_estimate(returns),
                "return rank": DASH if pd.isna(row.rank_return) else int(row.rank_return),
                "validation NLL": format_estimate(nlls),
                "NLL rank": DASH if pd.isna(row.rank_nll) else int(row.rank_nll),
            }
        )
    return records


def _paper_envs(task: str) -> set[str]:
    """The task's nominal env and its paper shifts (`role == "paper-shift"`)."""
    return {task, *(env.id for env in shifts_of(task) if env.role == "paper-shift")}


def leaderboard_section(frame: pd.DataFrame) -> list[str]:
    """Per task, return and validation NLL of every (policy, config) with their ranks on the nominal env
    and the paper's modified envs; the ladders' other envs are counted and left to `pbvi-bench leaderboard`
    and the site, where each has its table."""
    # the report's rows already carry their protocol (`frames.load` fills in schema-1 rows)
    shown = frame["env"].astype(str).isin(set().union(*map(_paper_envs, frame["task"].astype(str).unique())))
    others = frame.loc[~shown].groupby("task")["env"].nunique()
    frame = frame[shown]
    returns = aggregate(frame, "return_mean", seed=BOOTSTRAP_SEED)
    nlls = aggregate(frame, "nll_gibbs", seed=BOOTSTRAP_SEED)
    lines = [
        "",
        "## Leaderboard per task",
        "",
        "Per (env, policy, config) on each task's nominal env and the paper's modified envs: episode return and "
        "the validation Gibbs NLL (nats per step, action units), each `mean [95% CI]` with its rank within the "
        "env (1 = best). The ladders' other envs, counted under each task, are ranked by "
        "`pbvi-bench leaderboard --task ID --leaderboard leaderboard` and on the site's task and method pages.",
    ]
    keys = [*GROUP_KEYS, "overrides", "protocol"]
    merged = returns.merge(nlls, on=keys, how="outer", suffixes=("_return", "_nll"))
    merged["nominal_last"] = merged["env"] != merged["task"]
    merged = merged.sort_values(
        ["task", "nominal_last", "env", "rank_return", "policy", "config"], kind="mergesort"
    )
    for task, group in merged.groupby("task", sort=True):
        records = _leaderboard_records(group)
        lines += ["", f"### {short(task)}", "", markdown(records, list(records[0]))]
        if others.get(task, 0):
            lines += [
                "",
                f"The ladders' other {count(int(others[task]), 'env')}: `pbvi-bench leaderboard --task {task}`.",
            ]
    return lines
