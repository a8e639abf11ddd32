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
   split's episodes for that many epochs). K is the number of candidates in the run's
   candidate file (`pbb_candidates`: every config, σ_P and variant a certificate on the task
   may be chosen from, `num_candidates` of `fit`); the objective and the certificate use
   KL(Q ‖ P) + ln K, the union bound over all K.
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

`PbbConfig` is in `pbb_config`, the splits and P's training (2.) in `pbb_prior`, Q's model,
loss, objective and training (3.) in `pbb_posterior`, the certificate's split and KL (4.) in
`pbb_certificate`; the candidate files K comes from in `pbb_candidates`, and the pre-registered
choice among their candidates in `pbb_select`.
"""

from __future__ import annotations

import json
import math
from functools import partial
from pathlib import Path
from typing import ClassVar, Self

import numpy as np
import torch

from pbvi_bench.bounded_loss import LOSSES, BoundedNLL
from pbvi_bench.checks import check_integer
from pbvi_bench.demonstrations import Demonstrations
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
from pbvi_bench.policies.pbb_config import PbbConfig
from pbvi_bench.policies.pbb_posterior import (
    OBJECTIVES,
    PbbModel,
    TorchBoundedNLL,
    fit_posterior,
    pac_bayes_objective,
)
from pbvi_bench.policies.pbb_prior import (
    PRIOR_LOSS_SCOPES,
    _holdout_episodes,
    fit_prior,
    prior_split,
    split_episodes,
)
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
CANDIDATES_FILE = "candidates.json"
"""A saved pbb policy's K (`num_candidates`), so a loaded one pays the same ln K."""


