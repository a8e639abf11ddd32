"""The perturbed-network certificate: a PAC-Bayes bound for a point network (Dziugaite & Roy 2017).

A policy that exposes its trained networks (`HasPointNetworks`: `dnn`, `mcdropout`, `ensemble`,
or a plug-in) has no posterior of its own; this certifies the *Gaussian-perturbed policy* built
around it, which is a different predictor from the policy and is labelled so:

1. The training episodes are split as `pbb` splits them: the first half (by id) is the prior
   split, the rest the certified split (n steps).
2. The prior: the same learner, same config and seed (so the same initial weights), fitted on
   the prior split alone, its z-scoring from that split. P = (1/K) Σ_k N(θ^P_k, σ_P² I) over
   every weight, bias and output log-scale of its K members.
3. The posterior: the policy's own networks, fitted on the whole training split, re-expressed
   exactly in the prior's z-scoring (`PointNetworks.restandardized`), so the predictor reads
   nothing of the certified split but through θ. Q = (1/K) Σ_k N(θ_k, diag σ²): a member drawn
   uniformly, then Gaussian noise with one σ per parameter (shared by the members). The means
   stay at the trained weights; σ is chosen by minimizing the f-quad PAC-Bayes objective on the
   certified split, for each σ_P of `PRIOR_STDS`; the certified prior is the uniform mixture
   over that grid, which adds ln |grid| to the KL of whichever σ_P is kept.
4. The certificate (`bounds.certified_bound`) on the certified split with m networks drawn from
   Q (`protocol.perturbed_certificate`), the KL the convexity bound of `gaussian_kl_to`. It
   assumes i.i.d. steps, like the training-split certificate, and nothing else: it is valid.

Each evaluated env also gets the perturbed policy's held-out bounded risk and its return (one
network drawn per episode), so what was certified can be compared with what was deployed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pbvi_bench import bounds
from pbvi_bench.checks import check_integer, check_number
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.harness.spec import RunSpec
from pbvi_bench.policies.pbb import TorchBoundedNLL, pac_bayes_objective
from pbvi_bench.policies.point_networks import PointNetworks, gaussian_kl_to
from pbvi_bench.rollout import rollout

__all__ = [
    "NOISE_LEVELS",
    "PRIOR_FRACTION",
    "PRIOR_STDS",
    "NoiseLevel",
    "NoiseTradeoff",
    "PerturbedActor",
    "PerturbedCertificate",
    "best_isotropic_kl",
    "noise_tradeoff",
    "perturbed_certificate",
    "perturbed_columns",
    "weight_distance",
]

PRIOR_FRACTION = 0.5
"""Share of the training episodes (the first, by id) the prior network is fitted on."""
PRIOR_STDS = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
"""The σ_P grid; the certified prior is their uniform mixture (+ ln 7 nats of KL)."""
OPTIMIZER_STEPS = 300
"""Adam steps on ln σ for each σ_P."""
QUICK_OPTIMIZER_STEPS = 50
"""Adam steps on ln σ for each σ_P in a `--quick` run."""
OPTIMIZER_LR = 0.05
BATCH_STEPS = 1024
"""Certified-split steps per optimizer step."""
BATCH_NETWORKS = 8
"""Networks drawn from Q per optimizer step."""
NETWORK_CHUNK = 32
"""Networks evaluated at once in the certificate's Monte-Carlo step (bounds its memory)."""
OBJECTIVE_DELTA = 0.025
"""δ of the objective's ln(2√n/δ): the PAC-Bayes share of the protocol's δ = 0.05."""
PERTURBED_SEED = 991
"""Seeds the σ search (PERTURBED_SEED), the certificate's networks (+1) and the held-out ones (+2)."""


@dataclass(frozen=True)
class PerturbedCertificate:
    """The certified perturbed policy.

    Attributes:
        posterior: the policy's networks in the prior's z-scoring (Q's means).
        sigmas: per parameter tensor of one member, Q's standard deviations.
        prior_std: the σ_P kept.
        bound: the certificate (its KL includes ln |PRIOR_STDS|).
    """

    posterior: PointNetworks
    sigmas: tuple[torch.Tensor, ...]
    prior_std: float
    bound: bounds.BoundResult


