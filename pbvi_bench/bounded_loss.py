"""The bounded Gaussian NLL: the loss in [0, 1] that the PAC-Bayes certificate speaks of.

The certificate of `pbvi_bench.bounds` holds for a loss with values in [0, 1]; a Gaussian NLL is
unbounded, so `BoundedNLL` clips the predictive standard deviation, clamps the standardized
error and rescales the result linearly onto [0, 1]. A held-out comparison must use the same loss
with the same settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pbvi_bench.checks import check_integer, check_number
from pbvi_bench.errors import PbviError
from pbvi_bench.metrics import validate_predictive

__all__ = ["BoundedNLL"]


def _half_log_two_pi_variance(variance: float | np.ndarray) -> float | np.ndarray:
    """1/2 ln(2 pi sigma^2): the normalizing part of a Gaussian NLL."""
    return 0.5 * np.log(2.0 * np.pi * variance)


@dataclass(frozen=True)
class BoundedNLL:
    """A Gaussian NLL made bounded: the loss in [0, 1] that the certificate speaks of.

    The certificate bounds the risk of this bounded loss, not of the raw NLL (which is
    unbounded); a held-out comparison must use the same loss with the same settings. Per step,
    with sigma~_d = clip(sigma_d, sigma_min, sigma_max),

        l = sum_d [1/2 ln(2 pi sigma~_d^2) + 1/2 min(((a_d - mu_d) / sigma~_d)^2, z_max^2)],

    which lies in the exact range [l_min, l_max] = [A 1/2 ln(2 pi sigma_min^2),
    A (1/2 ln(2 pi sigma_max^2) + 1/2 z_max^2)] for A action dimensions, and is rescaled to
    (l - l_min) / (l_max - l_min) in [0, 1]. The defaults are in action units.

    Attributes:
        sigma_min: lower clip of the predictive standard deviation, > 0.
        sigma_max: upper clip of the predictive standard deviation, > sigma_min.
        z_max: clamp of the absolute standardized error |a - mu| / sigma~, > 0.
    """

    sigma_min: float = 0.05
    sigma_max: float = 2.0
    z_max: float = 4.0

    def __post_init__(self) -> None:
        for name in ("sigma_min", "sigma_max"):
            object.__setattr__(self, name, check_number(name, getattr(self, name)))
        if not 0.0 < self.sigma_min < self.sigma_max:
            raise PbviError(
                f"need 0 < sigma_min < sigma_max, got sigma_min={self.sigma_min!r}, sigma_max={self.sigma_max!r}"
            )
        object.__setattr__(self, "z_max", check_number("z_max", self.z_max, above=0.0))

    def min_nll(self, action_dim: int) -> float:
        """l_min = A 1/2 ln(2 pi sigma_min^2), the smallest clamped NLL per step (nats)."""
        action_dim = check_integer("action_dim", action_dim, minimum=1)
        return action_dim * float(_half_log_two_pi_variance(self.sigma_min**2))

    def max_nll(self, action_dim: int) -> float:
        """l_max = A (1/2 ln(2 pi sigma_max^2) + 1/2 z_max^2), the largest clamped NLL per step (nats)."""
        action_dim = check_integer("action_dim", action_dim, minimum=1)
        return action_dim * (float(_half_log_two_pi_variance(self.sigma_max**2)) + 0.5 * self.z_max**2)

    def __call__(self, means: ArrayLike, variances: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """Per-sample, per-step bounded loss.

        Args:
            means: (S, B, A) float64, mu of each of S posterior samples at each of B steps.
            variances: (S, B, A) float64, >= 0, sigma^2 of each sample at each step.
            actions: (B, A) float64, the demonstrator's actions.

        Returns:
            (S, B) float64 in [0, 1] (rounding is clipped away).

        Raises:
            PbviError: on bad shapes, NaN/inf or negative variances.
        """
        means, variances, actions = validate_predictive(means, variances, actions, allow_zero_variance=True)
        action_dim = means.shape[2]
        clipped_variance = np.clip(variances, self.sigma_min**2, self.sigma_max**2)
        squared_error = np.minimum((actions - means) ** 2 / clipped_variance, self.z_max**2)
        nll = np.sum(_half_log_two_pi_variance(clipped_variance) + 0.5 * squared_error, axis=2)
        lowest, highest = self.min_nll(action_dim), self.max_nll(action_dim)
        return np.clip((nll - lowest) / (highest - lowest), 0.0, 1.0)

    def describe(self) -> str:
        """One line stating the clamps and the rescaling, for result files."""
        lowest, highest = self.min_nll(1), self.max_nll(1)
        return (
            f"bounded Gaussian NLL per step: sigma clipped to [{self.sigma_min:g}, {self.sigma_max:g}], "
            f"squared standardized error clamped at z_max^2 = {self.z_max**2:g}, summed over the A action "
            f"dims and rescaled linearly from [A*{lowest:.6g}, A*{highest:.6g}] nats to [0, 1] "
            f"(action units)"
        )
