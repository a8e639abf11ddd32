"""The perturbed-network certificate: point networks as tensors, their re-expression, the KL, the run."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
import torch

from pbvi_bench import bounds, datasets, policies
from pbvi_bench.errors import PbviError
from pbvi_bench.harness import perturbed
from pbvi_bench.harness.spec import RunSpec
from pbvi_bench.policies.networks import Standardizer
from pbvi_bench.policies.pbb import split_episodes
from pbvi_bench.policies.point_networks import PointNetworks, gaussian_kl_to

TASK = "pbvi/Swimmer-v0"


@pytest.fixture(scope="module")
def train():
    return datasets.load(TASK, "train")


@pytest.fixture(scope="module")
def fitted(train):
    """Each point-network learner fitted for a few epochs on all of the training split and on its prior half."""
    prior_split, _ = split_episodes(train, perturbed.PRIOR_FRACTION)
    made = {}
    for name in ("dnn", "mcdropout", "ensemble"):
        made[name] = (
            policies.make(name, epochs=3, seed=1).fit(train, progress=False),
            policies.make(name, epochs=3, seed=1).fit(prior_split, progress=False),
        )
    return made


def _zero(networks: PointNetworks) -> list[torch.Tensor]:
    return [torch.zeros(()) for _ in networks.parameters()]


def _members(networks: PointNetworks, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, B, A) means and variances of each member, unperturbed, without dropout."""
    plain = dataclasses.replace(networks, dropout=0.0)
    parameters = [t.float() for t in plain.parameters()]
    inputs = plain.standardizer.observations(observations)
    with torch.no_grad():
        means, log_std = plain.forward_z(inputs, parameters)
    return plain.standardizer.action_means(means), plain.standardizer.action_variances(
        torch.exp(2 * log_std.double())
    )


