"""The protocols a scored policy implements: the few methods the harness calls.

Only `act` is required. A policy that also has `predictive` is scored on NLL, calibration and
Gibbs risk; one with `fit` is trained on the training split first; one with `kl_divergence` and
`posterior_predictive` gets a certified PAC-Bayes bound; one with `paper_bound_terms` also gets
the paper's heuristic bound; one with `training_trace` has its objective curve recorded; one
with `save` is checkpointed; one with `certificate_caveats` says whether its certificate is
valid; one with `certificate_data` and `certificate_samples` is certified on the part of the
training split its prior did not see; one with `point_networks` gets the perturbed-network
certificate when the protocol asks for it; a plug-in class with `loaded_files` (weights,
statistics) has those files' content, not their paths, in its rows' identity. The harness
discovers each with `isinstance(policy, Protocol)` (`loaded_files` on the class, before it is built).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, Self, runtime_checkable

import numpy as np

from pbvi_bench.demonstrations import Demonstrations

if TYPE_CHECKING:
    from pbvi_bench.policies.point_networks import PointNetworks

EpochCallback = Callable[[int], dict[str, float] | None]
"""`on_epoch(epoch)` called after every epoch (from 1); a returned dict joins that epoch's trace."""


@runtime_checkable
class Actor(Protocol):
    """A controller that acts: enough to be scored on reward."""

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Actions for a batch of raw observations.

        Args:
            observations: (batch, obs_dim) float, raw environment observations.

        Returns:
            actions: (batch, act_dim) float32 in the environment's units, not clipped.
        """
        ...


@runtime_checkable
class Policy(Actor, Protocol):
    """A controller with a Gaussian action distribution (S posterior samples, S = 1 for a point estimate)."""

    def predictive(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian action distribution under each of S posterior samples.

        Deterministic: repeated calls give identical arrays.

        Args:
            observations: (batch, obs_dim) float, raw environment observations.

        Returns:
            means: (S, batch, act_dim) float64 in action units.
            variances: (S, batch, act_dim) float64 in squared action units.
        """
        ...


@runtime_checkable
class Trainable(Protocol):
    """A policy the harness trains on the training split before scoring it."""

    def fit(
        self,
        demonstrations: Demonstrations,
        *,
        on_epoch: EpochCallback | None = None,
        progress: bool = True,
    ) -> Self:
        """Train on `demonstrations` (every statistic comes from them) and return self.

        Args:
            demonstrations: the training split.
            on_epoch: called as `on_epoch(epoch)` after each epoch (from 1); a returned dict is
                merged into that epoch's `training_trace` record.
            progress: show a progress bar (epoch, loss, rate, ETA).
        """
        ...


