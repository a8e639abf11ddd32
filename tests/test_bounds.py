"""Tests of pbvi_bench.bounds: hand-computed values, properties, and a coverage check of the certificate."""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.special
import scipy.stats

from pbvi_bench import bounds
from pbvi_bench.bounds import (
    BoundedNLL,
    BoundResult,
    certified_bound,
    compare_paper_bound,
    gaussian_kl,
    kl_bernoulli,
    kl_inverse,
    monte_carlo_risk_bound,
    paper_bound,
    seeger_bound,
)
from pbvi_bench.bounds import test_set_bound as held_out_bound  # aliased: pytest would collect test_*
from pbvi_bench.errors import PbviError

# ---------------------------------------------------------------------------------------------
# kl_bernoulli


def test_kl_bernoulli_hand_values():
    assert kl_bernoulli(0.5, 0.5) == 0.0
    assert kl_bernoulli(0.5, 0.25) == pytest.approx(0.5 * math.log(4.0 / 3.0), rel=1e-12)
    assert kl_bernoulli(0.2, 0.4) == pytest.approx(0.2 * math.log(0.5) + 0.8 * math.log(0.8 / 0.6), rel=1e-12)
    # 0 ln 0 = 0 at the ends
    assert kl_bernoulli(0.0, 0.3) == pytest.approx(-math.log(0.7), rel=1e-12)
    assert kl_bernoulli(1.0, 0.3) == pytest.approx(-math.log(0.3), rel=1e-12)
    assert kl_bernoulli(0.0, 0.0) == 0.0
    assert kl_bernoulli(1.0, 1.0) == 0.0
    assert kl_bernoulli(0.5, 0.0) == math.inf
    assert kl_bernoulli(0.5, 1.0) == math.inf


def test_kl_bernoulli_vectorized_and_nonnegative():
    q = np.linspace(0.0, 1.0, 11)[:, None]
    p = np.linspace(0.05, 0.95, 7)[None, :]
    values = kl_bernoulli(q, p)
    assert isinstance(values, np.ndarray) and values.shape == (11, 7)
    assert np.all(values >= 0.0)
    assert values[5, 3] == pytest.approx(0.0, abs=1e-15)  # q = p = 0.5
    assert isinstance(kl_bernoulli(0.3, 0.6), float)


@pytest.mark.parametrize(("q", "p"), [(-0.1, 0.5), (0.5, 1.5), (math.nan, 0.5)])
def test_kl_bernoulli_rejects_values_outside_unit_interval(q, p):
    with pytest.raises(PbviError, match="must lie in"):
        kl_bernoulli(q, p)


# ---------------------------------------------------------------------------------------------
# kl_inverse


@pytest.mark.parametrize(("q", "c"), [(0.0, 0.05), (0.1, 0.01), (0.3, 0.2), (0.7, 0.05), (0.95, 0.5)])
def test_kl_inverse_matches_fine_grid_search(q, c):
    grid = np.linspace(q, 1.0, 400_001)
    feasible = grid[kl_bernoulli(q, grid) <= c]
    step = grid[1] - grid[0]
    assert kl_inverse(q, c) == pytest.approx(feasible.max(), abs=step)


@pytest.mark.parametrize(("q", "c"), [(0.0, 0.05), (0.1, 0.01), (0.3, 0.2), (0.7, 0.05), (0.5, 1e-6)])
def test_kl_inverse_inverts_kl(q, c):
    p = kl_inverse(q, c)
    assert p >= q
    assert kl_bernoulli(q, p) == pytest.approx(c, rel=1e-6, abs=1e-12)


def test_kl_inverse_closed_form_at_zero():
    for c in (1e-4, 0.1, 1.0, 5.0):
        assert kl_inverse(0.0, c) == pytest.approx(1.0 - math.exp(-c), abs=1e-11)


def test_kl_inverse_monotone_in_budget_and_in_risk():
    budgets = np.geomspace(1e-5, 3.0, 25)
    for q in (0.0, 0.2, 0.6):
        values = [kl_inverse(q, c) for c in budgets]
        assert np.all(np.diff(values) > 0.0)
        assert min(values) >= q
    risks = np.linspace(0.0, 0.9, 10)
    assert np.all(np.diff([kl_inverse(q, 0.05) for q in risks]) > 0.0)


def test_kl_inverse_never_below_the_supremum():
    # the upper end of the bisection bracket is returned: kl(q || result) >= c
    for q, c in [(0.1, 0.01), (0.4, 0.3), (0.05, 0.002)]:
        assert kl_bernoulli(q, kl_inverse(q, c)) >= c


def test_kl_inverse_special_cases():
    assert kl_inverse(1.0, 0.3) == 1.0
    assert kl_inverse(0.25, 0.0) == 0.25
    assert kl_inverse(0.25, math.inf) == 1.0
    assert kl_inverse(0.0, 0.0) == 0.0
    assert kl_inverse(0.2, 50.0) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"q": 1.2, "c": 0.1}, "q must be in"),
        ({"q": -0.1, "c": 0.1}, "q must be in"),
        ({"q": 0.2, "c": -0.1}, "c must be >= 0"),
        ({"q": 0.2, "c": math.nan}, "c must not be NaN"),
        ({"q": 0.2, "c": 0.1, "tol": 0.0}, "tol must be in"),
        ({"q": "0.2", "c": 0.1}, "q must be a real number"),
    ],
)
def test_kl_inverse_rejects_bad_input(kwargs, message):
    with pytest.raises(PbviError, match=message):
        kl_inverse(**kwargs)


# ---------------------------------------------------------------------------------------------
# gaussian_kl


