"""PAC-Bayes bounds: all of pbvi-bench's bound math, as pure float/array functions.

The certificate (`certified_bound`) is the Maurer/Seeger PAC-Bayes-kl bound on the risk of a
Gibbs predictor drawn from a Gaussian posterior Q over the network weights, with prior P fixed
before seeing the data (N(0, I) here), for a loss in [0, 1] (`BoundedNLL`, defined in
`pbvi_bench.bounded_loss` and re-exported here), with the empirical Gibbs risk estimated from
posterior samples and that estimate's error bounded as in Pérez-Ortiz, Rivasplata et al. (2021),
"Tighter risk certificates for neural networks", JMLR 22(227). It assumes the n training steps
are i.i.d. draws from the data distribution; steps within an episode are not, and
`BoundResult.assumption` says so in every result file.

`paper_bound` reproduces the paper's equation 8 as its original code computed it; it is a
heuristic, not a certificate. It carries the likelihood weight λ, so `compare_paper_bound` sets
it against λ times a NLL, as the paper's tables do. `test_set_bound` is the held-out bound for policies without a
posterior (a point estimate or MC-dropout has no finite KL to the prior).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import scipy.special
from numpy.typing import ArrayLike

from pbvi_bench.bounded_loss import BoundedNLL
from pbvi_bench.checks import check_choice, check_integer, check_number, check_probability, finite_array
from pbvi_bench.errors import PbviError

__all__ = [
    "BoundResult",
    "BoundedNLL",
    "PaperBoundComparison",
    "certified_bound",
    "compare_paper_bound",
    "effective_sample_size",
    "gaussian_kl",
    "kl_bernoulli",
    "kl_inverse",
    "MONTE_CARLO_STEPS",
    "empirical_bernstein_risk_bound",
    "monte_carlo_risk_bound",
    "pac_bayes_log_term",
    "paper_bound",
    "seeger_bound",
    "test_set_bound",
]


# ---------------------------------------------------------------------------------------------
# Argument checks


def _kl_value(kl: object) -> float:
    """A KL divergence in nats: a number >= 0, possibly inf."""
    return check_number("kl", kl, minimum=0.0, finite=False)


def _risks(sample_risks: ArrayLike) -> np.ndarray:
    try:
        risks = np.asarray(sample_risks, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise PbviError(f"sample_risks must be an array of numbers, got {sample_risks!r}") from error
    if risks.ndim != 1 or risks.shape[0] == 0:
        raise PbviError(f"sample_risks must be 1-D with at least one value, got shape {risks.shape}")
    if np.any(np.isnan(risks)) or np.any(risks < 0.0) or np.any(risks > 1.0):
        bad = risks[np.isnan(risks) | (risks < 0.0) | (risks > 1.0)][:3]
        raise PbviError(f"sample_risks must lie in [0, 1] (a bounded loss), got values {bad.tolist()!r}")
    return risks


# ---------------------------------------------------------------------------------------------
# Divergences


def _binary_kl(q: ArrayLike, p: ArrayLike) -> np.ndarray:
    """kl(q || p) without argument checks; xlogy gives 0 ln 0 = 0 and x ln 0 = -inf for x > 0."""
    return (
        scipy.special.xlogy(q, q)
        - scipy.special.xlogy(q, p)
        + scipy.special.xlogy(1.0 - q, 1.0 - q)
        - scipy.special.xlogy(1.0 - q, 1.0 - p)
    )


def kl_bernoulli(q: ArrayLike, p: ArrayLike) -> float | np.ndarray:
    """Binary KL divergence kl(q || p) = q ln(q/p) + (1 - q) ln((1 - q)/(1 - p)).

    Uses 0 ln 0 = 0, so kl(0 || p) = -ln(1 - p) and kl(1 || p) = -ln p; it is +inf where p puts
    zero mass on an outcome q gives mass to (p = 0 < q or p = 1 > q).

    Args:
        q: float or array of floats in [0, 1], the first Bernoulli parameter.
        p: float or array of floats in [0, 1], broadcast against `q`.

    Returns:
        A float for scalar inputs, else a float64 array of the broadcast shape, in nats, >= 0.

    Raises:
        PbviError: when `q` or `p` holds NaN or values outside [0, 1].
    """
    arrays = []
    for name, value in (("q", q), ("p", p)):
        array = np.asarray(value, dtype=np.float64)
        outside = np.isnan(array) | (array < 0.0) | (array > 1.0)
        if np.any(outside):
            raise PbviError(f"{name} must lie in [0, 1], got {array[outside].ravel()[:3].tolist()!r}")
        arrays.append(array)
    divergence = np.maximum(_binary_kl(arrays[0], arrays[1]), 0.0)
    return float(divergence) if divergence.ndim == 0 else divergence


def kl_inverse(q: float, c: float, *, tol: float = 1e-12) -> float:
    """Upper inverse of the binary kl: kl^-1(q, c) = sup{p in [q, 1] : kl(q || p) <= c}.

    kl(q || p) increases in p on [q, 1], so the supremum is found by bisection; the upper end
    of the final bracket is returned, so the result is never below the true supremum (and at
    most `tol` above it). Special cases: q = 1 or c = inf give 1; c = 0 gives q; q = 0 has the
    closed form 1 - e^-c, which the bisection reproduces.

    Args:
        q: the empirical risk, in [0, 1].
        c: the kl budget, >= 0 (may be inf).
        tol: width of the final bisection bracket, > 0.

    Returns:
        p in [q, 1].

    Raises:
        PbviError: when `q` is outside [0, 1], `c` is negative or NaN, or `tol` is not positive.
    """
    q = check_probability("q", q)
    c = check_number("c", c, minimum=0.0, finite=False)
    tol = check_number("tol", tol, above=0.0, below=1.0)
    if q == 1.0 or math.isinf(c):
        return 1.0
    if c == 0.0:
        return q
    lower, upper = q, 1.0
    while upper - lower > tol:
        middle = 0.5 * (lower + upper)
        if middle in (lower, upper):  # no float left between them
            break
        if _binary_kl(q, middle) <= c:
            lower = middle
        else:
            upper = middle
    return float(upper)


def gaussian_kl(mean_q: ArrayLike, std_q: ArrayLike, mean_p: ArrayLike, std_p: ArrayLike) -> float:
    """KL(Q || P) between diagonal Gaussians Q = N(mu_q, diag(sigma_q^2)), P = N(mu_p, diag(sigma_p^2)).

    KL = 1/2 sum_i [ln(sigma_p,i^2 / sigma_q,i^2) + (sigma_q,i^2 + (mu_q,i - mu_p,i)^2) / sigma_p,i^2 - 1].

    Args:
        mean_q: (D,) float64 (or any shape), the posterior's means.
        std_q: float64, > 0, the posterior's standard deviations.
        mean_p: float64, the prior's means.
        std_p: float64, > 0, the prior's standard deviations. The four arrays broadcast (a
            scalar prior, e.g. N(0, 1), applies to every coordinate).

    Returns:
        The divergence in nats, summed over the broadcast coordinates, >= 0.

    Raises:
        PbviError: on NaN/inf, non-positive standard deviations or shapes that do not broadcast.
    """
    arrays = {
        name: finite_array(name, value)
        for name, value in (("mean_q", mean_q), ("std_q", std_q), ("mean_p", mean_p), ("std_p", std_p))
    }
    for name in ("std_q", "std_p"):
        if arrays[name].size and float(arrays[name].min()) <= 0.0:
            raise PbviError(f"{name} must be > 0, got a minimum of {float(arrays[name].min())!r}")
    try:
        mean_q, std_q, mean_p, std_p = np.broadcast_arrays(*arrays.values())
    except ValueError as error:
        shapes = {name: array.shape for name, array in arrays.items()}
        raise PbviError(f"mean_q, std_q, mean_p, std_p must broadcast, got shapes {shapes}") from error
    variance_ratio = (std_q / std_p) ** 2
    divergence = 0.5 * np.sum(
        -np.log(variance_ratio) + variance_ratio + ((mean_q - mean_p) / std_p) ** 2 - 1.0
    )
    return max(float(divergence), 0.0)


# ---------------------------------------------------------------------------------------------
# Bounds


def pac_bayes_log_term(n: int, delta: float) -> float:
    """ln(2 sqrt(n) / delta), the confidence term of the Maurer/Seeger bound (and of PAC-Bayes training objectives).

    Args:
        n: number of i.i.d. samples, >= 1.
        delta: confidence parameter, in (0, 1).

    Returns:
        The term in nats.

    Raises:
        PbviError: on arguments outside those ranges.
    """
    n = check_integer("n", n, minimum=1)
    delta = check_probability("delta", delta, open_interval=True)
    return math.log(2.0 * math.sqrt(n) / delta)


def _pac_bayes_budget(kl: float, n: int, delta: float) -> float:
    """(KL + ln(2 sqrt(n) / delta)) / n, the kl budget of the Maurer/Seeger bound."""
    return (kl + pac_bayes_log_term(n, delta)) / n


def _occam_budget(kl: float, n: int, delta: float) -> float:
    """(KL + ln(1 / delta)) / n; with KL = 0, the budget of a single held-out hypothesis."""
    return (kl + math.log(1.0 / delta)) / n


def seeger_bound(empirical_risk: float, kl: float, n: int, delta: float) -> float:
    """Maurer/Seeger PAC-Bayes-kl bound on the Gibbs risk of a posterior Q.

    For a loss in [0, 1] and n i.i.d. samples, with probability >= 1 - delta, for all Q at once:
    E_Q[L] <= kl^-1(E_Q[L^], (KL(Q || P) + ln(2 sqrt(n) / delta)) / n).

    Args:
        empirical_risk: E_Q[L^], the posterior's mean empirical risk, in [0, 1].
        kl: KL(Q || P) in nats, >= 0.
        n: number of i.i.d. training samples, >= 1.
        delta: confidence parameter, in (0, 1).

    Returns:
        The bound on E_Q[L], in [empirical_risk, 1].

    Raises:
        PbviError: on arguments outside those ranges.
    """
    empirical_risk = check_probability("empirical_risk", empirical_risk)
    kl = _kl_value(kl)
    n = check_integer("n", n, minimum=1)
    delta = check_probability("delta", delta, open_interval=True)
    return kl_inverse(empirical_risk, _pac_bayes_budget(kl, n, delta))


def monte_carlo_risk_bound(sample_risks: ArrayLike, delta: float) -> float:
    """Upper bound on E_Q[L^] from m posterior samples (Pérez-Ortiz, Rivasplata et al. 2021).

    With q^_m the mean of the m sampled risks, with probability >= 1 - delta over the draws of
    the samples: E_Q[L^] <= kl^-1(q^_m, ln(2 / delta) / m).

    Args:
        sample_risks: (m,) float64 in [0, 1], the empirical risk of each of m i.i.d. samples of Q
            (each on the whole training set).
        delta: confidence parameter, in (0, 1).

    Returns:
        The bound, in [q^_m, 1].

    Raises:
        PbviError: on an empty or non-1-D `sample_risks`, values outside [0, 1] or a bad `delta`.
    """
    risks = _risks(sample_risks)
    delta = check_probability("delta", delta, open_interval=True)
    return kl_inverse(float(risks.mean()), math.log(2.0 / delta) / risks.shape[0])


MONTE_CARLO_STEPS = ("kl", "bernstein")
"""The certificate's Monte-Carlo steps: `monte_carlo_risk_bound` and `empirical_bernstein_risk_bound`."""


