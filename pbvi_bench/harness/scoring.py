"""The metric groups of one evaluated env: reward, validation NLL, the paper's bound, the certificate.

Each group is a function of the policy, the run's settings and the data, returning its columns.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from pbvi_bench import bounds, datasets, metrics
from pbvi_bench.checks import check_integer
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError, UnknownNameError
from pbvi_bench.harness.spec import RunSpec
from pbvi_bench.policies.base import HasCertificateSplit, HasPaperBound, HasPosterior
from pbvi_bench.policies.caveats import caveats_of, invalid_reason
from pbvi_bench.rollout import RolloutResult, rollout
from pbvi_bench.tasks import TaskSpec

CERT_SEED = 777
"""Seed of the posterior samples drawn for the certificate (validation uses CERT_SEED + 1)."""
CERTIFICATE_BLOCK = 2**23
"""Bounded-loss values (samples x steps x action dims) evaluated at once for a `HasCertificateSplit`
policy's certificate, whose thousands of posterior samples would not fit in memory in one call."""


def nll_metrics(policy: Any, data: Demonstrations) -> dict[str, Any]:
    """Validation metrics of a policy's predictive on the demonstrator's executed actions."""
    means, variances = policy.predictive(data.observations)
    actions = data.actions.astype(np.float64)
    mean_actions = np.asarray(policy.act(data.observations), dtype=np.float64)
    return {
        "validation_steps": data.num_steps,
        "nll_gibbs": metrics.gibbs_nll(means, variances, actions),
        "nll_predictive": metrics.predictive_nll(means, variances, actions),
        "nll_gibbs_per_dim": _per_dim(metrics.gibbs_nll_per_dim(means, variances, actions)),
        "nll_predictive_per_dim": _per_dim(metrics.predictive_nll_per_dim(means, variances, actions)),
        "nll_expert": metrics.expert_nll(
            data.expert_mean, data.expert_std, actions, squash_bounds=data.squash_bounds
        ),
        "action_rmse": metrics.action_rmse(mean_actions, data.expert_actions),
        "coverage90": metrics.coverage(means, variances, actions, level=0.9),
    }


def _per_dim(values: np.ndarray) -> str:
    return ";".join(f"{v:.6g}" for v in values)


def has_posterior(policy: Any) -> bool:
    """Whether a policy offers what a PAC-Bayes certificate needs (a KL and posterior samples)."""
    return isinstance(policy, HasPosterior)


def sample_risks(
    policy: Any, data: Demonstrations, loss: bounds.BoundedNLL, *, num_samples: int, seed: int
) -> np.ndarray:
    """(num_samples, T) bounded losses of `num_samples` posterior networks at every step of `data`."""
    means, variances = policy.posterior_predictive(data.observations, num_samples, seed)
    return loss(means, variances, data.actions.astype(np.float64))