def test_gaussian_kl_hand_value():
    # KL(N(1, 0.5^2) || N(0, 1)) = 1/2 [ln(1 / 0.25) + 0.25 + 1 - 1]
    assert gaussian_kl(1.0, 0.5, 0.0, 1.0) == pytest.approx(0.5 * (math.log(4.0) + 0.25), rel=1e-12)
    # KL(N(0, 2^2) || N(1, 1^2)) = 1/2 [ln(1 / 4) + 4 + 1 - 1]
    assert gaussian_kl(0.0, 2.0, 1.0, 1.0) == pytest.approx(0.5 * (math.log(0.25) + 4.0), rel=1e-12)


def test_gaussian_kl_sums_coordinates_and_broadcasts_the_prior():
    mean_q = np.array([1.0, 0.0])
    std_q = np.array([0.5, 2.0])
    expected = gaussian_kl(1.0, 0.5, 0.0, 1.0) + gaussian_kl(0.0, 2.0, 0.0, 1.0)
    assert gaussian_kl(mean_q, std_q, 0.0, 1.0) == pytest.approx(expected, rel=1e-12)
    assert gaussian_kl(mean_q, std_q, np.zeros(2), np.ones(2)) == pytest.approx(expected, rel=1e-12)


def test_gaussian_kl_zero_for_identical_and_positive_otherwise():
    rng = np.random.default_rng(1)
    mean, std = rng.normal(size=50), rng.uniform(0.1, 2.0, size=50)
    assert gaussian_kl(mean, std, mean, std) == 0.0
    assert gaussian_kl(mean + 0.01, std, mean, std) > 0.0
    assert gaussian_kl(mean, std * 1.01, mean, std) > 0.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((0.0, 0.0, 0.0, 1.0), "std_q must be > 0"),
        ((0.0, 1.0, 0.0, -1.0), "std_p must be > 0"),
        ((math.nan, 1.0, 0.0, 1.0), "mean_q must be finite"),
        ((np.zeros(2), np.ones(3), 0.0, 1.0), "must broadcast"),
    ],
)
def test_gaussian_kl_rejects_bad_input(args, message):
    with pytest.raises(PbviError, match=message):
        gaussian_kl(*args)


# ---------------------------------------------------------------------------------------------
# BoundedNLL


def test_bounded_nll_hand_value_one_dim():
    loss = BoundedNLL(sigma_min=0.1, sigma_max=2.0, z_max=3.0)
    lowest = 0.5 * math.log(2.0 * math.pi * 0.01)
    highest = 0.5 * math.log(2.0 * math.pi * 4.0) + 4.5
    nll = 0.5 * math.log(2.0 * math.pi * 1.0) + 0.5 * 1.0  # mu = 0, sigma = 1, a = 1
    value = loss(np.zeros((1, 1, 1)), np.ones((1, 1, 1)), np.ones((1, 1)))
    assert value.shape == (1, 1)
    assert value[0, 0] == pytest.approx((nll - lowest) / (highest - lowest), rel=1e-12)
    assert loss.min_nll(1) == pytest.approx(lowest, rel=1e-12)
    assert loss.max_nll(3) == pytest.approx(3 * highest, rel=1e-12)


def test_bounded_nll_reaches_zero_and_one_and_applies_clamps():
    loss = BoundedNLL()
    zero = np.zeros((1, 1, 2))
    # sigma at or below sigma_min and no error: 0; sigma at or above sigma_max, error beyond z_max: 1
    assert loss(zero, np.full((1, 1, 2), 0.05**2), np.zeros((1, 2)))[0, 0] == pytest.approx(0.0, abs=1e-15)
    assert loss(zero, np.full((1, 1, 2), 1e-8), np.zeros((1, 2)))[0, 0] == pytest.approx(0.0, abs=1e-15)
    assert loss(zero, np.zeros((1, 1, 2)), np.zeros((1, 2)))[0, 0] == pytest.approx(0.0, abs=1e-15)
    assert loss(zero, np.full((1, 1, 2), 4.0), np.full((1, 2), 8.0))[0, 0] == pytest.approx(1.0, abs=1e-15)
    assert loss(zero, np.full((1, 1, 2), 1e6), np.full((1, 2), 1e5))[0, 0] == pytest.approx(1.0, abs=1e-15)


def test_bounded_nll_in_unit_interval_with_per_sample_per_step_shape():
    rng = np.random.default_rng(2)
    means = rng.normal(scale=3.0, size=(5, 40, 3))
    variances = np.exp(rng.normal(scale=3.0, size=(5, 40, 3)))
    actions = rng.normal(scale=3.0, size=(40, 3))
    values = BoundedNLL()(means, variances, actions)
    assert values.shape == (5, 40)
    assert np.all((values >= 0.0) & (values <= 1.0))


def test_bounded_nll_monotone_in_the_error_until_the_clamp():
    loss = BoundedNLL(z_max=4.0)
    errors = np.linspace(0.0, 6.0, 61)
    values = loss(np.zeros((1, 61, 1)), np.full((1, 61, 1), 0.25), errors[:, None])[0]
    below = errors <= 4.0 * 0.5
    assert np.all(np.diff(values[below]) > 0.0)
    assert np.all(np.diff(values) >= 0.0)
    assert np.all(values[~below] == values[~below][0])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sigma_min": 0.0}, "0 < sigma_min < sigma_max"),
        ({"sigma_min": 2.0, "sigma_max": 1.0}, "0 < sigma_min < sigma_max"),
        ({"z_max": 0.0}, "z_max must be > 0"),
        ({"sigma_max": math.inf}, "sigma_max must be finite"),
    ],
)
def test_bounded_nll_validates_at_construction(kwargs, message):
    with pytest.raises(PbviError, match=message):
        BoundedNLL(**kwargs)