def _objective_terms(
    posterior: PointNetworks,
    prior: PointNetworks,
    log_sigmas: Sequence[torch.Tensor],
    prior_std: float,
    loss: TorchBoundedNLL,
    x: torch.Tensor,
    y: torch.Tensor,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean bounded loss of `BATCH_NETWORKS` networks on the batch, KL) for the σ of `log_sigmas`."""
    sigmas = [s.exp() for s in log_sigmas]
    parameters, masks = posterior.draw(BATCH_NETWORKS, sigmas, generator, torch.float32)
    means, log_std = posterior.forward_z(x, parameters, masks)
    risk = loss(means, log_std, y).mean()
    kl = gaussian_kl_to(posterior, sigmas, prior, prior_std) + math.log(len(PRIOR_STDS))
    return risk, kl


def _optimize_sigmas(
    posterior: PointNetworks,
    prior: PointNetworks,
    prior_std: float,
    data: Demonstrations,
    spec: RunSpec,
    seed: int,
) -> tuple[tuple[torch.Tensor, ...], float]:
    """ln σ minimizing the f-quad objective on `data` for one σ_P; returns (σ, final objective)."""
    generator = torch.Generator().manual_seed(seed)
    standardizer = posterior.standardizer
    x_all, y_all = standardizer.observations(data.observations), standardizer.actions(data.actions)
    loss = TorchBoundedNLL(spec.loss, standardizer.act_std)
    log_sigmas = [
        torch.full(t.shape[1:], math.log(prior_std) - 1.0, dtype=torch.float32, requires_grad=True)
        for t in posterior.parameters()
    ]
    optimizer = torch.optim.Adam(log_sigmas, lr=OPTIMIZER_LR)
    rng = np.random.default_rng(seed)
    n = data.num_steps
    value = math.inf
    for _ in range(QUICK_OPTIMIZER_STEPS if spec.quick else OPTIMIZER_STEPS):
        rows = torch.from_numpy(rng.choice(n, size=min(BATCH_STEPS, n), replace=False))
        risk, kl = _objective_terms(
            posterior, prior, log_sigmas, prior_std, loss, x_all[rows], y_all[rows], generator
        )
        objective = pac_bayes_objective("f-quad", risk, kl.float(), n, OBJECTIVE_DELTA)
        optimizer.zero_grad()
        objective.backward()
        optimizer.step()
        value = float(objective.detach())
    return tuple(s.detach().exp() for s in log_sigmas), value


def sample_risks(
    networks: PointNetworks,
    sigmas: Sequence[torch.Tensor],
    data: Demonstrations,
    spec: RunSpec,
    num_networks: int,
    seed: int,
) -> np.ndarray:
    """(num_networks,) mean bounded loss over `data` of each network drawn from Q (i.i.d. draws)."""
    actions = data.actions.astype(np.float64)
    risks = []
    for start in range(0, num_networks, NETWORK_CHUNK):
        count = min(NETWORK_CHUNK, num_networks - start)
        means, variances = networks.sampled_predictive(data.observations, sigmas, count, seed + start)
        risks.append(spec.loss(means, variances, actions).mean(axis=1))
    return np.concatenate(risks)


def perturbed_certificate(
    policy_networks: PointNetworks, prior_networks: PointNetworks, certified: Demonstrations, spec: RunSpec
) -> PerturbedCertificate:
    """Certify the Gaussian-perturbed policy around `policy_networks` on the `certified` split.

    Args:
        policy_networks: the trained policy's networks (any z-scoring).
        prior_networks: the same learner's networks fitted on the prior split (its z-scoring).
        certified: the training episodes the prior did not see.
        spec: the run (its loss, δ and `perturbed_certificate`, the number m of networks).

    Returns:
        The certificate of the σ_P with the lowest objective.
    """
    posterior = policy_networks.restandardized(prior_networks.standardizer)
    best: tuple[float, float, tuple[torch.Tensor, ...]] | None = None
    for index, prior_std in enumerate(PRIOR_STDS):
        sigmas, value = _optimize_sigmas(
            posterior, prior_networks, prior_std, certified, spec, PERTURBED_SEED + 10 * index
        )
        if best is None or value < best[0]:
            best = (value, prior_std, sigmas)
    _, prior_std, sigmas = best
    with torch.no_grad():
        kl = float(gaussian_kl_to(posterior, sigmas, prior_networks, prior_std)) + math.log(len(PRIOR_STDS))
    risks = sample_risks(posterior, sigmas, certified, spec, spec.perturbed_certificate, PERTURBED_SEED + 1)
    result = bounds.certified_bound(
        risks,
        kl,
        certified.num_steps,
        delta=spec.delta,
        loss_description=spec.loss.describe()
        + "; the Gaussian-perturbed policy N(w, diag sigma^2) around the trained networks, not the policy itself",
        monte_carlo=spec.monte_carlo,
    )
    return PerturbedCertificate(posterior, sigmas, prior_std, result)


class PerturbedActor:
    """Acts with the perturbed policy: one network drawn from Q per episode (from its reset seed)."""

    def __init__(self, certificate: PerturbedCertificate) -> None:
        self.certificate = certificate
        self._networks: tuple[list[torch.Tensor], list[torch.Tensor] | None] | None = None

    def on_reset(self, seeds: Sequence[int]) -> None:
        """Draw row i's network from its episode's reset seed."""
        drawn = [self._draw(int(seed)) for seed in seeds]
        parameters = [torch.cat([d[0][i] for d in drawn]) for i in range(len(drawn[0][0]))]
        masks = (
            None
            if drawn[0][1] is None
            else [torch.cat([d[1][i] for d in drawn]) for i in range(len(drawn[0][1]))]
        )
        self._networks = (parameters, masks)

    def _draw(self, seed: int) -> tuple[list[torch.Tensor], list[torch.Tensor] | None]:
        generator = torch.Generator().manual_seed(PERTURBED_SEED + 3 + seed)
        return self.certificate.posterior.draw(1, self.certificate.sigmas, generator, torch.float32)

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Row i's mean action under row i's network, (rows, act_dim) float32 in action units."""
        if self._networks is None:
            raise PbviError("PerturbedActor needs on_reset(seeds) before acting")
        networks = self.certificate.posterior
        parameters, masks = self._networks
        inputs = networks.standardizer.observations(observations)
        with torch.no_grad():
            # row i through network i: network i reads a batch of one row
            means, _ = networks.forward_z(inputs.unsqueeze(1), parameters, masks)
        return networks.standardizer.action_means(means[:, 0]).astype(np.float32)


