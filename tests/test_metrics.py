"""Tests of pbvi_bench.metrics: hand-computed values and properties on tiny inputs."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest

from pbvi_bench import metrics, stats
from pbvi_bench.errors import PbviError
from pbvi_bench.metrics import (
    action_rmse,
    coverage,
    expert_nll,
    gaussian_log_density,
    gibbs_nll,
    gibbs_nll_per_dim,
    nll_to_standardized_units,
    normalized_score,
    predictive_nll,
    predictive_nll_per_dim,
)
from pbvi_bench.stats import bootstrap_ci, iqm, pearson_r, ratio_ci

HALF_LOG_TWO_PI = 0.5 * math.log(2.0 * math.pi)


def _random_predictive(seed: int, shape: tuple[int, int, int] = (4, 30, 3)):
    rng = np.random.default_rng(seed)
    means = rng.normal(size=shape)
    variances = rng.uniform(0.05, 2.0, size=shape)
    actions = rng.normal(size=shape[1:])
    return means, variances, actions


# ---------------------------------------------------------------------------------------------
# NLLs


def test_gaussian_log_density_hand_values():
    means = np.array([[[0.0, 1.0]]])
    variances = np.array([[[1.0, 4.0]]])
    actions = np.array([[0.0, 3.0]])
    values = gaussian_log_density(means, variances, actions)
    assert values.shape == (1, 1, 2)
    assert values[0, 0, 0] == pytest.approx(-HALF_LOG_TWO_PI, rel=1e-12)
    assert values[0, 0, 1] == pytest.approx(-0.5 * math.log(2.0 * math.pi * 4.0) - 0.5, rel=1e-12)


def test_gibbs_nll_of_standard_normal_at_its_mean():
    assert gibbs_nll(np.zeros((1, 1, 1)), np.ones((1, 1, 1)), np.zeros((1, 1))) == pytest.approx(
        HALF_LOG_TWO_PI
    )


def test_gibbs_nll_averages_samples_and_steps_and_sums_dims():
    means, variances, actions = _random_predictive(0)
    direct = np.mean(np.sum(-gaussian_log_density(means, variances, actions), axis=2))
    assert gibbs_nll(means, variances, actions) == pytest.approx(direct, rel=1e-12)
    per_dim = gibbs_nll_per_dim(means, variances, actions)
    assert per_dim.shape == (3,)
    assert per_dim.sum() == pytest.approx(gibbs_nll(means, variances, actions), rel=1e-12)


def test_predictive_nll_hand_value_two_components():
    # mixture of N(0, 1) and N(2, 1) at a = 0: -log((phi(0) + phi(2)) / 2)
    means = np.array([[[0.0]], [[2.0]]])
    value = predictive_nll(means, np.ones((2, 1, 1)), np.zeros((1, 1)))
    expected = -math.log(0.5 * (math.exp(-HALF_LOG_TWO_PI) + math.exp(-HALF_LOG_TWO_PI - 2.0)))
    assert value == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_predictive_nll_at_most_gibbs_nll(seed):
    means, variances, actions = _random_predictive(seed)
    assert predictive_nll(means, variances, actions) <= gibbs_nll(means, variances, actions)
    per_dim = predictive_nll_per_dim(means, variances, actions)
    assert per_dim.shape == (3,)
    assert np.all(per_dim <= gibbs_nll_per_dim(means, variances, actions))


def test_predictive_equals_gibbs_for_one_sample():
    means, variances, actions = _random_predictive(4, shape=(1, 20, 2))
    assert predictive_nll(means, variances, actions) == pytest.approx(gibbs_nll(means, variances, actions))
    np.testing.assert_allclose(
        predictive_nll_per_dim(means, variances, actions), gibbs_nll_per_dim(means, variances, actions)
    )


def test_predictive_nll_is_stable_far_in_the_tails():
    # densities underflow to 0 in float64; logsumexp keeps the value finite and exact
    value = predictive_nll(np.zeros((2, 1, 1)), np.ones((2, 1, 1)), np.full((1, 1), 60.0))
    assert value == pytest.approx(HALF_LOG_TWO_PI + 1800.0, rel=1e-12)


def test_expert_nll_matches_gibbs_nll_of_its_gaussian():
    rng = np.random.default_rng(5)
    mean, std = rng.normal(size=(50, 2)), rng.uniform(0.1, 1.0, size=(50, 2))
    actions = mean + std * rng.standard_normal((50, 2))
    assert expert_nll(mean, std, actions) == pytest.approx(gibbs_nll(mean[None], std[None] ** 2, actions))
    # at its own mean: sum_d [1/2 ln(2 pi) + ln sigma_d]
    assert expert_nll(np.zeros((1, 2)), np.array([[1.0, 2.0]]), np.zeros((1, 2))) == pytest.approx(
        2 * HALF_LOG_TWO_PI + math.log(2.0)
    )
    with pytest.raises(PbviError, match="expert_std must be > 0"):
        expert_nll(mean, np.zeros_like(std), actions)


def test_squashed_expert_nll_matches_torchs_tanh_transformed_gaussian():
    import torch
    from torch.distributions import AffineTransform, Normal, TanhTransform, TransformedDistribution

    rng = np.random.default_rng(6)
    low, high = np.array([-0.4, -1.0]), np.array([0.4, 3.0])
    mean, std = rng.normal(size=(40, 2)), rng.uniform(0.1, 1.0, size=(40, 2))
    pre_squash = mean + std * rng.standard_normal((40, 2))
    actions = low + (np.tanh(pre_squash) + 1.0) * (high - low) / 2.0
    dist = TransformedDistribution(
        Normal(torch.as_tensor(mean), torch.as_tensor(std)),
        [
            TanhTransform(),
            AffineTransform(torch.as_tensor((low + high) / 2), torch.as_tensor((high - low) / 2)),
        ],
    )
    expected = -dist.log_prob(torch.as_tensor(actions)).sum(-1).mean().item()
    value = expert_nll(mean, std, actions, squash_bounds=(low, high))
    assert value == pytest.approx(expected, rel=1e-6)
    # the Jacobian makes it differ from the Gaussian NLL of the actions
    assert value != pytest.approx(expert_nll(mean, std, actions))
    with pytest.raises(PbviError, match="outside the squash bounds"):
        expert_nll(mean, std, actions + 5.0, squash_bounds=(low, high))


# ---------------------------------------------------------------------------------------------
# Point and interval metrics


def test_action_rmse_hand_value():
    # errors 1, -1, 2, 0 -> sqrt((1 + 1 + 4 + 0) / 4)
    assert action_rmse([[1.0, 0.0], [2.0, 5.0]], [[0.0, 1.0], [0.0, 5.0]]) == pytest.approx(math.sqrt(1.5))
    with pytest.raises(PbviError, match=r"shapes \(2, 2\) and \(2, 1\)"):
        action_rmse(np.zeros((2, 2)), np.zeros((2, 1)))


def test_coverage_hand_values():
    means, variances = np.zeros((1, 3, 1)), np.ones((1, 3, 1))
    # central 90% interval of N(0, 1) is [-1.6449, 1.6449]
    assert coverage(means, variances, np.array([[0.0], [1.6], [1.7]]), level=0.9) == pytest.approx(2.0 / 3.0)
    assert coverage(means, variances, np.array([[-1.7], [-1.6], [0.5]]), level=0.5) == pytest.approx(
        1.0 / 3.0
    )


def test_coverage_of_draws_from_the_predictive_is_nominal():
    rng = np.random.default_rng(6)
    num_samples, num_steps, action_dim = 3, 10_000, 2
    means = rng.normal(scale=2.0, size=(num_samples, num_steps, action_dim))
    variances = rng.uniform(0.1, 2.0, size=(num_samples, num_steps, action_dim))
    component = rng.integers(0, num_samples, size=(num_steps, action_dim))
    steps, dims = np.indices((num_steps, action_dim))
    chosen_mean = means[component, steps, dims]
    chosen_std = np.sqrt(variances[component, steps, dims])
    actions = chosen_mean + chosen_std * rng.standard_normal((num_steps, action_dim))
    assert coverage(means, variances, actions, level=0.9) == pytest.approx(0.9, abs=0.01)
    assert coverage(means, variances, actions, level=0.5) == pytest.approx(0.5, abs=0.01)
    # an over-confident policy (variances shrunk) under-covers
    assert coverage(means, variances / 10.0, actions, level=0.9) < 0.85


def test_coverage_rejects_bad_level():
    with pytest.raises(PbviError, match=r"level must be in \(0, 1\), got 1.5"):
        coverage(np.zeros((1, 1, 1)), np.ones((1, 1, 1)), np.zeros((1, 1)), level=1.5)


# ---------------------------------------------------------------------------------------------
# Aggregates


def test_normalized_score():
    assert normalized_score(300.0, random_return=-50.0, expert_return=300.0) == pytest.approx(100.0)
    assert normalized_score(-50.0, random_return=-50.0, expert_return=300.0) == pytest.approx(0.0)
    scores = normalized_score(np.array([125.0, 650.0]), random_return=-50.0, expert_return=300.0)
    np.testing.assert_allclose(scores, [50.0, 200.0])
    with pytest.raises(PbviError, match="expert_return must differ from random_return"):
        normalized_score(1.0, random_return=2.0, expert_return=2.0)


# Across seeds: `pbvi_bench.stats`, still importable from `pbvi_bench.metrics`


def test_metrics_re_exports_the_statistics_of_stats():
    for name in ("bootstrap_ci", "iqm", "pearson_r"):
        assert getattr(metrics, name) is getattr(stats, name), name
        assert name in metrics.__all__


def _brute_force_bootstrap_ci(values: np.ndarray, level: float) -> tuple[float, float]:
    """The documented interval from all n^n equally likely ordered index tuples, by brute force."""
    n = values.shape[0]
    tuples = np.array(list(itertools.product(range(n), repeat=n)))
    means = np.sort(values[tuples].mean(axis=1))
    # the k-th smallest (largest) of the n^n means is the first with P(X <= m) >= alpha (P(X >= m))
    k = math.ceil((1.0 - level) / 2.0 * n**n)
    return float(means[k - 1]), float(means[n**n - k])


def test_bootstrap_ci_exact_hand_values():
    # [0, 1]: means 0, 1/2, 1 with probabilities 1/4, 1/2, 1/4
    assert bootstrap_ci([0.0, 1.0]) == (0.0, 1.0)
    assert bootstrap_ci([1.0, 0.0], level=0.4) == (0.5, 0.5)  # alpha = 0.3 > 1/4 at either end
    assert bootstrap_ci([0.0, 1.0], level=0.5) == (0.0, 1.0)  # alpha = 1/4 = P(X = 0) = P(X = 1): kept
    # [0, 1, 10]: 10 multisets of 3 draws, means (count of the 27 ordered draws):
    # 0 (1), 1/3 (3), 2/3 (3), 1 (1), 10/3 (3), 11/3 (6), 4 (3), 20/3 (3), 7 (3), 10 (1)
    # level 0.8: alpha * 27 = 2.7; counts from below 1, 4 -> 1/3; from above 1, 4 -> 7
    assert bootstrap_ci([10.0, 0.0, 1.0], level=0.8) == pytest.approx((1.0 / 3.0, 7.0), rel=1e-15)
    # level 0.5: alpha * 27 = 6.75; from below 1, 4, 7 -> 2/3; from above 1, 4, 7 -> 20/3
    assert bootstrap_ci([0.0, 1.0, 10.0], level=0.5) == pytest.approx((2.0 / 3.0, 20.0 / 3.0), rel=1e-15)
    assert bootstrap_ci([0.0, 1.0, 10.0], level=0.95) == (0.0, 10.0)  # alpha * 27 = 0.675 < 1


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
@pytest.mark.parametrize("level", [0.5, 0.8, 0.9, 0.95, 0.99])
def test_bootstrap_ci_exact_branch_matches_brute_force_enumeration(n, level):
    for seed in range(3):
        values = np.random.default_rng([n, seed]).normal(loc=2.0, scale=3.0, size=n)
        expected = _brute_force_bootstrap_ci(values, level)
        assert bootstrap_ci(values, level=level) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_bootstrap_ci_exact_branch_matches_a_large_monte_carlo_bootstrap():
    rng = np.random.default_rng(9)
    for values in (rng.normal(size=4), rng.exponential(size=5), np.array([0.0, 0.0, 1.0, 5.0, 5.5, 9.0])):
        n = values.shape[0]
        means = values[rng.integers(0, n, size=(400_000, n))].mean(axis=1)
        for level in (0.8, 0.95):
            expected = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
            spread = values.max() - values.min()
            assert bootstrap_ci(values, level=level) == pytest.approx(tuple(expected), abs=0.03 * spread)


def test_bootstrap_ci_monte_carlo_branch_matches_a_large_monte_carlo_bootstrap():
    rng = np.random.default_rng(10)
    values = rng.normal(loc=3.0, size=9)
    means = values[rng.integers(0, 9, size=(400_000, 9))].mean(axis=1)
    expected = np.quantile(means, [0.025, 0.975])
    # each end's Monte-Carlo error is about 0.027 / sqrt(reps / 10_000) standard errors of the mean
    standard_error = values.std() / 3.0
    for seed in range(2):
        interval = bootstrap_ci(values, reps=400_000, seed=seed)
        assert interval == pytest.approx(tuple(expected), abs=0.05 * standard_error)
        assert bootstrap_ci(values, seed=seed) == pytest.approx(tuple(expected), abs=0.15 * standard_error)


def _bits(interval: tuple[float, float]) -> bytes:
    """The interval's float64 bits: unlike ==, it tells -0.0 from 0.0."""
    return np.array(interval, dtype=np.float64).tobytes()


