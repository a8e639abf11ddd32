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
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import ClassVar, Self

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm

from pbvi_bench import bounds
from pbvi_bench.bounded_loss import LOSSES, BoundedNLL
from pbvi_bench.checks import check_choice, check_flag, check_integer, check_number, check_probability
from pbvi_bench.demonstrations import STEP_FIELDS, Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.base import EpochCallback
from pbvi_bench.policies.learner import (
    PREDICTION_SEED_OFFSET,
    Learner,
    LearnerConfig,
    minibatch_indices,
    predict_in_chunks,
    training_arrays,
)
from pbvi_bench.policies.networks import MeanFieldMLP, Standardizer, layer_sizes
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

OBJECTIVES = ("f-quad", "f-classic")
PRIOR_LOSS_SCOPES = ("all", "weights")
"""What of the prior's point estimate `PbbConfig.prior_loss` trains: every parameter, or the weights only."""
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
    in_prior = np.isin(demonstrations.episode_ids, episodes[:num_prior])
    return _episode_subset(demonstrations, in_prior, "prior"), _episode_subset(
        demonstrations, ~in_prior, "certificate"
    )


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
    arrays = {name: getattr(data, name)[mask] for name in STEP_FIELDS}
    subset = {"part": part, "episodes": np.unique(arrays["episode_ids"]).tolist()}
    return dataclasses.replace(data, **arrays, metadata={**data.metadata, "subset": subset})


