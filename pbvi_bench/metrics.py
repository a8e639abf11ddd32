"""Evaluation metrics: pure array functions, no torch and no I/O.

A stochastic policy is evaluated through `S` draws of its predictive Gaussian at `B` steps with
`A` action dimensions: `means` and `variances` of shape (S, B, A) float64, one diagonal Gaussian
N(mu_s, diag(sigma_s^2)) per draw `s` (a posterior sample, an ensemble member or a dropout mask),
against `actions` of shape (B, A) float64, the demonstrator's actions at those steps. Its
predictive distribution is the mixture (1/S) sum_s N(mu_s, sigma_s^2). NLLs are in nats per step
(summed over action dimensions, averaged over steps) unless a name ends in `_per_dim`.

Every function rejects NaN or infinite inputs and inconsistent shapes with a `PbviError`.

These are the scores of one run. Statistics of several runs' scores (`bootstrap_ci`, `iqm`,
`pearson_r`) are `pbvi_bench.stats`, re-exported here under their old names.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.special
from numpy.typing import ArrayLike

from pbvi_bench.checks import check_probability, finite_array
from pbvi_bench.errors import PbviError

# Statistics across seeds live in `pbvi_bench.stats`; re-exported under their old names here.
from pbvi_bench.stats import bootstrap_ci, iqm, pearson_r

__all__ = [
    "action_rmse",
    "bootstrap_ci",
    "coverage",
    "expert_nll",
    "gaussian_log_density",
    "gibbs_nll",
    "gibbs_nll_per_dim",
    "iqm",
    "nll_to_standardized_units",
    "normalized_score",
    "pearson_r",
    "predictive_nll",
    "predictive_nll_per_dim",
    "validate_predictive",
]


def validate_predictive(
    means: ArrayLike, variances: ArrayLike, actions: ArrayLike, *, allow_zero_variance: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check and convert a policy's predictive Gaussians and the actions they are scored against.

    Args:
        means: (S, B, A) float, mu of each draw at each step.
        variances: (S, B, A) float, sigma^2 of each draw at each step; > 0 (>= 0 when
            `allow_zero_variance`).
        actions: (B, A) float, the demonstrator's actions.
        allow_zero_variance: accept sigma^2 = 0 (for losses that clip sigma from below).

    Returns:
        The three arrays as float64, shapes unchanged.

    Raises:
        PbviError: on wrong dimensions, mismatched shapes, NaN/inf, or non-positive variances.
    """
    means = finite_array("means", means)
    variances = finite_array("variances", variances)
    actions = finite_array("actions", actions)
    if means.ndim != 3:
        raise PbviError(
            f"means must have shape (S, B, A) (samples, steps, action dims), got shape {means.shape}"
        )
    if variances.shape != means.shape:
        raise PbviError(f"variances must have the shape of means {means.shape}, got shape {variances.shape}")
    if actions.shape != means.shape[1:]:
        raise PbviError(
            f"actions must have shape (B, A) = {means.shape[1:]} to match means {means.shape}, "
            f"got shape {actions.shape}"
        )
    if 0 in means.shape:
        raise PbviError(f"means must be non-empty in every dimension, got shape {means.shape}")
    smallest = float(variances.min())
    if smallest < 0.0 or (smallest == 0.0 and not allow_zero_variance):
        allowed = ">= 0" if allow_zero_variance else "> 0"
        raise PbviError(f"variances must be {allowed}, got a minimum of {smallest!r}")
    return means, variances, actions


def gaussian_log_density(means: ArrayLike, variances: ArrayLike, actions: ArrayLike) -> np.ndarray:
    """Per-dimension Gaussian log density log N(a_d | mu_d, sigma_d^2).

    log N(a | mu, sigma^2) = -1/2 ln(2 pi sigma^2) - (a - mu)^2 / (2 sigma^2).

    Args:
        means: (S, B, A) float64.
        variances: (S, B, A) float64, > 0.
        actions: (B, A) float64, broadcast over the S draws.

    Returns:
        (S, B, A) float64, in nats.

    Raises:
        PbviError: on bad shapes, NaN/inf or non-positive variances.
    """
    means, variances, actions = validate_predictive(means, variances, actions)
    return _log_density(means, variances, actions)


def _log_density(means: np.ndarray, variances: np.ndarray, actions: np.ndarray) -> np.ndarray:
    return -0.5 * np.log(2.0 * np.pi * variances) - 0.5 * (actions - means) ** 2 / variances


def gibbs_nll(means: ArrayLike, variances: ArrayLike, actions: ArrayLike) -> float:
    """Gibbs NLL: the expected NLL of one draw, E_s mean_b [-sum_d log N(a_bd | mu_sbd, sigma_sbd^2)].

    Args:
        means: (S, B, A) float64.
        variances: (S, B, A) float64, > 0.
        actions: (B, A) float64.

    Returns:
        Nats per step (summed over the A dimensions).

    Raises:
        PbviError: on bad shapes, NaN/inf or non-positive variances.
    """
    return float(gibbs_nll_per_dim(means, variances, actions).sum())


