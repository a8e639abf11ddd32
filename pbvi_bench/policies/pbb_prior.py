"""`pbb`'s prior P: the prior and certificate splits, the held-out prior episodes, θ_P's training.

The training episodes split by episode into the prior split (the first, by id) and the
certificate split (`split_episodes`; `prior_split` builds the first alone); the prior split's last episodes are held out
(`_holdout_episodes`) to choose the epoch of θ_P, the point estimate `fit_prior` trains on the
others (and, with `prior_refit`, again on all of them for that many epochs). `fit_prior` then
sets P = N(θ_P, σ_P² I), σ_P the config's `prior_std` (the ln K of the run's candidates is
`PbbPolicy.union_kl`), and starts Q at P.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from pbvi_bench.checks import check_number
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.learner import minibatch_indices
from pbvi_bench.policies.pbb_posterior import PbbModel, TorchBoundedNLL, raise_if_diverged

__all__ = ["PRIOR_LOSS_SCOPES", "fit_prior", "prior_split", "split_episodes"]

PRIOR_LOSS_SCOPES = ("all", "weights")
"""What of the prior's point estimate `PbbConfig.prior_loss` trains: every parameter, or the weights only."""


def split_episodes(
    demonstrations: Demonstrations, prior_fraction: float
) -> tuple[Demonstrations, Demonstrations]:
    """The prior split and the certificate split: whole episodes, the first ones by id for the prior.

    The prior gets the first k = ⌊prior_fraction · E + ½⌋ of the E episodes, the certificate the
    other E − k; both keep their episode ids and the metadata, with `metadata["subset"]` naming
    the part and its episodes.

    Args:
        demonstrations: the training split.
        prior_fraction: in (0, 1).

    Returns:
        (prior split, certificate split).

    Raises:
        PbviError: not `Demonstrations`, or a fraction that leaves either part without an episode.
    """
    in_prior = _prior_mask(demonstrations, prior_fraction)
    return _episode_subset(demonstrations, in_prior, "prior"), _episode_subset(
        demonstrations, ~in_prior, "certificate"
    )


def prior_split(demonstrations: Demonstrations, prior_fraction: float) -> Demonstrations:
    """The prior split of `split_episodes` alone: the certificate split is not built, so none of its values is read.

    Raises:
        PbviError: as `split_episodes`.
    """
    return _episode_subset(demonstrations, _prior_mask(demonstrations, prior_fraction), "prior")


def _prior_mask(demonstrations: Demonstrations, prior_fraction: float) -> np.ndarray:
    """(T,) bool: the steps of the first ⌊prior_fraction · E + ½⌋ episodes (`split_episodes`)."""
    if not isinstance(demonstrations, Demonstrations):
        raise PbviError(
            f"pbb splits its training data by episode: it needs Demonstrations, got {type(demonstrations).__name__}"
        )
    prior_fraction = check_number("prior_fraction", prior_fraction, above=0.0, below=1.0)
    episodes = np.unique(demonstrations.episode_ids)
    num_prior = math.floor(prior_fraction * episodes.size + 0.5)
    if not 1 <= num_prior < episodes.size:
        raise PbviError(
            f"prior_fraction={prior_fraction!r} of {episodes.size} training episodes gives the prior "
            f"{num_prior} and the certificate {episodes.size - num_prior}; each needs at least one episode"
        )
    return np.isin(demonstrations.episode_ids, episodes[:num_prior])


def _holdout_episodes(prior: Demonstrations, holdout: float) -> tuple[Demonstrations, Demonstrations | None]:
    """The prior split's training episodes and its held-out last ones (None for `holdout` = 0)."""
    if holdout == 0.0:
        return prior, None
    episodes = np.unique(prior.episode_ids)
    num_held = max(1, math.floor(holdout * episodes.size + 0.5))
    if num_held >= episodes.size:
        raise PbviError(
            f"prior_holdout={holdout!r} of the prior's {episodes.size} episodes leaves none to train the "
            "prior on; use more episodes, a larger prior_fraction or prior_holdout=0"
        )
    held = np.isin(prior.episode_ids, episodes[-num_held:])
    return _episode_subset(prior, ~held, "prior"), _episode_subset(prior, held, "prior holdout")


def _episode_subset(data: Demonstrations, mask: np.ndarray, part: str) -> Demonstrations:
    """The episodes of `mask`, named in the metadata as the `part` of the split they are."""
    return data.steps_where(
        mask, subset={"part": part, "episodes": np.unique(data.episode_ids[mask]).tolist()}
    )


def _inverse_softplus(value: float) -> float:
    """ρ with softplus(ρ) = value > 0."""
    return math.log(math.expm1(value))