def perturbed_columns(
    certificate: PerturbedCertificate, env_id: str, validation: Demonstrations | None, spec: RunSpec
) -> dict[str, Any]:
    """One evaluated env's perturbed-policy columns: the certificate, its held-out risk and return."""
    outcome = rollout(PerturbedActor(certificate), env_id, episodes=spec.episodes)
    columns: dict[str, Any] = {
        "perturbed_bound": certificate.bound.bound,
        "perturbed_risk_train": certificate.bound.empirical_risk,
        "perturbed_kl": certificate.bound.kl,
        "perturbed_prior_std": certificate.prior_std,
        "perturbed_return_mean": float(outcome.returns.mean()),
    }
    if validation is not None:
        risk = float(
            sample_risks(
                certificate.posterior,
                certificate.sigmas,
                validation,
                spec,
                spec.posterior_samples,
                PERTURBED_SEED + 2,
            ).mean()
        )
        columns["perturbed_risk_val"] = risk
        columns["perturbed_bound_holds"] = bool(risk <= certificate.bound.bound)
    return columns


NOISE_LEVELS = (0.001, 0.003, 0.01, 0.03, 0.1)
"""The noise levels s of `noise_tradeoff`: the standard deviation on every parameter."""


def weight_distance(posterior: PointNetworks, prior: PointNetworks) -> float:
    """D², the members' mean squared distance ‖θ_k − θ^P_k‖² between matched members' parameters."""
    return sum(
        float((a - b).square().sum()) / a.shape[0]
        for a, b in zip(posterior.parameters(), prior.parameters(), strict=True)
    )


def best_isotropic_kl(posterior: PointNetworks, prior: PointNetworks, noise: float) -> tuple[float, float]:
    """The least KL(Q ‖ P) of isotropic noise over every prior std, and that std.

    With Q = (1/K) Σ_k N(θ_k, s² I), P = (1/K) Σ_k N(θ^P_k, σ_P² I), d parameters per member and
    D² = `weight_distance`, the KL of `gaussian_kl_to` is least at σ_P² = s² + D²/d, where it is
    (d/2) ln(1 + D²/(d s²)). A σ_P chosen so reads the posterior's weights, so this is no
    certificate's KL: every certificate of this noise with a σ_P grid pays at least this much.
    """
    noise = check_number("noise", noise, above=0.0)
    distance, dimension = weight_distance(posterior, prior), posterior.num_parameters()
    kl = 0.5 * dimension * math.log1p(distance / (dimension * noise**2))
    return kl, math.sqrt(noise**2 + distance / dimension)


