"""Policies: the θ_j weights, the KL estimate, fitting a known problem, persistence, seeding, plug-ins, errors."""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch

from pbvi_bench import policies
from pbvi_bench.datasets import Demonstrations
from pbvi_bench.errors import PbviError, UnknownNameError
from pbvi_bench.experts import Normalization
from pbvi_bench.policies import BviPolicy, HasPosterior, HasTrainingTrace, Policy, Trainable
from pbvi_bench.policies.learner import AdamUpdate, epoch_minibatches, minibatch_indices
from pbvi_bench.policies.networks import MeanFieldMLP

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import learner_predictions  # noqa: E402
import learner_training  # noqa: E402
import reference_training  # noqa: E402

LEARNERS = ("bvi", "dnn", "mcdropout", "ensemble")
SMALL = {"hidden": [16, 16], "minibatches": 4}
"""A small network and few minibatches keep each fit well under a second."""


@pytest.fixture(scope="module")
def data() -> Demonstrations:
    """400 steps of actions = observations @ W + 0.1 noise, obs_dim 3, act_dim 2."""
    return Demonstrations.synthetic(num_episodes=4, steps=100, obs_dim=3, act_dim=2, seed=0)


@pytest.fixture(scope="module")
def probe() -> np.ndarray:
    """Fresh observations from the training distribution, (300, 3)."""
    return np.random.default_rng(123).normal(size=(300, 3))


def quick(name: str, seed: int = 0, epochs: int = 3, **config: Any) -> Any:
    """A small, briefly trained learner."""
    return policies.make(name, seed=seed, epochs=epochs, **(SMALL | config))


# -- equation 6 ---------------------------------------------------------------------------------


def test_minibatch_weights_sum_to_one_and_follow_the_formula():
    assert policies.minibatch_weights(3) == pytest.approx([4 / 7, 2 / 7, 1 / 7], abs=1e-15)
    assert policies.minibatch_weights(1) == pytest.approx([1.0])
    for count in (2, 20, 64, 2000):
        theta = policies.minibatch_weights(count)
        assert theta.shape == (count,)
        assert theta.sum() == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.diff(theta) <= 0) and np.all(np.isfinite(theta))
    theta = policies.minibatch_weights(20)
    j = np.arange(1, 21)
    assert theta == pytest.approx(2.0 ** (20 - j) / (2.0**20 - 1), rel=1e-12)


@pytest.mark.parametrize("prior_std", [1.0, 0.5])
def test_sampled_kl_estimate_converges_to_the_closed_form(prior_std):
    generator = torch.Generator().manual_seed(0)
    posterior = MeanFieldMLP((3, 5, 2), num_posteriors=1)
    posterior.initialize(rho_init=-1.0, mean_init="fan_in", generator=generator)
    with torch.no_grad():
        closed = float(posterior.kl_divergence(prior_std)[0])
        weights, noise = posterior.sample(40_000, generator)
        estimates = posterior.log_density_ratio(weights, noise, prior_std).double()
    standard_error = float(estimates.std()) / math.sqrt(estimates.numel())
    assert abs(float(estimates.mean()) - closed) < 4 * standard_error
    assert float(estimates.mean()) == pytest.approx(closed, rel=0.01)
    # A single sample is a noisy estimate: the average is what converges.
    assert float(estimates.std()) > 10 * standard_error


def test_kl_divergence_is_the_diagonal_gaussian_formula(data):
    policy = quick("bvi", prior_std=0.7).fit(data, progress=False)
    mean = policy.model.posterior.mean.detach().double().numpy()
    sigma = np.log1p(np.exp(policy.model.posterior.rho.detach().double().numpy()))
    s = 0.7
    expected = np.sum(np.log(s / sigma) + (sigma**2 + mean**2) / (2 * s**2) - 0.5)
    assert policy.kl_divergence() == pytest.approx(expected, rel=1e-5)
    assert mean.size == 3 * 16 + 16 + 16 * 16 + 16 + 16 * 2 + 2  # every weight and bias


def _reference_network(weights: np.ndarray, sizes: tuple[int, ...], observations: np.ndarray) -> np.ndarray:
    """One network from a flat weight vector (per layer: (in, out) weights row-major, then bias)."""
    hidden, offset = observations, 0
    for index, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        weight = weights[offset : offset + fan_in * fan_out].reshape(fan_in, fan_out)
        bias = weights[offset + fan_in * fan_out : offset + fan_in * fan_out + fan_out]
        offset += fan_in * fan_out + fan_out
        hidden = hidden @ weight + bias
        if index < len(sizes) - 2:
            hidden = np.maximum(hidden, 0)
    return hidden


