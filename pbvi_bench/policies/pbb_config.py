"""`pbb`'s config, `PbbConfig`: the keys and their checks; the defaults are in `baselines/policies/pbb.toml`.

K, the candidates a certificate pays ln K for, is no config key: it is the number of candidates
in the run's candidate file (`pbb_candidates`), passed to `PbbPolicy.fit`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Self

from pbvi_bench.bounded_loss import LOSSES
from pbvi_bench.checks import check_choice, check_flag, check_integer, check_number, check_probability
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.learner import LearnerConfig
from pbvi_bench.policies.pbb_posterior import OBJECTIVES
from pbvi_bench.policies.pbb_prior import PRIOR_LOSS_SCOPES

__all__ = ["PbbConfig"]


@dataclass(frozen=True)
class PbbConfig(LearnerConfig):
    """Config of `pbb`; the defaults are in `baselines/policies/pbb.toml`."""

    objective: str = "f-quad"
    """the posterior's training objective: "f-quad" or "f-classic" (Pérez-Ortiz et al. 2021)."""
    prior_fraction: float = 0.5
    """share of the training episodes (the first, by id) the prior and the z-scoring are fitted on."""
    prior_std: float = 0.003
    """σ_P, the standard deviation of the prior N(θ_P, σ_P² I) and the posterior's initial σ."""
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
    """Adam's learning rate for Q on the certificate split; None: `lr`. The bound holds for every Q
    at once, so a learning rate fixed before the certificate split needs no union bound; one
    chosen among several by their certificates does, and each is then a candidate of its own.
    Q starts at P, and where the objective's risk gains little from moving, the minibatch noise
    alone moves μ and ρ: the KL it costs grows with the step size."""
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

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, learner: str) -> Self:
        """`LearnerConfig.from_dict`, refusing `prior_std_grid_size` with where K is said now."""
        if "prior_std_grid_size" in values:
            raise PbviError(
                f"prior_std_grid_size = {values['prior_std_grid_size']!r} is not a pbb config key: K is the "
                "number of candidates in the run's candidate file (baselines/candidates/<task>.toml)"
            )
        return super().from_dict(values, learner=learner)

    @property
    def num_prior_epochs(self) -> int:
        """The prior's epochs: `prior_epochs`, else `epochs`."""
        return self.epochs if self.prior_epochs is None else self.prior_epochs

    @property
    def posterior_learning_rate(self) -> float:
        """Q's learning rate: `posterior_lr`, else `lr`."""
        return self.lr if self.posterior_lr is None else self.posterior_lr