@pytest.mark.parametrize(
    "values",
    [
        *(np.random.default_rng(n).normal(size=n) for n in (2, 3, 4, 5, 6, 7, 12, 40)),
        np.array([3.0, 3.0, -1.0, 0.5, 3.0, 2.0]),  # ties
        np.array([0.0, -0.0, 0.0, 3.0]),  # the lower end is a mean of zeros
        np.array([0.0, -0.0, 0.0, -0.0, 0.0, -0.0, 4.0, 1.0]),
    ],
    ids=lambda values: f"n={values.shape[0]}",
)
def test_bootstrap_ci_does_not_depend_on_the_order_of_the_values(values):
    rng = np.random.default_rng(values.shape[0])
    expected = bootstrap_ci(values)
    assert math.isfinite(expected[0]) and expected[0] < expected[1]
    for _ in range(100):
        assert _bits(bootstrap_ci(rng.permutation(values))) == _bits(expected)


def test_bootstrap_ci_is_symmetric_under_negation():
    values = np.random.default_rng(11).normal(size=5)
    for level in (0.5, 0.9):
        lower, upper = bootstrap_ci(values, level=level)
        assert bootstrap_ci(-values, level=level) == pytest.approx((-upper, -lower), rel=1e-12)


def test_bootstrap_ci_contains_the_mean_and_is_reproducible():
    values = np.random.default_rng(7).normal(loc=3.0, size=25)
    lower, upper = bootstrap_ci(values, seed=11)
    assert lower <= values.mean() <= upper
    assert (lower, upper) == bootstrap_ci(values, seed=11)
    assert (lower, upper) != bootstrap_ci(values, seed=12)
    assert (lower, upper) != bootstrap_ci(values, reps=20_000, seed=11)
    narrow = bootstrap_ci(values, level=0.5, seed=11)
    assert lower <= narrow[0] <= narrow[1] <= upper
    # the exact branch draws nothing
    assert bootstrap_ci(values[:6], seed=1) == bootstrap_ci(values[:6], reps=50_000, seed=2)