class PbbPolicy(Learner):
    """PAC-Bayes by backprop on the certificate split, against a prior learned on the prior split.

    Trace records: `training_trace` has one per posterior epoch: `epoch`; `loss`, the mean over
    the epoch's minibatches of the objective; `risk_train`, their mean bounded loss under the
    sampled networks; `kl`, KL(Q ‖ P) + ln K in nats after the epoch (`union_kl`). `prior_trace` has one per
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
        self.num_candidates = 1
        """K, the candidates the certificate and the objective pay ln K for (`fit`'s `num_candidates`)."""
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

    @property
    def union_kl(self) -> float:
        """ln K, K = `num_candidates`: the union bound over the candidates, added to KL(Q ‖ P)."""
        return math.log(self.num_candidates)

    def kl_divergence(self) -> float:
        """KL(Q ‖ P) + ln K in nats, over every weight, bias and log σ (`certified_kl`: closed form, float64)."""
        self._require_fitted()
        return certified_kl(self.model, self.config.prior_std, self.union_kl)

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
        num_candidates: int = 1,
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
            num_candidates: K, the candidates of the run's candidate file (the harness passes
                it); the objective and `kl_divergence` pay ln K. 1: a config fixed alone.

        Returns:
            self, trained.

        Raises:
            PbviError: data that cannot be split, parts with fewer steps than minibatches,
                non-finite values, a loss that becomes non-finite, or `num_candidates` < 1.
        """
        config = self.config
        self.num_candidates = check_integer("num_candidates", num_candidates, minimum=1)
        _, certificate_part = split_episodes(demonstrations, config.prior_fraction)
        certificate_observations, certificate_actions = training_arrays(certificate_part, config.minibatches)
        generator = torch.Generator().manual_seed(config.seed)
        rng = np.random.default_rng(config.seed)
        self._fit_prior(demonstrations, loss, generator, rng, progress)
        standardizer = self.standardizer
        self.training_trace = fit_posterior(
            self.model,
            standardizer.observations(certificate_observations),
            standardizer.actions(certificate_actions),
            TorchBoundedNLL(self._loss, standardizer.act_std),
            objective_name=config.objective,
            epochs=config.epochs,
            lr=config.posterior_learning_rate,
            minibatches=config.minibatches,
            num_samples=config.num_samples,
            prior_std=config.prior_std,
            union_kl=self.union_kl,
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

    def train_prior(
        self, demonstrations: Demonstrations, *, loss: BoundedNLL | None = None, progress: bool = True
    ) -> list[dict[str, float]]:
        """The first phase of `fit` alone: the z-scoring and θ_P on the prior split; Q is left at P.

        The same numbers as `fit`'s prior for the same seed; the certificate split is neither
        checked nor read (the pre-registered choice among candidates scores priors with it,
        `pbb_select`).

        Args:
            demonstrations: the training split (whole episodes).
            loss: the run's bounded loss; None: the default `BoundedNLL()`.
            progress: show a tqdm bar.

        Returns:
            The prior's trace (`prior_trace`).

        Raises:
            PbviError: data that cannot be split, a prior split with fewer steps than
                minibatches or non-finite values, or a loss that becomes non-finite.
        """
        seed = self.config.seed
        self._fit_prior(
            demonstrations, loss, torch.Generator().manual_seed(seed), np.random.default_rng(seed), progress
        )
        return self.prior_trace

    def _fit_prior(
        self,
        demonstrations: Demonstrations,
        loss: BoundedNLL | None,
        generator: torch.Generator,
        rng: np.random.Generator,
        progress: bool,
    ) -> None:
        """Fit the z-scoring and θ_P on the prior split (`train_prior`), drawing from `generator` and `rng`."""
        config = self.config
        prior_part = prior_split(demonstrations, config.prior_fraction)
        prior_observations, prior_actions = training_arrays(prior_part, config.minibatches)
        fitted_part, holdout_part = _holdout_episodes(prior_part, config.prior_holdout)
        fitted_observations, fitted_actions = training_arrays(fitted_part, config.minibatches)
        standardizer = Standardizer.from_data(prior_observations, prior_actions)
        self.standardizer = standardizer
        self.model = self._build(prior_observations.shape[1], prior_actions.shape[1])
        self._forget_predictions()
        self._loss = BoundedNLL(*DEFAULT_LOSS) if loss is None else loss
        run_loss = TorchBoundedNLL(self._loss, standardizer.act_std)
        prior_loss = (
            run_loss
            if config.prior_loss is None
            else TorchBoundedNLL(LOSSES[config.prior_loss], standardizer.act_std)
        )
        holdout = None
        if holdout_part is not None:
            holdout = (
                standardizer.observations(holdout_part.observations),
                standardizer.actions(holdout_part.actions),
            )
        scoped = config.prior_loss is not None and config.prior_loss_scope == "weights"
        self.prior_trace = fit_prior(
            self.model,
            self._initial_log_std(),
            (standardizer.observations(fitted_observations), standardizer.actions(fitted_actions)),
            holdout,
            (standardizer.observations(prior_observations), standardizer.actions(prior_actions)),
            prior_loss,
            run_loss,
            run_loss if scoped else None,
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
        """Write what `Learner.save` writes, the prior's trace (`prior_trace.json`) and K (`candidates.json`).

        Returns:
            The directory.
        """
        directory = super().save(directory)
        (directory / PRIOR_TRACE_FILE).write_text(json.dumps(self.prior_trace) + "\n")
        (directory / CANDIDATES_FILE).write_text(json.dumps({"num_candidates": self.num_candidates}) + "\n")
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> Self:
        """Restore a saved policy exactly (it predicts bit-identically), with its prior's trace and K.

        Raises:
            PbviError: when the files are missing or were saved by another learner, or K is not
                an integer >= 1.
        """
        policy = super().load(directory)
        path = Path(directory) / PRIOR_TRACE_FILE
        if path.exists():
            policy.prior_trace = json.loads(path.read_text())
        path = Path(directory) / CANDIDATES_FILE
        if path.exists():
            saved = json.loads(path.read_text()).get("num_candidates")
            policy.num_candidates = check_integer(f"num_candidates of {str(path)!r}", saved, minimum=1)
        return policy
