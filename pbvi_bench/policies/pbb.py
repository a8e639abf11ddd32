"""`pbb`: PAC-Bayes by backprop with a learned prior (Pérez-Ortiz et al., JMLR 2021), certified honestly.

The training episodes, in episode-id order, are split by episode: the first `prior_fraction`
of them are the prior split, the rest the certificate split (n steps). The predictor uses the
certificate split only through the posterior Q, which is what the certificate pays for:

1. z-scoring of observations and actions: fitted on the prior split.
2. The prior P = N(θ_P, prior_std² I) over θ = (w, s): w the weights and biases of the
   90-30-10 ReLU MLP, s the per-dimension log standard deviation of the predictive
   N(f_w(x), diag(e^{2s})) on z-scored actions. θ_P is the point estimate that minimizes the
   mean bounded loss on the prior split (Adam, `prior_epochs` epochs), stopped early: the
   epoch with the lowest bounded loss on the prior split's last `prior_holdout` of episodes,
   which it does not train on (with `prior_refit`, θ_P is then trained again on all the prior
   split's episodes for that many epochs). Where `prior_std` was chosen among K values
   (`prior_std_grid_size`), the certified prior is their uniform mixture, and
   KL(Q ‖ mixture) ≤ KL(Q ‖ P) + ln K is the KL that the objective and the certificate use.
3. The posterior Q = N(μ, diag(softplus(ρ)²)) over the same θ (the predictive σ is in Q and pays
   its share of the KL) starts at P (μ = θ_P, σ = prior_std) and is trained on the certificate
   split by minimizing, per minibatch (Pérez-Ortiz et al., equations of f_quad and f_classic),

       f-quad:     (√(L̂ + c) + √c)²,
       f-classic:  L̂ + √c,          c = (KL(Q ‖ P) + ln K + ln(2√n/δ)) / (2n),

   L̂ the minibatch's mean bounded loss under M networks drawn from Q: the run's `BoundedNLL`
   (the protocol's `loss`, passed to `fit`), in action units, the loss the harness certifies.
4. The harness certifies Q on the certificate split only (`certificate_data`) with at least
   `certificate_samples` networks drawn from Q, and the policy declares no caveats.

Rollouts act with the posterior mean network (θ = μ); `predictive` gives `prediction_samples`
networks drawn once from Q (seed + 2^32).

The splits and P's training (2.) are in `pbb_prior`, Q's model, loss, objective and training
(3.) in `pbb_posterior`, the certificate's split and KL (4.) in `pbb_certificate`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import ClassVar, Self

import numpy as np
import torch

from pbvi_bench.bounded_loss import LOSSES, BoundedNLL
from pbvi_bench.checks import check_choice, check_flag, check_integer, check_number, check_probability
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.base import EpochCallback
from pbvi_bench.policies.learner import (
    PREDICTION_SEED_OFFSET,
    Learner,
    LearnerConfig,
    predict_in_chunks,
    training_arrays,
)
from pbvi_bench.policies.networks import Standardizer, layer_sizes
from pbvi_bench.policies.pbb_certificate import certificate_split, certified_kl
from pbvi_bench.policies.pbb_posterior import (
    OBJECTIVES,
    PbbModel,
    TorchBoundedNLL,
    fit_posterior,
    pac_bayes_objective,
)
from pbvi_bench.policies.pbb_prior import PRIOR_LOSS_SCOPES, _holdout_episodes, fit_prior, split_episodes
from pbvi_bench.protocol import DEFAULT_LOSS

__all__ = [
    "OBJECTIVES",
    "PRIOR_LOSS_SCOPES",
    "PbbConfig",
    "PbbModel",
    "PbbPolicy",
    "TorchBoundedNLL",
    "pac_bayes_objective",
    "split_episodes",
]

POSTERIOR_CHUNK = 64
"""Networks drawn and evaluated at once by `posterior_predictive` (bounds its memory)."""
PRIOR_TRACE_FILE = "prior_trace.json"


@dataclass(frozen=True)
class PbbConfig(LearnerConfig):
    """Config of `pbb`; the defaults are in `baselines/policies/pbb.toml`."""

    objective: str = "f-quad"
    """the posterior's training objective: "f-quad" or "f-classic" (Pérez-Ortiz et al. 2021)."""
    prior_fraction: float = 0.5
    """share of the training episodes (the first, by id) the prior and the z-scoring are fitted on."""
    prior_std: float = 0.003
    """σ_P, the standard deviation of the prior N(θ_P, σ_P² I) and the posterior's initial σ."""
    prior_std_grid_size: int = 3
    """K, the candidate priors the config was chosen among (the σ_P values 0.003, 0.03, 0.1, times the
    prior fractions where the fraction was chosen too); the KL carries + ln K (a union bound)."""
    prior_epochs: int | None = None
    """epochs of the prior's training on the prior split; None: `epochs`."""
    prior_loss: str | None = None
    """the bounded loss (a name in `bounded_loss.LOSSES`) θ_P is trained on; None: the run's loss.
    The prior's epoch is still chosen by the run's loss, and Q is trained and certified on it. A
    loss with a wider z clamp gives the prior's mean a gradient from every step, where the
    expert-calibrated loss (z_max = 1) gives none to errors beyond one σ."""
    prior_loss_scope: str = "all"
    """what of θ_P trains on `prior_loss`: "all" (the weights and the predictive log σ s) or
    "weights" (the weights only; s trains on the run's loss, at the weights' means). With "all" a
    wider loss can leave s outside the run's σ clamps, where neither the prior nor Q gets a
    gradient in s (Swimmer: held-out risk 0.48 against 0.25). No effect without `prior_loss`."""
    prior_holdout: float = 0.2
    """share of the prior split's episodes (the last, at least one) held out to choose the prior's
    epoch, the one with the lowest held-out bounded loss; 0: the last epoch, all prior episodes."""
    prior_refit: bool = False
    """after the held-out episodes chose the epoch e, train θ_P again from the same initial
    parameters on all the prior split's episodes for e epochs (the held-out ones included), the
    point estimate the prior is centred at. Needs `prior_holdout` > 0."""
    posterior_lr: float | None = None
    """Adam's learning rate for Q on the certificate split; None: `lr`. It shapes Q only, so the
    bound (uniform over Q for a fixed prior) needs no union bound over it. Q starts at P, and
    where the objective's risk gains little from moving, the minibatch noise alone moves μ and
    ρ: the KL it costs grows with the step size."""
    num_samples: int = 1
    """M, networks drawn from Q per training step (Pérez-Ortiz et al.: 1)."""
    prediction_samples: int = 10
    """networks drawn once from Q for `predictive` (NLL and calibration); rollouts use Q's mean."""
    certificate_samples: int = 4000
    """m, networks drawn from Q for the certificate's Monte-Carlo step (at least the protocol's)."""
    delta: float = 0.025
    """δ of the training objective's ln(2√n/δ): the PAC-Bayes share of the protocol's δ = 0.05."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("objective", self.objective, OBJECTIVES)
        check_number("prior_fraction", self.prior_fraction, above=0.0, below=1.0)
        check_number("prior_std", self.prior_std, above=0.0)
        check_integer("prior_std_grid_size", self.prior_std_grid_size, minimum=1)
        if self.prior_epochs is not None:
            check_integer("prior_epochs", self.prior_epochs, minimum=1)
        if self.prior_loss is not None:
            check_choice("prior_loss", self.prior_loss, LOSSES)
        check_choice("prior_loss_scope", self.prior_loss_scope, PRIOR_LOSS_SCOPES)
        check_number("prior_holdout", self.prior_holdout, minimum=0.0, below=1.0)
        if check_flag("prior_refit", self.prior_refit) and self.prior_holdout == 0.0:
            raise PbviError(
                "prior_refit = true needs prior_holdout > 0 (the held-out episodes choose the refit's "
                "epochs), got prior_holdout = 0"
            )
        if self.posterior_lr is not None:
            check_number("posterior_lr", self.posterior_lr, above=0.0)
        check_integer("num_samples", self.num_samples, minimum=1)
        check_integer("prediction_samples", self.prediction_samples, minimum=1)
        check_integer("certificate_samples", self.certificate_samples, minimum=1)
        check_probability("delta", self.delta, open_interval=True)

    @property
    def num_prior_epochs(self) -> int:
        """The prior's epochs: `prior_epochs`, else `epochs`."""
        return self.epochs if self.prior_epochs is None else self.prior_epochs

    @property
    def posterior_learning_rate(self) -> float:
        """Q's learning rate: `posterior_lr`, else `lr`."""
        return self.lr if self.posterior_lr is None else self.posterior_lr

    @property
    def mixture_kl(self) -> float:
        """ln K: what the uniform mixture over the K candidate priors adds to KL(Q ‖ P) at most."""
        return math.log(self.prior_std_grid_size)


