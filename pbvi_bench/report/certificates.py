"""The report's certificate tables: the certified bound beside the paper's heuristic bound, every
protocol's valid certificates (pbb, fresh episodes, perturbed networks), and pbb against its targets.

Rendering only, as `tables`: the numbers come from `stats.estimate`, the sentences from `text`.
"""

from __future__ import annotations

import math

import pandas as pd

from pbvi_bench.report.frames import nominal, select
from pbvi_bench.report.stats import estimate, ratio_estimate
from pbvi_bench.report.text import DASH, count, format_estimate, format_number, markdown, short, true_of_set

__all__ = [
    "PBB_RETURN_TARGET", "PBB_TARGET_SEEDS", "PBB_TIGHTNESS_TARGET", "certificate_protocols_section",
    "certificate_section", "pbb_targets_section",
]  # fmt: skip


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
                "cert valid": true_of_set(group, "cert_valid"),
                "cert holds": true_of_set(group, "cert_bound_holds"),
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
                "cert valid": true_of_set(group, "cert_valid"),
                "perturbed holds": true_of_set(group, "perturbed_bound_holds"),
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