def empirical_bernstein_risk_bound(sample_risks: ArrayLike, delta: float) -> float:
    """Upper bound on E_Q[L^] from m posterior samples by the empirical Bernstein inequality.

    Maurer & Pontil (2009), "Empirical Bernstein bounds and sample variance penalization",
    Theorem 4: for m >= 2 i.i.d. values in [0, 1] with mean q^_m and sample variance V_m
    (ddof 1), with probability >= 1 - delta,
    E <= q^_m + sqrt(2 V_m ln(2 / delta) / m) + 7 ln(2 / delta) / (3 (m - 1)).
    Much tighter than `monte_carlo_risk_bound` when the sampled risks hardly vary (a posterior
    over a network's weights whose risk is averaged over thousands of steps).

    Args:
        sample_risks: (m,) float64 in [0, 1], m >= 2, the empirical risk of each of m i.i.d. samples of Q.
        delta: confidence parameter, in (0, 1).

    Returns:
        The bound, in [q^_m, 1].

    Raises:
        PbviError: fewer than 2 samples, values outside [0, 1] or a bad `delta`.
    """
    return _empirical_bernstein(sample_risks, delta, "posterior samples")


def _empirical_bernstein(values: ArrayLike, delta: float, what: str) -> float:
    """Maurer & Pontil's Theorem 4 (see `empirical_bernstein_risk_bound`) for i.i.d. `values` in [0, 1]."""
    values = _risks(values)
    delta = check_probability("delta", delta, open_interval=True)
    m = values.shape[0]
    if m < 2:
        raise PbviError(f"the empirical Bernstein step needs at least 2 {what}, got {m}")
    log_term = math.log(2.0 / delta)
    spread = math.sqrt(2.0 * float(values.var(ddof=1)) * log_term / m)
    return min(1.0, float(values.mean()) + spread + 7.0 * log_term / (3.0 * (m - 1)))