@dataclass(frozen=True)
class NoiseLevel:
    """The perturbed policy at one noise level s (`noise_tradeoff`).

    Attributes:
        noise: s, the standard deviation of the Gaussian on every parameter.
        return_mean: its mean return over the protocol's episodes (one network per episode).
        risk_certified, risk_validation: its bounded risk on the certified split and the validation split.
        kl, prior_std: `best_isotropic_kl` and its σ_P.
        bound: the certificate with that KL: a floor under what noise s can certify.
    """

    noise: float
    return_mean: float
    risk_certified: float
    risk_validation: float
    kl: float
    prior_std: float
    bound: float


@dataclass(frozen=True)
class NoiseTradeoff:
    """`noise_tradeoff`'s answer: the network, its distance to the prior, and each noise level."""

    parameters: int
    """d, parameters per member."""
    distance: float
    """D², `weight_distance` to the prior's networks."""
    weight_norm: float
    """the members' mean ‖θ_k‖², to set D² beside."""
    certified_steps: int
    unperturbed_return: float
    """the return of the networks themselves, on the same episodes."""
    levels: tuple[NoiseLevel, ...]


def noise_tradeoff(
    policy_networks: PointNetworks,
    prior_networks: PointNetworks,
    certified: Demonstrations,
    validation: Demonstrations,
    env_id: str,
    spec: RunSpec,
    levels: Sequence[float] = NOISE_LEVELS,
) -> NoiseTradeoff:
    """What isotropic noise costs a point network in return, and the best certificate it could buy.

    For each s of `levels`: the return of the perturbed policy on `env_id`, its risks (m =
    `spec.perturbed_certificate` networks on the certified split, m/4 on validation), and the
    certificate (`bounds.certified_bound`, the protocol's δ and Monte-Carlo step) at the least KL
    any prior std gives (`best_isotropic_kl`). Where even that bound is vacuous at every s that keeps
    the return, no σ_P grid makes the perturbed-network certificate of this network say something.

    Raises:
        PbviError: `spec.perturbed_certificate` below 4.
    """
    networks = check_integer("perturbed_certificate", spec.perturbed_certificate, minimum=4)
    posterior = policy_networks.restandardized(prior_networks.standardizer)

    def returns(sigmas: tuple[torch.Tensor, ...], bound: bounds.BoundResult | None) -> float:
        actor = PerturbedActor(PerturbedCertificate(posterior, sigmas, 1.0, bound))
        return float(rollout(actor, env_id, episodes=spec.episodes).returns.mean())

    rows = []
    for index, noise in enumerate(levels):
        sigmas = tuple(torch.full(t.shape[1:], float(noise)) for t in posterior.parameters())
        kl, prior_std = best_isotropic_kl(posterior, prior_networks, noise)
        seed = PERTURBED_SEED + 100 * (index + 1)
        risks = sample_risks(posterior, sigmas, certified, spec, networks, seed)
        bound = bounds.certified_bound(
            risks,
            kl,
            certified.num_steps,
            delta=spec.delta,
            loss_description=spec.loss.describe()
            + f"; isotropic noise {noise}, the least KL of any prior std",
            monte_carlo=spec.monte_carlo,
        )
        validation_risks = sample_risks(posterior, sigmas, validation, spec, networks // 4, seed + 1)
        rows.append(
            NoiseLevel(
                noise=float(noise),
                return_mean=returns(sigmas, bound),
                risk_certified=float(risks.mean()),
                risk_validation=float(validation_risks.mean()),
                kl=kl,
                prior_std=prior_std,
                bound=bound.bound,
            )
        )
    return NoiseTradeoff(
        parameters=posterior.num_parameters(),
        distance=weight_distance(posterior, prior_networks),
        weight_norm=sum(float(t.square().sum()) / t.shape[0] for t in posterior.parameters()),
        certified_steps=certified.num_steps,
        unperturbed_return=returns(tuple(torch.zeros(t.shape[1:]) for t in posterior.parameters()), None),
        levels=tuple(rows),
    )