def test_a_bvi_step_minimizes_equation_8(data):
    """F(D_j) = 1/M Σ_i [θ_j (log q(w_i) − log p(w_i)) − λ log N(a | f_{w_i}(x), β)], by hand."""
    policy = quick("bvi", likelihood_weight=3.0, likelihood_variance=2.0, prior_std=0.8, num_samples=6)
    x, y = policy._initialize(data.observations, data.actions)
    generator = torch.Generator()
    generator.set_state(policy._generator.get_state())
    posterior = policy.model.posterior
    mean = posterior.mean.detach().double().numpy()[0]
    sigma = np.log1p(np.exp(posterior.rho.detach().double().numpy()[0]))
    noise = torch.randn(6, posterior.num_weights, generator=generator).double().numpy()
    inputs, targets = x[:100].double().numpy(), y[:100].double().numpy()
    terms = []
    for eps in noise:
        w = mean + sigma * eps
        log_q = np.sum(-np.log(sigma) - 0.5 * ((w - mean) / sigma) ** 2 - 0.5 * np.log(2 * np.pi))
        log_p = np.sum(-np.log(0.8) - 0.5 * (w / 0.8) ** 2 - 0.5 * np.log(2 * np.pi))
        outputs = _reference_network(w, posterior.sizes, inputs)
        log_likelihood = np.sum(-0.5 * (targets - outputs) ** 2 / 2.0 - 0.5 * np.log(2 * np.pi * 2.0))
        terms.append(policy._theta[1].item() * (log_q - log_p) - 3.0 * log_likelihood)
    stats = policy._train_step(x[:100], y[:100], minibatch=2)
    assert policy._theta[1].item() == pytest.approx(4 / 15)  # θ_2 of B = 4
    assert float(stats["complexity"] + 3.0 * stats["nll"]) == pytest.approx(np.mean(terms), rel=1e-5)


def test_bvi_trace_records_the_objective_terms(data):
    calls = []

    def on_epoch(epoch):
        calls.append(epoch)
        return {"extra": 10.0 * epoch}

    policy = quick("bvi", epochs=4).fit(data, on_epoch=on_epoch, progress=False)
    trace = policy.training_trace
    assert calls == [1, 2, 3, 4]
    assert [record["epoch"] for record in trace] == [1, 2, 3, 4]
    assert [record["extra"] for record in trace] == [10.0, 20.0, 30.0, 40.0]
    for record in trace:
        assert record["elbo"] == pytest.approx(-(record["kl"] + data.num_steps * record["nll_train"]))
        # With beta = 100 the per-step NLL is close to its constant d/2 ln(2 pi 100).
        assert record["nll_train"] == pytest.approx(0.5 * 2 * math.log(2 * math.pi * 100), rel=0.01)
        assert record["kl"] > 0
    assert policy.kl_divergence() == pytest.approx(trace[-1]["kl"])


# -- fitting a known problem ----------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNERS)
def test_each_learner_fits_the_linear_gaussian_problem(name, data, probe):
    """The true mean is observations @ W and the noise std 0.1.

    A learner that found the linear map predicts the mean with an error well below the noise
    scale (0.1); predicting the training mean instead errs by more than 0.5. Variances fitted on
    training data must match the noise variance 0.01 within a factor of 3 (bvi's is β·σ_a² by
    construction).
    """
    policy = policies.make(name, seed=0, epochs=150, hidden=[32, 32], minibatches=4).fit(data, progress=False)
    truth = probe @ np.asarray(data.metadata["weights"])
    actions = policy.act(probe)
    assert actions.dtype == np.float32 and actions.shape == (300, 2)
    assert np.sqrt(np.mean((actions - truth) ** 2)) < 0.1
    assert np.sqrt(np.mean((truth - data.actions.mean(0)) ** 2)) > 0.5  # the error of a constant
    means, variances = policy.predictive(probe)
    samples = {"bvi": 10, "dnn": 1, "mcdropout": 50, "ensemble": 5}[name]
    assert means.shape == variances.shape == (samples, 300, 2)
    assert means.dtype == variances.dtype == np.float64
    if name == "bvi":
        np.testing.assert_allclose(
            variances,
            np.broadcast_to(100 * data.actions.astype(np.float64).std(0) ** 2, variances.shape),
            rtol=1e-12,
        )
    else:
        assert 0.01 / 3 < variances.mean() < 0.01 * 3