def test_set_bound(risk: float, n: int, delta: float) -> float:
    """Held-out bound for a fixed predictor (no posterior, e.g. a point estimate or MC-dropout).

    For a loss in [0, 1], n i.i.d. held-out samples not used in training and a predictor fixed
    before seeing them, with probability >= 1 - delta: L <= kl^-1(L^, ln(1 / delta) / n).

    Args:
        risk: L^, the mean held-out loss, in [0, 1].
        n: number of held-out samples, >= 1.
        delta: confidence parameter, in (0, 1).

    Returns:
        The bound on the true risk L, in [risk, 1].

    Raises:
        PbviError: on arguments outside those ranges.
    """
    risk = check_probability("risk", risk)
    n = check_integer("n", n, minimum=1)
    delta = check_probability("delta", delta, open_interval=True)
    return kl_inverse(risk, _occam_budget(0.0, n, delta))


@dataclass(frozen=True)
class BoundResult:
    """A PAC-Bayes certificate and what it rests on (JSON round-trippable).

    With probability >= 1 - delta over the training set and the posterior samples,
    E_Q[L] <= bound, where the Monte Carlo step used delta_monte_carlo of delta.

    Attributes:
        bound: kl^-1(risk_upper, (kl + ln(2 sqrt(n) / (delta - delta_monte_carlo))) / n), in [0, 1].
        empirical_risk: q^_m, the mean bounded loss over the posterior samples, in [0, 1].
        risk_upper: the Monte Carlo step's upper bound on E_Q[L^] at delta_monte_carlo (kl^-1(q^_m,
            ln(2 / delta_monte_carlo) / num_samples), or the empirical Bernstein bound) >= empirical_risk.
        kl: KL(Q || P) in nats.
        n: number of training samples (steps).
        delta: total confidence parameter, in (0, 1).
        delta_monte_carlo: the part of delta spent on the Monte Carlo step, in (0, delta).
        num_samples: m, the number of posterior samples.
        assumption: what the bound assumes, in words (sampling and the loss).
    """

    bound: float
    empirical_risk: float
    risk_upper: float
    kl: float
    n: int
    delta: float
    delta_monte_carlo: float
    num_samples: int
    assumption: str

    def __post_init__(self) -> None:
        for name in ("bound", "empirical_risk", "risk_upper"):
            object.__setattr__(self, name, check_probability(name, getattr(self, name)))
        object.__setattr__(self, "kl", _kl_value(self.kl))
        object.__setattr__(self, "n", check_integer("n", self.n, minimum=1))
        object.__setattr__(self, "num_samples", check_integer("num_samples", self.num_samples, minimum=1))
        object.__setattr__(self, "delta", check_probability("delta", self.delta, open_interval=True))
        delta_monte_carlo = check_probability("delta_monte_carlo", self.delta_monte_carlo, open_interval=True)
        if delta_monte_carlo >= self.delta:
            raise PbviError(f"delta_monte_carlo must be < delta = {self.delta!r}, got {delta_monte_carlo!r}")
        object.__setattr__(self, "delta_monte_carlo", delta_monte_carlo)
        if not isinstance(self.assumption, str):
            raise PbviError(f"assumption must be a string, got {self.assumption!r}")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-serializable dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BoundResult:
        """Rebuild from `to_dict()` output; unknown or missing keys raise `PbviError`."""
        allowed = [field.name for field in fields(cls)]
        unknown = sorted(set(data) - set(allowed))
        missing = [name for name in allowed if name not in data]
        if unknown or missing:
            raise PbviError(
                f"BoundResult dict has unknown keys {unknown!r} and missing keys {missing!r}; "
                f"expected exactly {allowed!r}"
            )
        return cls(**data)


