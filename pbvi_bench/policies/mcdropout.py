"""`mcdropout`: the same MLP with dropout and weight decay, T stochastic passes at prediction (Gal & Ghahramani 2016).

Training minimizes the mean-squared error of z-scored actions plus the L2 term of the dropout
approximation to a Gaussian process with prior length-scale l and model precision τ:
Σ_k r_k ||W_k||², r_k = l² · keep_k / (2 N τ), with keep_k the keep-probability of layer k's input
(1 for the first layer: the observations are not dropped; 1 − p after a hidden layer), N the
number of training steps (Gal's UCI code regularizes weights, not biases). After training the noise
precision is fitted on the training data: 1/τ̂_d = mean over passes t and steps n of
(a_nd − f_t(x_n)_d)², the maximum-likelihood value of the average per-pass Gaussian log-likelihood.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch

from pbvi_bench.checks import check_integer, check_number
from pbvi_bench.policies.dnn import MIN_VARIANCE
from pbvi_bench.policies.learner import PREDICTION_SEED_OFFSET, Learner, LearnerConfig
from pbvi_bench.policies.networks import MLPWithVariance, layer_sizes
from pbvi_bench.policies.point_networks import PointNetworks

FIT_CHUNK = 4096
"""Training steps per block when the noise precision is fitted."""


@dataclass(frozen=True)
class McDropoutConfig(LearnerConfig):
    """Config of `mcdropout`."""

    dropout: float = 0.1
    """p, the probability of dropping a hidden unit, in training and in the T prediction passes."""
    num_passes: int = 50
    """T, stochastic forward passes (dropout masks) at prediction."""
    length_scale: float = 1e-2
    """l, the prior length-scale of the weight-decay term (Gal's UCI default)."""
    model_precision: float = 1.0
    """τ of the weight-decay term, in z-scored action units (the predictive precision is refit after training)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_number("dropout", self.dropout, minimum=0.0, below=1.0)
        check_integer("num_passes", self.num_passes, minimum=1)
        check_number("length_scale", self.length_scale, minimum=0.0)
        check_number("model_precision", self.model_precision, above=0.0)


class McDropoutPolicy(Learner):
    """MC dropout: S = T networks, one per fixed dropout mask, each with variance 1/τ̂.

    A prediction mask is shared by the whole batch (one mask = one network), drawn from a
    generator seeded with `config.seed + 2**32`, so predictions are deterministic and do not
    depend on the batch. Training masks are drawn per step.

    Trace records: `epoch`, `loss` (MSE plus weight decay, mean over minibatches) and `mse`.
    """

    name: ClassVar[str] = "mcdropout"
    config_class: ClassVar[type[LearnerConfig]] = McDropoutConfig
    config: McDropoutConfig

    def __init__(self, config: McDropoutConfig | None = None) -> None:
        super().__init__(config)
        self._masks: list[torch.Tensor] | None = None
        self._decay: list[float] = []

    @property
    def _keep(self) -> float:
        return 1.0 - float(self.config.dropout)

    def _build(self, obs_dim: int, act_dim: int) -> MLPWithVariance:
        """The MLP and its fitted noise variance 1/τ̂ (z-scored units)."""
        return MLPWithVariance(layer_sizes(obs_dim, self.config.hidden, act_dim))

    def _initialize_model(self, generator: torch.Generator, num_steps: int) -> None:
        self.model.network.initialize(generator)
        base = self.config.length_scale**2 / (2 * num_steps * self.config.model_precision)
        num_layers = len(self.model.network.layers)
        self._decay = [base * (1.0 if index == 0 else self._keep) for index in range(num_layers)]

    def _draw_masks(self, shape: tuple[int, ...], generator: torch.Generator) -> list[torch.Tensor]:
        """Inverted-dropout masks, one per hidden layer, each `(*shape, width)` float32."""
        keep = self._keep
        return [
            torch.empty(*shape, width).bernoulli_(keep, generator=generator).div_(keep)
            for width in self.model.network.sizes[1:-1]
        ]

    def _train_step(
        self, observations: torch.Tensor, actions: torch.Tensor, minibatch: int
    ) -> dict[str, torch.Tensor]:
        network = self.model.network
        masks = (
            self._draw_masks((observations.shape[0],), self._generator) if self.config.dropout > 0 else None
        )
        mse = (network(observations, masks) - actions).square().mean()
        decay = sum(
            rate * layer.weight.square().sum()
            for rate, layer in zip(self._decay, network.layers, strict=True)
        )
        loss = mse + decay
        self._descend(loss)
        return {"loss": loss.detach(), "mse": mse.detach()}

    def _forget_predictions(self) -> None:
        self._masks = None

    def _pass_means(self, observations: torch.Tensor) -> torch.Tensor:
        """(T, batch, act_dim) z-scored means of the T fixed-mask networks."""
        if self._masks is None:
            generator = torch.Generator().manual_seed(self.config.seed + PREDICTION_SEED_OFFSET)
            self._masks = self._draw_masks((self.config.num_passes, 1), generator)
        return self.model.network(observations, self._masks)

    def _finish_fit(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        total = torch.zeros(actions.shape[1], dtype=torch.float64)
        for x, y in zip(observations.split(FIT_CHUNK), actions.split(FIT_CHUNK), strict=True):
            total += (self._pass_means(x) - y).double().square().sum((0, 1))
        variance = total / (self.config.num_passes * observations.shape[0])
        self.model.variance.copy_(variance.clamp_min(MIN_VARIANCE))

    def _predict(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        means = self._pass_means(observations)
        return means, self.model.variance.expand(means.shape)

    def point_networks(self) -> PointNetworks:
        """The MLP, its fitted noise standard deviation and its dropout (a mask per network drawn), K = 1."""
        standardizer = self._require_fitted()
        variance = self.model.variance
        return PointNetworks.from_mlp(
            self.model.network.layers, 0.5 * variance.log(), standardizer, self.config.dropout
        )