@pytest.mark.parametrize(
    "options",
    [
        {"closed_form_kl": True},
        {"closed_form_kl": True, "local_reparameterization": True},
        {"learn_variance": True},
        {"independent_posteriors": True, "mean_init": "zeros"},
    ],
)
def test_bvi_options_fit_the_linear_gaussian_problem(options, data, probe):
    policy = policies.make("bvi", seed=0, epochs=150, hidden=[32, 32], minibatches=4, **options)
    policy.fit(data, progress=False)
    truth = probe @ np.asarray(data.metadata["weights"])
    assert np.sqrt(np.mean((policy.act(probe) - truth) ** 2)) < 0.15
    means, variances = policy.predictive(probe)
    assert means.shape == (10, 300, 2)
    if options.get("learn_variance"):
        assert (
            float(policy.model.log_variance.detach().exp().max()) < 100
        )  # moved from beta towards the residuals


def test_independent_posteriors_average_one_network_of_each(data):
    policy = quick("bvi", independent_posteriors=True, num_samples=4).fit(data, progress=False)
    posterior = policy.model.posterior
    assert posterior.num_posteriors == 4
    per_posterior = posterior.kl_divergence(1.0).detach().double().numpy()
    assert policy.kl_divergence() == pytest.approx(per_posterior.mean())
    means, _ = policy.posterior_predictive(data.observations[:5], 7, seed=3)
    assert means.shape == (7, 5, 2)


# -- persistence and determinism ----------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNERS)
def test_save_then_load_predicts_identically(name, data, tmp_path):
    policy = quick(name).fit(data, progress=False)
    policy.save(tmp_path / name)
    loaded = policies.load(tmp_path / name)
    assert type(loaded) is type(policy) and loaded.config == policy.config
    assert loaded.training_trace == policy.training_trace
    for before, after in zip(
        policy.predictive(data.observations), loaded.predictive(data.observations), strict=True
    ):
        np.testing.assert_array_equal(before, after)
    np.testing.assert_array_equal(policy.act(data.observations), loaded.act(data.observations))
    if isinstance(policy, HasPosterior):
        assert loaded.kl_divergence() == policy.kl_divergence()
        for before, after in zip(
            policy.posterior_predictive(data.observations, 6, seed=9),
            loaded.posterior_predictive(data.observations, 6, seed=9),
            strict=True,
        ):
            np.testing.assert_array_equal(before, after)


@pytest.mark.parametrize(
    ("name", "legacy_key"), [("dnn", "residual_variance"), ("mcdropout", "noise_variance")]
)
def test_a_policy_saved_with_its_old_variance_key_loads_and_predicts_identically(
    name, legacy_key, data, tmp_path
):
    # dnn and mcdropout saved their variance under these names before they shared MLPWithVariance.
    policy = quick(name).fit(data, progress=False)
    policy.save(tmp_path)
    state = torch.load(tmp_path / "state.pt", weights_only=True)
    state["model"][legacy_key] = state["model"].pop("variance")
    torch.save(state, tmp_path / "state.pt")
    loaded = policies.load(tmp_path)
    for before, after in zip(
        policy.predictive(data.observations), loaded.predictive(data.observations), strict=True
    ):
        np.testing.assert_array_equal(before, after)


def test_dnn_and_mcdropout_predict_as_before_they_shared_a_network():
    """The golden file was made by the separate DnnModel and McDropoutModel; on that machine the
    match is bit for bit, the tolerance only allows another CPU's float32 rounding."""
    golden = np.load(learner_predictions.PATH)
    for key, values in learner_predictions.predictions().items():
        np.testing.assert_allclose(values, golden[key], rtol=1e-5, atol=1e-7, err_msg=key)


# -- the lean training step: the same numbers as the training it replaced --------------------------

TRAINING_CASES = (*learner_training.SWIMMER_CASES, *learner_training.SMALL_CASES)