def certified_bound(
    sample_risks: ArrayLike,
    kl: float,
    n: int,
    *,
    delta: float = 0.05,
    monte_carlo_share: float = 0.5,
    loss_description: str = "",
    monte_carlo: str = "kl",
) -> BoundResult:
    """PAC-Bayes certificate from posterior samples: Monte Carlo step plus Maurer/Seeger, by a union bound.

    With delta' = monte_carlo_share * delta and q^_m the mean of the m sampled risks:
    risk_upper = kl^-1(q^_m, ln(2 / delta') / m) (holds with prob. >= 1 - delta'), and
    bound = kl^-1(risk_upper, (KL + ln(2 sqrt(n) / (delta - delta'))) / n) (holds with prob.
    >= 1 - (delta - delta') given the first); together E_Q[L] <= bound with probability >= 1 - delta.

    Args:
        sample_risks: (m,) float64 in [0, 1], the mean bounded loss over the n training samples
            of each of m i.i.d. samples of the posterior Q.
        kl: KL(Q || P) in nats, >= 0, P fixed before seeing the data.
        n: number of training samples, >= 1.
        delta: total confidence parameter, in (0, 1).
        monte_carlo_share: the share of delta spent on the Monte Carlo step, in (0, 1).
        loss_description: the loss, e.g. `BoundedNLL.describe()`, recorded in `assumption`.
        monte_carlo: the Monte Carlo step: "kl" (the kl⁻¹ step above) or "bernstein"
            (`empirical_bernstein_risk_bound` at delta', for m >= 2).

    Returns:
        The `BoundResult`; bound >= risk_upper >= empirical_risk.

    Raises:
        PbviError: on arguments outside those ranges.
    """
    risks = _risks(sample_risks)
    delta = check_probability("delta", delta, open_interval=True)
    share = check_probability("monte_carlo_share", monte_carlo_share, open_interval=True)
    if not isinstance(loss_description, str):
        raise PbviError(f"loss_description must be a string, got {loss_description!r}")
    kl = _kl_value(kl)
    n = check_integer("n", n, minimum=1)
    check_choice("monte_carlo", monte_carlo, MONTE_CARLO_STEPS)
    delta_monte_carlo = share * delta
    step = monte_carlo_risk_bound if monte_carlo == "kl" else empirical_bernstein_risk_bound
    risk_upper = step(risks, delta_monte_carlo)
    bound = seeger_bound(risk_upper, kl, n, delta - delta_monte_carlo)
    loss = loss_description or "a loss with values in [0, 1]"
    assumption = (
        f"the {n} training steps are i.i.d. draws from the data distribution (steps within an "
        f"episode are not independent); the prior was fixed before seeing them; the "
        f"{risks.shape[0]} posterior samples are i.i.d. draws from Q"
        + ("" if monte_carlo == "kl" else " (empirical Bernstein Monte-Carlo step)")
        + f"; loss = {loss}"
    )
    return BoundResult(
        bound=bound,
        empirical_risk=float(risks.mean()),
        risk_upper=risk_upper,
        kl=kl,
        n=n,
        delta=delta,
        delta_monte_carlo=delta_monte_carlo,
        num_samples=int(risks.shape[0]),
        assumption=assumption,
    )


