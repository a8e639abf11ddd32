"""The bounded Gaussian NLL: the loss in [0, 1] that the PAC-Bayes certificate speaks of.

The certificate of `pbvi_bench.bounds` holds for a loss with values in [0, 1]; a Gaussian NLL is
unbounded, so `BoundedNLL` clips the predictive standard deviation, clamps the standardized
error and rescales the result linearly onto [0, 1]. A held-out comparison must use the same loss
with the same settings.

Two settings are named in `LOSSES` (`loss_by_name` looks one up): `"default"`, the original
`BoundedNLL()` with sigma in [0.05, 2] and z_max = 4, and `"expert-calibrated"`, whose clips
`calibrate_loss` fixes from the experts' shipped demonstrations so that the expert's own
predictive scores low and a trivial predictor high. Under the default the two score close
together: per dimension their ln sigma differ by about 1.5 nats, small beside the default's
range of ln(2 / 0.05) + 4^2 / 2 = 11.7 nats, 8 of which are the error term's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from pbvi_bench.checks import check_choice, check_integer, check_number
from pbvi_bench.errors import PbviError
from pbvi_bench.metrics import validate_predictive

if TYPE_CHECKING:
    from pbvi_bench.demonstrations import Demonstrations

__all__ = [
    "CALIBRATION_EXPERT_QUANTILE",
    "CALIBRATION_APART_EPISODES",
    "CALIBRATION_SPLIT",
    "CALIBRATION_TASKS",
    "CALIBRATION_Z_MAX",
    "LOSSES",
    "BoundedNLL",
    "calibrate_loss",
    "expert_action_gaussian",
    "loss_by_name",
]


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


CALIBRATION_TASKS = (
    "pbvi/Swimmer-v0",
    "pbvi/HalfCheetah-v0",
    "pbvi/Hopper-v0",
    "pbvi/Walker2d-v0",
    "pbvi/Ant-v0",
    "pbvi/Humanoid-v0",
)
"""The tasks whose experts fix the `"expert-calibrated"` loss: the Gymnasium family, and only it,
so that adding other task families does not move the constants."""
CALIBRATION_SPLIT = "train"
"""The split of each of `CALIBRATION_TASKS` that `calibrate_loss` is given for `"expert-calibrated"`."""
CALIBRATION_APART_EPISODES = 10
"""Fresh expert episodes of each of `CALIBRATION_TASKS` (`pbvi_bench.collect.calibration_episodes`)
that `calibrate_loss` is given for `"calibrated-apart"`."""
CALIBRATION_EXPERT_QUANTILE = 0.75
"""sigma_min is this quantile of the expert's effective standard deviation (see `calibrate_loss`)."""
CALIBRATION_Z_MAX = 1.0
"""z_max of the calibrated loss: the squared standardized error is clamped at one sigma."""


def expert_action_gaussian(split: Demonstrations) -> tuple[np.ndarray, np.ndarray]:
    """The expert's predictive Gaussian per step in action units: (mean, effective std).

    For a Gaussian expert (`split.squash_bounds` is None) this is (expert_mean, expert_std). For
    a squashed expert, a = low + (tanh(u) + 1) h with h = (high - low) / 2 and
    u ~ N(expert_mean, expert_std^2), it is the first-order (delta-method) Gaussian of a around
    the squashed mean: mean = low + (tanh(mu) + 1) h (`split.expert_actions`) and
    std = expert_std h (1 - tanh(mu)^2), the pre-squash std times the squash's slope at mu.

    Args:
        split: one split of demonstrations.

    Returns:
        Two (T, act_dim) float64 arrays, the mean and the standard deviation.
    """
    mean = split.expert_mean.astype(np.float64)
    std = split.expert_std.astype(np.float64)
    bounds = split.squash_bounds
    if bounds is None:
        return mean, std
    low, high = bounds
    half_range = (high - low) / 2.0
    slope = half_range * (1.0 - np.tanh(mean) ** 2)
    return low + (np.tanh(mean) + 1.0) * half_range, std * slope


