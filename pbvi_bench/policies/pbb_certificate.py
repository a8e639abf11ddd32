"""`pbb`'s certificate terms: the data the harness certifies Q on and the KL the certificate pays.

The harness certifies Q on the certificate split only (`certificate_split`: the training
episodes after the prior's, which reach neither the z-scoring nor P), with at least
`PbbConfig.certificate_samples` networks drawn from Q, against `certified_kl`, KL(Q ‖ P) + ln K
(K: the candidates of the run's candidate file); `PbbPolicy` declares these, and no caveats.
"""

from __future__ import annotations

import torch

from pbvi_bench import bounds
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.policies.pbb_posterior import PbbModel
from pbvi_bench.policies.pbb_prior import split_episodes

__all__ = ["certificate_split", "certified_kl"]


def certificate_split(train: Demonstrations, prior_fraction: float) -> Demonstrations:
    """The certificate split of `train`: the episodes after the prior's (`split_episodes`)."""
    return split_episodes(train, prior_fraction)[1]


def certified_kl(model: PbbModel, prior_std: float, union_kl: float) -> float:
    """KL(Q ‖ P) + ln K in nats, over every weight, bias and log σ (closed form, float64).

    ln K is the union bound over the K candidates of the run's candidate file
    (`pbb_candidates`), each a prior fixed by its own prior split before its certificate split:
    at δ/K each, ln(2√n/(δ/K)) = ln(2√n/δ) + ln K, so every candidate's certificate holds at
    once with probability ≥ 1 − δ and the chosen one holds whichever it is. For candidates that
    differ in σ_P alone it is also the bound KL(Q ‖ P_mix) ≤ KL(Q ‖ P) + ln K on the uniform
    mixture of their priors.

    Args:
        model: Q and P.
        prior_std: σ_P.
        union_kl: ln K.
    """
    with torch.no_grad():
        arrays = [values.double().numpy() for values in (model.means(), model.stds(), model.prior_means())]
    kl = bounds.gaussian_kl(arrays[0], arrays[1], arrays[2], prior_std)
    return kl + union_kl