def paper_bound(
    kl: float,
    train_nll_mean: float,
    n: int,
    *,
    likelihood_weight: float = 1.0,
    likelihood_variance: float = 100.0,
    delta: float = 0.1,
) -> float:
    """The paper's equation 8 as its original code computed it. A heuristic, NOT a certificate.

    bound = (KL + ln(1 / delta)) / N + s^2 / 2 + lambda * train_nll_mean, with s^2 = beta + lambda,
    where beta is the likelihood variance and lambda the likelihood weight: the code's
    -lambda * log-lik / N, with log-lik summed over the N training points, is
    lambda * train_nll_mean. It has the form of Germain et al. (2016), Cor. 4, which holds for an
    s^2-sub-Gaussian loss; that constant is not computable for a neural network, and s^2 here is
    a guess, so the value certifies nothing. With beta = 100 the s^2 / 2 term alone adds 50.

    Args:
        kl: KL(Q || P) in nats (the paper used a sampled estimate), >= 0.
        train_nll_mean: mean per-step NLL of the training data under N(f(x), beta), in nats.
        n: N, the number of training points, >= 1.
        likelihood_weight: lambda (the paper's C1, C2, C3 are 1, 1e6, 1e12), > 0.
        likelihood_variance: beta, the likelihood's variance, > 0.
        delta: confidence parameter, in (0, 1).

    Returns:
        The value of equation 8 (unbounded above).

    Raises:
        PbviError: on arguments outside those ranges or a NaN/inf `train_nll_mean`.
    """
    kl = _kl_value(kl)
    train_nll_mean = check_number("train_nll_mean", train_nll_mean)
    n = check_integer("n", n, minimum=1)
    delta = check_probability("delta", delta, open_interval=True)
    likelihood_weight = check_number("likelihood_weight", likelihood_weight, above=0.0)
    likelihood_variance = check_number("likelihood_variance", likelihood_variance, above=0.0)
    sub_gaussian_guess = likelihood_variance + likelihood_weight
    return _occam_budget(kl, n, delta) + sub_gaussian_guess / 2.0 + likelihood_weight * train_nll_mean