def fit_prior(
    model: PbbModel,
    start_log_std: torch.Tensor,
    fitted: tuple[torch.Tensor, torch.Tensor],
    holdout: tuple[torch.Tensor, torch.Tensor] | None,
    prior: tuple[torch.Tensor, torch.Tensor],
    loss: TorchBoundedNLL,
    selection_loss: TorchBoundedNLL,
    log_std_loss: TorchBoundedNLL | None,
    *,
    num_epochs: int,
    lr: float,
    minibatches: int,
    prior_std: float,
    refit: bool,
    seed: int,
    generator: torch.Generator,
    rng: np.random.Generator,
    progress: bool,
) -> list[dict[str, float]]:
    """Train θ_P, a point estimate, on the z-scored prior split with `loss`; set P and start Q at it.

    The weights start at `model.network.initialize` (drawn from `generator`), s at
    `start_log_std` (1, A). Each of `fitted`, `holdout` and `prior` is (z-scored observations,
    z-scored actions): the prior episodes trained on, the held-out ones, all of them. With
    `holdout`, θ_P is the epoch's parameters with the lowest held-out `selection_loss` (the first
    of equals); with `refit`, θ_P is then trained again from the same start and minibatch seed
    (`seed`) on `prior` for that many epochs, as `prior_holdout = 0` would train it (trace
    records with `refit_risk` in place of `risk`). With `log_std_loss`, `loss` trains the weights
    only and `log_std_loss` the log σ s (each with the other's parameters held fixed); the
    recorded risk is still `loss`'s. Adam with `lr`, `minibatches` per epoch, `num_epochs`
    epochs; P's and Q's initial standard deviation is `prior_std`.

    Returns:
        The prior's trace.

    Raises:
        PbviError: a loss that becomes non-finite.
    """
    model.network.initialize(rho_init=0.0, mean_init="fan_in", generator=generator)
    start = (model.network.mean.detach().clone(), start_log_std)
    train = partial(
        _train_point,
        model,
        loss=loss,
        log_std_loss=log_std_loss,
        lr=lr,
        minibatches=minibatches,
        rng=rng,
        progress=progress,
    )
    trace, chosen = train(start, *fitted, num_epochs, "risk", holdout, selection_loss)
    if refit and holdout is not None:
        epochs = int(min(trace, key=lambda record: record["holdout_risk"])["epoch"])
        # a fresh minibatch stream: the refit is the prior_holdout = 0, prior_epochs = e one
        refit_trace, chosen = train(start, *prior, epochs, "refit_risk", rng=np.random.default_rng(seed))
        trace += refit_trace
    chosen_weights, chosen_log_std = chosen
    with torch.no_grad():
        model.prior_weights.copy_(chosen_weights)
        model.prior_log_std.copy_(chosen_log_std)
        model.network.mean.copy_(chosen_weights)
        model.log_std_mean.copy_(chosen_log_std)
        rho = _inverse_softplus(prior_std)
        model.network.rho.fill_(rho)
        model.log_std_rho.fill_(rho)
    return trace


def _train_point(
    model: PbbModel,
    start: tuple[torch.Tensor, torch.Tensor],
    observations: torch.Tensor,
    actions: torch.Tensor,
    epochs: int,
    risk_key: str,
    holdout: tuple[torch.Tensor, torch.Tensor] | None = None,
    selection_loss: TorchBoundedNLL | None = None,
    *,
    loss: TorchBoundedNLL,
    log_std_loss: TorchBoundedNLL | None,
    lr: float,
    minibatches: int,
    rng: np.random.Generator,
    progress: bool,
) -> tuple[list[dict[str, float]], tuple[torch.Tensor, torch.Tensor]]:
    """Adam on the point estimate (w, s) from `start` for `epochs` epochs: (trace, chosen (w, s)).

    The chosen parameters are the last epoch's, or with `holdout` those with the lowest held-out
    `selection_loss`.
    """
    weights = nn.Parameter(start[0].clone())
    log_std = nn.Parameter(start[1].clone())
    optimizer = torch.optim.Adam([weights, log_std], lr=lr)
    trace = []
    best: tuple[float, torch.Tensor, torch.Tensor] | None = None
    description = "fit pbb prior" if risk_key == "risk" else "refit pbb prior"
    bar = tqdm(range(1, epochs + 1), desc=description, unit="epoch", disable=not progress)
    for epoch in bar:
        risks = []
        for indices in minibatch_indices(rng, observations.shape[0], minibatches, 1):
            means, spread = model.evaluate(observations[indices], weights, log_std)
            if log_std_loss is None:
                risk = loss(means, spread, actions[indices]).mean()
                objective = risk
            else:
                risk = loss(means, spread.detach(), actions[indices]).mean()
                objective = risk + log_std_loss(means.detach(), spread, actions[indices]).mean()
            optimizer.zero_grad(set_to_none=True)
            objective.backward()
            optimizer.step()
            risks.append(risk.detach())
        record = {"epoch": epoch, risk_key: float(torch.stack(risks).double().mean())}
        raise_if_diverged(record[risk_key], "prior", epoch, "lr", lr)
        if holdout is not None:
            with torch.no_grad():
                means, spread = model.evaluate(holdout[0], weights, log_std)
                record["holdout_risk"] = float(selection_loss(means, spread, holdout[1]).double().mean())
            if best is None or record["holdout_risk"] < best[0]:
                best = (record["holdout_risk"], weights.detach().clone(), log_std.detach().clone())
        trace.append(record)
        bar.set_postfix(risk=f"{record[risk_key]:.5g}", refresh=False)
    bar.close()
    if best is not None:
        return trace, (best[1], best[2])
    return trace, (weights.detach(), log_std.detach())