@pytest.mark.parametrize("name", ["dnn", "ensemble"])
def test_point_networks_are_the_policys_own_predictive(fitted, train, name):
    policy, _ = fitted[name]
    means, variances = _members(policy.point_networks(), train.observations[:300])
    expected_means, expected_variances = policy.predictive(train.observations[:300])
    np.testing.assert_allclose(means, expected_means, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(variances, expected_variances, rtol=1e-5)


def test_mcdropout_exposes_its_dropout_rate(fitted):
    policy, _ = fitted["mcdropout"]
    assert policy.point_networks().dropout == policy.config.dropout > 0


@pytest.mark.parametrize("name", ["dnn", "mcdropout", "ensemble"])
def test_restandardized_networks_are_the_same_functions(fitted, train, name):
    policy, prior = fitted[name]
    networks = policy.point_networks()
    target = prior.point_networks().standardizer
    assert not torch.equal(target.obs_mean, networks.standardizer.obs_mean)  # a real change of z-scoring
    moved = networks.restandardized(target)
    observations = train.observations[-400:]
    for before, after in zip(_members(networks, observations), _members(moved, observations), strict=True):
        np.testing.assert_allclose(after, before, rtol=2e-5, atol=2e-6)


def test_restandardizing_changes_the_parameters_and_back_again(fitted):
    policy, prior = fitted["dnn"]
    networks = policy.point_networks()
    there = networks.restandardized(prior.point_networks().standardizer)
    back = there.restandardized(networks.standardizer)
    assert not torch.allclose(there.weights[0], networks.weights[0])
    for original, returned in zip(networks.parameters(), back.parameters(), strict=True):
        torch.testing.assert_close(returned, original, rtol=1e-9, atol=1e-9)


def test_restandardizing_to_another_shape_is_an_error(fitted):
    policy, _ = fitted["dnn"]
    with pytest.raises(PbviError, match="cannot re-express networks of 8 observations"):
        policy.point_networks().restandardized(Standardizer(5, 2))


def test_point_networks_name_bad_shapes(fitted):
    networks = fitted["dnn"][0].point_networks()
    with pytest.raises(PbviError, match="log_scale must have shape"):
        dataclasses.replace(networks, log_scale=torch.zeros(1, 3))
    with pytest.raises(PbviError, match="head must be one of"):
        dataclasses.replace(networks, head="tanh")


def test_the_kl_of_one_member_is_the_closed_form_gaussian_kl(fitted):
    policy, prior = fitted["dnn"]
    posterior = policy.point_networks().restandardized(prior.point_networks().standardizer)
    generator = torch.Generator().manual_seed(0)
    sigmas = [
        0.01 + 0.05 * torch.rand(t.shape[1:], generator=generator, dtype=torch.float64)
        for t in posterior.parameters()
    ]
    expected = bounds.gaussian_kl(
        torch.cat([t.flatten() for t in posterior.parameters()]).numpy(),
        torch.cat([s.flatten() for s in sigmas]).numpy(),
        torch.cat([t.flatten() for t in prior.point_networks().parameters()]).numpy(),
        0.3,
    )
    assert float(gaussian_kl_to(posterior, sigmas, prior.point_networks(), 0.3)) == pytest.approx(
        expected, rel=1e-10
    )


def test_the_kl_of_matched_members_is_their_mean_and_zero_at_the_prior(fitted):
    policy, prior = fitted["ensemble"]
    posterior = policy.point_networks().restandardized(prior.point_networks().standardizer)
    sigmas = [torch.tensor(0.1, dtype=torch.float64) for _ in posterior.parameters()]
    total = float(gaussian_kl_to(posterior, sigmas, prior.point_networks(), 0.2))
    singles = []
    for k in range(posterior.num_members):

        def member(networks: PointNetworks, k: int = k) -> PointNetworks:
            return dataclasses.replace(
                networks,
                weights=tuple(w[k : k + 1] for w in networks.weights),
                biases=tuple(b[k : k + 1] for b in networks.biases),
                log_scale=networks.log_scale[k : k + 1],
            )

        singles.append(float(gaussian_kl_to(member(posterior), sigmas, member(prior.point_networks()), 0.2)))
    assert total == pytest.approx(np.mean(singles), rel=1e-10)
    itself = prior.point_networks()
    assert float(gaussian_kl_to(itself, sigmas, itself, 0.1)) == pytest.approx(0.0, abs=1e-9)


def test_draws_pick_members_uniformly_and_perturb_by_sigma(fitted):
    networks = fitted["ensemble"][0].point_networks()
    sigmas = [torch.tensor(0.05, dtype=torch.float64) for _ in networks.parameters()]
    generator = torch.Generator().manual_seed(3)
    drawn, masks = networks.draw(2000, sigmas, generator, torch.float64)
    assert masks is None
    first = drawn[0]  # (2000, in, out)
    nearest = ((first[:, None] - networks.weights[0][None]) ** 2).sum((2, 3)).argmin(1)
    counts = np.bincount(nearest.numpy(), minlength=networks.num_members)
    assert counts.min() > 330 and counts.max() < 470  # 400 expected per member
    residual = first - networks.weights[0][nearest]
    assert float(residual.std()) == pytest.approx(0.05, rel=0.02)


@pytest.fixture
def fast_search(monkeypatch):
    monkeypatch.setattr(perturbed, "OPTIMIZER_STEPS", 40)
    monkeypatch.setattr(perturbed, "QUICK_OPTIMIZER_STEPS", 40)


def _spec(**values) -> RunSpec:
    return RunSpec(task_id=TASK, policy="dnn", progress=False, **values)


@pytest.mark.slow
def test_the_certificate_is_a_valid_bound_on_the_certified_split(fitted, train, fast_search):
    policy, prior = fitted["dnn"]
    _, certified = split_episodes(train, perturbed.PRIOR_FRACTION)
    spec = _spec(perturbed_certificate=64)
    result = perturbed.perturbed_certificate(policy.point_networks(), prior.point_networks(), certified, spec)
    assert result.prior_std in perturbed.PRIOR_STDS
    assert result.bound.n == certified.num_steps and result.bound.num_samples == 64
    assert result.bound.kl >= math.log(len(perturbed.PRIOR_STDS))
    risks = perturbed.sample_risks(
        result.posterior, result.sigmas, certified, spec, 64, perturbed.PERTURBED_SEED + 1
    )
    expected = bounds.certified_bound(risks, result.bound.kl, certified.num_steps, delta=spec.delta)
    assert result.bound.bound == pytest.approx(expected.bound, rel=1e-12)
    assert result.bound.empirical_risk <= result.bound.bound <= 1
    assert "Gaussian-perturbed policy" in result.bound.assumption
    again = perturbed.perturbed_certificate(policy.point_networks(), prior.point_networks(), certified, spec)
    assert again.bound.bound == result.bound.bound  # the same seed, the same numbers


def test_the_perturbed_actor_draws_one_network_per_episode(fitted, train, fast_search):
    policy, prior = fitted["dnn"]
    _, certified = split_episodes(train, perturbed.PRIOR_FRACTION)
    result = perturbed.perturbed_certificate(
        policy.point_networks(), prior.point_networks(), certified, _spec(perturbed_certificate=16)
    )
    actor = perturbed.PerturbedActor(result)
    observations = train.observations[:3]
    actor.on_reset([10, 11, 10])
    batched = actor(observations)
    assert batched.shape == (3, 2)
    np.testing.assert_array_equal(batched[0], batched[0])
    alone = perturbed.PerturbedActor(result)
    alone.on_reset([11])
    np.testing.assert_allclose(alone(observations[1:2])[0], batched[1], rtol=1e-5, atol=1e-6)
    same_seed = perturbed.PerturbedActor(result)
    same_seed.on_reset([10, 10])
    rows = same_seed(observations[[0, 0]])
    np.testing.assert_allclose(rows[0], rows[1], rtol=1e-6)
    other = perturbed.PerturbedActor(result)
    other.on_reset([10, 11])
    differs = other(observations[[0, 0]])
    assert not np.allclose(differs[0], differs[1])
    with pytest.raises(PbviError, match="on_reset"):
        perturbed.PerturbedActor(result)(observations)


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["dnn", "ensemble"])
def test_a_run_with_the_perturbed_certificate_fills_every_env_row(tmp_path, fast_search, policy):
    from pbvi_bench.harness import run

    spec = RunSpec(
        task_id=TASK, policy=policy, quick=True, shifts=("pbvi/SwimmerHeavy-v0",), perturbed_certificate=32,
        out_dir=str(tmp_path / "runs"), leaderboard_dir=str(tmp_path / "board"), progress=False,
    )  # fmt: skip
    rows = run(spec)
    assert [row.env for row in rows] == [TASK, "pbvi/SwimmerHeavy-v0"]
    assert len({row.perturbed_bound for row in rows}) == 1
    for row in rows:
        assert 0 <= row.perturbed_risk_train <= row.perturbed_bound <= 1
        assert row.perturbed_bound_holds == (row.perturbed_risk_val <= row.perturbed_bound)
        assert row.perturbed_prior_std in perturbed.PRIOR_STDS and row.perturbed_kl > 0
        assert math.isfinite(row.perturbed_return_mean)
        assert "perturbed_certificate=32" in row.protocol
    plain = dataclasses.replace(spec, perturbed_certificate=0)
    assert run(plain)[0].protocol_hash != rows[0].protocol_hash