@dataclass(frozen=True)
class PaperBoundComparison:
    """The paper's bound set against a NLL in its units (the `paper_bound_*` columns).

    Attributes:
        likelihood_weight: λ, the weight the bound was computed with.
        holds: λ·NLL ≤ bound.
        margin: (bound − λ·NLL) / λ, in nats per step of z-scored actions; ≥ 0 where it holds.
    """

    likelihood_weight: float
    holds: bool
    margin: float


def compare_paper_bound(bound: float, nll: float, likelihood_weight: float) -> PaperBoundComparison:
    """Whether λ·NLL lies under the paper's bound, and by how much per unit of λ.

    `paper_bound` is λ·NLL_train + (β + λ)/2 + (KL + ln(1/δ))/N: λ-scaled, as the paper prints
    it (its C2 and C3 tables set λ·NLL beside the bound). Comparing it with the unscaled NLL
    would hold by construction for λ ≫ 1; the margin (bound − λ·NLL)/λ is
    NLL_train − NLL + ½ + β/(2λ) + (KL + ln(1/δ))/(λN), about ½ nat for large λ. At λ = 1 it is
    bound − NLL exactly.

    Args:
        bound: the paper's bound (`paper_bound`).
        nll: the NLL set against it, nats per step in z-scored action units (`nll_paper_units`).
        likelihood_weight: λ of the bound, > 0.

    Returns:
        λ, holds and the margin.

    Raises:
        PbviError: a NaN or infinite bound or NLL, or λ ≤ 0.
    """
    bound = check_number("paper bound", bound)
    nll = check_number("nll", nll)
    likelihood_weight = check_number("likelihood_weight", likelihood_weight, above=0.0)
    scaled = likelihood_weight * nll
    # holds is decided on λ·NLL itself: the division of a tiny negative difference could round to -0.0
    return PaperBoundComparison(
        likelihood_weight, bool(scaled <= bound), (bound - scaled) / likelihood_weight
    )


FRESH_EPISODE_STEPS = ("kl", "bernstein")
"""The fresh-episode certificate's bounds for i.i.d. episode losses (`fresh_episode_bound`)."""