class PbbPolicy(Learner):
    """PAC-Bayes by backprop on the certificate split, against a prior learned on the prior split.

    Trace records: `training_trace` has one per posterior epoch: `epoch`; `loss`, the mean over
    the epoch's minibatches of the objective; `risk_train`, their mean bounded loss under the
    sampled networks; `kl`, KL(Q ‖ P) + ln K in nats after the epoch. `prior_trace` has one per
    prior epoch: `epoch`; `risk`, the mean minibatch bounded loss of the prior's point estimate
    (on `prior_loss` where it is set); and, with `prior_holdout` > 0, `holdout_risk`, its bounded
    loss on the run's loss on the held-out prior episodes after the epoch (θ_P is the epoch where
    it is lowest); with `prior_refit`, then one per refit epoch: `epoch` and `refit_risk`, the
    mean minibatch bounded loss on all prior episodes.

    Example:
        >>> from pbvi_bench.datasets import Demonstrations
        >>> data = Demonstrations.synthetic(num_episodes=4, steps=40)
        >>> policy = PbbPolicy(PbbConfig(epochs=2, minibatches=4)).fit(data, progress=False)
        >>> policy.act(data.observations[:3]).shape, policy.certificate_data(data).num_episodes
        ((3, 2), 2)
    """

    name: ClassVar[str] = "pbb"
    config_class: ClassVar[type[LearnerConfig]] = PbbConfig
    config: PbbConfig

    def __init__(self, config: PbbConfig | None = None) -> None:
        super().__init__(config)
        self.prior_trace: list[dict[str, float]] = []
        self._loss = BoundedNLL(*DEFAULT_LOSS)
        self._prediction: tuple[torch.Tensor, torch.Tensor] | None = None

    # -- the certificate's terms ----------------------------------------------------------------

    def certificate_caveats(self) -> list[str]:
        """None: z-scoring and prior come from the prior split; σ is in Q; the rest is Q."""
        return []

    @property
    def certificate_samples(self) -> int:
        """m, the networks the certificate's Monte-Carlo step draws (`config.certificate_samples`)."""
        return self.config.certificate_samples

    def certificate_data(self, train: Demonstrations) -> Demonstrations:
        """The certificate split of `train`: the episodes after the prior's (`certificate_split`)."""
        return certificate_split(train, self.config.prior_fraction)

    def kl_divergence(self) -> float:
        """KL(Q ‖ P) + ln K in nats, over every weight, bias and log σ (`certified_kl`: closed form, float64)."""
        self._require_fitted()
        return certified_kl(self.model, self.config.prior_std, self.config.mixture_kl)

    # -- training -------------------------------------------------------------------------------

    def _build(self, obs_dim: int, act_dim: int) -> PbbModel:
        return PbbModel(layer_sizes(obs_dim, self.config.hidden, act_dim))

    def fit(
        self,
        demonstrations: Demonstrations,
        *,
        on_epoch: EpochCallback | None = None,
        progress: bool = True,
        loss: BoundedNLL | None = None,
    ) -> Self:
        """Fit the z-scoring and the prior on the prior split, then Q on the certificate split.

        Deterministic for a given `config.seed` (a `torch.Generator` for the initial weights and
        every sampled network, a numpy Generator for the minibatch orders). The certificate
        split's values do not reach the z-scoring or the prior.

        Args:
            demonstrations: the training split (whole episodes, `episode_ids`).
            on_epoch: called as `on_epoch(epoch)` after each posterior epoch (from 1); a returned
                dict joins that epoch's trace record.
            progress: show tqdm bars (prior, then posterior).
            loss: the bounded loss both are trained on, the one the harness certifies (the
                run's protocol passes it); None: the default `BoundedNLL()`.

        Returns:
            self, trained.

        Raises:
            PbviError: data that cannot be split, parts with fewer steps than minibatches,
                non-finite values, or a loss that becomes non-finite.
        """
        config = self.config
        prior_part, certificate_part = split_episodes(demonstrations, config.prior_fraction)
        prior_observations, prior_actions = training_arrays(prior_part, config.minibatches)
        certificate_observations, certificate_actions = training_arrays(certificate_part, config.minibatches)
        fitted_part, holdout_part = _holdout_episodes(prior_part, config.prior_holdout)
        fitted_observations, fitted_actions = training_arrays(fitted_part, config.minibatches)
        generator = torch.Generator().manual_seed(config.seed)
        rng = np.random.default_rng(config.seed)
        standardizer = Standardizer.from_data(prior_observations, prior_actions)
        self.standardizer = standardizer
        self.model = self._build(prior_observations.shape[1], prior_actions.shape[1])
        self._forget_predictions()
        self._loss = BoundedNLL(*DEFAULT_LOSS) if loss is None else loss
        loss = TorchBoundedNLL(self._loss, standardizer.act_std)
        prior_loss = (
            loss
            if config.prior_loss is None
            else TorchBoundedNLL(LOSSES[config.prior_loss], standardizer.act_std)
        )
        holdout = None
        if holdout_part is not None:
            holdout = (
                standardizer.observations(holdout_part.observations),
                standardizer.actions(holdout_part.actions),
            )
        self.prior_trace = fit_prior(
            self.model,
            self._initial_log_std(),
            (standardizer.observations(fitted_observations), standardizer.actions(fitted_actions)),
            holdout,
            (standardizer.observations(prior_observations), standardizer.actions(prior_actions)),
            prior_loss,
            loss,
            loss if config.prior_loss is not None and config.prior_loss_scope == "weights" else None,
            num_epochs=config.num_prior_epochs,
            lr=config.lr,
            minibatches=config.minibatches,
            prior_std=config.prior_std,
            refit=config.prior_refit,
            seed=config.seed,
            generator=generator,
            rng=rng,
            progress=progress,
        )
        self.training_trace = fit_posterior(
            self.model,
            standardizer.observations(certificate_observations),
            standardizer.actions(certificate_actions),
            loss,
            objective_name=config.objective,
            epochs=config.epochs,
            lr=config.posterior_learning_rate,
            minibatches=config.minibatches,
            num_samples=config.num_samples,
            prior_std=config.prior_std,
            mixture_kl=config.mixture_kl,
            delta=config.delta,
            kl_divergence=self.kl_divergence,
            generator=generator,
            rng=rng,
            on_epoch=on_epoch,
            progress=progress,
        )
        self.model.eval()
        self._forget_predictions()
        return self

    def _initial_log_std(self) -> torch.Tensor:
        """(1, A): s with σ in action units = the prior split's action std clipped to [2σ_min, σ_max/2].

        Inside the clamps, so the bounded loss has a gradient in s from the first step; for a
        narrow range (σ_max < 4σ_min) the clip is to √(σ_min σ_max), its middle on a log scale.
        """
        loss = self._loss
        middle = math.sqrt(loss.sigma_min * loss.sigma_max)
        action_std = self.standardizer.act_std
        start = action_std.clamp(min(2.0 * loss.sigma_min, middle), max(0.5 * loss.sigma_max, middle))
        return (start / action_std).log().float().unsqueeze(0)

    # -- prediction -----------------------------------------------------------------------------

    def _forget_predictions(self) -> None:
        self._prediction = None

    def _predict(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self._prediction is None:
            generator = torch.Generator().manual_seed(self.config.seed + PREDICTION_SEED_OFFSET)
            self._prediction = self.model.draw(self.config.prediction_samples, generator)
        means, log_std = self.model.evaluate(observations, *self._prediction)
        return means, torch.exp(2.0 * log_std).expand_as(means)

    def predictive(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian action distribution of `prediction_samples` networks drawn once from Q.

        Equal to `posterior_predictive(observations, config.prediction_samples, config.seed + 2**32)`.

        Args:
            observations: (batch, obs_dim) float, raw observations.

        Returns:
            means: (S, batch, act_dim) float64 in action units.
            variances: (S, batch, act_dim) float64 in squared action units.
        """
        return super().predictive(observations)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The posterior mean network's action (θ = μ, w and s at Q's means).

        Args:
            observations: (batch, obs_dim) float, raw observations.

        Returns:
            (batch, act_dim) float32 in action units, not clipped.
        """
        x = self._z_observations(observations)
        model = self.model
        with torch.no_grad():
            means = torch.cat([model.network(chunk, model.network.mean) for chunk in x.split(4096)], dim=1)
        self._clock += 1
        return self.standardizer.action_means(means[0]).astype(np.float32)

    def posterior_predictive(
        self, observations: np.ndarray, num_samples: int, seed: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian action distribution under `num_samples` networks drawn i.i.d. from Q.

        The networks are drawn `POSTERIOR_CHUNK` at a time from one generator, so they depend
        only on `seed` and `num_samples`, not on the batch.

        Args:
            observations: (batch, obs_dim) float, raw observations.
            num_samples: S ≥ 1.
            seed: seeds the `torch.Generator` the networks are drawn from.

        Returns:
            means: (S, batch, act_dim) float64 in action units.
            variances: (S, batch, act_dim) float64 in squared action units.
        """
        check_integer("num_samples", num_samples, minimum=1)
        check_integer("seed", seed, minimum=0)
        x = self._z_observations(observations)
        standardizer = self.standardizer
        generator = torch.Generator().manual_seed(int(seed))
        shape = (num_samples, x.shape[0], standardizer.act_dim)
        means, variances = np.empty(shape), np.empty(shape)
        with torch.no_grad():
            for start in range(0, num_samples, POSTERIOR_CHUNK):
                stop = min(start + POSTERIOR_CHUNK, num_samples)
                draws = self.model.draw(stop - start, generator)
                chunk_means, chunk_variances = predict_in_chunks(
                    partial(self._evaluate_draws, draws=draws), x
                )
                means[start:stop] = standardizer.action_means(chunk_means)
                variances[start:stop] = standardizer.action_variances(chunk_variances)
        return means, variances

    def _evaluate_draws(
        self, observations: torch.Tensor, draws: tuple[torch.Tensor, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        means, log_std = self.model.evaluate(observations, *draws)
        return means, torch.exp(2.0 * log_std).expand_as(means)

    # -- persistence ----------------------------------------------------------------------------

    def save(self, directory: str | Path) -> Path:
        """Write what `Learner.save` writes and the prior's trace (`prior_trace.json`).

        Returns:
            The directory.
        """
        directory = super().save(directory)
        (directory / PRIOR_TRACE_FILE).write_text(json.dumps(self.prior_trace) + "\n")
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> Self:
        """Restore a saved policy exactly (it predicts bit-identically), with its prior's trace.

        Raises:
            PbviError: when the files are missing or were saved by another learner.
        """
        policy = super().load(directory)
        path = Path(directory) / PRIOR_TRACE_FILE
        if path.exists():
            policy.prior_trace = json.loads(path.read_text())
        return policy