def test_bootstrap_ci_single_and_constant_values():
    assert all(math.isnan(end) for end in bootstrap_ci([4.2]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # 0.1 + 0.1 + 0.1 != 0.3: a mean of equal values need not round back to the value
        for n in (2, 3, 6, 7, 30):
            assert bootstrap_ci(np.full(n, 0.1)) == (0.1, 0.1)


def test_bootstrap_ci_bad_input():
    with pytest.raises(PbviError, match="values must be 1-D"):
        bootstrap_ci([])
    with pytest.raises(PbviError, match=r"^reps must be an integer >= 10000, got 9999$"):
        bootstrap_ci(np.arange(8.0), reps=9999)
    with pytest.raises(PbviError, match="reps must be an integer >= 10000, got 2000"):
        bootstrap_ci([1.0, 2.0], reps=2000)
    with pytest.raises(PbviError, match="reps must be an integer >= 10000, got True"):
        bootstrap_ci(np.arange(8.0), reps=True)
    with pytest.raises(PbviError, match="seed must be an integer >= 0, got -1"):
        bootstrap_ci(np.arange(8.0), seed=-1)
    with pytest.raises(PbviError, match=r"level must be in \(0, 1\), got 1.0"):
        bootstrap_ci([1.0, 2.0], level=1.0)


def _brute_force_ratio_ci(a: np.ndarray, b: np.ndarray, level: float) -> tuple[float, float]:
    """The documented ratio interval from all n^n * m^m equally likely pairs of ordered draws."""
    n, m = a.shape[0], b.shape[0]
    means_a = a[np.array(list(itertools.product(range(n), repeat=n)))].mean(axis=1)
    means_b = b[np.array(list(itertools.product(range(m), repeat=m)))].mean(axis=1)
    ratios = np.sort((means_a[:, None] / means_b[None, :]).ravel())
    k = math.ceil((1.0 - level) / 2.0 * ratios.shape[0])
    return float(ratios[k - 1]), float(ratios[ratios.shape[0] - k])


def test_ratio_ci_hand_values():
    # a = [1, 3]: means 1, 2, 3 (1/4, 1/2, 1/4); b = [1, 2]: means 1, 3/2, 2 (1/4, 1/2, 1/4)
    # ratios (count of 16): 1/2 (1), 2/3 (2), 1 (3), 4/3 (4), 3/2 (1), 2 (4), 3 (1)
    # level 0.5: alpha * 16 = 4; counts from below 1, 3, 6 -> 1; from above 1, 5 -> 2
    assert ratio_ci([1.0, 3.0], [1.0, 2.0], level=0.5) == pytest.approx((1.0, 2.0), rel=1e-15)
    assert ratio_ci([3.0, 1.0], [2.0, 1.0], level=0.5) == pytest.approx((1.0, 2.0), rel=1e-15)
    # a constant denominator scales the one-sample interval
    assert ratio_ci([0.0, 1.0, 10.0], [2.0, 2.0], level=0.8) == pytest.approx((1.0 / 6.0, 3.5), rel=1e-15)


@pytest.mark.parametrize(("n", "m"), [(2, 2), (2, 3), (3, 2), (3, 3), (4, 2)])
@pytest.mark.parametrize("level", [0.5, 0.8, 0.95])
def test_ratio_ci_exact_branch_matches_brute_force_enumeration(n, m, level):
    for seed in range(3):
        rng = np.random.default_rng([n, m, seed])
        a, b = rng.normal(loc=2.0, scale=1.0, size=n), rng.uniform(0.5, 3.0, size=m)
        assert ratio_ci(a, b, level=level) == pytest.approx(_brute_force_ratio_ci(a, b, level), rel=1e-12)


def test_ratio_ci_swapped_samples_give_the_reciprocal_interval():
    rng = np.random.default_rng(12)
    a, b = rng.uniform(1.0, 4.0, size=5), rng.uniform(1.0, 4.0, size=4)
    lower, upper = ratio_ci(a, b)
    assert ratio_ci(b, a) == pytest.approx((1.0 / upper, 1.0 / lower), rel=1e-12)


def test_ratio_ci_monte_carlo_branch_matches_a_large_two_sample_bootstrap():
    rng = np.random.default_rng(13)
    a, b = rng.normal(loc=3.0, size=9), rng.uniform(1.0, 2.0, size=8)
    means_a = a[rng.integers(0, 9, size=(400_000, 9))].mean(axis=1)
    means_b = b[rng.integers(0, 8, size=(400_000, 8))].mean(axis=1)  # resampled on their own
    expected = np.quantile(means_a / means_b, [0.025, 0.975])
    spread = expected[1] - expected[0]
    assert ratio_ci(a, b, reps=400_000, seed=1) == pytest.approx(tuple(expected), abs=0.02 * spread)
    assert ratio_ci(a, b, seed=1) == ratio_ci(a[::-1], b[::-1], seed=1)


def test_ratio_ci_with_one_value_beside_a_large_sample_resamples_the_other_alone():
    # pbb's first seed on Ant against dnn's ten: the Monte-Carlo branch, with one sample of one value
    rng = np.random.default_rng(14)
    many = rng.uniform(1000.0, 2000.0, size=10)
    low, high = bootstrap_ci(many, seed=3)  # the same resamples of the same sample, sorted as ratio_ci sorts
    assert ratio_ci([700.0], many, seed=3) == pytest.approx((700.0 / high, 700.0 / low), rel=2e-3)
    assert ratio_ci(many, [1500.0], seed=3) == pytest.approx((low / 1500.0, high / 1500.0), rel=1e-12)


def test_ratio_ci_single_values_and_bad_input():
    assert all(math.isnan(end) for end in ratio_ci([2.0], [4.0]))
    assert ratio_ci([2.0], [1.0, 2.0], level=0.5) == pytest.approx((1.0, 2.0), rel=1e-15)
    with pytest.raises(PbviError, match=r"^denominator values must be > 0 for a ratio of means, got -1.0$"):
        ratio_ci([1.0, 2.0], [3.0, -1.0])
    with pytest.raises(PbviError, match="numerator must be 1-D"):
        ratio_ci([], [1.0])
    with pytest.raises(PbviError, match="denominator must be finite"):
        ratio_ci([1.0], [1.0, math.nan])


def test_iqm_hand_value():
    # 8 values: trim 2 from each end, mean of 3, 4, 5, 6
    assert iqm([8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]) == pytest.approx(4.5)
    assert iqm([1.0, 2.0, 3.0, 100.0]) == pytest.approx(2.5)  # robust to the outlier


def test_pearson_r():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert pearson_r(x, 2.0 * x + 1.0) == pytest.approx(1.0)
    assert pearson_r(x, -x) == pytest.approx(-1.0)
    assert pearson_r([1.0, 2.0, 3.0], [1.0, 3.0, 2.0]) == pytest.approx(0.5)
    assert math.isnan(pearson_r(x, np.full(4, 2.0)))
    with pytest.raises(PbviError, match=r"shapes \(4,\) and \(3,\)"):
        pearson_r(x, x[:3])


def test_nll_to_standardized_units_matches_direct_computation():
    rng = np.random.default_rng(8)
    action_mean, action_std = np.array([0.3, -1.0]), np.array([0.5, 2.0])
    mu_z, sigma_z = rng.normal(size=(1, 40, 2)), rng.uniform(0.2, 1.5, size=(1, 40, 2))
    z = rng.normal(size=(40, 2))
    nll_z = gibbs_nll(mu_z, sigma_z**2, z)
    # the same Gaussian in action units: a = mu_a + sigma_a z
    nll_a = gibbs_nll(
        action_mean + action_std * mu_z, (action_std * sigma_z) ** 2, action_mean + action_std * z
    )
    assert nll_to_standardized_units(nll_a, action_std) == pytest.approx(nll_z, rel=1e-12)
    with pytest.raises(PbviError, match="action_std must be > 0"):
        nll_to_standardized_units(1.0, np.array([1.0, 0.0]))


# ---------------------------------------------------------------------------------------------
# Input checks


@pytest.mark.parametrize(
    ("means", "variances", "actions", "message"),
    [
        (np.zeros((3, 2)), np.ones((3, 2)), np.zeros((3, 2)), r"means must have shape \(S, B, A\).*\(3, 2\)"),
        (
            np.zeros((2, 3, 1)),
            np.ones((2, 3, 2)),
            np.zeros((3, 1)),
            r"variances must have the shape.*\(2, 3, 2\)",
        ),
        (
            np.zeros((2, 3, 1)),
            np.ones((2, 3, 1)),
            np.zeros((4, 1)),
            r"actions must have shape \(B, A\) = \(3, 1\)",
        ),
        (np.zeros((2, 3, 1)), np.zeros((2, 3, 1)), np.zeros((3, 1)), "variances must be > 0"),
        (np.full((2, 3, 1), np.nan), np.ones((2, 3, 1)), np.zeros((3, 1)), "means must be finite"),
        (np.zeros((2, 3, 1)), np.ones((2, 3, 1)), np.full((3, 1), np.inf), "actions must be finite"),
        (np.zeros((0, 3, 1)), np.ones((0, 3, 1)), np.zeros((3, 1)), "non-empty"),
    ],
)
def test_predictive_metrics_reject_bad_input(means, variances, actions, message):
    for metric in (gibbs_nll, predictive_nll, gibbs_nll_per_dim, predictive_nll_per_dim, coverage):
        with pytest.raises(PbviError, match=message):
            metric(means, variances, actions)


def test_a_non_finite_entry_is_named_with_its_index_and_the_shape():
    variances = np.ones((2, 3, 2))
    variances[1, 0, 1] = math.inf
    variances[1, 2, 0] = math.nan
    with pytest.raises(PbviError) as caught:
        gibbs_nll(np.zeros((2, 3, 2)), variances, np.zeros((3, 2)))
    assert str(caught.value) == (
        "variances must be finite (no NaN or inf), got inf at index (1, 0, 1) of an array of shape "
        "(2, 3, 2) (2 of 12 entries are NaN or inf)"
    )
    with pytest.raises(PbviError) as caught:
        iqm([1.0, 2.0, -math.inf])
    assert str(caught.value) == (
        "values must be finite (no NaN or inf), got -inf at index 2 of an array of shape (3,) "
        "(1 of 3 entries are NaN or inf)"
    )
    with pytest.raises(PbviError, match=r"^random_return must be finite \(no NaN or inf\), got nan$"):
        normalized_score(1.0, random_return=math.nan, expert_return=1.0)
    with pytest.raises(PbviError, match=r"^random_return must be finite \(no NaN or inf\), got None$"):
        normalized_score(1.0, random_return=None, expert_return=1.0)  # type: ignore[arg-type]


def test_a_non_numeric_input_is_named_on_one_line():
    with pytest.raises(
        PbviError, match=r"^means must be an array of numbers, got array\(\[\['a', 'b'\], \['c', 'd'\]\]"
    ):
        gibbs_nll(np.array([["a", "b"], ["c", "d"]]), np.ones((2, 2)), np.zeros((2,)))
    with pytest.raises(PbviError, match=r"^values must be an array of numbers, got \[1, 10000.*\.\.\.$"):
        iqm([1, 10**400])


@pytest.mark.parametrize(
    "call",
    [
        lambda: iqm([1.0, math.nan]),
        lambda: bootstrap_ci([1.0, math.nan]),
        lambda: pearson_r([1.0, math.nan], [1.0, 2.0]),
        lambda: normalized_score(math.nan, 0.0, 1.0),
        lambda: action_rmse([[math.nan]], [[0.0]]),
        lambda: nll_to_standardized_units(math.nan, [1.0]),
    ],
)
def test_aggregates_reject_nan(call):
    with pytest.raises(PbviError, match="must be finite"):
        call()
