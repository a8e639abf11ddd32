"""The pre-registered choice among a candidate file's candidates, made on the prior splits' held-out episodes.

The rule, fixed with the candidate file (`pbb_candidates`) before any certificate under it:

1. The eligible candidates are those on the run's bounded loss and Monte-Carlo step (a score on
   one loss does not rank certificates on another, and the protocol fixes both).
2. Each eligible candidate's prior is trained as its run trains it (`PbbPolicy.train_prior`,
   seeded with the file's `seed`, without the refit) on its own prior split's training
   episodes, and scored on its prior split's held-out episodes (the last `prior_holdout` of
   them): r̂, the bounded loss of θ_P at the epoch those episodes choose. Its score is the
   certificate it would get with that risk, KL(Q ‖ P) = 0 and n̂ certified steps,

       score = kl⁻¹(r̂, (ln K + ln(2√n̂/δ)) / n̂),   n̂ = (E − k) · (steps of the k prior episodes) / k,

   E the training episodes, k the prior episodes and δ the candidate's `delta`: it weighs a
   larger prior split's better prior against the certified steps it leaves, as the certificate
   does. n̂ counts the certificate split's episodes, never its steps or values.
3. The lowest score wins. Candidates that share a prior (`prior_settings`: they differ in σ_P,
   m, `posterior_lr`, the objective or the refit, none of which the prior's training reads)
   have the same score, and the first of them in the file wins: the tie-break is the file's
   order. A candidate with no held-out prior episodes (`prior_holdout = 0`) has no score and is
   never chosen.

Why the choice is valid. Each candidate's prior is fixed by its own prior split before its
certificate split, so its certificate at confidence δ/K holds with probability ≥ 1 − δ/K
whatever the other candidates do; by the union bound all K hold at once with probability
≥ 1 − δ, and then the chosen one holds, however it was chosen. Paying ln K for every candidate of
the file (`certified_kl`: δ/K in KL form) is what makes this choice valid, although it is not
independent of the chosen certificate's episodes: a larger prior fraction's held-out episodes
can lie in a smaller one's certificate split. What the rule adds to the union bound: the choice is
fixed before any certificate is computed, by a function of the prior splits alone. It never
reads a candidate's own certificate split, the validation split (the held-out risk a certificate
is compared with stays unbiased) or a leaderboard row (rows certify on the same episodes), and it
draws no network from any Q: the Monte-Carlo step's networks are drawn after it, from the
harness's own seed, which the file's `seed` may not be (`harness.registration`). A candidate
outside the file, or a file changed after rows came in, is not covered by the union bound.

Cost: one prior training per distinct prior of the eligible candidates, the first phase of a
pbb run, with the candidates' own epochs (`--quick`: 30).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pbvi_bench import bounds
from pbvi_bench.bounded_loss import BoundedNLL
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.pbb import PbbPolicy
from pbvi_bench.policies.pbb_candidates import CandidateFile, loss_label
from pbvi_bench.policies.pbb_config import PbbConfig
from pbvi_bench.policies.pbb_prior import prior_split

__all__ = ["PRIOR_KEYS", "CandidateScore", "Selection", "prior_settings", "select_candidate"]

PRIOR_KEYS = (
    "hidden", "lr", "minibatches", "time_feature", "prior_fraction", "prior_holdout", "prior_loss",
    "prior_loss_scope",
)  # fmt: skip
"""The config keys a prior's training reads besides its epochs and seed (`PbbPolicy.train_prior`)."""


@dataclass(frozen=True)
class CandidateScore:
    """One candidate's line of the choice.

    Attributes:
        index: its position in the candidate file (0 first).
        holdout_risk: r̂, its prior's bounded loss on its held-out prior episodes at the epoch they
            choose; None where it was not scored.
        certified_steps: n̂, its certificate split's episodes times the prior episodes' mean length.
        score: the certificate at r̂, KL(Q ‖ P) = 0 and n̂ steps; None where it was not scored.
        note: why it was not scored (empty when it was).
    """

    index: int
    holdout_risk: float | None = None
    certified_steps: int | None = None
    score: float | None = None
    note: str = ""


@dataclass(frozen=True)
class Selection:
    """The rule's choice among a candidate file's candidates, with every candidate's score.

    Attributes:
        candidates_sha256: the SHA-256 of the candidate file (64 hex).
        num_candidates: K, the file's candidates (the eligible and the others).
        loss: the run's bounded loss (sigma_min, sigma_max, z_max).
        monte_carlo: the run's Monte-Carlo step.
        quick: the priors were trained with `--quick`'s epochs.
        seed: the priors' seed (the file's).
        scores: one per candidate, in file order.
        chosen: the position of the chosen candidate.
    """

    candidates_sha256: str
    num_candidates: int
    loss: tuple[float, float, float]
    monte_carlo: str
    quick: bool
    seed: int
    scores: tuple[CandidateScore, ...]
    chosen: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        values = asdict(self)
        values["loss"] = list(self.loss)
        return values

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Selection:
        """The selection `to_dict` wrote."""
        fields = dict(values)
        fields["loss"] = tuple(fields["loss"])
        fields["scores"] = tuple(CandidateScore(**score) for score in fields["scores"])
        return cls(**fields)


