"""`ensemble`: a deep ensemble of Gaussian-NLL networks (Lakshminarayanan et al. 2017).

Each of K members is the same MLP with a two-headed output, a mean μ_k(x) and a variance
σ²_k(x) = softplus(v_k(x)) + 1e-6 on z-scored actions, trained on the Gaussian NLL
½ Σ_d [log 2π σ²_kd + (a_d − μ_kd)² / σ²_kd]. Members differ by their initial weights and their
minibatch order; all K train in one batched computation. The adversarial-training term of the
original recipe is not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from pbvi_bench.checks import check_integer
from pbvi_bench.policies.learner import Learner, LearnerConfig
from pbvi_bench.policies.networks import StackedMLP, layer_sizes
from pbvi_bench.policies.point_networks import SOFTPLUS_EPSILON, PointNetworks

MIN_VARIANCE = SOFTPLUS_EPSILON
"""Added to each predicted variance on z-scored actions."""


@dataclass(frozen=True)
class EnsembleConfig(LearnerConfig):
    """Config of `ensemble`."""

    num_members: int = 5
    """K, independently initialized networks (Lakshminarayanan et al.: 5)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_integer("num_members", self.num_members, minimum=1)


class EnsemblePolicy(Learner):
    """A deep ensemble: S = K members, each with its own predicted Gaussian.

    Trace records: `epoch` and `loss`, the members' mean per-step Gaussian NLL (z-scored units),
    averaged over the epoch's minibatches.
    """

    name: ClassVar[str] = "ensemble"
    config_class: ClassVar[type[LearnerConfig]] = EnsembleConfig
    config: EnsembleConfig

    @property
    def num_orders(self) -> int:  # one minibatch order per member
        return self.config.num_members

    def _build(self, obs_dim: int, act_dim: int) -> nn.Module:
        return StackedMLP(layer_sizes(obs_dim, self.config.hidden, 2 * act_dim), self.config.num_members)

    def _initialize_model(self, generator: torch.Generator, num_steps: int) -> None:
        self.model.initialize(generator)

    def _heads(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        outputs = self.model(observations)
        means, raw = outputs.chunk(2, dim=-1)
        return means, F.softplus(raw) + MIN_VARIANCE

    def _train_step(
        self, observations: torch.Tensor, actions: torch.Tensor, minibatch: int
    ) -> dict[str, torch.Tensor]:
        means, variances = self._heads(observations)
        per_step = 0.5 * (variances.log() + (actions - means).square() / variances).sum(-1)
        member_loss = per_step.mean(1) + 0.5 * actions.shape[-1] * math.log(2 * math.pi)
        self._descend(member_loss.sum())
        return {"loss": member_loss.detach().mean()}

    def _predict(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self._heads(observations)

    def point_networks(self) -> PointNetworks:
        """The K members with their predicted variances (a softplus head, log-scale 0)."""
        standardizer = self._require_fitted()
        return PointNetworks(
            tuple(self.model.weights),
            tuple(self.model.biases),
            torch.zeros(self.config.num_members, standardizer.act_dim, dtype=torch.float64),
            standardizer,
            head="softplus",
        )