def fresh_episode_bound(episode_risks: ArrayLike, delta: float = 0.05, step: str = "kl") -> float:
    """A bound on the expected bounded loss of a (randomized) predictor from fresh episodes.

    Each entry is one episode's mean loss, the episodes never used to fit the predictor and i.i.d.
    (independent reset seeds and expert action draws). For a posterior Q, each episode is scored
    by networks drawn from Q for it alone (independently across episodes), so the episode losses
    are i.i.d. draws whose mean is the Gibbs risk E_Q[L]: a bound for i.i.d. values in [0, 1]
    applies to them directly, with no Monte-Carlo step and no KL. Nothing the predictor fitted on
    its training data (z-scoring, variances, the prior) matters; steps within an episode may
    depend on each other. Two such bounds, fixed before the episodes are seen:

    - "kl": the test-set bound kl^-1(r, ln(1/delta)/n). It treats each value as if it could be
      0 or 1, so at n = 1000 and r = 0.09 it lies 26% above r.
    - "bernstein": the empirical Bernstein bound (Maurer & Pontil 2009, Theorem 4),
      r + sqrt(2 V ln(2/delta)/n) + 7 ln(2/delta)/(3 (n - 1)), V the episodes' sample variance.
      An episode's mean over a thousand steps varies little from episode to episode, and then
      it is much tighter; it needs n >= 2.

    Args:
        episode_risks: (n,) in [0, 1], one per episode.
        delta: confidence parameter, in (0, 1).
        step: "kl" or "bernstein" (`FRESH_EPISODE_STEPS`).

    Returns:
        The bound, in [mean risk, 1].

    Raises:
        PbviError: an empty array, values outside [0, 1], a bad delta, an unknown step, or
            "bernstein" with fewer than 2 episodes.
    """
    check_choice("step", step, FRESH_EPISODE_STEPS)
    if step == "bernstein":
        return _empirical_bernstein(episode_risks, delta, "episodes")
    risks = _risks(episode_risks)
    return test_set_bound(float(risks.mean()), int(risks.shape[0]), delta)


def effective_sample_size(step_losses: ArrayLike, episode_ids: ArrayLike) -> float:
    """How many i.i.d. steps the per-step certificate's n steps are worth: n / τ.

    The per-step certificate assumes its n steps are i.i.d.; consecutive steps of an episode are
    not. τ = 1 + 2 Σ_k ρ_k is the integrated autocorrelation time of the per-step loss, ρ_k its
    lag-k autocorrelation within episodes (pairs never span two episodes; one mean and variance
    over all steps, so a shift of one episode's level counts as dependence, which it is), summed
    by Geyer's (1992) initial monotone sequence: pairs ρ_{2m} + ρ_{2m+1} while positive, each no
    larger than the one before. A sequence of i.i.d. steps gives ≈ n; an AR(1) with coefficient
    φ gives ≈ n (1 − φ) / (1 + φ). It is a diagnostic beside the certificate, not a correction
    of it: the certificate stays the one its assumption states.

    Args:
        step_losses: (n,) the per-step losses, in episode order within each episode.
        episode_ids: (n,) the episode of each step (equal ids together or not: each id's steps
            are taken in the order they appear).

    Returns:
        n / τ, in (0, n] for a positively correlated sequence (larger than n when the steps are
        anti-correlated); n for a constant sequence, whose mean has no variance to estimate.

    Raises:
        PbviError: arrays of different lengths, non-finite losses or fewer than 2 steps.
    """
    values = finite_array("step_losses", step_losses, ndim=1, min_length=2)
    ids = np.asarray(episode_ids)
    if ids.shape != values.shape:
        raise PbviError(
            f"episode_ids must have one id per step: shape {ids.shape}, step_losses shape {values.shape}"
        )
    n = values.shape[0]
    if np.ptp(values) == 0.0:
        return float(n)
    centred = values - values.mean()
    variance = float(np.dot(centred, centred)) / n
    _, inverse = np.unique(ids, return_inverse=True)
    episodes = [centred[inverse == e] for e in range(int(inverse.max()) + 1)]
    longest = max(len(e) for e in episodes)
    # autocovariance of every lag within episodes, by FFT (zero padding keeps lags from wrapping)
    size = 1 << int(np.ceil(np.log2(2 * longest)))
    covariance = np.zeros(longest)
    for episode in episodes:
        spectrum = np.fft.rfft(episode, size)
        covariance[: len(episode)] += np.fft.irfft(spectrum * np.conj(spectrum), size)[: len(episode)]
    rho = covariance / n / variance
    tau, previous = -1.0, math.inf
    for m in range(longest // 2):
        pair = rho[2 * m] + rho[2 * m + 1]
        if pair <= 0.0:
            break
        previous = min(previous, pair)
        tau += 2.0 * previous
    return float(n / tau) if tau > 0.0 else float(n)
