"""A trained point network as plain tensors: what a Gaussian-perturbation certificate perturbs.

`PointNetworks` is the predictor of `dnn`, `mcdropout` and `ensemble` (and of any plug-in that
builds one): K ReLU MLPs on z-scored observations, each giving the Gaussian

    mean_a(x) = act_mean + act_std · y_k(z(x))[:A]
    var_a(x)  = act_std² · e^{2 v_k} · g_k(x),   g_k = 1 (head "fixed") or softplus(y_k(z(x))[A:]) + ε
                                                 (head "softplus", a predicted variance),

with v_k one log-scale per action dimension, and optional inverted dropout after every hidden
layer (one mask per network, shared by the batch). Its parameters θ_k are the weights, biases
and v_k; `restandardized` re-expresses the same functions under other z-scoring statistics,
exactly (an affine change of the first layer's inputs and of the mean outputs, a shift of v).

A Gaussian-perturbed predictor (Dziugaite & Roy 2017) draws a member k uniformly and θ ~
N(θ_k, diag σ²): `sampled_predictive` evaluates networks drawn so.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pbvi_bench.checks import check_choice, check_integer, check_number
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.networks import Standardizer

__all__ = ["HEADS", "SOFTPLUS_EPSILON", "PointNetworks"]

HEADS = ("fixed", "softplus")
SOFTPLUS_EPSILON = 1e-6
"""ε added to a softplus variance head (the `ensemble` learner's)."""


@dataclass(frozen=True)
class PointNetworks:
    """K trained MLPs and their Gaussian heads (see the module docstring), float64 tensors.

    Attributes:
        weights: per layer, (K, in, out): hidden = x @ W + b.
        biases: per layer, (K, 1, out).
        log_scale: (K, A), v_k: the log standard deviation of z-scored actions (head "fixed") or
            the log of the factor on the predicted standard deviation (head "softplus").
        standardizer: the z-scoring the networks read and write.
        head: "fixed" (outputs A means) or "softplus" (outputs A means, then A raw variances).
        dropout: probability of dropping a hidden unit in each network drawn (0: none).
    """

    weights: tuple[torch.Tensor, ...]
    biases: tuple[torch.Tensor, ...]
    log_scale: torch.Tensor
    standardizer: Standardizer
    head: str = "fixed"
    dropout: float = 0.0

    def __post_init__(self) -> None:
        check_choice("head", self.head, HEADS)
        check_number("dropout", self.dropout, minimum=0.0, below=1.0)
        object.__setattr__(self, "weights", tuple(w.detach().double() for w in self.weights))
        object.__setattr__(self, "biases", tuple(b.detach().double() for b in self.biases))
        object.__setattr__(self, "log_scale", self.log_scale.detach().double())
        if not self.weights or len(self.weights) != len(self.biases):
            raise PbviError(
                f"need one bias per weight and at least one layer, got {len(self.weights)} weights and {len(self.biases)} biases"
            )
        members, act_dim = self.num_members, self.act_dim
        outputs = act_dim * (2 if self.head == "softplus" else 1)
        if self.weights[0].shape[1] != self.standardizer.obs_dim or self.weights[-1].shape[2] != outputs:
            raise PbviError(
                f"the networks map {self.weights[0].shape[1]} inputs to {self.weights[-1].shape[2]} outputs; "
                f"the z-scoring and the {self.head!r} head need {self.standardizer.obs_dim} to {outputs}"
            )
        for weight, bias in zip(self.weights, self.biases, strict=True):
            if weight.dim() != 3 or weight.shape[0] != members or bias.shape != (members, 1, weight.shape[2]):
                raise PbviError(
                    f"layer shapes {tuple(weight.shape)} and {tuple(bias.shape)} are not (K, in, out) and (K, 1, out)"
                )
        if self.log_scale.shape != (members, act_dim):
            raise PbviError(
                f"log_scale must have shape ({members}, {act_dim}), got {tuple(self.log_scale.shape)}"
            )

    @classmethod
    def from_mlp(
        cls,
        layers: Sequence[torch.nn.Linear],
        log_std: torch.Tensor,
        standardizer: Standardizer,
        dropout: float = 0.0,
    ) -> PointNetworks:
        """One network (K = 1) from `nn.Linear` layers and its fixed log standard deviation (z-scored)."""
        weights = tuple(layer.weight.detach().double().T.unsqueeze(0) for layer in layers)
        biases = tuple(layer.bias.detach().double().view(1, 1, -1) for layer in layers)
        return cls(weights, biases, log_std.detach().double().view(1, -1), standardizer, "fixed", dropout)

    @property
    def num_members(self) -> int:
        return int(self.weights[0].shape[0])

    @property
    def act_dim(self) -> int:
        return self.standardizer.act_dim

    def parameters(self) -> tuple[torch.Tensor, ...]:
        """θ's tensors in a fixed order: each layer's weight and bias, then the log-scales."""
        return (*(t for pair in zip(self.weights, self.biases, strict=True) for t in pair), self.log_scale)

    def num_parameters(self) -> int:
        """Parameters of one member (the dimension of θ_k)."""
        return sum(int(t[0].numel()) for t in self.parameters())

    def restandardized(self, target: Standardizer) -> PointNetworks:
        """The same K predictive functions, reading and writing `target`'s z-scoring.

        With r_x = target.obs_std / obs_std and r_a = act_std / target.act_std, the first layer
        becomes W ← diag(r_x) W, b ← b + ((target.obs_mean − obs_mean) / obs_std) W; the mean
        outputs y ← r_a y + (act_mean − target.act_mean) / target.act_std; and v ← v + ln r_a.
        """
        source = self.standardizer
        if (target.obs_dim, target.act_dim) != (source.obs_dim, source.act_dim):
            raise PbviError(
                f"cannot re-express networks of {source.obs_dim} observations and {source.act_dim} actions "
                f"in z-scoring of {target.obs_dim} and {target.act_dim}"
            )
        weights, biases = list(self.weights), list(self.biases)
        ratio_in = (target.obs_std / source.obs_std).view(1, -1, 1)
        shift_in = ((target.obs_mean - source.obs_mean) / source.obs_std).view(1, 1, -1)
        biases[0] = biases[0] + shift_in @ weights[0]
        weights[0] = weights[0] * ratio_in
        ratio_out = source.act_std / target.act_std
        shift_out = (source.act_mean - target.act_mean) / target.act_std
        act_dim = self.act_dim
        scale = torch.ones(weights[-1].shape[2], dtype=torch.float64)
        scale[:act_dim] = ratio_out
        offset = torch.zeros_like(scale)
        offset[:act_dim] = shift_out
        weights[-1] = weights[-1] * scale.view(1, 1, -1)
        biases[-1] = biases[-1] * scale.view(1, 1, -1) + offset.view(1, 1, -1)
        log_scale = self.log_scale + ratio_out.log().view(1, -1)
        return dataclasses.replace(
            self, weights=tuple(weights), biases=tuple(biases), log_scale=log_scale, standardizer=target
        )

    def forward_z(
        self,
        inputs: torch.Tensor,
        parameters: Sequence[torch.Tensor],
        masks: Sequence[torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """z-scored (S, B, A) means and log standard deviations of S networks with `parameters`.

        Args:
            inputs: (B, obs_dim) z-scored observations shared by the S networks, or (S, B, obs_dim),
                network s reading `inputs[s]`; in the parameters' dtype.
            parameters: as `parameters()`, each with leading dimension S (one network each).
            masks: per hidden layer, (S, 1, width) inverted-dropout masks, or None.
        """
        num_layers = len(self.weights)
        hidden = inputs if inputs.dim() == 3 else inputs.expand(parameters[0].shape[0], *inputs.shape)
        for index in range(num_layers):
            hidden = torch.baddbmm(parameters[2 * index + 1], hidden, parameters[2 * index])
            if index < num_layers - 1:
                hidden = torch.relu(hidden)
                if masks is not None:
                    hidden = hidden * masks[index]
        log_scale = parameters[-1].unsqueeze(1)
        act_dim = self.act_dim
        if self.head == "fixed":
            return hidden, log_scale.expand_as(hidden)
        means, raw = hidden[..., :act_dim], hidden[..., act_dim:]
        return means, log_scale + 0.5 * torch.log(torch.nn.functional.softplus(raw) + SOFTPLUS_EPSILON)

    def draw(
        self,
        num_networks: int,
        sigmas: Sequence[torch.Tensor],
        generator: torch.Generator,
        dtype: torch.dtype,
    ) -> tuple[list[torch.Tensor], list[torch.Tensor] | None]:
        """Parameters and dropout masks of `num_networks` networks drawn from the perturbed predictor.

        Each network picks a member k uniformly and θ = θ_k + σ ⊙ ε, ε ~ N(0, I); `sigmas` are
        broadcastable to each parameter tensor of one member (e.g. one scalar per tensor).

        Returns:
            (parameters with leading dimension `num_networks`, masks or None).
        """
        num_networks = check_integer("num_networks", num_networks, minimum=1)
        members = torch.randint(self.num_members, (num_networks,), generator=generator)
        drawn = []
        for tensor, sigma in zip(self.parameters(), sigmas, strict=True):
            centre = tensor[members].to(dtype)
            noise = torch.randn(centre.shape, generator=generator, dtype=dtype)
            drawn.append(centre + noise * sigma.to(dtype))
        return drawn, self.draw_masks(num_networks, generator, dtype)

    def draw_masks(
        self, num_networks: int, generator: torch.Generator, dtype: torch.dtype
    ) -> list[torch.Tensor] | None:
        """Inverted-dropout masks, (num_networks, 1, width) per hidden layer, or None without dropout."""
        if self.dropout == 0.0:
            return None
        keep = 1.0 - self.dropout
        widths = [int(w.shape[2]) for w in self.weights[:-1]]
        return [
            torch.empty(num_networks, 1, width, dtype=dtype).bernoulli_(keep, generator=generator).div_(keep)
            for width in widths
        ]

    def sampled_predictive(
        self, observations: np.ndarray, sigmas: Sequence[torch.Tensor], num_networks: int, seed: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Means and variances in action units, (S, batch, A), of S networks drawn with `seed`.

        The same seed draws the same networks whatever the batch.
        """
        generator = torch.Generator().manual_seed(seed)
        parameters, masks = self.draw(num_networks, sigmas, generator, torch.float32)
        inputs = self.standardizer.observations(observations)
        with torch.no_grad():
            means, log_std = self.forward_z(inputs, parameters, masks)
        return self.standardizer.action_means(means), self.standardizer.action_variances(
            torch.exp(2.0 * log_std.double())
        )


def gaussian_kl_to(
    posterior: PointNetworks, sigmas: Sequence[torch.Tensor], prior: PointNetworks, prior_std: float
) -> torch.Tensor:
    """KL(Q ‖ P) in nats, differentiable in `sigmas`, for Q and P mixtures of K matched members.

    Q = (1/K) Σ_k N(θ_k, diag σ²) and P = (1/K) Σ_k N(θ^P_k, σ_P² I); by the joint convexity of
    the KL, KL(Q ‖ P) ≤ (1/K) Σ_k KL(N(θ_k, σ²) ‖ N(θ^P_k, σ_P²)), which is what is returned (it
    is exact for K = 1).
    """
    if posterior.num_members != prior.num_members:
        raise PbviError(
            f"the posterior has {posterior.num_members} members and the prior {prior.num_members}"
        )
    prior_std = check_number("prior_std", prior_std, above=0.0)
    total = torch.zeros((), dtype=torch.float64)
    log_prior = math.log(prior_std)
    for centre, prior_centre, sigma in zip(posterior.parameters(), prior.parameters(), sigmas, strict=True):
        per_member = centre[0].numel()
        variance = sigma.double().square().expand(centre[0].shape)
        distance = (centre - prior_centre).square().sum() / centre.shape[0]
        total = total + (
            per_member * log_prior
            - 0.5 * variance.log().sum()
            + (variance.sum() + distance) / (2 * prior_std**2)
            - 0.5 * per_member
        )
    return total
