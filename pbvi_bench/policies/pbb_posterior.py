"""`pbb`'s posterior Q and its training: the model of Q and P, the bounded loss in torch, the objective.

`PbbModel` holds Q = N(μ, diag(softplus(ρ)²)) over θ = (w, s), the MLP's weights and the
predictive log σ, and the prior's means θ_P; `TorchBoundedNLL` is the run's `BoundedNLL` in
torch on z-scored values; `pac_bayes_objective` is f-quad or f-classic; `fit_posterior` trains Q
on the certificate split with it, from Q = P.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm

from pbvi_bench import bounds
from pbvi_bench.bounded_loss import BoundedNLL
from pbvi_bench.checks import check_choice
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.base import EpochCallback
from pbvi_bench.policies.learner import minibatch_indices
from pbvi_bench.policies.networks import MeanFieldMLP

__all__ = [
    "OBJECTIVES",
    "PbbModel",
    "TorchBoundedNLL",
    "fit_posterior",
    "pac_bayes_objective",
    "raise_if_diverged",
]

OBJECTIVES = ("f-quad", "f-classic")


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


def raise_if_diverged(value: float, phase: str, epoch: int, rate_name: str, rate: float) -> None:
    """Raise where an epoch's mean training loss is not finite.

    Args:
        value: the epoch's mean loss.
        phase: "prior" or "posterior".
        epoch: the epoch, from 1.
        rate_name: the config key of the phase's learning rate, which the message suggests lowering.
        rate: its value.

    Raises:
        PbviError: `value` is NaN or infinite.
    """
    if not math.isfinite(value):
        raise PbviError(
            f"pbb {phase} training diverged at epoch {epoch}: loss is {value}; try a lower {rate_name} (now {rate})"
        )


def fit_posterior(
    model: PbbModel,
    observations: torch.Tensor,
    actions: torch.Tensor,
    loss: TorchBoundedNLL,
    *,
    objective_name: str,
    epochs: int,
    lr: float,
    minibatches: int,
    num_samples: int,
    prior_std: float,
    union_kl: float,
    delta: float,
    kl_divergence: Callable[[], float],
    generator: torch.Generator,
    rng: np.random.Generator,
    on_epoch: EpochCallback | None,
    progress: bool,
) -> list[dict[str, float]]:
    """Train Q on the z-scored certificate split with a PAC-Bayes objective: Adam, from Q = P (`fit_prior`).

    Args:
        model: Q and P; Q is trained in place.
        observations: (n, obs_dim) float32, the certificate split's z-scored observations.
        actions: (n, act_dim) float32, its z-scored actions.
        loss: the run's bounded loss.
        objective_name: "f-quad" or "f-classic" (`pac_bayes_objective`).
        epochs: passes over the certificate split.
        lr: Adam's learning rate.
        minibatches: minibatches per epoch.
        num_samples: M, networks drawn from Q per step.
        prior_std: σ_P.
        union_kl: ln K, added to KL(Q ‖ P): the union bound over the K candidates.
        delta: δ of the objective's ln(2√n/δ).
        kl_divergence: KL(Q ‖ P) + ln K in nats (float64), recorded after each epoch.
        generator: draws the networks.
        rng: draws the minibatch orders.
        on_epoch: called as `on_epoch(epoch)` after each epoch; a returned dict joins its record.
        progress: show a tqdm bar.

    Returns:
        The trace: per epoch `epoch`, `loss`, `risk_train` and `kl`.

    Raises:
        PbviError: a loss that becomes non-finite.
    """
    num_steps = observations.shape[0]
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    trace = []
    model.train()
    bar = tqdm(range(1, epochs + 1), desc="fit pbb posterior", unit="epoch", disable=not progress)
    for epoch in bar:
        objectives, risks = [], []
        for indices in minibatch_indices(rng, num_steps, minibatches, 1):
            weights, log_std = model.draw(num_samples, generator)
            means, spread = model.evaluate(observations[indices], weights, log_std)
            risk = loss(means, spread, actions[indices]).mean()
            kl = model.kl_divergence(prior_std) + union_kl
            objective = pac_bayes_objective(objective_name, risk, kl, num_steps, delta)
            optimizer.zero_grad(set_to_none=True)
            objective.backward()
            optimizer.step()
            objectives.append(objective.detach())
            risks.append(risk.detach())
        record = {
            "epoch": epoch,
            "loss": float(torch.stack(objectives).double().mean()),
            "risk_train": float(torch.stack(risks).double().mean()),
            "kl": kl_divergence(),
        }
        raise_if_diverged(record["loss"], "posterior", epoch, "posterior_lr", lr)
        if on_epoch is not None:
            record.update(on_epoch(epoch) or {})
        trace.append(record)
        bar.set_postfix(loss=f"{record['loss']:.5g}", kl=f"{record['kl']:.4g}", refresh=False)
    bar.close()
    return trace