def prior_settings(config: Mapping[str, Any]) -> dict[str, Any]:
    """What a resolved pbb config's prior training reads: `PRIOR_KEYS` and the prior's epochs.

    Two candidates with equal settings train the same prior for a seed, bit for bit, so the
    held-out prior episodes cannot tell them apart. `prior_loss_scope` counts only with a
    `prior_loss`.
    """
    full = PbbConfig.from_dict({k: v for k, v in config.items() if k != "seed"}, learner="pbb")
    values = full.to_dict()
    settings = {key: values[key] for key in PRIOR_KEYS}
    if settings["prior_loss"] is None:
        settings["prior_loss_scope"] = "all"
    settings["prior_epochs"] = full.num_prior_epochs
    return settings


def select_candidate(
    candidates: CandidateFile,
    train: Demonstrations,
    loss: BoundedNLL,
    monte_carlo: str,
    *,
    quick: bool = False,
    progress: bool = False,
) -> Selection:
    """The rule's choice (the module docstring): every eligible candidate's prior scored on its held-out prior episodes.

    Args:
        candidates: the candidate file.
        train: the task's training split (whole episodes); only each candidate's prior split is read.
        loss: the run's bounded loss: the priors' and the scores' loss, and what makes a candidate eligible.
        monte_carlo: the run's Monte-Carlo step ("kl" or "bernstein").
        quick: train the priors with `--quick`'s epochs, as a `--quick` run's candidates.
        progress: show the priors' tqdm bars.

    Returns:
        The `Selection`.

    Raises:
        PbviError: no eligible candidate with held-out prior episodes, or data a prior cannot be
            trained on.
    """
    resolved = candidates.resolved_configs(quick=quick)
    union_kl = candidates.union_kl
    trained: dict[str, tuple[float | None, int]] = {}
    scores = []
    for index, (candidate, config) in enumerate(zip(candidates.candidates, resolved, strict=True)):
        if not candidates.matches_protocol(index, loss, monte_carlo):
            note = f"not on this protocol ({candidate.loss} loss, {candidate.monte_carlo} step)"
            scores.append(CandidateScore(index, note=note))
            continue
        settings = prior_settings(config)
        key = json.dumps(settings, sort_keys=True)
        if key not in trained:
            trained[key] = _held_out_risk(settings, candidates.seed, train, loss, progress)
        risk, steps = trained[key]
        if risk is None:
            scores.append(CandidateScore(index, certified_steps=steps, note="no held-out prior episodes"))
            continue
        delta = PbbConfig.from_dict(config, learner="pbb").delta
        score = bounds.seeger_bound(risk, union_kl, steps, delta)
        scores.append(CandidateScore(index, holdout_risk=risk, certified_steps=steps, score=score))
    scored = [entry for entry in scores if entry.score is not None]
    if not scored:
        raise PbviError(
            f"{candidates.path}: no candidate on the {loss_label(loss)} loss with the {monte_carlo} step has "
            "held-out prior episodes to be scored on; name the run's --loss and --monte-carlo of a candidate"
        )
    chosen = min(scored, key=lambda entry: entry.score)  # the first of equal scores: the file's order
    return Selection(
        candidates_sha256=candidates.sha256,
        num_candidates=candidates.num_candidates,
        loss=(loss.sigma_min, loss.sigma_max, loss.z_max),
        monte_carlo=monte_carlo,
        quick=quick,
        seed=candidates.seed,
        scores=tuple(scores),
        chosen=chosen.index,
    )


def _held_out_risk(
    settings: Mapping[str, Any], seed: int, train: Demonstrations, loss: BoundedNLL, progress: bool
) -> tuple[float | None, int]:
    """(r̂ or None without held-out prior episodes, n̂) of the prior these settings train with `seed`."""
    values = {**settings, "epochs": settings["prior_epochs"], "seed": seed}
    config = PbbConfig.from_dict(values, learner="pbb")
    if config.time_feature:
        # its column would be added to the whole training split, the certificate split's values included
        raise PbviError("a pbb candidate with time_feature = true cannot be scored on its prior split alone")
    prior_part = prior_split(train, config.prior_fraction)
    num_prior = int(np.unique(prior_part.episode_ids).size)
    num_episodes = int(np.unique(train.episode_ids).size)
    steps = max(1, round((num_episodes - num_prior) * prior_part.num_steps / num_prior))
    if config.prior_holdout == 0.0:
        return None, steps
    trace = PbbPolicy(config).train_prior(train, loss=loss, progress=progress)
    risk = min(record["holdout_risk"] for record in trace if "holdout_risk" in record)
    if not math.isfinite(risk):
        raise PbviError(f"the prior of {dict(settings)!r} has a non-finite held-out risk {risk!r}")
    return risk, steps