def gibbs_nll_per_dim(means: ArrayLike, variances: ArrayLike, actions: ArrayLike) -> np.ndarray:
    """Gibbs NLL of each action dimension: E_s mean_b [-log N(a_bd | mu_sbd, sigma_sbd^2)].

    Args:
        means: (S, B, A) float64.
        variances: (S, B, A) float64, > 0.
        actions: (B, A) float64.

    Returns:
        (A,) float64, nats per step per dimension; it sums to `gibbs_nll`.

    Raises:
        PbviError: on bad shapes, NaN/inf or non-positive variances.
    """
    return -gaussian_log_density(means, variances, actions).mean(axis=(0, 1))


def _log_mixture(log_densities: np.ndarray) -> np.ndarray:
    """log (1/S) sum_s exp(log_densities[s]) over axis 0, via logsumexp."""
    return scipy.special.logsumexp(log_densities, axis=0) - math.log(log_densities.shape[0])


def predictive_nll(means: ArrayLike, variances: ArrayLike, actions: ArrayLike) -> float:
    """NLL of the predictive mixture: mean_b [-log (1/S) sum_s prod_d N(a_bd | mu_sbd, sigma_sbd^2)].

    By Jensen's inequality it is at most `gibbs_nll`, with equality for S = 1.

    Args:
        means: (S, B, A) float64.
        variances: (S, B, A) float64, > 0.
        actions: (B, A) float64.

    Returns:
        Nats per step.

    Raises:
        PbviError: on bad shapes, NaN/inf or non-positive variances.
    """
    joint = gaussian_log_density(means, variances, actions).sum(axis=2)  # (S, B)
    return float(-_log_mixture(joint).mean())


def predictive_nll_per_dim(means: ArrayLike, variances: ArrayLike, actions: ArrayLike) -> np.ndarray:
    """NLL of each dimension's marginal mixture: mean_b [-log (1/S) sum_s N(a_bd | mu_sbd, sigma_sbd^2)].

    The marginals ignore the dependence between dimensions that the mixture induces, so the
    entries need not sum to `predictive_nll`.

    Args:
        means: (S, B, A) float64.
        variances: (S, B, A) float64, > 0.
        actions: (B, A) float64.

    Returns:
        (A,) float64, nats per step per dimension.

    Raises:
        PbviError: on bad shapes, NaN/inf or non-positive variances.
    """
    return -_log_mixture(gaussian_log_density(means, variances, actions)).mean(axis=0)


def expert_nll(
    expert_mean: ArrayLike,
    expert_std: ArrayLike,
    actions: ArrayLike,
    *,
    squash_bounds: tuple[ArrayLike, ArrayLike] | None = None,
) -> float:
    """NLL of the actions under the expert's own policy: the floor a learner can reach.

    mean_b [-sum_d log N(a_bd | mu^E_bd, (sigma^E_bd)^2)] for a Gaussian expert. For a squashed
    expert (SAC: a = low + (tanh(u) + 1) (high - low) / 2, u ~ N(mu^E, sigma^E^2)) the density
    gains the change of variables' Jacobian; actions are kept 1e-6 inside the bounds in the
    tanh scale so that float32 rounding at a saturated action stays finite.

    Args:
        expert_mean: (B, A) float64, the expert's mean (before the squash, when there is one).
        expert_std: (B, A) float64, > 0, the expert's standard deviation (likewise).
        actions: (B, A) float64, actions sampled from the expert's policy.
        squash_bounds: (low, high) of the action space for a squashed expert, else None.

    Returns:
        Nats per step.

    Raises:
        PbviError: on bad shapes, NaN/inf, non-positive standard deviations, or actions outside
            the squash bounds.
    """
    expert_mean = finite_array("expert_mean", expert_mean)
    expert_std = finite_array("expert_std", expert_std)
    if expert_mean.ndim != 2 or expert_std.shape != expert_mean.shape:
        raise PbviError(
            f"expert_mean and expert_std must have the same shape (B, A), got shapes "
            f"{expert_mean.shape} and {expert_std.shape}"
        )
    if expert_std.size and float(expert_std.min()) <= 0.0:
        raise PbviError(f"expert_std must be > 0, got a minimum of {float(expert_std.min())!r}")
    if squash_bounds is None:
        return gibbs_nll(expert_mean[None], expert_std[None] ** 2, actions)
    actions = finite_array("actions", actions)
    if actions.shape != expert_mean.shape:
        raise PbviError(f"actions must have shape {expert_mean.shape}, got {actions.shape}")
    low = np.broadcast_to(np.asarray(squash_bounds[0], np.float64), actions.shape)
    high = np.broadcast_to(np.asarray(squash_bounds[1], np.float64), actions.shape)
    if np.any(actions < low) or np.any(actions > high):
        raise PbviError("actions lie outside the squash bounds: they cannot come from a squashed expert")
    half_range = (high - low) / 2.0
    squashed = np.clip((actions - low) / half_range - 1.0, -1.0 + 1e-6, 1.0 - 1e-6)
    pre_squash = np.arctanh(squashed)
    log_jacobian = np.log1p(-(squashed**2)) + np.log(half_range)
    gaussian = gaussian_log_density(expert_mean[None], expert_std[None] ** 2, pre_squash)[0]
    return float(-(gaussian - log_jacobian).sum(axis=1).mean())