@pytest.fixture
def one_thread():
    """One torch thread, as in every training process and as the golden results were made."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _exact_here(case: str) -> bool:
    """Whether two code paths may be asked to round alike here: on the machine the golden training
    results were recorded on (`learner_training.environment`), and for a `case` the file does not
    mark as rounding apart there. Elsewhere another CPU's kernels (another SIMD width, FMA or not)
    may round them apart, and over epochs of training the difference grows (seen: ulps after a
    step, 1e-4 relative after 4 epochs), so they are compared after their first epoch instead."""
    with np.load(learner_training.PATH) as golden:
        recorded, apart = str(golden["environment"]), set(golden["rounds_apart"].tolist())
    return recorded == learner_training.environment() and case not in apart


def assert_same_results(
    actual: dict[str, np.ndarray], expected: dict[str, np.ndarray], *, exact: bool = True
) -> None:
    """The same keys and dtypes; bit for bit (a −0.0 for a 0.0 would count) where `exact`, else
    within float32 rounding, where a wrong term moves them by orders of magnitude more."""
    assert sorted(actual) == sorted(expected)
    for key, value in actual.items():
        assert value.dtype == expected[key].dtype, key
        if exact:
            assert value.tobytes() == expected[key].tobytes(), f"{key} differs"
        else:
            np.testing.assert_allclose(value, expected[key], rtol=1e-5, atol=1e-7, err_msg=key)


@pytest.mark.parametrize("case", TRAINING_CASES)
def test_training_equals_the_replaced_loop_bit_for_bit(case, one_thread):
    """`fit` against the loop and steps it replaced (`tests/golden/reference_training.py`), here:
    every epoch bit for bit where `_exact_here`, else the first epoch within float32 rounding."""
    exact = _exact_here(case)
    epochs = None if exact else 1
    policy, data = learner_training.make_case(case, epochs=epochs)
    reference = reference_training.reference_fit(learner_training.make_case(case, epochs=epochs)[0], data)
    policy.fit(data, progress=False)
    assert_same_results(
        learner_training.results(policy, data.observations),
        learner_training.results(reference, data.observations),
        exact=exact,
    )
    assert policy._generator.get_state().equal(reference._generator.get_state())


@pytest.mark.parametrize("case", TRAINING_CASES)
def test_training_equals_the_golden_results_recorded_before_the_lean_step(case, one_thread):
    """Bit for bit on the machine they were recorded on, except the cases marked there as rounding
    apart (within float32 rounding); skipped elsewhere."""
    with np.load(learner_training.PATH) as golden:
        recorded = str(golden["environment"])
        if recorded != learner_training.environment():
            pytest.skip(f"recorded with {recorded}, this is {learner_training.environment()}")
        expected = {key.split("/", 1)[1]: golden[key] for key in golden.files if key.startswith(f"{case}/")}
        exact = case not in set(golden["rounds_apart"].tolist())
    policy, data = learner_training.make_case(case)
    assert_same_results(
        learner_training.results(policy.fit(data, progress=False), data.observations), expected, exact=exact
    )


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"independent_posteriors": True},
        {"num_samples": 1, "likelihood_weight": 1.0},
        {"likelihood_weight": 0.3, "likelihood_variance": 3.0, "prior_std": 0.7, "lr": 3e-3},
        {"likelihood_weight": 1e6, "rho_init": -5.0, "mean_init": "zeros", "minibatches": 7},
    ],
)
def test_the_explicit_bvi_gradient_equals_autograd(options, data, monkeypatch, one_thread):
    """The hand-written step against bvi's own autograd step, on uneven minibatches (400 / 7), after
    one epoch: within float32 rounding on any CPU (the paper config's fits are bit for bit the old
    autograd loop's on the recorded machine: the golden test above)."""
    fitted = {}
    for explicit_gradient in (True, False):
        monkeypatch.setattr(BviPolicy, "explicit_gradient", explicit_gradient)
        policy = quick("bvi", epochs=1, **options)
        policy._initialize(data.observations, data.actions)
        assert (policy._explicit_step is not None) == explicit_gradient
        fitted[explicit_gradient] = policy.fit(data, progress=False)
        assert policy._explicit_step is None  # the training buffers go with the training
    explicit, autograd = fitted[True], fitted[False]
    assert_same_results(
        learner_training.results(explicit, data.observations),
        learner_training.results(autograd, data.observations),
        exact=False,
    )
    assert explicit._generator.get_state().equal(autograd._generator.get_state())
    for before, after in zip(
        explicit._optimizer.state.values(), autograd._optimizer.state.values(), strict=True
    ):
        keys = ("step", "exp_avg", "exp_avg_sq")
        assert_same_results(
            {key: before[key].numpy() for key in keys}, {key: after[key].numpy() for key in keys}, exact=False
        )


@pytest.mark.parametrize(
    "options", [{"closed_form_kl": True}, {"learn_variance": True, "closed_form_kl": True}]
)
def test_the_options_beyond_the_paper_train_through_autograd(options, data):
    policy = quick("bvi", **options)
    policy._initialize(data.observations, data.actions)
    assert policy._explicit_step is None


def test_adam_update_is_adams_step_and_skips_a_missing_gradient():
    generator = torch.Generator().manual_seed(0)
    shapes = [(3, 7), (5,), (2, 2, 3)]
    ours, theirs = (
        [
            torch.nn.Parameter(torch.randn(shape, generator=torch.Generator().manual_seed(index)))
            for index, shape in enumerate(shapes)
        ]
        for _ in range(2)
    )
    update = AdamUpdate(torch.optim.Adam(ours, lr=2e-3, betas=(0.8, 0.99), eps=1e-6), tuple(ours))
    optimizer = torch.optim.Adam(theirs, lr=2e-3, betas=(0.8, 0.99), eps=1e-6)
    for step in range(6):
        grads = [torch.randn(shape, generator=generator) for shape in shapes]
        grads[1] = None if step % 3 == 0 else grads[1]
        for parameter, grad in zip(theirs, grads, strict=True):
            parameter.grad = grad
        optimizer.step()
        with torch.no_grad():
            update(tuple(grads))
    for mine, reference in zip(ours, theirs, strict=True):
        assert mine.detach().equal(reference.detach())
    with pytest.raises(PbviError, match="plain torch.optim.Adam"):
        AdamUpdate(torch.optim.Adam(ours, weight_decay=0.1), tuple(ours))
    with pytest.raises(PbviError, match="plain torch.optim.Adam"):
        AdamUpdate(torch.optim.AdamW(ours), tuple(ours))


@pytest.mark.parametrize("num_orders", [1, 3])
def test_epoch_minibatches_are_the_indexed_minibatches(num_orders):
    observations, actions = torch.randn(103, 4), torch.randn(103, 2)
    gathered = epoch_minibatches(np.random.default_rng(5), observations, actions, 6, num_orders)
    indexed = minibatch_indices(np.random.default_rng(5), 103, 6, num_orders)
    assert len(gathered) == len(indexed) == 6
    for (x, y), indices in zip(gathered, indexed, strict=True):
        assert x.is_contiguous() and y.is_contiguous()
        assert x.equal(observations[indices]) and y.equal(actions[indices])


@pytest.mark.parametrize("name", LEARNERS)
def test_a_seed_reproduces_a_fit_and_another_seed_does_not(name, data):
    first = quick(name, seed=4).fit(data, progress=False)
    again = quick(name, seed=4).fit(data, progress=False)
    other = quick(name, seed=5).fit(data, progress=False)
    assert first.training_trace == again.training_trace
    np.testing.assert_array_equal(
        first.predictive(data.observations)[0], again.predictive(data.observations)[0]
    )
    assert not np.array_equal(first.predictive(data.observations)[0], other.predictive(data.observations)[0])
    # Repeated predictions are identical.
    np.testing.assert_array_equal(
        first.predictive(data.observations)[1], first.predictive(data.observations)[1]
    )


def test_posterior_samples_depend_on_the_seed_not_on_the_batch(data):
    policy = quick("bvi").fit(data, progress=False)
    whole = policy.posterior_predictive(data.observations, 12, seed=1)
    chunks = [policy.posterior_predictive(part, 12, seed=1) for part in np.array_split(data.observations, 3)]
    np.testing.assert_allclose(whole[0], np.concatenate([c[0] for c in chunks], axis=1), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(whole[1], np.concatenate([c[1] for c in chunks], axis=1))
    assert not np.allclose(whole[0], policy.posterior_predictive(data.observations, 12, seed=2)[0])
    # predictive uses M networks from the fixed seed `seed + 2**32`.
    fixed = policy.posterior_predictive(data.observations, 10, seed=2**32)
    np.testing.assert_array_equal(policy.predictive(data.observations)[0], fixed[0])


@pytest.mark.parametrize("name", ["mcdropout", "bvi"])
def test_large_batches_are_predicted_in_chunks_with_the_same_networks(name, data):
    policy = quick(name).fit(data, progress=False)
    observations = np.random.default_rng(1).normal(size=(9000, 3))
    means, variances = policy.predictive(observations)
    head_means, head_variances = policy.predictive(observations[:7])
    np.testing.assert_allclose(means[:, :7], head_means, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(variances[:, :7], head_variances)


def test_learners_implement_the_protocols():
    for name in LEARNERS:
        policy = policies.make(name)
        assert isinstance(policy, Policy) and isinstance(policy, Trainable)
        assert isinstance(policy, HasTrainingTrace)
        assert isinstance(policy, HasPosterior) == (name == "bvi")
        assert policy.name == name
    assert policies.available() == sorted((*LEARNERS, "pbb"))  # pbb: tests/test_pbb.py


def test_progress_bar_shows_epochs_and_loss(data, capsys):
    quick("dnn", epochs=2).fit(data, progress=True)
    assert "loss=" in capsys.readouterr().err
    quick("dnn", epochs=2).fit(data, progress=False)
    assert capsys.readouterr().err == ""


# -- configs -------------------------------------------------------------------------------------


def test_committed_configs_hold_the_defaults():
    for name in LEARNERS:
        config = policies.load_config(name)
        assert policies.make(name, **config).config == policies.make(name).config
    bvi = policies.make("bvi").config
    assert (bvi.num_samples, bvi.likelihood_variance, bvi.prior_std, bvi.hidden) == (
        10,
        100.0,
        1.0,
        (90, 30, 10),
    )
    assert (bvi.epochs, bvi.minibatches, bvi.lr) == (5000, 20, 1e-3)
    assert not (
        bvi.closed_form_kl or bvi.learn_variance or bvi.local_reparameterization or bvi.independent_posteriors
    )


def test_named_configs_and_override_files(tmp_path):
    weights = [policies.load_config("bvi", name)["likelihood_weight"] for name in ("C1", "C2", "C3")]
    assert weights == [1.0, 1e6, 1e12]
    assert policies.load_config("bvi", "original")["independent_posteriors"] is True
    path = tmp_path / "mine.toml"
    path.write_text("epochs = 7\nhidden = [8]\n")
    config = policies.load_config("bvi", str(path), overrides={"seed": 3})
    assert (config["epochs"], config["hidden"], config["seed"]) == (7, [8], 3)
    with pytest.raises(UnknownNameError, match="C1, C2, C3"):
        policies.load_config("bvi", "C4")
    with pytest.raises(PbviError, match="does not exist"):
        policies.load_config("bvi", str(tmp_path / "missing.toml"))
    with pytest.raises(UnknownNameError, match="num_samples"):
        policies.load_config("bvi", overrides={"num_sample": 3})


@pytest.mark.parametrize("name", ["mcdropout", "ensemble"])
def test_a_named_config_of_a_learner_without_any_says_so(name):
    message = rf"^{name} has no named configs \(got 'C9'\); pass a TOML file of overrides, or no --config$"
    with pytest.raises(PbviError, match=message) as caught:
        policies.load_config(name, "C9")
    assert not isinstance(caught.value, UnknownNameError)  # no empty "Allowed:" list
    with pytest.raises(PbviError, match=r"config must be a config name or a TOML file path.*got 3"):
        policies.load_config(name, 3)  # type: ignore[arg-type]


def test_unknown_config_keys_and_bad_values_are_named():
    with pytest.raises(UnknownNameError, match=r"'epoch'.*Did you mean 'epochs'.*hidden.*lr.*minibatches"):
        policies.make("dnn", epoch=3)
    with pytest.raises(UnknownNameError, match="Did you mean 'bvi'"):
        policies.make("bvii")
    with pytest.raises(PbviError, match="epochs must be an integer >= 1, got 0"):
        policies.make("bvi", epochs=0)
    with pytest.raises(PbviError, match="mean_init must be one of"):
        policies.make("bvi", mean_init="xavier")
    with pytest.raises(PbviError, match="needs closed_form_kl=True"):
        policies.make("bvi", local_reparameterization=True)
    with pytest.raises(PbviError, match=r"dropout must be in \[0, 1\), got 1.0"):
        policies.make("mcdropout", dropout=1.0)


# -- bad data ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("observations", "actions", "message"),
    [
        (np.zeros((0, 3)), np.zeros((0, 2)), "empty"),
        (np.zeros(10), np.zeros((10, 2)), "2-D"),
        (np.zeros((10, 3)), np.zeros((9, 2)), "10 observations but 9 actions"),
        (np.full((10, 3), np.nan), np.zeros((10, 2)), "NaN"),
        (np.zeros((3, 3)), np.zeros((3, 2)), "fewer than minibatches=4"),
    ],
)
@pytest.mark.parametrize("name", LEARNERS)
def test_bad_training_data_fails_clearly(name, observations, actions, message):
    bad = SimpleNamespace(observations=observations, actions=actions)
    with pytest.raises(PbviError, match=message):
        quick(name).fit(bad, progress=False)


def test_bad_demonstrations_and_observations_fail_clearly(data):
    with pytest.raises(PbviError, match="empty"):
        Demonstrations.synthetic(num_episodes=0)
    with pytest.raises(PbviError, match="must have `observations` and `actions`"):
        quick("dnn").fit((data.observations, data.actions), progress=False)
    with pytest.raises(PbviError, match="not fitted"):
        policies.make("bvi").act(data.observations)
    policy = quick("dnn").fit(data, progress=False)
    with pytest.raises(PbviError, match=r"shape \(batch, 3\), got \(3,\).*observations\[None\]"):
        policy.act(data.observations[0])
    with pytest.raises(PbviError, match=r"got \(5, 4\)"):
        policy.predictive(np.zeros((5, 4)))


def test_training_that_diverges_raises(data):
    with pytest.raises(PbviError, match="diverged at epoch 1"):
        quick("dnn", lr=1e30, epochs=2).fit(data, progress=False)


# -- plug-ins ------------------------------------------------------------------------------------

PLUGIN_SOURCE = textwrap.dedent(
    """
    import numpy as np

    class Constant:
        def __init__(self, value=0.5, act_dim=2):
            self.value, self.act_dim = value, act_dim

        def act(self, observations):
            return np.full((len(observations), self.act_dim), self.value, dtype=np.float32)

        def predictive(self, observations):
            means = self.act(observations).astype(np.float64)[None]
            return means, np.ones_like(means)

    class NoAct:
        def predict(self, observations):
            return observations
    """
)


def test_a_plugin_class_from_a_file_loads_and_acts(tmp_path):
    path = tmp_path / "my_policy.py"
    path.write_text(PLUGIN_SOURCE)
    policy = policies.make(f"{path}:Constant", value=0.25)
    assert isinstance(policy, Policy) and not isinstance(policy, Trainable)
    actions = policy.act(np.zeros((4, 3)))
    assert actions.shape == (4, 2) and np.all(actions == 0.25)
    assert policy.predictive(np.zeros((4, 3)))[0].shape == (1, 4, 2)


def test_a_plugin_class_from_a_module_loads_and_acts(tmp_path, monkeypatch):
    (tmp_path / "plugin_module_for_tests.py").write_text(PLUGIN_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    policy = policies.make("plugin_module_for_tests:Constant", act_dim=3)
    assert policy.act(np.zeros((2, 5))).shape == (2, 3)
    # A built-in learner class is a plug-in too.
    assert isinstance(policies.make("pbvi_bench.policies.dnn:DnnPolicy"), policies.DnnPolicy)


def test_bad_plugin_specs_raise_clear_errors(tmp_path):
    path = tmp_path / "my_policy.py"
    path.write_text(PLUGIN_SOURCE)
    with pytest.raises(PbviError, match=r"plug-in file .*missing\.py.* does not exist"):
        policies.make(f"{tmp_path / 'missing.py'}:Constant")
    with pytest.raises(UnknownNameError, match=r"'Constent'.*Did you mean 'Constant'.*Constant, NoAct"):
        policies.make(f"{path}:Constent")
    with pytest.raises(PbviError, match="has no act"):
        policies.make(f"{path}:NoAct")
    with pytest.raises(PbviError, match="cannot import plug-in module 'no_such_module_xyz'"):
        policies.make("no_such_module_xyz:Policy")
    with pytest.raises(PbviError, match="cannot be built with config"):
        policies.make(f"{path}:Constant", colour="red")
    with pytest.raises(PbviError, match=r"no stable-baselines3 model at .*nothing\.zip"):
        policies.make(f"sb3:{tmp_path / 'nothing.zip'}")
    not_a_zip = tmp_path / "fake.zip"
    not_a_zip.write_text("hello")
    with pytest.raises(PbviError, match="not a stable-baselines3 model zip"):
        policies.make(f"sb3:{not_a_zip}")
    with pytest.raises(UnknownNameError, match="algorithm"):
        policies.make(f"sb3:{not_a_zip}", algo="PPO")


def test_an_sb3_zip_loads_acts_and_applies_its_normalization(tmp_path):
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", "Pendulum-v1", n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    model.save(tmp_path / "model.zip")
    observations = np.random.default_rng(0).normal(size=(6, 3))

    plain = policies.make(f"sb3:{tmp_path / 'model.zip'}")
    assert isinstance(plain, Policy) and plain.config.algorithm == "PPO"
    with torch.no_grad():
        expected = model.policy.get_distribution(
            torch.as_tensor(observations, dtype=torch.float32)
        ).distribution
    np.testing.assert_allclose(plain.act(observations), expected.mean.numpy(), rtol=1e-6)
    means, variances = plain.predictive(observations)
    assert means.shape == variances.shape == (1, 6, 1)
    np.testing.assert_allclose(variances[0], expected.stddev.double().numpy() ** 2, rtol=1e-6)

    normalization = Normalization(np.full(3, 0.5), np.full(3, 4.0), 1e-8, 10.0)
    normalization.save(tmp_path / "normalization.npz")
    normalized = policies.make(f"sb3:{tmp_path}")  # a folder holding model.zip works too
    np.testing.assert_allclose(
        normalized.act(observations), plain.act(normalization(observations)), rtol=1e-6
    )
    assert not np.allclose(normalized.act(observations), plain.act(observations))

    normalized.save(tmp_path / "saved")
    loaded = policies.load(tmp_path / "saved")
    np.testing.assert_array_equal(loaded.act(observations), normalized.act(observations))


# --- the original code's DNN: time feature and lowest-minibatch-MSE checkpoint --------------------


def test_the_time_feature_is_the_step_within_each_episode_times_a_thousandth():
    data = Demonstrations.synthetic(num_episodes=3, steps=7, obs_dim=2, act_dim=1, seed=0)
    featured = data.with_time_feature()
    assert featured.obs_dim == data.obs_dim + 1 and featured.metadata["time_feature"] is True
    np.testing.assert_array_equal(featured.observations[:, :-1], data.observations)
    np.testing.assert_allclose(featured.observations[:, -1], np.tile(np.arange(7), 3) * 1e-3, rtol=1e-6)
    assert featured.with_time_feature() is featured  # idempotent


def test_a_time_feature_learner_reads_its_clock_in_rollouts_and_the_column_in_stored_steps():
    data = Demonstrations.synthetic(num_episodes=2, steps=30, obs_dim=3, act_dim=2, seed=1)
    policy = policies.make("dnn", epochs=3, time_feature=True).fit(data, progress=False)
    observations = data.observations[:4].astype(np.float64)
    policy.on_reset([0, 1, 2, 3])
    first, second = policy.act(observations), policy.act(observations)
    for t, acted in ((0, first), (1, second)):
        stored = np.hstack([observations, np.full((4, 1), t * 1e-3)])
        np.testing.assert_allclose(acted, policy.predictive(stored)[0][0].astype(np.float32), rtol=1e-6)
    assert not np.allclose(first, second)  # the clock moved
    policy.on_reset([0])
    np.testing.assert_array_equal(policy.act(observations), first)


class _RecordingDnn(policies.LEARNERS["dnn"]):
    """A dnn that records, for every step, its minibatch MSE and the weights it was measured at."""

    def _train_step(self, observations, actions, minibatch):
        weights = [p.detach().clone() for p in self.model.network.parameters()]
        stats = super()._train_step(observations, actions, minibatch)
        self.steps = [*getattr(self, "steps", []), (float(stats["loss"]), weights)]
        return stats


@pytest.mark.parametrize("keep_best", [True, False])
def test_keep_best_restores_the_weights_of_the_lowest_minibatch_mse(keep_best):
    data = Demonstrations.synthetic(num_episodes=2, steps=40, obs_dim=3, act_dim=2, seed=2)
    config = policies.LEARNERS["dnn"].config_class(epochs=30, minibatches=4, lr=0.05, keep_best=keep_best)
    policy = _RecordingDnn(config).fit(data, progress=False)
    losses = [loss for loss, _ in policy.steps]
    best = int(np.argmin(losses))
    assert best < len(losses) - 1  # the lowest is not the last step: the test tells the two apart
    final = [p.detach() for p in policy.model.network.parameters()]
    restored = all(torch.equal(a, b) for a, b in zip(final, policy.steps[best][1], strict=True))
    assert restored is keep_best


def test_dnn_config_paper_is_the_original_codes_dnn():
    config = policies.load_config("dnn", "paper")
    assert config["time_feature"] is True and config["keep_best"] is True
    with pytest.raises(PbviError, match="keep_best must be true or false, got 'yes'"):
        policies.make("dnn", keep_best="yes")