@pytest.mark.parametrize("policy", ["bvi", "pbb", "expert", "tests/plugins/toy_policies.py:EpisodeRecorder"])
def test_a_policy_without_point_networks_is_refused_before_training(tmp_path, policy):
    from pbvi_bench.harness import run

    overrides = {"record": str(tmp_path / "record.json")} if ":" in policy else {}
    spec = RunSpec(
        task_id=TASK, policy=policy, overrides=overrides, quick=True, shifts="none", perturbed_certificate=32,
        out_dir=str(tmp_path / "runs"), leaderboard_dir=None, progress=False,
    )  # fmt: skip
    label = policy.rpartition("/")[2]
    message = (
        f"perturbed_certificate=32 perturbs a policy's point networks; {label!r} has no point_networks(). "
        "Policies that have: dnn, ensemble, mcdropout, or a plug-in class with point_networks() and fit()"
    )
    with pytest.raises(PbviError, match=re.escape(message)):
        run(spec)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "record.json").exists()


def test_a_plugin_with_point_networks_but_no_fit_is_refused(tmp_path):
    from pbvi_bench.harness import identify

    spec = RunSpec(
        task_id=TASK, policy="tests/plugins/toy_policies.py:PointNetworksOnly", perturbed_certificate=8
    )
    with pytest.raises(PbviError, match="'toy_policies.py:PointNetworksOnly' has no fit"):
        identify(spec)