class TorchBoundedNLL:
    """`BoundedNLL` in torch, differentiable, for z-scored predictions and actions.

    Per step, the value of `BoundedNLL(sigma_min, sigma_max, z_max)` in action units for the
    action-unit mean act_mean + act_std·μ and standard deviation act_std·e^s (the z-scoring's
    mean cancels in the error): with σ̃² = clip(act_std² e^{2s}, σ_min², σ_max²),

        ℓ = Σ_d [½ ln(2π σ̃_d²) + ½ min(act_std_d² (a_d − μ_d)² / σ̃_d², z_max²)], rescaled to [0, 1].

    Args:
        loss: the clamps (those the certificate speaks of).
        action_std: (act_dim,) the z-scoring's action standard deviations.
    """

    def __init__(self, loss: BoundedNLL, action_std: torch.Tensor) -> None:
        self.action_std = action_std.float()
        self.log_action_std = action_std.double().log().float()
        self.min_variance, self.max_variance = loss.sigma_min**2, loss.sigma_max**2
        self.max_squared_error = loss.z_max**2
        action_dim = int(action_std.shape[0])
        self.lowest = loss.min_nll(action_dim)
        self.width = loss.max_nll(action_dim) - self.lowest

    def __call__(self, means: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Per-sample, per-step bounded loss.

        Args:
            means: (S, B, A) float32, z-scored means of S networks.
            log_std: (S, 1, A) or (S, B, A) float32, s: log σ of z-scored actions.
            actions: (B, A) float32, z-scored actions.

        Returns:
            (S, B) float32 in [0, 1] (up to rounding).
        """
        variance = torch.exp(2.0 * (log_std + self.log_action_std)).clamp(
            self.min_variance, self.max_variance
        )
        squared = (((actions - means) * self.action_std).square() / variance).clamp(
            max=self.max_squared_error
        )
        nll = 0.5 * (torch.log(2.0 * math.pi * variance) + squared).sum(-1)
        return (nll - self.lowest) / self.width


def pac_bayes_objective(
    objective: str, risk: torch.Tensor, kl: torch.Tensor, num_steps: int, delta: float
) -> torch.Tensor:
    """A PAC-Bayes training objective of Pérez-Ortiz et al. (2021), an upper bound to minimize.

    With c = (KL + ln(2√n/δ)) / (2n):
    f-quad = (√(L̂ + c) + √c)²; f-classic = L̂ + √c.

    Args:
        objective: "f-quad" or "f-classic".
        risk: L̂, 0-d, the empirical bounded risk in [0, 1].
        kl: KL(Q ‖ P) in nats, 0-d.
        num_steps: n, the steps the certificate will count.
        delta: δ, in (0, 1).

    Returns:
        0-d, differentiable in `risk` and `kl`.

    Raises:
        PbviError: an unknown objective, n < 1 or δ outside (0, 1).
    """
    check_choice("objective", objective, OBJECTIVES)
    complexity = (kl + bounds.pac_bayes_log_term(num_steps, delta)) / (2 * num_steps)
    if objective == "f-quad":
        return (torch.sqrt(risk + complexity) + torch.sqrt(complexity)).square()
    return risk + torch.sqrt(complexity)


def _inverse_softplus(value: float) -> float:
    """ρ with softplus(ρ) = value > 0."""
    return math.log(math.expm1(value))


class PbbModel(nn.Module):
    """Q over θ = (w, s) and the prior's means θ_P = (w_P, s_P).

    State-dict keys: `network.mean`, `network.rho` (Q over the MLP's flat weights w, (1, D)),
    `log_std_mean`, `log_std_rho` (Q over s, (1, A)), and the buffers `prior_weights` (1, D) and
    `prior_log_std` (1, A).

    Args:
        sizes: layer widths, (obs_dim, *hidden, act_dim).
    """

    def __init__(self, sizes: tuple[int, ...]) -> None:
        super().__init__()
        self.network = MeanFieldMLP(sizes)
        action_dim = sizes[-1]
        self.log_std_mean = nn.Parameter(torch.zeros(1, action_dim))
        self.log_std_rho = nn.Parameter(torch.zeros(1, action_dim))
        self.register_buffer("prior_weights", torch.zeros(1, self.network.num_weights))
        self.register_buffer("prior_log_std", torch.zeros(1, action_dim))

    def means(self) -> torch.Tensor:
        """(1, D + A): μ, Q's means of (w, s)."""
        return torch.cat([self.network.mean, self.log_std_mean], dim=1)

    def stds(self) -> torch.Tensor:
        """(1, D + A): σ = softplus(ρ), Q's standard deviations of (w, s)."""
        return F.softplus(torch.cat([self.network.rho, self.log_std_rho], dim=1))

    def prior_means(self) -> torch.Tensor:
        """(1, D + A): θ_P."""
        return torch.cat([self.prior_weights, self.prior_log_std], dim=1)

    def draw(self, num_samples: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """S networks from Q by reparameterization (the weights' noise first, then the log σ's).

        Returns:
            weights: (S, D) float32; log_std: (S, A) float32; both differentiable in μ and ρ.
        """
        weights, _ = self.network.sample(num_samples, generator)
        noise = torch.randn(num_samples, self.log_std_mean.shape[1], generator=generator)
        return weights, self.log_std_mean + F.softplus(self.log_std_rho) * noise

    def evaluate(
        self, observations: torch.Tensor, weights: torch.Tensor, log_std: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The predictive of S networks at z-scored `observations: (batch, obs_dim)`.

        Returns:
            means: (S, batch, A) float32; log_std: (S, 1, A) float32 (z-scored action units).
        """
        return self.network(observations, weights), log_std.unsqueeze(1)

    def kl_divergence(self, prior_std: float) -> torch.Tensor:
        """0-d float32, differentiable: KL(Q ‖ N(θ_P, prior_std² I)) = Σ [ln(σ_P/σ) + (σ² + (μ − θ_P)²)/(2σ_P²) − ½]."""
        std = self.stds()
        squared = std.square() + (self.means() - self.prior_means()).square()
        return (math.log(prior_std) - std.log() + squared / (2.0 * prior_std**2) - 0.5).sum()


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
        """The certificate split of `train`: the episodes after the prior's (`split_episodes`)."""
        return split_episodes(train, self.config.prior_fraction)[1]

    def kl_divergence(self) -> float:
        """KL(Q ‖ P) + ln K in nats, over every weight, bias and log σ (closed form, float64).

        ln K (K = `prior_std_grid_size`) makes it an upper bound on KL(Q ‖ P_mix), P_mix the
        uniform mixture of the priors of the K candidate σ_P, which are all fixed before the
        certificate split: the certificate then holds whichever candidate was chosen. Where the
        candidates differ in their prior split too, + ln K is the union bound over the K
        certificates (δ/K each: ln(2√n/(δ/K)) = ln(2√n/δ) + ln K).
        """
        self._require_fitted()
        model = self.model
        with torch.no_grad():
            arrays = [
                values.double().numpy() for values in (model.means(), model.stds(), model.prior_means())
            ]
        kl = bounds.gaussian_kl(arrays[0], arrays[1], arrays[2], self.config.prior_std)
        return kl + self.config.mixture_kl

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
        self.prior_trace = self._fit_prior(
            (standardizer.observations(fitted_observations), standardizer.actions(fitted_actions)),
            holdout,
            (standardizer.observations(prior_observations), standardizer.actions(prior_actions)),
            prior_loss,
            loss,
            loss if config.prior_loss is not None and config.prior_loss_scope == "weights" else None,
            generator,
            rng,
            progress,
        )
        self.training_trace = self._fit_posterior(
            standardizer.observations(certificate_observations),
            standardizer.actions(certificate_actions),
            loss,
            generator,
            rng,
            on_epoch,
            progress,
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

    def _check_finite(self, value: float, phase: str, epoch: int) -> None:
        if not math.isfinite(value):
            name, lr = (
                ("posterior_lr", self.config.posterior_learning_rate)
                if phase == "posterior"
                else ("lr", self.config.lr)
            )
            raise PbviError(
                f"pbb {phase} training diverged at epoch {epoch}: loss is {value}; try a lower {name} (now {lr})"
            )

    def _fit_prior(
        self,
        fitted: tuple[torch.Tensor, torch.Tensor],
        holdout: tuple[torch.Tensor, torch.Tensor] | None,
        prior: tuple[torch.Tensor, torch.Tensor],
        loss: TorchBoundedNLL,
        selection_loss: TorchBoundedNLL,
        log_std_loss: TorchBoundedNLL | None,
        generator: torch.Generator,
        rng: np.random.Generator,
        progress: bool,
    ) -> list[dict[str, float]]:
        """Train θ_P, a point estimate, on the z-scored prior split with `loss`; set P and start Q at it.

        Each of `fitted`, `holdout` and `prior` is (z-scored observations, z-scored actions): the
        prior episodes trained on, the held-out ones, all of them. With `holdout`, θ_P is the
        epoch's parameters with the lowest held-out `selection_loss` (the first of equals); with
        `prior_refit`, θ_P is then trained again from the same start and minibatch seed on
        `prior` for that many epochs, as `prior_holdout = 0` would train it (trace records with
        `refit_risk` in place of `risk`). With `log_std_loss`, `loss` trains the weights only and
        `log_std_loss` the log σ s (each with the other's parameters held fixed); the recorded risk
        is still `loss`'s.
        """
        config, model = self.config, self.model
        model.network.initialize(rho_init=0.0, mean_init="fan_in", generator=generator)
        start = (model.network.mean.detach().clone(), self._initial_log_std())
        train = partial(self._train_point, loss=loss, log_std_loss=log_std_loss, rng=rng, progress=progress)
        trace, chosen = train(start, *fitted, config.num_prior_epochs, "risk", holdout, selection_loss)
        if config.prior_refit and holdout is not None:
            epochs = int(min(trace, key=lambda record: record["holdout_risk"])["epoch"])
            # a fresh minibatch stream: the refit is the prior_holdout = 0, prior_epochs = e one
            refit_trace, chosen = train(
                start, *prior, epochs, "refit_risk", rng=np.random.default_rng(config.seed)
            )
            trace += refit_trace
        chosen_weights, chosen_log_std = chosen
        with torch.no_grad():
            model.prior_weights.copy_(chosen_weights)
            model.prior_log_std.copy_(chosen_log_std)
            model.network.mean.copy_(chosen_weights)
            model.log_std_mean.copy_(chosen_log_std)
            rho = _inverse_softplus(config.prior_std)
            model.network.rho.fill_(rho)
            model.log_std_rho.fill_(rho)
        return trace

    def _train_point(
        self,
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
        rng: np.random.Generator,
        progress: bool,
    ) -> tuple[list[dict[str, float]], tuple[torch.Tensor, torch.Tensor]]:
        """Adam on the point estimate (w, s) from `start` for `epochs` epochs: (trace, chosen (w, s)).

        The chosen parameters are the last epoch's, or with `holdout` those with the lowest held-out
        `selection_loss`.
        """
        config, model = self.config, self.model
        weights = nn.Parameter(start[0].clone())
        log_std = nn.Parameter(start[1].clone())
        optimizer = torch.optim.Adam([weights, log_std], lr=config.lr)
        trace = []
        best: tuple[float, torch.Tensor, torch.Tensor] | None = None
        description = "fit pbb prior" if risk_key == "risk" else "refit pbb prior"
        bar = tqdm(range(1, epochs + 1), desc=description, unit="epoch", disable=not progress)
        for epoch in bar:
            risks = []
            for indices in minibatch_indices(rng, observations.shape[0], config.minibatches, 1):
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
            self._check_finite(record[risk_key], "prior", epoch)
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

    def _fit_posterior(
        self,
        observations: torch.Tensor,
        actions: torch.Tensor,
        loss: TorchBoundedNLL,
        generator: torch.Generator,
        rng: np.random.Generator,
        on_epoch: EpochCallback | None,
        progress: bool,
    ) -> list[dict[str, float]]:
        """Train Q on the z-scored certificate split with the configured PAC-Bayes objective."""
        config, model = self.config, self.model
        num_steps = observations.shape[0]
        optimizer = torch.optim.Adam(model.parameters(), lr=config.posterior_learning_rate)
        trace = []
        model.train()
        bar = tqdm(range(1, config.epochs + 1), desc="fit pbb posterior", unit="epoch", disable=not progress)
        for epoch in bar:
            objectives, risks = [], []
            for indices in minibatch_indices(rng, num_steps, config.minibatches, 1):
                weights, log_std = model.draw(config.num_samples, generator)
                means, spread = model.evaluate(observations[indices], weights, log_std)
                risk = loss(means, spread, actions[indices]).mean()
                kl = model.kl_divergence(config.prior_std) + config.mixture_kl
                objective = pac_bayes_objective(config.objective, risk, kl, num_steps, config.delta)
                optimizer.zero_grad(set_to_none=True)
                objective.backward()
                optimizer.step()
                objectives.append(objective.detach())
                risks.append(risk.detach())
            record = {
                "epoch": epoch,
                "loss": float(torch.stack(objectives).double().mean()),
                "risk_train": float(torch.stack(risks).double().mean()),
                "kl": self.kl_divergence(),
            }
            self._check_finite(record["loss"], "posterior", epoch)
            if on_epoch is not None:
                record.update(on_epoch(epoch) or {})
            trace.append(record)
            bar.set_postfix(loss=f"{record['loss']:.5g}", kl=f"{record['kl']:.4g}", refresh=False)
        bar.close()
        return trace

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
