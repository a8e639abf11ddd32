"""`dnn`: the paper's deterministic network: the same MLP trained by mean-squared error, no regularization.

For NLL and calibration it predicts N(f(x), σ²) with a per-dimension variance σ² fitted on its
training residuals after training (the maximum-likelihood variance of those residuals).

`keep_best = true` restores, after the last epoch, the weights with which a minibatch had the
lowest MSE of the whole training (the weights that step started from), as the original code's
DNN did; with `time_feature = true` that is config `paper`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch

from pbvi_bench.errors import PbviError
from pbvi_bench.policies.learner import Learner, LearnerConfig
from pbvi_bench.policies.networks import MLPWithVariance, layer_sizes
from pbvi_bench.policies.point_networks import PointNetworks

MIN_VARIANCE = 1e-8
"""Floor of a fitted variance on z-scored actions."""


@dataclass(frozen=True)
class DnnConfig(LearnerConfig):
    """Config of `dnn`: the shared keys (the paper's values) and the original code's checkpoint choice."""

    keep_best: bool = False
    """restore the weights of the lowest minibatch MSE seen in training instead of the last ones."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.keep_best, bool):
            raise PbviError(f"keep_best must be true or false, got {self.keep_best!r}")


class DnnPolicy(Learner):
    """A point-estimate MLP trained on the mean-squared error of z-scored actions (S = 1).

    Trace records: `epoch` and `loss`, the mean over the epoch's minibatches of the MSE (mean over
    steps and action dimensions, z-scored units).
    """

    name: ClassVar[str] = "dnn"
    config_class: ClassVar[type[LearnerConfig]] = DnnConfig

    def _build(self, obs_dim: int, act_dim: int) -> MLPWithVariance:
        """The MLP and its residual variance σ² (z-scored units)."""
        return MLPWithVariance(layer_sizes(obs_dim, self.config.hidden, act_dim))

    def _initialize_model(self, generator: torch.Generator, num_steps: int) -> None:
        self.model.network.initialize(generator)
        self._best: tuple[float, list[torch.Tensor]] | None = None

    def _train_step(
        self, observations: torch.Tensor, actions: torch.Tensor, minibatch: int
    ) -> dict[str, torch.Tensor]:
        loss = (self.model.network(observations) - actions).square().mean()
        if self.config.keep_best and (self._best is None or loss.item() < self._best[0]):
            # the weights this minibatch's MSE was measured at, before the step moves them
            self._best = (loss.item(), [p.detach().clone() for p in self.model.network.parameters()])
        self._descend(loss)
        return {"loss": loss.detach()}

    def _finish_fit(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        if self.config.keep_best and self._best is not None:
            for parameter, best in zip(self.model.network.parameters(), self._best[1], strict=True):
                parameter.copy_(best)
        residuals = (self.model.network(observations) - actions).double()
        self.model.variance.copy_(residuals.square().mean(0).clamp_min(MIN_VARIANCE))

    def _predict(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        means = self.model.network(observations).unsqueeze(0)
        return means, self.model.variance.expand(means.shape)

    def point_networks(self) -> PointNetworks:
        """The MLP with its fitted residual standard deviation (a fixed head), K = 1."""
        standardizer = self._require_fitted()
        return PointNetworks.from_mlp(
            self.model.network.layers, 0.5 * self.model.variance.log(), standardizer
        )
