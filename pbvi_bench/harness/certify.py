"""The fresh-episode certificate: a bound on the policy's expected bounded loss from the task's
certify split, episodes the policy never trained on, each episode's mean loss one draw.

Unlike the training-split certificate (`scoring.certificate`) it assumes nothing of the steps
within an episode and needs no data-free prior: the certify episodes are independent of the
training data, so the posterior itself is the prior (KL 0) and whatever the predictor fitted on
the training split is fixed before them. A policy with a posterior scores each episode under
`NETWORKS_PER_EPISODE` networks drawn for it alone; any other policy with a predictive under its
fixed predictive (the loss averaged over its fixed components, as `heldout_bound` does). Either
way the episode losses are i.i.d., and the run's `certify_step` bounds their mean
(`bounds.fresh_episode_bound`: the test-set kl bound, or the empirical Bernstein bound).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pbvi_bench import bounds, datasets
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.harness.scoring import CERT_SEED, episode_means, has_posterior
from pbvi_bench.harness.spec import RunSpec

CERTIFY_SEED = CERT_SEED + 2
"""Episode e of the certify split is scored under networks drawn with seed CERTIFY_SEED + e."""
NETWORKS_PER_EPISODE = 10
"""Networks drawn from a posterior for each certify episode (their mean loss is the episode's)."""
PREDICTIVE_BLOCK = 65_536
"""Steps evaluated at once by a policy's `predictive` on the certify split."""


def certify_split(task_id: str, episodes: int) -> Demonstrations:
    """The task's certify split, which must hold exactly `episodes` episodes.

    Raises:
        PbviError: no certify split collected, or one of another size; the message gives the
            command that collects the right one.
    """
    data = datasets.load(task_id, "certify")
    if data.num_episodes != episodes:
        raise PbviError(
            f"the certify split of {task_id!r} has {data.num_episodes} episodes, not {episodes}; collect "
            f"{episodes} with `pbvi-bench datasets collect --task {task_id} --split certify --episodes {episodes}`"
        )
    return data


def _predictive_losses(policy: Any, data: Demonstrations, spec: RunSpec) -> np.ndarray:
    """(S, T) bounded losses of the S fixed components of the policy's predictive (S = 1 for a
    point predictor) at every step of `data`."""
    actions = data.actions.astype(np.float64)
    parts = []
    for start in range(0, data.num_steps, PREDICTIVE_BLOCK):
        stop = start + PREDICTIVE_BLOCK
        means, variances = policy.predictive(data.observations[start:stop])
        parts.append(spec.loss(means, variances, actions[start:stop]))
    return np.concatenate(parts, axis=1)


def _posterior_episode_risks(policy: Any, data: Demonstrations, spec: RunSpec) -> np.ndarray:
    """(episodes,) mean loss of each episode under networks drawn from Q for it alone."""
    # One pass over the steps grouped by episode (a stable sort keeps each episode's step order).
    order = np.argsort(data.episode_ids, kind="stable")
    edges = [0, *(np.flatnonzero(np.diff(data.episode_ids[order])) + 1), order.size]
    observations, actions = data.observations[order], data.actions[order].astype(np.float64)
    risks = []
    for index, (start, stop) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        means, variances = policy.posterior_predictive(
            observations[start:stop], NETWORKS_PER_EPISODE, CERTIFY_SEED + index
        )
        risks.append(float(spec.loss(means, variances, actions[start:stop]).mean()))
    return np.array(risks)


def certify_columns(policy: Any, data: Demonstrations, spec: RunSpec) -> dict[str, Any]:
    """The fresh-episode certificate's columns for the run's nominal env.

    Args:
        policy: the seed's policy (with a predictive).
        data: the task's certify split (`certify_split`).
        spec: the run's spec (its bounded loss and delta).

    Returns:
        `certify_episodes`, `certify_risk` (the mean episode loss) and `certify_bound`.
    """
    if has_posterior(policy):
        risks = _posterior_episode_risks(policy, data, spec)
    else:
        risks = episode_means(_predictive_losses(policy, data, spec), data.episode_ids).mean(axis=0)
    return {
        "certify_episodes": int(risks.size),
        "certify_risk": float(risks.mean()),
        "certify_bound": bounds.fresh_episode_bound(risks, spec.delta, spec.certify_step),
    }