def test_bounded_nll_rejects_bad_shapes_and_negative_variances():
    loss = BoundedNLL()
    with pytest.raises(PbviError, match=r"actions must have shape"):
        loss(np.zeros((2, 3, 1)), np.ones((2, 3, 1)), np.zeros((3, 2)))
    with pytest.raises(PbviError, match=r"variances must be >= 0"):
        loss(np.zeros((2, 3, 1)), -np.ones((2, 3, 1)), np.zeros((3, 1)))


def test_bounded_nll_describe_states_the_clamps_and_range():
    text = BoundedNLL(sigma_min=0.1, sigma_max=3.0, z_max=5.0).describe()
    for part in ("[0.1, 3]", "z_max^2 = 25", "[0, 1]", f"{0.5 * math.log(2 * math.pi * 0.01):.6g}"):
        assert part in text


# ---------------------------------------------------------------------------------------------
# seeger_bound, monte_carlo_risk_bound, test_set_bound


def test_seeger_bound_hand_value():
    # zero risk, KL 0, n = 100, delta = 0.05: c = ln(2 * 10 / 0.05) / 100, kl^-1(0, c) = 1 - e^-c
    c = math.log(400.0) / 100.0
    assert seeger_bound(0.0, 0.0, 100, 0.05) == pytest.approx(1.0 - math.exp(-c), abs=1e-11)
    c = (3.0 + math.log(2.0 * math.sqrt(500.0) / 0.1)) / 500.0
    assert seeger_bound(0.2, 3.0, 500, 0.1) == pytest.approx(kl_inverse(0.2, c), abs=1e-11)


def test_seeger_bound_above_risk_and_decreasing_in_n_increasing_in_kl():
    risk = 0.15
    by_n = [seeger_bound(risk, 5.0, n, 0.05) for n in (100, 1_000, 10_000, 100_000)]
    assert all(value >= risk for value in by_n)
    assert np.all(np.diff(by_n) < 0.0)
    by_kl = [seeger_bound(risk, kl, 1_000, 0.05) for kl in (0.0, 1.0, 10.0, 100.0)]
    assert np.all(np.diff(by_kl) > 0.0)


def test_monte_carlo_risk_bound_hand_value():
    # all-zero risks, m = 10, delta = 0.1: kl^-1(0, ln(20) / 10) = 1 - 20^-0.1
    assert monte_carlo_risk_bound(np.zeros(10), 0.1) == pytest.approx(1.0 - 20.0**-0.1, abs=1e-11)
    risks = np.array([0.1, 0.2, 0.3])
    assert monte_carlo_risk_bound(risks, 0.05) == pytest.approx(
        kl_inverse(0.2, math.log(40.0) / 3), abs=1e-11
    )


def test_test_set_bound_hand_value():
    assert held_out_bound(0.0, 100, 0.05) == pytest.approx(1.0 - 20.0**-0.01, abs=1e-11)
    assert held_out_bound(0.3, 50, 0.1) >= 0.3


# ---------------------------------------------------------------------------------------------
# certified_bound and BoundResult


def test_certified_bound_hand_value_and_order():
    result = certified_bound(np.zeros(10), 0.0, 100, delta=0.1, monte_carlo_share=0.5)
    risk_upper = 1.0 - 40.0**-0.1  # kl^-1(0, ln(2 / 0.05) / 10)
    assert result.risk_upper == pytest.approx(risk_upper, abs=1e-11)
    expected = kl_inverse(risk_upper, math.log(2.0 * 10.0 / 0.05) / 100.0)
    assert result.bound == pytest.approx(expected, abs=1e-10)
    assert result.delta_monte_carlo == pytest.approx(0.05)
    assert result.empirical_risk == 0.0 and result.num_samples == 10 and result.n == 100

    rng = np.random.default_rng(3)
    for _ in range(20):
        risks = rng.uniform(0.0, rng.uniform(0.01, 1.0), size=int(rng.integers(1, 200)))
        result = certified_bound(risks, float(rng.exponential(20.0)), int(rng.integers(1, 10_000)))
        assert result.bound >= result.risk_upper >= result.empirical_risk
        assert result.empirical_risk == pytest.approx(risks.mean())


def test_certified_bound_share_trades_the_two_steps():
    risks = np.full(20, 0.1)
    small = certified_bound(risks, 2.0, 5_000, monte_carlo_share=0.1)
    large = certified_bound(risks, 2.0, 5_000, monte_carlo_share=0.9)
    assert small.risk_upper > large.risk_upper  # less confidence spent on Monte Carlo: looser step
    assert small.delta_monte_carlo == pytest.approx(0.005) and large.delta_monte_carlo == pytest.approx(0.045)