def action_rmse(mean_actions: ArrayLike, expert_mean: ArrayLike) -> float:
    """Root-mean-square error of the learner's mean action: sqrt(mean_bd (a^L_bd - mu^E_bd)^2).

    Args:
        mean_actions: (B, A) float64, the learner's mean action.
        expert_mean: (B, A) float64, the expert's mean action at the same steps.

    Returns:
        RMSE in action units, averaged over steps and dimensions.

    Raises:
        PbviError: on mismatched or non-2-D shapes, empty input or NaN/inf.
    """
    mean_actions = finite_array("mean_actions", mean_actions)
    expert_mean = finite_array("expert_mean", expert_mean)
    if mean_actions.ndim != 2 or mean_actions.shape != expert_mean.shape or mean_actions.size == 0:
        raise PbviError(
            f"mean_actions and expert_mean must have the same non-empty shape (B, A), got shapes "
            f"{mean_actions.shape} and {expert_mean.shape}"
        )
    return float(np.sqrt(np.mean((mean_actions - expert_mean) ** 2)))


def coverage(means: ArrayLike, variances: ArrayLike, actions: ArrayLike, level: float = 0.9) -> float:
    """Fraction of (step, dim) pairs whose action lies in the central `level` predictive interval.

    The interval is that of each dimension's marginal mixture, with CDF
    F_bd(a) = (1/S) sum_s Phi((a - mu_sbd) / sigma_sbd); the action is covered when
    (1 - level)/2 <= F_bd(a_bd) <= (1 + level)/2. Computed exactly, without sampling. A calibrated
    policy scores about `level`.

    Args:
        means: (S, B, A) float64.
        variances: (S, B, A) float64, > 0.
        actions: (B, A) float64.
        level: nominal coverage, in (0, 1).

    Returns:
        The empirical coverage in [0, 1].

    Raises:
        PbviError: on bad shapes, NaN/inf, non-positive variances or `level` outside (0, 1).
    """
    level = check_probability("level", level, open_interval=True)
    means, variances, actions = validate_predictive(means, variances, actions)
    cdf = scipy.special.ndtr((actions - means) / np.sqrt(variances)).mean(axis=0)  # (B, A)
    inside = (cdf >= (1.0 - level) / 2.0) & (cdf <= (1.0 + level) / 2.0)
    return float(inside.mean())


def normalized_score(returns: ArrayLike, random_return: float, expert_return: float) -> float | np.ndarray:
    """Expert-normalized score: 100 (R - R_random) / (R_expert - R_random).

    Args:
        returns: a return R, or an array of returns of any shape, float64.
        random_return: R_random, the mean return of a uniformly random policy.
        expert_return: R_expert, the mean return of the expert; must differ from `random_return`.

    Returns:
        A float for a scalar `returns`, else a float64 array of its shape: 0 at the random
        policy's return, 100 at the expert's.

    Raises:
        PbviError: on NaN/inf or `expert_return == random_return`.
    """
    scores = finite_array("returns", returns)
    random_return = float(finite_array("random_return", random_return, ndim=0))
    expert_return = float(finite_array("expert_return", expert_return, ndim=0))
    if expert_return == random_return:
        raise PbviError(f"expert_return must differ from random_return, got both equal to {expert_return!r}")
    normalized = 100.0 * (scores - random_return) / (expert_return - random_return)
    return float(normalized) if normalized.ndim == 0 else normalized


def nll_to_standardized_units(nll_per_step: float, action_std: ArrayLike) -> float:
    """The same Gaussian's NLL when targets are z-scored, as in the paper's tables.

    With a = mu_a + sigma_a z per dimension, densities change as p_z(z) = p_a(a) prod_d sigma_a,d,
    so NLL_z = NLL_a - sum_d ln sigma_a,d.

    Args:
        nll_per_step: NLL in action units, nats per step (summed over dimensions).
        action_std: (A,) float64, > 0, the training actions' standard deviation per dimension.

    Returns:
        NLL in standardized units, nats per step.

    Raises:
        PbviError: on NaN/inf, a non-1-D or empty `action_std`, or non-positive entries.
    """
    nll = float(finite_array("nll_per_step", nll_per_step, ndim=0))
    action_std = finite_array("action_std", action_std, ndim=1)
    if float(action_std.min()) <= 0.0:
        raise PbviError(f"action_std must be > 0, got a minimum of {float(action_std.min())!r}")
    return nll - float(np.sum(np.log(action_std)))