def test_a_bad_number_of_networks_is_named():
    with pytest.raises(PbviError, match="perturbed_certificate must be an integer >= 0, got -1"):
        _spec(perturbed_certificate=-1)


def _shifted(networks: PointNetworks, c: float) -> PointNetworks:
    return dataclasses.replace(
        networks,
        weights=tuple(w + c for w in networks.weights),
        biases=tuple(b + c for b in networks.biases),
        log_scale=networks.log_scale + c,
    )


def test_weight_distance_is_the_members_mean_squared_distance(fitted):
    networks = fitted["ensemble"][0].point_networks()
    assert perturbed.weight_distance(networks, networks) == 0.0
    d = networks.num_parameters()
    assert perturbed.weight_distance(_shifted(networks, 0.5), networks) == pytest.approx(0.25 * d, rel=1e-12)


@pytest.mark.parametrize("name", ["dnn", "ensemble"])
def test_the_least_isotropic_kl_is_the_minimum_over_prior_stds(fitted, name):
    policy, prior = fitted[name]
    priornets = prior.point_networks()
    posterior = policy.point_networks().restandardized(priornets.standardizer)
    for noise in (0.003, 0.1):
        kl, prior_std = perturbed.best_isotropic_kl(posterior, priornets, noise)
        sigmas = [torch.full(t.shape[1:], noise, dtype=torch.float64) for t in posterior.parameters()]

        def at(std, sigmas=sigmas):
            return float(gaussian_kl_to(posterior, sigmas, priornets, std))

        assert at(prior_std) == pytest.approx(kl, rel=1e-9)
        assert all(at(prior_std * factor) > kl for factor in (0.9, 0.99, 1.01, 1.1))
    with pytest.raises(PbviError, match="noise"):
        perturbed.best_isotropic_kl(posterior, priornets, 0.0)


def test_the_noise_tradeoff_prices_each_level(fitted, train):
    policy, prior = fitted["dnn"]
    _, certified = split_episodes(train, perturbed.PRIOR_FRACTION)
    validation = datasets.load(TASK, "validation")
    spec = _spec(episodes=2, perturbed_certificate=8)
    tradeoff = perturbed.noise_tradeoff(
        policy.point_networks(), prior.point_networks(), certified, validation, TASK, spec, [1e-6, 0.3]
    )
    small, large = tradeoff.levels
    # a millionth of noise leaves the policy acting as itself
    assert small.return_mean == pytest.approx(tradeoff.unperturbed_return, rel=1e-3)
    assert large.kl < small.kl and large.risk_certified > small.risk_certified
    assert all(level.bound >= level.risk_certified for level in tradeoff.levels)
    assert tradeoff.certified_steps == certified.num_steps
    with pytest.raises(PbviError, match="perturbed_certificate"):
        perturbed.noise_tradeoff(
            policy.point_networks(), prior.point_networks(), certified, validation, TASK, _spec(), [0.1]
        )