@runtime_checkable
class HasPosterior(Protocol):
    """A policy with a posterior Q over weights and a prior P: what a PAC-Bayes certificate needs."""

    def kl_divergence(self) -> float:
        """KL(Q || P) in nats over every weight and bias (closed form)."""
        ...

    def posterior_predictive(
        self, observations: np.ndarray, num_samples: int, seed: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian action distribution under `num_samples` networks drawn from Q.

        The same `seed` draws the same networks whatever the batch, so a dataset can be
        evaluated chunk by chunk under one set of sampled networks.

        Args:
            observations: (batch, obs_dim) float, raw environment observations.
            num_samples: S, the number of networks drawn.
            seed: seeds the `torch.Generator` the weights are drawn from.

        Returns:
            means: (S, batch, act_dim) float64 in action units.
            variances: (S, batch, act_dim) float64 in squared action units.
        """
        ...


@runtime_checkable
class DeclaresCertificateCaveats(Protocol):
    """A policy that says how its predictor depends on the certified (training) data beyond Q.

    A PAC-Bayes certificate pays, through KL(Q || P), only for what the posterior Q learned from
    the data it certifies; its prior P and everything else the predictor uses must be fixed
    before seeing them. A policy without this method gets `UNKNOWN_CAVEAT`: its certificate is
    not counted as valid.
    """

    def certificate_caveats(self) -> list[str]:
        """Each way the predictor uses the certified data that the bound does not pay for.

        Returns:
            One short reason per dependence, each one line without commas or semicolons (e.g.
            `input/output z-scoring fitted on the certified split`); empty when the predictor
            is Q alone under a data-free prior, so the certificate is valid.
        """
        ...


UNKNOWN_CAVEAT = "unknown whether the predictor uses the certified data"
"""The caveat of a policy that declares none (`DeclaresCertificateCaveats`)."""


@runtime_checkable
class HasCertificateSplit(Protocol):
    """A posterior certified on part of the training split, with its own number of posterior samples.

    A prior learned on some training episodes is fixed before the others only, so its
    certificate may use only those others. The harness computes the certificate (n, the
    empirical risk, the Monte-Carlo step) on `certificate_data(train)` with
    max(the protocol's posterior samples, `certificate_samples`) networks drawn from Q. A policy
    without these members is certified on the whole training split with the protocol's samples.
    """

    @property
    def certificate_samples(self) -> int:
        """m, the posterior samples the certificate's Monte-Carlo step should draw at least."""
        ...

    def certificate_data(self, train: Demonstrations) -> Demonstrations:
        """The steps of `train` the certificate may use (those the prior and z-scoring did not see).

        Called before `fit` too (the training trace monitors the certificate on these steps), so
        it depends on `train` and the config only.

        Args:
            train: the training split the policy was (or will be) fitted on.

        Returns:
            A subset of its episodes, whole episodes, their episode ids kept.
        """
        ...


@runtime_checkable
class HasPointNetworks(Protocol):
    """A policy whose predictor is trained networks, exposed for the perturbed-network certificate.

    `pbvi_bench.harness.perturbed` certifies the Gaussian-perturbed policy around these networks
    against a prior fitted, by the same learner, on part of the training episodes. The
    networks and their z-scoring must be the whole predictor: everything the policy took from
    its training data is in their parameters.
    """

    def point_networks(self) -> PointNetworks:
        """The trained networks, their heads and their z-scoring (`PointNetworks`)."""
        ...


@runtime_checkable
class DeclaresLoadedFiles(Protocol):
    """A plug-in class that names the files it loads, so that their content is part of its identity.

    The rows' `policy_hash` is the SHA-256 of the class's source file and of these files' bytes
    (not their names or paths): the same weights at another path pool with each other, weights
    overwritten at the same path do not. A `--set` value that is the path of one of these files
    enters the config and the `overrides` column as `sha256:<16 hex>` of its content; the class
    is still built with the path (`pbvi_bench.policies.identity`). It may also be a class
    attribute holding a list of paths.
    """

    @classmethod
    def loaded_files(cls, **config: object) -> list[str | Path]:
        """The files an instance built with `config` (the `--set` values) reads.

        Called on the class before it is built, with the keyword arguments it will be built
        with; relative paths are relative to the working directory. Each must exist.
        """
        ...


@runtime_checkable
class HasTrainingTrace(Protocol):
    """A policy that records its training objective, one dict per epoch (at least `epoch`, `loss`)."""

    training_trace: list[dict[str, float]]


@dataclass(frozen=True)
class PaperBoundTerms:
    """What the paper's bound needs beyond the KL and the data: its likelihood's λ and β.

    Attributes:
        likelihood_weight: λ, the factor on the log-likelihood in the training objective.
        likelihood_variance: β, the fixed variance of the Gaussian likelihood (z-scored actions).
    """

    likelihood_weight: float
    likelihood_variance: float


@runtime_checkable
class HasPaperBound(HasPosterior, Protocol):
    """A posterior trained with the paper's objective: the paper's bound applies to it."""

    def paper_bound_terms(self) -> PaperBoundTerms:
        """λ and β of the objective the posterior was trained with."""
        ...


@runtime_checkable
class Saveable(Protocol):
    """A policy that writes itself to a folder (the harness keeps it as the run's checkpoint)."""

    def save(self, directory: str | Path) -> Path:
        """Write the policy to `directory`; `pbvi_bench.policies.load(directory)` reads it back."""
        ...