def calibrate_loss(splits: Sequence[Demonstrations]) -> BoundedNLL:
    """The bounded loss whose sigma range spans the experts' and a trivial predictor's sigma.

    The rule, over all the given splits together:

    - sigma_min = the `CALIBRATION_EXPERT_QUANTILE` (0.75) quantile (numpy's linear
      interpolation) of the expert's effective standard deviation over every step and action
      dimension of every split (`expert_action_gaussian`: expert_std itself for a Gaussian
      expert, expert_std h (1 - tanh(mu)^2) for a squashed one). Clipping at a high quantile,
      rather than the median, leaves most experts' sigma at the clip, so an expert's loss is
      mostly its error term and sits near the bottom of [0, 1] even for broad experts.
    - sigma_max = the median, over every action dimension of every split, of the standard
      deviation of the split's actions: the sigma of the trivial predictor
      N(mean of the actions, variance of the actions) per dimension.
    - z_max = `CALIBRATION_Z_MAX` (1.0), fixed: a small clamp keeps the error term from
      dominating the range, so a predictor with sigma near sigma_max and errors beyond one
      sigma sits near the top.

    Only the experts' data enter (their Gaussians and the actions they sampled), never a
    learner's. The `"expert-calibrated"` entry of `LOSSES` is this function's value on the
    `CALIBRATION_SPLIT` split of each of `CALIBRATION_TASKS`; `"calibrated-apart"` is its value on
    `CALIBRATION_APART_EPISODES` fresh episodes of each.

    Args:
        splits: one or more splits of demonstrations.

    Returns:
        The calibrated `BoundedNLL`.

    Raises:
        PbviError: when `splits` is empty, or the rule gives sigma_min >= sigma_max.
    """
    splits = list(splits)
    if not splits:
        raise PbviError("calibrate_loss needs at least one split of demonstrations, got none")
    expert_std = np.concatenate([expert_action_gaussian(split)[1].ravel() for split in splits])
    action_std = np.concatenate([split.actions.astype(np.float64).std(axis=0) for split in splits])
    return BoundedNLL(
        sigma_min=float(np.quantile(expert_std, CALIBRATION_EXPERT_QUANTILE)),
        sigma_max=float(np.median(action_std)),
        z_max=CALIBRATION_Z_MAX,
    )


LOSSES: dict[str, BoundedNLL] = {
    "default": BoundedNLL(),
    # calibrate_loss on the CALIBRATION_SPLIT of each of CALIBRATION_TASKS, to 4 significant digits;
    # recompute with: python -c "from pbvi_bench import datasets, bounded_loss as b;
    #   print(b.calibrate_loss([datasets.load(t, b.CALIBRATION_SPLIT) for t in b.CALIBRATION_TASKS]))"
    "expert-calibrated": BoundedNLL(sigma_min=0.1773, sigma_max=0.4357, z_max=1.0),
    # calibrate_loss on CALIBRATION_APART_EPISODES fresh episodes of each of CALIBRATION_TASKS; recompute with:
    # python -c "from pbvi_bench import bounded_loss as b; from pbvi_bench.collect import calibration_episodes as c;
    #   print(b.calibrate_loss([c(t, episodes=b.CALIBRATION_APART_EPISODES) for t in b.CALIBRATION_TASKS]))"
    "calibrated-apart": BoundedNLL(sigma_min=0.1790, sigma_max=0.4375, z_max=1.0),
}
"""The named bounded losses. `"default"` is `BoundedNLL()`, the loss used unless another is
named. `"expert-calibrated"` is `calibrate_loss` on the experts' training splits, which every
training-split certificate also certifies on; `"calibrated-apart"` is the same rule on fresh expert
episodes (reset seeds 5,000,000 + i) that no learner trains, selects or certifies on."""


def loss_by_name(name: str) -> BoundedNLL:
    """The bounded loss of `LOSSES` called `name`.

    Raises:
        PbviError: e.g. `loss must be one of ['default', 'expert-calibrated'], got 'calibrated'`.
    """
    return LOSSES[check_choice("loss", name, LOSSES)]