def test_bound_result_round_trips_through_json_and_records_the_assumption():
    loss = BoundedNLL()
    result = certified_bound([0.2, 0.3], 4.0, 1_000, loss_description=loss.describe())
    assert loss.describe() in result.assumption and "i.i.d." in result.assumption
    assert BoundResult.from_dict(json.loads(json.dumps(result.to_dict()))) == result
    with pytest.raises(PbviError, match="unknown keys \\['extra'\\]"):
        BoundResult.from_dict({**result.to_dict(), "extra": 1})
    with pytest.raises(PbviError, match="missing keys \\['bound'\\]"):
        BoundResult.from_dict({k: v for k, v in result.to_dict().items() if k != "bound"})
    with pytest.raises(PbviError, match="delta_monte_carlo must be < delta"):
        BoundResult(**{**result.to_dict(), "delta_monte_carlo": 0.06})


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: seeger_bound(0.1, 1.0, 0, 0.05), "n must be an integer >= 1, got 0"),
        (lambda: seeger_bound(0.1, 1.0, 10.5, 0.05), "n must be an integer >= 1, got 10.5"),
        (lambda: seeger_bound(0.1, 1.0, 100, 1.0), r"delta must be in \(0, 1\), got 1.0"),
        (lambda: seeger_bound(0.1, -1.0, 100, 0.05), "kl must be >= 0"),
        (lambda: seeger_bound(1.5, 1.0, 100, 0.05), r"empirical_risk must be in \[0, 1\], got 1.5"),
        (lambda: monte_carlo_risk_bound([0.1, 1.2], 0.05), r"sample_risks must lie in \[0, 1\]"),
        (lambda: monte_carlo_risk_bound([], 0.05), "sample_risks must be 1-D"),
        (lambda: monte_carlo_risk_bound([0.1, math.nan], 0.05), r"sample_risks must lie in \[0, 1\]"),
        (lambda: certified_bound([0.1], 1.0, 10, monte_carlo_share=1.0), "monte_carlo_share must be in"),
        (lambda: held_out_bound(0.1, 10, 0.0), r"delta must be in \(0, 1\)"),
        (lambda: paper_bound(1.0, 2.0, 10, likelihood_variance=0.0), "likelihood_variance must be"),
        (lambda: paper_bound(1.0, math.nan, 10), r"train_nll_mean must be finite \(no NaN or inf\), got nan"),
        (lambda: compare_paper_bound(57.0, 6.4, 0.0), "likelihood_weight must be > 0, got 0.0"),
        (lambda: compare_paper_bound(57.0, math.inf, 1.0), r"nll must be finite \(no NaN or inf\), got inf"),
    ],
)
def test_bounds_reject_bad_input(call, message):
    with pytest.raises(PbviError, match=message):
        call()


# ---------------------------------------------------------------------------------------------
# paper_bound


def test_paper_bound_hand_value():
    # lambda = 1, beta = 100: s^2 / 2 = 50.5
    value = paper_bound(10.0, 6.44, 10_000, likelihood_weight=1.0, likelihood_variance=100.0, delta=0.1)
    assert value == pytest.approx((10.0 + math.log(10.0)) / 10_000 + 50.5 + 6.44, rel=1e-12)
    value = paper_bound(0.0, 1.0, 1, likelihood_weight=1e6, likelihood_variance=100.0, delta=0.5)
    assert value == pytest.approx(math.log(2.0) + (100.0 + 1e6) / 2.0 + 1e6, rel=1e-12)


def test_the_paper_bound_is_compared_with_lambda_times_the_nll():
    # Swimmer at C2: the bound carries λ = 1e6; the NLL 6.44 is far below it, λ·NLL is not
    train_nll, weight = 6.4434, 1e6
    bound = paper_bound(0.0, train_nll, 10_000, likelihood_weight=weight, likelihood_variance=100.0)
    held = compare_paper_bound(bound, 6.4434, weight)
    assert held.holds and held.likelihood_weight == weight
    assert held.margin == pytest.approx(0.5 + 50.0 / weight + math.log(10.0) / (weight * 10_000), rel=1e-9)
    # a validation NLL 0.6 nats above the training NLL: "7.04 <= 6.94e6" held, 7.04e6 <= bound does not
    failed = compare_paper_bound(bound, 7.0434, weight)
    assert bound >= 7.0434 and not failed.holds
    assert failed.margin == pytest.approx(-0.1, abs=1e-4)


def test_at_lambda_one_the_comparison_is_bound_minus_nll_exactly():
    comparison = compare_paper_bound(56.96, 6.44, 1.0)
    assert comparison.holds and comparison.margin == 56.96 - 6.44
    assert not compare_paper_bound(6.0, 6.44, 1.0).holds


# ---------------------------------------------------------------------------------------------
# The certificate holds: a synthetic problem whose true risk is known

W_TRUE = 1.5
NOISE_STD = 0.5
PREDICTIVE_STD = 0.5
VALIDITY_LOSS = BoundedNLL()


def _true_risk(mean_w: float, std_w: float, loss: BoundedNLL = VALIDITY_LOSS) -> float:
    """E_{w ~ N(mean_w, std_w^2)} E_{x, y} [bounded loss of N(w x, PREDICTIVE_STD^2) at y].

    With x ~ N(0, 1) and y = W_TRUE x + eps, eps ~ N(0, NOISE_STD^2), the residual y - w x is
    N(0, v) with v = (W_TRUE - w)^2 + NOISE_STD^2, so the standardized error is tau Z with
    tau^2 = v / sigma~^2, and E[min(tau^2 Z^2, z^2)] = tau^2 [(2 Phi(k) - 1) - 2 k phi(k)] + 2 z^2 (1 - Phi(k)),
    k = z / tau. The outer expectation over w is Gauss-Hermite quadrature.
    """
    nodes, weights = np.polynomial.hermite_e.hermegauss(80)
    w = mean_w + std_w * nodes
    clipped_variance = float(np.clip(PREDICTIVE_STD**2, loss.sigma_min**2, loss.sigma_max**2))
    tau = np.sqrt(((W_TRUE - w) ** 2 + NOISE_STD**2) / clipped_variance)
    k = loss.z_max / tau
    density, cdf = np.exp(-0.5 * k**2) / math.sqrt(2.0 * math.pi), scipy.special.ndtr(k)
    clamped_square = tau**2 * ((2.0 * cdf - 1.0) - 2.0 * k * density) + 2.0 * loss.z_max**2 * (1.0 - cdf)
    nll = 0.5 * math.log(2.0 * math.pi * clipped_variance) + 0.5 * clamped_square
    risk = (nll - loss.min_nll(1)) / (loss.max_nll(1) - loss.min_nll(1))
    return float(np.sum(weights * risk) / np.sum(weights))