def blocked_sample_risks(
    policy: Any, data: Demonstrations, loss: bounds.BoundedNLL, *, num_samples: int, seed: int
) -> np.ndarray:
    """`sample_risks`, the steps evaluated in blocks of at most `CERTIFICATE_BLOCK` loss values.

    `posterior_predictive` draws the same networks for a seed whatever the batch, so each block
    is scored under the same `num_samples` networks.

    Returns:
        (num_samples, T) float64 bounded losses.
    """
    block = max(1, CERTIFICATE_BLOCK // (num_samples * data.act_dim))
    actions = data.actions.astype(np.float64)
    parts = []
    for start in range(0, data.num_steps, block):
        stop = start + block
        means, variances = policy.posterior_predictive(data.observations[start:stop], num_samples, seed)
        parts.append(loss(means, variances, actions[start:stop]))
    return np.concatenate(parts, axis=1)


def certificate_split(policy: Any, train: Demonstrations) -> Demonstrations:
    """The steps a policy's certificate may use: its `certificate_data(train)`, else all of `train`.

    Raises:
        PbviError: when `certificate_data` gives something other than whole episodes of `train`.
    """
    if not isinstance(policy, HasCertificateSplit):
        return train
    owner = type(policy).__name__
    data = policy.certificate_data(train)
    if not isinstance(data, Demonstrations):
        raise PbviError(f"{owner}.certificate_data() must return Demonstrations, got {type(data).__name__}")
    episodes = np.unique(data.episode_ids)
    counts = dict(zip(*np.unique(train.episode_ids, return_counts=True), strict=True))
    steps = dict(zip(*np.unique(data.episode_ids, return_counts=True), strict=True))
    if any(counts.get(episode) != steps[episode] for episode in episodes):
        raise PbviError(
            f"{owner}.certificate_data() must return whole episodes of the training split, "
            f"got episodes {episodes.tolist()!r} with other step counts"
        )
    return data


def certificate_samples(policy: Any, spec: RunSpec) -> int:
    """m of the certificate's Monte-Carlo step: the protocol's, or more where the policy asks for more."""
    if not isinstance(policy, HasCertificateSplit):
        return spec.posterior_samples
    wanted = check_integer(
        f"{type(policy).__name__}.certificate_samples", policy.certificate_samples, minimum=1
    )
    return max(spec.posterior_samples, wanted)


def episode_means(losses: np.ndarray, episode_ids: np.ndarray) -> np.ndarray:
    """(m, T) step losses -> (m, num_episodes) mean loss of each episode."""
    _, inverse, counts = np.unique(episode_ids, return_inverse=True, return_counts=True)
    sums = np.zeros((losses.shape[0], counts.size))
    np.add.at(sums, (slice(None), inverse), losses)
    return sums / counts


class Certificate(NamedTuple):
    """The training-split certificate of a run (`certificate`).

    Attributes:
        per_step: the bound with n = certified steps, assuming i.i.d. steps.
        per_episode: the bound with n = certified episodes, each episode's mean loss one draw.
        effective_steps: how many i.i.d. steps the certified steps are worth
            (`bounds.effective_sample_size` of Q's per-step loss), beside `per_step`.
    """

    per_step: bounds.BoundResult
    per_episode: bounds.BoundResult
    effective_steps: float


def certificate(policy: Any, train: Demonstrations, spec: RunSpec) -> Certificate:
    """The certified bound with n = certified steps, and with n = certified episodes.

    Both use the closed-form KL of the posterior to the prior; the episode version treats each
    episode's mean bounded loss as one i.i.d. draw. The certified steps are the training split,
    or the part of it a `HasCertificateSplit` policy names (`certificate_split`), and the
    Monte-Carlo step draws `certificate_samples(policy, spec)` networks: `spec.posterior_samples`,
    or more where such a policy asks for more. The effective sample size is that of the sampled
    networks' mean loss per step, the Gibbs loss the per-step bound is about.
    """
    kl = float(policy.kl_divergence())
    data = certificate_split(policy, train)
    num_samples = certificate_samples(policy, spec)
    score = blocked_sample_risks if isinstance(policy, HasCertificateSplit) else sample_risks
    losses = score(policy, data, spec.loss, num_samples=num_samples, seed=CERT_SEED)
    description = spec.loss.describe()
    per_step = bounds.certified_bound(
        losses.mean(axis=1),
        kl,
        data.num_steps,
        delta=spec.delta,
        loss_description=description,
        monte_carlo=spec.monte_carlo,
    )
    per_episode_losses = episode_means(losses, data.episode_ids)
    per_episode = bounds.certified_bound(
        per_episode_losses.mean(axis=1),
        kl,
        data.num_episodes,
        delta=spec.delta,
        loss_description=description + "; unit: one episode's mean loss, episodes i.i.d.",
        monte_carlo=spec.monte_carlo,
    )
    effective = bounds.effective_sample_size(losses.mean(axis=0), data.episode_ids)
    return Certificate(per_step, per_episode, effective)


def paper_terms(policy: Any, train: Demonstrations) -> dict[str, float] | None:
    """The paper's bound on the training split, or None for a policy it does not apply to.

    Needs a posterior trained with the paper's objective (`HasPaperBound`: its λ and β). The
    training NLL is the Gibbs NLL in z-scored action units (the paper's); the bound carries λ
    (`likelihood_weight`), as the paper prints it.
    """
    if not isinstance(policy, HasPaperBound):
        return None
    terms = policy.paper_bound_terms()
    means, variances = policy.predictive(train.observations)
    action_std = train.actions.astype(np.float64).std(axis=0)
    nll = metrics.gibbs_nll(means, variances, train.actions.astype(np.float64))
    train_nll = metrics.nll_to_standardized_units(nll, action_std)
    bound = bounds.paper_bound(
        float(policy.kl_divergence()),
        train_nll,
        train.num_steps,
        likelihood_weight=terms.likelihood_weight,
        likelihood_variance=terms.likelihood_variance,
    )
    return {
        "bound": bound,
        "train_nll": train_nll,
        "action_std": action_std,
        "likelihood_weight": terms.likelihood_weight,
    }


def _references(env: TaskSpec) -> tuple[float, float, str] | None:
    """(random return, expert return, reference task) for the normalized score of an env."""
    try:
        entries = datasets.read_manifest()["datasets"]
    except PbviError:
        return None
    for task_id in (env.id, env.nominal):
        if task_id in entries:
            entry = entries[task_id]
            return entry["random_return_mean"], entry["expert"]["return_stochastic_mean"], task_id
    return None


def validation_split(env: TaskSpec) -> Demonstrations | None:
    """The env's validation episodes, or None for an env without them (a ladder level)."""
    if "validation" not in datasets.splits_for(env.id):
        return None
    try:
        return datasets.load(env.id, "validation")
    except UnknownNameError:
        return None


def reward_columns(
    policy: Any, env: TaskSpec, episodes: int, *, inertia: str = "recomputed"
) -> tuple[dict[str, Any], RolloutResult]:
    """Rollout columns of one evaluated env: returns, failures, normalized score.

    Episode i resets with `EVAL_SEED + i` for every policy, so two policies' rows pair episode by
    episode; `inertia` is the shifted bodies' physics (`envs.make_env`).
    """
    kwargs = {"inertia": inertia} if inertia != "recomputed" else None
    outcome = rollout(policy.act, env.id, episodes=episodes, env_kwargs=kwargs)
    references = _references(env)
    mean = float(outcome.returns.mean())
    columns = {
        "env": env.id,
        "env_role": env.role,
        "shift_value": env.shift_value,
        "episodes": episodes,
        "failed_episodes": int(outcome.failed.sum()),
        "failure": outcome.first_failure,
        "return_mean": mean,
        "return_std": float(outcome.returns.std()),
        "returns": ";".join(repr(float(r)) for r in outcome.returns),
        "normalized_score": metrics.normalized_score(mean, references[0], references[1])
        if references
        else None,
        "score_reference": references[2] if references else None,
    }
    return columns, outcome


def nll_columns(policy: Any, validation: Demonstrations, spec: RunSpec) -> dict[str, Any]:
    """Validation NLL and calibration of a policy's predictive, and its held-out test-set bound."""
    return {**nll_metrics(policy, validation), "heldout_bound": _heldout_bound(policy, validation, spec)}


def paper_bound_columns(nll_gibbs: float, paper: dict[str, Any]) -> dict[str, Any]:
    """The paper's bound against λ times the validation NLL in the paper's units (z-scored actions).

    The bound is λ-scaled (`bounds.compare_paper_bound`); `paper_bound_margin` is (bound − λ·NLL)/λ,
    nats per step, and equals bound − NLL at λ = 1.
    """
    nll_paper = metrics.nll_to_standardized_units(nll_gibbs, paper["action_std"])
    comparison = bounds.compare_paper_bound(paper["bound"], nll_paper, paper["likelihood_weight"])
    return {
        "nll_paper_units": nll_paper,
        "paper_bound": paper["bound"],
        "paper_bound_lambda": comparison.likelihood_weight,
        "paper_bound_holds": comparison.holds,
        "paper_bound_margin": comparison.margin,
    }


def certificate_columns(
    policy: Any,
    validation: Demonstrations,
    spec: RunSpec,
    cert: Certificate,
    unregistered: Sequence[str] = (),
) -> dict[str, Any]:
    """The certificate (computed on the certified steps) against the bounded risk on held-out episodes.

    The certificate is valid only when the policy declares that its predictor uses the training
    split through Q alone (`caveats.caveats_of`) and nothing says its choice was not
    pre-registered (`unregistered`: `harness.registration`'s reasons); otherwise `cert_valid` is
    false, the caveats and reasons are `cert_invalid_reason` and `cert_bound_holds` is empty:
    the numbers stay, as diagnostics.
    """
    per_step, per_episode, effective_steps = cert
    caveats = [*caveats_of(policy), *unregistered]
    risk_val = float(
        sample_risks(
            policy, validation, spec.loss, num_samples=spec.posterior_samples, seed=CERT_SEED + 1
        ).mean()
    )
    return {
        "cert_bound": per_step.bound,
        "cert_bound_episodes": per_episode.bound,
        "cert_risk_train": per_step.empirical_risk,
        "cert_risk_val": risk_val,
        "cert_valid": not caveats,
        "cert_invalid_reason": invalid_reason(caveats),
        "cert_bound_holds": None if caveats else bool(risk_val <= per_step.bound),
        "cert_gap": per_step.bound - risk_val,
        "cert_kl": per_step.kl,
        "cert_assumption": per_step.assumption,
        "cert_effective_steps": effective_steps,
    }


def env_columns(
    policy: Any,
    env: TaskSpec,
    spec: RunSpec,
    paper: dict[str, Any] | None,
    cert: Certificate | None,
    validation: Demonstrations | None,
    unregistered: Sequence[str] = (),
) -> dict[str, Any]:
    """One evaluated env's metric groups: reward; NLL, paper bound, certificate where they apply.

    `validation` is the env's validation split (`validation_split`) for a policy with a
    predictive, else None (reward only); `unregistered` says why a certificate's choice was not
    pre-registered (`certificate_columns`).
    """
    columns, _ = reward_columns(policy, env, spec.episodes, inertia=spec.inertia)
    if validation is None:
        return columns
    columns.update(nll_columns(policy, validation, spec))
    if paper is not None:
        columns.update(paper_bound_columns(columns["nll_gibbs"], paper))
    if cert is not None:
        columns.update(certificate_columns(policy, validation, spec, cert, unregistered))
    return columns


def _heldout_bound(policy: Any, validation: Demonstrations, spec: RunSpec) -> float:
    """kl⁻¹ test-set bound on the bounded Gibbs risk from the validation steps (any policy).

    Assumes the validation steps are i.i.d. draws (they are not: steps of an episode depend on
    each other), like the per-step certificate. It needs no prior, so what the predictor took
    from the training split does not matter; only the validation episodes must be unseen.
    """
    means, variances = policy.predictive(validation.observations)
    risk = float(spec.loss(means, variances, validation.actions.astype(np.float64)).mean())
    return bounds.test_set_bound(risk, validation.num_steps, spec.delta)