def _sample_risks(weights: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(m,) mean bounded loss over the data (n,) of each sampled weight (m,)."""
    means = (weights[:, None] * x[None, :])[..., None]
    return VALIDITY_LOSS(means, np.full(means.shape, PREDICTIVE_STD**2), y[:, None]).mean(axis=1)


@pytest.mark.parametrize(("mean_w", "std_w"), [(1.2, 0.3), (0.0, 1.0)])
def test_true_risk_quadrature_matches_brute_force(mean_w, std_w):
    # i.i.d. (w, x, y) triples; the second case clamps the error often
    rng = np.random.default_rng(4)
    count = 400_000
    w = mean_w + std_w * rng.standard_normal(count)
    x = rng.standard_normal(count)
    y = W_TRUE * x + NOISE_STD * rng.standard_normal(count)
    losses = VALIDITY_LOSS((w * x)[None, :, None], np.full((1, count, 1), PREDICTIVE_STD**2), y[:, None])[0]
    standard_error = losses.std() / math.sqrt(count)
    assert _true_risk(mean_w, std_w) == pytest.approx(losses.mean(), abs=5.0 * standard_error)


def test_certified_bound_holds_on_resampled_training_sets():
    """Bayesian linear regression y = w x + noise, posterior fit on each of 200 training sets.

    Q is the conjugate posterior of w under the prior P = N(0, 1) (data-dependent, as the bound
    allows); its empirical risk is estimated from m = 100 samples. The certificate must exceed
    Q's true risk in at least 1 - delta of the training sets; the empirical risk alone must not.
    """
    rng = np.random.default_rng(5)
    delta, n, num_samples, trials = 0.05, 200, 100, 200
    held = empirical_held = 0
    for _ in range(trials):
        x = rng.standard_normal(n)
        y = W_TRUE * x + NOISE_STD * rng.standard_normal(n)
        precision = 1.0 + x @ x / NOISE_STD**2
        mean_w, std_w = (x @ y / NOISE_STD**2) / precision, precision**-0.5
        weights = mean_w + std_w * rng.standard_normal(num_samples)
        result = certified_bound(
            _sample_risks(weights, x, y),
            gaussian_kl(mean_w, std_w, 0.0, 1.0),
            n,
            delta=delta,
            loss_description=VALIDITY_LOSS.describe(),
        )
        true_risk = _true_risk(mean_w, std_w)
        held += result.bound >= true_risk
        empirical_held += result.empirical_risk >= true_risk
        assert result.bound < 1.0  # not vacuous
    assert held / trials >= 1.0 - delta
    assert empirical_held / trials < 1.0 - delta  # the check can tell a bound from a point estimate


# ---------------------------------------------------------------------------------------------
# Coverage with power: regimes where the bound is nearly tight, and broken bounds it must reject
#
# The linear-regression check above has KL ~ 4 and n = 200, so its certificate sits ~0.3 above the
# true risk and a broken bound (KL dropped, no Monte Carlo correction, n inflated, ...) passes it too.
# Below, coverage = P(bound >= true risk) is computed exactly from the binomial distribution wherever
# the bound depends on the data only through a binomial count, and estimated by simulation elsewhere,
# in settings where the correct bound's coverage is close to what it guarantees. Every check passes
# for the real functions, and each broken bound ("mutant") fails the checks named beside it.
#
# ln(1 / delta) in place of ln(2 sqrt(n) / delta) is itself a valid bound in these regimes (the
# held-out bound at KL = 0, Occam's union bound for a point-mass posterior over K hypotheses), so no
# "coverage >= 1 - delta" check can catch it there. The exact checks therefore also assert the level
# the correct formula guarantees in its regime: for a fixed hypothesis, kl^-1(r^, c) fails with
# probability <= exp(-n c) (Chernoff: P(r^ <= q) <= exp(-n kl(q || p)) for q <= p), which with the
# Seeger budget c = (ln K + ln(2 sqrt(n) / delta)) / n and a union bound over the K hypotheses is
# delta / (2 sqrt(n)); likewise the Monte Carlo budget ln(2 / delta') / m gives delta' / 2.

COVERAGE_DELTA = 0.2  # large, so that a broken bound's coverage can fall below the nominal 1 - delta = 0.8
RISK_GRID = np.linspace(0.01, 0.99, 99)  # true risks p (or mu) of the exact checks


def _seeger_kl_dropped(empirical_risk: float, kl: float, n: int, delta: float) -> float:
    """KL(Q || P) left out of the budget."""
    return kl_inverse(empirical_risk, math.log(2.0 * math.sqrt(n) / delta) / n)


def _seeger_log_one_over_delta(empirical_risk: float, kl: float, n: int, delta: float) -> float:
    """ln(1 / delta) in place of ln(2 sqrt(n) / delta)."""
    return kl_inverse(empirical_risk, (kl + math.log(1.0 / delta)) / n)


def _seeger_no_log_term(empirical_risk: float, kl: float, n: int, delta: float) -> float:
    """No confidence term at all: budget KL / n."""
    return kl_inverse(empirical_risk, kl / n)


def _seeger_n_inflated(empirical_risk: float, kl: float, n: int, delta: float) -> float:
    """100 n samples claimed for n."""
    return seeger_bound(empirical_risk, kl, 100 * n, delta)


def _seeger_quarter_gap(empirical_risk: float, kl: float, n: int, delta: float) -> float:
    """A quarter of the gap between the bound and the empirical risk."""
    return empirical_risk + 0.25 * (seeger_bound(empirical_risk, kl, n, delta) - empirical_risk)


def _monte_carlo_raw_mean(sample_risks: np.ndarray, delta: float) -> float:
    """The mean of the sampled risks, without the kl^-1 correction."""
    return float(np.mean(sample_risks))


def _monte_carlo_m_inflated(sample_risks: np.ndarray, delta: float) -> float:
    """100 m posterior samples claimed for m."""
    return kl_inverse(float(np.mean(sample_risks)), math.log(2.0 / delta) / (100 * len(sample_risks)))


def _monte_carlo_quarter_gap(sample_risks: np.ndarray, delta: float) -> float:
    """A quarter of the gap between the Monte Carlo bound and the mean."""
    mean = float(np.mean(sample_risks))
    return mean + 0.25 * (monte_carlo_risk_bound(sample_risks, delta) - mean)


@dataclass(frozen=True)
class _Coverage:
    """Worst coverage over a regime's settings and, for exact checks, the worst failure / guaranteed level."""

    worst: float
    level_ratio: float = 0.0

    def holds(self) -> bool:
        return self.worst >= 1.0 - COVERAGE_DELTA and self.level_ratio <= 1.0 + 1e-9


def _covered(pmf: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """(P,) coverage sum_k pmf[p, k] [bounds[k] >= p] for each true risk p of RISK_GRID."""
    return np.sum(pmf * (bounds[None, :] >= RISK_GRID[:, None]), axis=1)


def _kl_zero_exact(seeger) -> _Coverage:
    """Q = P (KL = 0), n Bernoulli(p) losses: exact coverage of seeger(k / n, 0, n, delta), k ~ Bin(n, p).

    Over p in RISK_GRID and n in (5, ..., 200). Guaranteed: failure <= delta / (2 sqrt(n)).
    """
    worst, level_ratio = 1.0, 0.0
    for n in (5, 10, 20, 50, 100, 200):
        counts = np.arange(n + 1)
        bounds = np.array([seeger(count / n, 0.0, n, COVERAGE_DELTA) for count in counts])
        coverage = _covered(scipy.stats.binom.pmf(counts[None, :], n, RISK_GRID[:, None]), bounds)
        worst = min(worst, float(coverage.min()))
        level_ratio = max(
            level_ratio, float(np.max(1.0 - coverage)) / (COVERAGE_DELTA / (2.0 * math.sqrt(n)))
        )
    return _Coverage(worst, level_ratio)


def _erm_exact(seeger) -> _Coverage:
    """ERM over K hypotheses of equal true risk p with independent Bernoulli losses: exact coverage.

    Uniform prior, Q = point mass on the empirical minimizer, KL = ln K. The minimizer's loss count M
    has P(M >= k) = P(Bin(n, p) >= k)^K. Guaranteed (union bound): failure <= delta / (2 sqrt(n)).
    """
    worst, level_ratio = 1.0, 0.0
    for num_hypotheses, n in ((200, 20), (1_000, 50), (1_000, 100)):
        counts = np.arange(n + 1)
        bounds = np.array(
            [seeger(count / n, math.log(num_hypotheses), n, COVERAGE_DELTA) for count in counts]
        )
        at_least = (
            scipy.stats.binom.sf(np.arange(-1, n + 1)[None, :], n, RISK_GRID[:, None]) ** num_hypotheses
        )
        coverage = _covered(at_least[:, :-1] - at_least[:, 1:], bounds)
        worst = min(worst, float(coverage.min()))
        level_ratio = max(
            level_ratio, float(np.max(1.0 - coverage)) / (COVERAGE_DELTA / (2.0 * math.sqrt(n)))
        )
    return _Coverage(worst, level_ratio)


# coverage standard error sqrt(c (1 - c) / 2000): <= 0.0022 for the correct bound (c >= 0.99, 85 SE above
# 0.8), <= 0.011 for the mutants it rejects (c <= 0.16 with KL dropped, 0 with n inflated or a quarter gap)
ERM_REPETITIONS = 2_000


@functools.cache
def _erm_draws(num_hypotheses: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(loss count, true risk) of the empirical minimizer in each repetition, risks spread over [0.25, 0.3]."""
    rng = np.random.default_rng(n)
    risks = rng.permutation(np.linspace(0.25, 0.30, num_hypotheses))  # shuffled: argmin's ties are neutral
    # each count is the sum of n Bernoulli(risk) losses of one hypothesis on one training set
    counts = rng.binomial(n, risks, size=(ERM_REPETITIONS, num_hypotheses))
    selected = np.argmin(counts, axis=1)
    return counts[np.arange(ERM_REPETITIONS), selected], risks[selected]


def _erm_simulated(seeger) -> _Coverage:
    """ERM over K = 1000 hypotheses of known, nearly equal risks: estimated coverage of seeger(., ln K, n, .).

    The correct bound's coverage is ~0.998; dropping KL gives ~0.16 (n = 20) and ~0.4 (n = 100).
    """
    worst = 1.0
    for n in (20, 100):
        selected_counts, true_risks = _erm_draws(1_000, n)
        values, index = np.unique(selected_counts, return_inverse=True)
        bounds = np.array([seeger(count / n, math.log(1_000), n, COVERAGE_DELTA) for count in values])
        worst = min(worst, float(np.mean(bounds[index] >= true_risks)))
    return _Coverage(worst)


def _monte_carlo_exact(monte_carlo) -> _Coverage:
    """m posterior samples with 0/1 risks (Bernoulli(mu), the widest spread for a mean mu): exact coverage.

    The sampled mean is Bin(m, mu) / m; over mu in RISK_GRID and m in (10, 20, 50, 100).
    Guaranteed: failure <= delta' / 2.
    """
    worst, level_ratio = 1.0, 0.0
    for m in (10, 20, 50, 100):
        counts = np.arange(m + 1)
        bounds = np.array(
            [monte_carlo(np.repeat([1.0, 0.0], [count, m - count]), COVERAGE_DELTA) for count in counts]
        )
        coverage = _covered(scipy.stats.binom.pmf(counts[None, :], m, RISK_GRID[:, None]), bounds)
        worst = min(worst, float(coverage.min()))
        level_ratio = max(level_ratio, float(np.max(1.0 - coverage)) / (COVERAGE_DELTA / 2.0))
    return _Coverage(worst, level_ratio)


# standard error sqrt(c (1 - c) / 2000): 0.0024 for the correct bound (c ~ 0.99), <= 0.011 for the mutants
# (c ~ 0.47 raw mean, 0.56 m inflated, 0.71 quarter gap: 8 SE or more below 0.8)
MONTE_CARLO_REPETITIONS = 2_000


@functools.cache
def _beta_sample_risks() -> np.ndarray:
    """(repetitions, m = 20) sampled risks ~ Beta(0.06, 0.14): mean 0.3, concentration 0.2 (mostly near 0 or 1)."""
    return np.random.default_rng(12).beta(0.3 * 0.2, 0.7 * 0.2, size=(MONTE_CARLO_REPETITIONS, 20))


def _monte_carlo_simulated(monte_carlo) -> _Coverage:
    """Estimated coverage of monte_carlo(risks, delta') >= 0.3, the posterior's expected risk."""
    return _Coverage(
        float(np.mean([monte_carlo(risks, COVERAGE_DELTA) >= 0.3 for risks in _beta_sample_risks()]))
    )


def test_coverage_checks_pass_for_the_real_bounds():
    results = {check.__name__: check(seeger_bound) for check in (_kl_zero_exact, _erm_exact, _erm_simulated)}
    for check in (_monte_carlo_exact, _monte_carlo_simulated):
        results[check.__name__] = check(monte_carlo_risk_bound)
    for name, coverage in results.items():
        assert coverage.holds(), (name, coverage)
    # near the guaranteed level, not vacuously far above it (what gives the checks their power)
    assert results["_kl_zero_exact"].level_ratio > 0.5
    assert results["_monte_carlo_exact"].level_ratio > 0.5


BROKEN_BOUNDS = [  # (mutant, the checks that must reject it)
    (_seeger_kl_dropped, (_erm_exact, _erm_simulated)),
    (_seeger_log_one_over_delta, (_kl_zero_exact, _erm_exact)),
    (_seeger_no_log_term, (_kl_zero_exact, _erm_exact)),
    (_seeger_n_inflated, (_kl_zero_exact, _erm_exact, _erm_simulated)),
    (_seeger_quarter_gap, (_kl_zero_exact, _erm_exact, _erm_simulated)),
    (_monte_carlo_raw_mean, (_monte_carlo_exact, _monte_carlo_simulated)),
    (_monte_carlo_m_inflated, (_monte_carlo_exact, _monte_carlo_simulated)),
    (_monte_carlo_quarter_gap, (_monte_carlo_exact, _monte_carlo_simulated)),
]


@pytest.mark.parametrize(
    ("mutant", "checks"), BROKEN_BOUNDS, ids=[mutant.__name__.strip("_") for mutant, _ in BROKEN_BOUNDS]
)
def test_coverage_checks_fail_for_broken_bounds(mutant, checks):
    for check in checks:
        coverage = check(mutant)
        assert not coverage.holds(), (check.__name__, coverage)


# -- the empirical Bernstein Monte-Carlo step (Maurer & Pontil 2009, Theorem 4) ----------------------


def _bernstein_exact(step) -> _Coverage:
    """m 0/1 sampled risks (Bernoulli(mu)): exact coverage of step(risks, delta) >= mu, m up to 1000.

    Guaranteed: failure <= delta (one bound for both the mean and the variance estimate). Small m
    with mu near 0 (all samples 0: no variance seen) needs the 7 ln(2/delta) / (3 (m - 1)) term;
    m = 1000 near mu = 1/2 needs the variance term.
    """
    worst, level_ratio = 1.0, 0.0
    for m in (10, 20, 100, 1000):
        counts = np.arange(m + 1)
        bounds = np.array(
            [step(np.repeat([1.0, 0.0], [count, m - count]), COVERAGE_DELTA) for count in counts]
        )
        coverage = _covered(scipy.stats.binom.pmf(counts[None, :], m, RISK_GRID[:, None]), bounds)
        worst = min(worst, float(coverage.min()))
        level_ratio = max(level_ratio, float(np.max(1.0 - coverage)) / COVERAGE_DELTA)
    return _Coverage(worst, level_ratio)


def _bernstein_no_range_term(sample_risks: np.ndarray, delta: float) -> float:
    """Without 7 ln(2/delta) / (3 (m - 1)): the sample variance taken for the true one."""
    m = len(sample_risks)
    return float(np.mean(sample_risks)) + math.sqrt(
        2 * np.var(sample_risks, ddof=1) * math.log(2 / delta) / m
    )


def _bernstein_no_variance_term(sample_risks: np.ndarray, delta: float) -> float:
    """Without the sqrt(2 V ln(2/delta) / m) term."""
    return float(np.mean(sample_risks)) + 7 * math.log(2 / delta) / (3 * (len(sample_risks) - 1))


def _bernstein_m_inflated(sample_risks: np.ndarray, delta: float) -> float:
    """100 m samples claimed for m (both terms)."""
    m, variance = 100 * len(sample_risks), float(np.var(sample_risks, ddof=1))
    log_term = math.log(2 / delta)
    return (
        float(np.mean(sample_risks)) + math.sqrt(2 * variance * log_term / m) + 7 * log_term / (3 * (m - 1))
    )


def test_the_empirical_bernstein_step_covers_and_is_near_its_level():
    coverage = _bernstein_exact(bounds.empirical_bernstein_risk_bound)
    assert coverage.holds(), coverage
    assert coverage.level_ratio > 0.02  # measured 0.038: conservative, yet not vacuously above its guarantee


@pytest.mark.parametrize(
    "mutant", [_bernstein_no_range_term, _bernstein_no_variance_term, _bernstein_m_inflated]
)
def test_the_empirical_bernstein_check_rejects_broken_steps(mutant):
    assert not _bernstein_exact(mutant).holds(), mutant.__name__


def test_the_empirical_bernstein_step_by_hand_below_one():
    # 200 networks' risks, half 0.2 and half 0.3: the bound lies well below 1, so a wrong log term shows
    risks = np.tile([0.2, 0.3], 100)
    m, delta = 200, 0.05
    log_term = math.log(2 / delta)  # ln(2/δ'): a two-sided Bernstein inequality's
    expected = 0.25 + math.sqrt(2 * np.var(risks, ddof=1) * log_term / m) + 7 * log_term / (3 * (m - 1))
    assert expected < 0.5
    assert bounds.empirical_bernstein_risk_bound(risks, delta) == pytest.approx(expected, rel=1e-12)
    one_sided = (
        0.25
        + math.sqrt(2 * np.var(risks, ddof=1) * math.log(1 / delta) / m)
        + 7 * math.log(1 / delta) / (3 * (m - 1))
    )
    assert abs(expected - one_sided) > 1e-3  # the hand value tells ln(2/δ') from ln(1/δ')


def test_the_empirical_bernstein_step_by_hand_and_where_it_beats_kl():
    risks = np.array([0.2, 0.25, 0.3, 0.25])
    log_term = math.log(2 / 0.1)
    expected = 0.25 + math.sqrt(2 * np.var(risks, ddof=1) * log_term / 4) + 7 * log_term / 9
    assert bounds.empirical_bernstein_risk_bound(risks, 0.1) == pytest.approx(min(1.0, expected))
    # 4000 networks whose risks hardly vary (pbb's): far tighter than the kl step
    tight = np.random.default_rng(0).normal(0.19, 2e-4, size=4000)
    bernstein = bounds.empirical_bernstein_risk_bound(tight, 0.025)
    assert bernstein - tight.mean() < 0.004 < monte_carlo_risk_bound(tight, 0.025) - tight.mean()
    result = bounds.certified_bound(tight, 1.0, 5000, monte_carlo="bernstein")
    assert result.risk_upper == pytest.approx(bernstein) and "empirical Bernstein" in result.assumption
    with pytest.raises(PbviError, match="at least 2 posterior samples, got 1"):
        bounds.empirical_bernstein_risk_bound([0.3], 0.1)
    with pytest.raises(
        PbviError, match="monte_carlo must be one of \\['kl', 'bernstein'\\], got 'hoeffding'"
    ):
        bounds.certified_bound(tight, 1.0, 5000, monte_carlo="hoeffding")


def _ar1_episodes(phi: float, episodes: int, length: int, seed: int) -> np.ndarray:
    """`episodes` independent stationary AR(1) series of coefficient phi, concatenated."""
    rng = np.random.default_rng(seed)
    series = np.empty((episodes, length))
    series[:, 0] = rng.normal(size=episodes) / math.sqrt(1 - phi**2)
    for t in range(1, length):
        series[:, t] = phi * series[:, t - 1] + rng.normal(size=episodes)
    return series.ravel()


EPISODE_IDS = np.repeat(np.arange(40), 500)


def test_the_effective_sample_size_of_iid_steps_is_their_number():
    steps = np.random.default_rng(3).normal(size=EPISODE_IDS.size)
    assert bounds.effective_sample_size(steps, EPISODE_IDS) == pytest.approx(EPISODE_IDS.size, rel=0.1)


@pytest.mark.parametrize("phi", [0.5, 0.8])
def test_the_effective_sample_size_of_an_ar1_is_n_times_its_known_factor(phi):
    # tau = (1 + phi) / (1 - phi): 3 at 0.5, 9 at 0.8; a tau without the factor 2 gives 2 and 5
    steps = _ar1_episodes(phi, 40, 500, seed=int(phi * 10))
    expected = EPISODE_IDS.size * (1 - phi) / (1 + phi)
    assert bounds.effective_sample_size(steps, EPISODE_IDS) == pytest.approx(expected, rel=0.15)


def test_the_effective_sample_size_pairs_steps_within_episodes_only():
    steps = _ar1_episodes(0.8, 40, 500, seed=4)
    shuffled = np.random.default_rng(5).permutation(40)
    reordered = steps.reshape(40, 500)[shuffled].ravel()
    # the episodes' order cannot matter, and ids interleaved keep each episode's steps in order
    first = bounds.effective_sample_size(steps, EPISODE_IDS)
    assert bounds.effective_sample_size(reordered, EPISODE_IDS) == pytest.approx(first, rel=1e-9)
    # a level shared by each episode's steps is dependence: 40 levels, ~40 effective steps
    levels = np.repeat(np.random.default_rng(6).normal(size=40), 500)
    noisy = levels + 0.01 * np.random.default_rng(7).normal(size=levels.size)
    assert 20 < bounds.effective_sample_size(noisy, EPISODE_IDS) < 80
    # the same steps as 20000 one-step episodes have no lag to correlate: every step counts
    assert bounds.effective_sample_size(noisy, np.arange(levels.size)) == pytest.approx(levels.size)


def test_the_effective_sample_size_refuses_what_it_cannot_measure():
    assert bounds.effective_sample_size(np.full(10, 0.3), np.zeros(10)) == 10.0
    with pytest.raises(PbviError, match=r"one id per step: shape \(9,\), step_losses shape \(10,\)"):
        bounds.effective_sample_size(np.arange(10.0), np.zeros(9))
    with pytest.raises(PbviError, match="step_losses"):
        bounds.effective_sample_size([0.1, float("nan")], [0, 0])
