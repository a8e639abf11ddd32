"""pbb: config checks, the episode split, what the prior sees, the objectives, the certificate, a run."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from pbvi_bench import bounds, policies
from pbvi_bench.bounded_loss import BoundedNLL
from pbvi_bench.cli import app
from pbvi_bench.datasets import Demonstrations
from pbvi_bench.demonstrations import STEP_FIELDS
from pbvi_bench.errors import PbviError, UnknownNameError
from pbvi_bench.harness import RunSpec, certificate, scoring
from pbvi_bench.leaderboard import read
from pbvi_bench.policies import PbbConfig, PbbPolicy, caveats
from pbvi_bench.policies.base import HasCertificateSplit, HasPosterior, Policy, Trainable
from pbvi_bench.policies.pbb import TorchBoundedNLL, pac_bayes_objective, split_episodes
from pbvi_bench.policies.pbb_candidates import candidates_path, read_candidates


@pytest.fixture
def data() -> Demonstrations:
    return Demonstrations.synthetic(num_episodes=4, steps=60, obs_dim=3, act_dim=2, seed=3)


def small(**overrides) -> PbbPolicy:
    return PbbPolicy(PbbConfig(**{"epochs": 4, "minibatches": 3, "hidden": [8, 4], **overrides}))


def _with_garbage_in(data: Demonstrations, episodes: list[int]) -> Demonstrations:
    """`data` with the observations and actions of `episodes` replaced by large random values."""
    rng = np.random.default_rng(99)
    mask = np.isin(data.episode_ids, episodes)
    observations, actions = data.observations.copy(), data.actions.copy()
    observations[mask] = 100.0 * rng.standard_normal((mask.sum(), data.obs_dim))
    actions[mask] = 100.0 * rng.standard_normal((mask.sum(), data.act_dim))
    return dataclasses.replace(data, observations=observations, actions=actions)


# -- config --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"objective": "fquad"}, "objective must be one of ['f-quad', 'f-classic'], got 'fquad'"),
        ({"prior_fraction": 1.0}, "prior_fraction must be in (0, 1), got 1.0"),
        ({"prior_std": 0.0}, "prior_std must be > 0, got 0.0"),
        ({"prior_epochs": 2.5}, "prior_epochs must be an integer >= 1, got 2.5"),
        ({"num_samples": 0}, "num_samples must be an integer >= 1, got 0"),
        ({"certificate_samples": 0}, "certificate_samples must be an integer >= 1, got 0"),
        ({"delta": 1.5}, "delta must be in (0, 1), got 1.5"),
        ({"prior_holdout": 1.0}, "prior_holdout must be in [0, 1), got 1.0"),
        (
            {"prior_std_grid_size": 12},
            "prior_std_grid_size = 12 is not a pbb config key: K is the number of candidates in the run's "
            "candidate file (baselines/candidates/<task>.toml)",
        ),
        (
            {"prior_loss": "wide"},
            "prior_loss must be one of ['default', 'expert-calibrated', 'calibrated-apart'], got 'wide'",
        ),
        ({"prior_loss_scope": "sigma"}, "prior_loss_scope must be one of ['all', 'weights'], got 'sigma'"),
        ({"prior_refit": "yes"}, "prior_refit must be true or false, got 'yes'"),
        ({"posterior_lr": 0.0}, "posterior_lr must be > 0, got 0.0"),
        (
            {"prior_refit": True, "prior_holdout": 0.0},
            "prior_refit = true needs prior_holdout > 0 (the held-out episodes choose the refit's "
            "epochs), got prior_holdout = 0",
        ),
    ],
)
def test_bad_config_values_are_named_with_what_is_allowed(overrides, message):
    with pytest.raises(PbviError) as error:
        policies.make("pbb", **overrides)
    assert str(error.value) == message


def test_unknown_keys_and_configs_list_the_known_ones():
    with pytest.raises(UnknownNameError, match="Did you mean 'prior_std'"):
        policies.load_config("pbb", overrides={"prior_sd": 0.1})
    with pytest.raises(UnknownNameError, match="f-classic"):
        policies.load_config("pbb", "f-lambda")


def test_a_bad_value_on_the_command_line_is_one_line(tmp_path):
    result = CliRunner().invoke(
        app,
        ["run", "--task", "pbvi/Swimmer-v0", "--policy", "pbb", "--set", "objective=fquad",
         "--leaderboard", str(tmp_path / "board"), "--out", str(tmp_path / "runs")],
    )  # fmt: skip
    assert result.exit_code == 2
    assert "objective must be one of ['f-quad', 'f-classic'], got 'fquad'" in result.output
    assert not (tmp_path / "board").exists()


def test_the_committed_config_holds_the_defaults_and_names_both_objectives():
    assert policies.make("pbb", **policies.load_config("pbb")).config == PbbConfig()
    default = PbbConfig()
    assert (default.epochs, default.minibatches, default.hidden, default.certificate_samples) == (
        5000, 20, (90, 30, 10), 4000)  # fmt: skip
    assert default.num_prior_epochs == 5000 and PbbConfig(epochs=7).num_prior_epochs == 7
    for name in ("f-quad", "f-classic"):
        assert policies.load_config("pbb", name)["objective"] == name
    assert "pbb" in policies.available()


def test_pbb_implements_the_certificate_protocols():
    policy = policies.make("pbb")
    assert isinstance(policy, Policy) and isinstance(policy, Trainable) and isinstance(policy, HasPosterior)
    assert isinstance(policy, HasCertificateSplit) and policy.certificate_samples >= 4000
    assert caveats.caveats_of(policy) == []


# -- the split and what the prior sees -----------------------------------------------------------


def test_the_split_is_by_episode_first_episodes_for_the_prior(data):
    prior, certified = split_episodes(data, 0.5)
    assert np.unique(prior.episode_ids).tolist() == [0, 1]
    assert np.unique(certified.episode_ids).tolist() == [2, 3]
    assert prior.num_steps + certified.num_steps == data.num_steps
    np.testing.assert_array_equal(certified.observations, data.observations[data.episode_ids >= 2])
    assert certified.metadata["subset"] == {"part": "certificate", "episodes": [2, 3]}
    assert np.unique(split_episodes(data, 0.75)[0].episode_ids).tolist() == [0, 1, 2]
    with pytest.raises(PbviError, match=r"prior_fraction=0.1 of 4 training episodes gives the prior 0"):
        split_episodes(data, 0.1)
    with pytest.raises(PbviError, match="needs Demonstrations"):
        split_episodes(object(), 0.5)


def test_the_prior_and_the_z_scoring_never_see_the_certificate_split(data):
    clean = small().fit(data, progress=False)
    garbage = small().fit(_with_garbage_in(data, [2, 3]), progress=False)
    for name, buffer in clean.standardizer.state_dict().items():
        torch.testing.assert_close(buffer, garbage.standardizer.state_dict()[name], rtol=0, atol=0)
    for name in ("prior_weights", "prior_log_std"):
        torch.testing.assert_close(getattr(clean.model, name), getattr(garbage.model, name), rtol=0, atol=0)
    assert clean.prior_trace == garbage.prior_trace
    # the certificate split does train the posterior
    assert not torch.equal(clean.model.network.mean, garbage.model.network.mean)
    # and garbage in the prior split does change the prior
    other = small().fit(_with_garbage_in(data, [0]), progress=False)
    assert not torch.equal(clean.model.prior_weights, other.model.prior_weights)


def test_the_posterior_starts_at_the_prior(data):
    policy = small(lr=1e-12, epochs=1).fit(data, progress=False, num_candidates=3)
    union = math.log(3)
    assert policy.kl_divergence() - union < 1e-3
    torch_kl = float(policy.model.kl_divergence(policy.config.prior_std).detach())
    assert policy.kl_divergence() == pytest.approx(torch_kl + union, abs=1e-3)
    np.testing.assert_allclose(policy.model.stds().detach().numpy(), 0.003, rtol=1e-4)


def test_the_kl_carries_ln_k_of_the_candidates(data):
    one, three = small().fit(data, progress=False), small().fit(data, progress=False, num_candidates=3)
    torch.testing.assert_close(one.model.prior_weights, three.model.prior_weights, rtol=0, atol=0)
    model = three.model
    arrays = [
        values.detach().double().numpy() for values in (model.means(), model.stds(), model.prior_means())
    ]
    closed_form = bounds.gaussian_kl(*arrays, three.config.prior_std)
    assert three.kl_divergence() == pytest.approx(closed_form + math.log(3), rel=1e-12)
    assert one.kl_divergence() < math.log(3) < three.kl_divergence()


def test_the_prior_stops_at_its_best_held_out_epoch(data):
    # episode 1, the prior's held-out episode, gets its actions shuffled: training on episode 0
    # soon makes its loss grow, so an early epoch is the best
    actions = data.actions.copy()
    held = data.episode_ids == 1
    actions[held] = np.random.default_rng(1).permutation(actions[held])
    data = dataclasses.replace(data, actions=actions)
    policy = small(prior_epochs=30, lr=1e-2).fit(data, progress=False)
    holdout = [record["holdout_risk"] for record in policy.prior_trace]
    best = int(np.argmin(holdout)) + 1
    assert len(holdout) == 30 and best < 15
    # training for exactly `best` epochs ends at the same parameters
    shorter = small(prior_epochs=best, lr=1e-2).fit(data, progress=False)
    torch.testing.assert_close(policy.model.prior_weights, shorter.model.prior_weights, rtol=0, atol=0)
    torch.testing.assert_close(policy.model.prior_log_std, shorter.model.prior_log_std, rtol=0, atol=0)
    without = small(prior_holdout=0.0).fit(data, progress=False)
    assert "holdout_risk" not in without.prior_trace[0]
    with pytest.raises(PbviError, match=r"prior_holdout=0.2 of the prior's 1 episodes leaves none"):
        small().fit(Demonstrations.synthetic(num_episodes=2, steps=60), progress=False)


def test_the_refitted_prior_trains_on_every_prior_episode_for_the_chosen_epochs(data):
    # as above, the held-out episode 1 is shuffled, so an early epoch is best
    actions = data.actions.copy()
    held = data.episode_ids == 1
    actions[held] = np.random.default_rng(1).permutation(actions[held])
    data = dataclasses.replace(data, actions=actions)
    settings = {"prior_epochs": 30, "lr": 1e-2}
    refit = small(prior_refit=True, **settings).fit(data, progress=False)
    chosen = small(**settings).fit(data, progress=False)
    selection = [record for record in refit.prior_trace if "risk" in record]
    assert selection == chosen.prior_trace
    best = int(np.argmin([record["holdout_risk"] for record in selection])) + 1
    refitting = [record for record in refit.prior_trace if "refit_risk" in record]
    assert best < 15 and [record["epoch"] for record in refitting] == list(range(1, best + 1))
    # the refit is the fit on both prior episodes, none held out, for exactly `best` epochs
    both = small(prior_holdout=0.0, prior_epochs=best, lr=1e-2).fit(data, progress=False)
    torch.testing.assert_close(refit.model.prior_weights, both.model.prior_weights, rtol=0, atol=0)
    torch.testing.assert_close(refit.model.prior_log_std, both.model.prior_log_std, rtol=0, atol=0)
    assert [record["refit_risk"] for record in refitting] == [record["risk"] for record in both.prior_trace]
    assert not torch.equal(refit.model.prior_weights, chosen.model.prior_weights)
    # Q starts at the refitted prior, and the certificate split is still the last two episodes
    assert refit.certificate_data(data).metadata["subset"]["episodes"] == [2, 3]


def test_the_posterior_lr_trains_q_only(data):
    settings = {"prior_epochs": 6, "epochs": 5, "prior_holdout": 0.0}
    default, explicit = (
        small(**settings).fit(data, progress=False),
        small(posterior_lr=1e-3, **settings).fit(data, progress=False),
    )
    slow = small(posterior_lr=1e-5, **settings).fit(data, progress=False)
    assert default.config.posterior_learning_rate == 1e-3 == explicit.config.posterior_learning_rate
    for name, values in default.model.state_dict().items():  # None is `lr`: the same fit, bit for bit
        torch.testing.assert_close(explicit.model.state_dict()[name], values, rtol=0, atol=0, msg=name)
    # the prior is the same; Q, started at it, moves less
    torch.testing.assert_close(slow.model.prior_weights, default.model.prior_weights, rtol=0, atol=0)
    torch.testing.assert_close(slow.model.prior_log_std, default.model.prior_log_std, rtol=0, atol=0)
    moved = [
        float((policy.model.means() - policy.model.prior_means()).detach().abs().max())
        for policy in (default, slow)
    ]
    assert 0.0 < moved[1] < moved[0] / 5.0
    assert slow.prior_trace == default.prior_trace


# -- the loss and the objectives -----------------------------------------------------------------


def test_the_torch_bounded_loss_is_the_certified_one():
    rng = np.random.default_rng(0)
    act_mean, act_std = np.array([0.3, -1.0]), np.array([0.5, 3.0])
    means_z = rng.normal(size=(3, 40, 2))
    log_std_z = rng.normal(scale=2.0, size=(3, 1, 2))  # some sigmas below 0.05 or above 2: clipped
    actions_z = means_z[0] + rng.normal(scale=3.0, size=(40, 2))  # some errors beyond z_max
    torch_loss = TorchBoundedNLL(BoundedNLL(), torch.from_numpy(act_std))
    values = torch_loss(*(torch.from_numpy(a).float() for a in (means_z, log_std_z, actions_z)))
    expected = BoundedNLL()(
        act_mean + act_std * means_z,
        np.broadcast_to((act_std * np.exp(log_std_z)) ** 2, means_z.shape),
        act_mean + act_std * actions_z,
    )
    np.testing.assert_allclose(values.numpy(), expected, rtol=1e-5, atol=1e-6)


def test_the_objectives_match_a_hand_computation():
    # L = 0.2, KL = 10, n = 100, delta = 0.025: ln(2 * sqrt(100) / 0.025) = ln(800) = 6.684611727667927,
    # c = (10 + 6.684611727667927) / 200 = 0.08342305863833964, sqrt(c) = 0.28883050157201136
    # f-classic = 0.2 + 0.28883050157201136; f-quad = (sqrt(0.28342305863833964) + sqrt(c))^2
    risk, kl = torch.tensor(0.2, dtype=torch.float64), torch.tensor(10.0, dtype=torch.float64)
    classic = float(pac_bayes_objective("f-classic", risk, kl, 100, 0.025))
    quad = float(pac_bayes_objective("f-quad", risk, kl, 100, 0.025))
    assert classic == pytest.approx(0.48883050157201136, abs=1e-12)
    assert quad == pytest.approx(0.6743783493450841, abs=1e-12)

    # mutants of the formulas miss the hand values by far more than the tolerance
    def mutants(risk, kl, n, delta):
        c = (kl + math.log(2 * math.sqrt(n) / delta)) / (2 * n)
        c_n = (kl + math.log(2 * math.sqrt(n) / delta)) / n  # n instead of 2n
        c_occam = (kl + math.log(1 / delta)) / (2 * n)  # ln(1/delta) instead of ln(2 sqrt(n)/delta)
        yield from (risk + math.sqrt(c_n), risk + math.sqrt(c_occam), risk + c)
        yield from ((math.sqrt(risk + c_n) + math.sqrt(c_n)) ** 2, math.sqrt(risk + c) + math.sqrt(c))
        yield (math.sqrt(risk + c_occam) + math.sqrt(c_occam)) ** 2

    for value in mutants(0.2, 10.0, 100, 0.025):
        assert value != pytest.approx(classic, abs=1e-3) and value != pytest.approx(quad, abs=1e-3)
    with pytest.raises(PbviError, match="objective must be one of"):
        pac_bayes_objective("f-lambda", risk, kl, 100, 0.025)


@pytest.mark.parametrize("risk", [0.0, 0.05, 0.3, 0.9])
@pytest.mark.parametrize("kl", [0.0, 5.0, 500.0])
def test_both_objectives_upper_bound_the_seeger_bound_they_relax(risk, kl):
    n, delta = 1000, 0.025
    exact = bounds.seeger_bound(risk, kl, n, delta)
    for name in ("f-quad", "f-classic"):
        relaxed = float(pac_bayes_objective(name, torch.tensor(risk), torch.tensor(kl), n, delta))
        assert relaxed >= exact - 1e-6


# -- the certificate -----------------------------------------------------------------------------


class _Recording(PbbPolicy):
    """Records the observations and sample counts `posterior_predictive` is asked for."""

    def posterior_predictive(self, observations, num_samples, seed):
        self.calls.append((np.array(observations), num_samples))
        return super().posterior_predictive(observations, num_samples, seed)


def test_the_certificate_uses_the_certificate_split_only_and_4000_samples(data, monkeypatch):
    policy = _Recording(PbbConfig(epochs=3, minibatches=3, hidden=[8, 4])).fit(data, progress=False)
    policy.calls = []
    monkeypatch.setattr(scoring, "CERTIFICATE_BLOCK", 4000 * 2 * 25)  # 25 steps per call
    spec = RunSpec("pbvi/Swimmer-v0", "pbb", posterior_samples=20)
    per_step, per_episode, _ = certificate(policy, data, spec)
    certified = data.observations[data.episode_ids >= 2]
    seen = np.concatenate([observations for observations, _ in policy.calls])
    np.testing.assert_array_equal(seen, certified)  # every certified step once, nothing else
    assert {samples for _, samples in policy.calls} == {4000}
    assert (per_step.n, per_step.num_samples, per_episode.n) == (120, 4000, 2)
    assert per_step.kl == pytest.approx(policy.kl_divergence())
    # the blocks score the same networks as one call would
    split = policy.certificate_data(data)
    whole = scoring.sample_risks(policy, split, spec.loss, num_samples=4000, seed=scoring.CERT_SEED)
    assert per_step.empirical_risk == pytest.approx(float(whole.mean(axis=1).mean()), rel=1e-12)
    # the protocol's count wins where it is larger
    more = certificate(policy, data, RunSpec("pbvi/Swimmer-v0", "pbb", posterior_samples=5000))[0]
    assert more.num_samples == 5000


def test_a_certificate_split_that_is_not_whole_training_episodes_is_refused(data):
    policy = small().fit(data, progress=False)
    policy.certificate_data = (
        lambda train: dataclasses.replace(  # half an episode
            train, **{name: getattr(train, name)[:30] for name in STEP_FIELDS}
        )
    )
    with pytest.raises(PbviError, match="whole episodes of the training split"):
        scoring.certificate_split(policy, data)


def test_the_same_seed_gives_the_same_policy_and_certificate(data):
    first, second = small().fit(data, progress=False), small().fit(data, progress=False)
    for name, tensor in first.model.state_dict().items():
        torch.testing.assert_close(tensor, second.model.state_dict()[name], rtol=0, atol=0)
    assert first.training_trace == second.training_trace and first.prior_trace == second.prior_trace
    spec = RunSpec("pbvi/Swimmer-v0", "pbb", posterior_samples=20)
    assert certificate(first, data, spec) == certificate(second, data, spec)
    other = small(seed=1).fit(data, progress=False)
    assert not torch.equal(first.model.network.mean, other.model.network.mean)


def test_a_saved_policy_loads_and_predicts_identically(data, tmp_path):
    policy = small().fit(data, progress=False)
    loaded = policies.load(policy.save(tmp_path / "pbb"))
    assert isinstance(loaded, PbbPolicy) and loaded.prior_trace == policy.prior_trace
    for got, expected in zip(
        loaded.predictive(data.observations), policy.predictive(data.observations), strict=True
    ):
        np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(loaded.act(data.observations), policy.act(data.observations))
    assert loaded.kl_divergence() == policy.kl_divergence()


def test_predictive_draws_sigma_from_q_and_rollouts_use_the_mean_network(data):
    policy = small().fit(data, progress=False)
    means, variances = policy.predictive(data.observations[:5])
    assert means.shape == variances.shape == (10, 5, 2)
    again = policy.posterior_predictive(data.observations[:5], 10, policy.config.seed + 2**32)
    np.testing.assert_array_equal(means, again[0])
    np.testing.assert_array_equal(variances, again[1])
    assert np.ptp(variances[:, 0], axis=0).min() > 0  # each network has its own sigma, drawn from Q
    model = policy.model
    with torch.no_grad():
        mean_network = model.network(policy._z_observations(data.observations[:5]), model.network.mean)
    expected = policy.standardizer.action_means(mean_network[0]).astype(np.float32)
    np.testing.assert_array_equal(policy.act(data.observations[:5]), expected)
    # the same networks whatever the batch (the certificate is scored in blocks)
    head = policy.posterior_predictive(data.observations[:2], 70, 5)[0]
    np.testing.assert_allclose(
        policy.posterior_predictive(data.observations[:5], 70, 5)[0][:, :2], head, rtol=1e-6
    )


# -- end to end ----------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("config", ["f-quad", "f-classic"])
def test_a_quick_run_has_a_valid_certificate_that_is_checked(tmp_path, config, commit_candidates):
    # the file lists the run's config first: the two share a prior, so the rule's tie-break picks it
    other = "f-classic" if config == "f-quad" else "f-quad"
    commit_candidates("pbvi/Swimmer-v0", [(name, {"prior_std": 0.003, "epochs": 5}, "default", "kl")
                                          for name in (config, other)])  # fmt: skip
    board, out = tmp_path / "board", tmp_path / "runs"
    result = CliRunner().invoke(
        app,
        ["run", "--task", "pbvi/Swimmer-v0", "--policy", "pbb", "--config", config, "--quick",
         "--shifts", "none", "--set", "epochs=5", "--leaderboard", str(board), "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    row = read(board, "pbvi/Swimmer-v0").iloc[0]
    assert row["policy"] == "pbb" and row["config"] == config
    assert row["cert_valid"] == True and pd.isna(row["cert_invalid_reason"])  # noqa: E712
    assert row["cert_kl"] > math.log(2)  # KL(Q || P) + ln K, K = 2
    assert row["cert_bound_holds"] == (row["cert_risk_val"] <= row["cert_bound"])
    assert not pd.isna(row["cert_bound_holds"])
    assert 0 <= row["cert_risk_train"] <= row["cert_bound"] <= 1
    assert (
        "the 5000 training steps" in row["cert_assumption"]
        and "4000 posterior samples" in row["cert_assumption"]
    )
    run_dir = next(out.iterdir())
    metrics = json.loads((run_dir / "seed0" / "metrics.json").read_text())
    per_step, per_episode = metrics["certificate"]
    assert (per_step["n"], per_step["num_samples"], per_episode["n"]) == (5000, 4000, 5)
    # the effective steps of the certified steps, beside the steps bound, in the row and the record
    assert row["cert_effective_steps"] == pytest.approx(metrics["certificate_effective_steps"], rel=1e-12)
    assert 0 < row["cert_effective_steps"] < 1.5 * 5000
    assert "cert_monitor" in (run_dir / "seed0" / "trace.csv").read_text().splitlines()[0].split(",")


def test_pbb_trains_on_the_loss_the_run_passes(data):
    from pbvi_bench.bounded_loss import LOSSES
    from pbvi_bench.harness.runner import _fit_keywords

    calibrated = LOSSES["expert-calibrated"]
    assert "loss" in _fit_keywords(PbbPolicy.fit, {"loss": calibrated, "other": 1})
    default, other = small().fit(data, progress=False), small().fit(data, progress=False, loss=calibrated)
    assert default._loss == BoundedNLL() and other._loss == calibrated
    assert not torch.equal(default.model.means(), other.model.means())  # another loss, another posterior
    unpassed = small().fit(data, progress=False, loss=None)
    assert torch.equal(
        unpassed.model.means(), default.model.means()
    )  # no loss passed: the default, as before
    # the predictive sigma starts inside the narrow calibrated range: sqrt(sigma_min sigma_max)
    start = torch.exp(other._initial_log_std().double()) * other.standardizer.act_std
    assert torch.allclose(
        start, torch.full_like(start, math.sqrt(calibrated.sigma_min * calibrated.sigma_max))
    )


def test_the_prior_can_train_on_another_loss_and_is_still_chosen_by_the_runs(data):
    from pbvi_bench.bounded_loss import LOSSES
    from pbvi_bench.policies.pbb import _holdout_episodes

    calibrated = LOSSES["expert-calibrated"]
    unset = small(prior_epochs=30, lr=1e-2).fit(data, progress=False, loss=calibrated)
    named = small(prior_epochs=30, lr=1e-2, prior_loss="expert-calibrated").fit(
        data, progress=False, loss=calibrated
    )
    torch.testing.assert_close(named.model.prior_weights, unset.model.prior_weights, rtol=0, atol=0)
    wide = small(prior_epochs=30, lr=1e-2, prior_loss="default").fit(data, progress=False, loss=calibrated)
    assert not torch.equal(wide.model.prior_weights, unset.model.prior_weights)
    assert wide._loss == calibrated  # Q is trained and certified on the run's loss
    # the prior's epoch is chosen by the run's loss on the held-out prior episode
    prior_part, _ = split_episodes(data, wide.config.prior_fraction)
    _, holdout = _holdout_episodes(prior_part, wide.config.prior_holdout)
    standardizer = wide.standardizer
    with torch.no_grad():
        means, spread = wide.model.evaluate(
            standardizer.observations(holdout.observations),
            wide.model.prior_weights,
            wide.model.prior_log_std,
        )
        chosen = TorchBoundedNLL(calibrated, standardizer.act_std)(
            means, spread, standardizer.actions(holdout.actions)
        )
    best = min(record["holdout_risk"] for record in wide.prior_trace)
    assert float(chosen.double().mean()) == pytest.approx(best, rel=1e-6)


@pytest.mark.slow
def test_a_prior_loss_scoped_to_the_weights_leaves_the_predictive_sigma_to_the_runs_loss(data):
    from pbvi_bench.bounded_loss import BoundedNLL

    # the data's noise is 0.1 in action units: the default loss (sigma in [0.05, 2]) moves sigma
    # from the start, sqrt(0.3 * 0.6), down towards it, below this run's sigma range, where the
    # run's loss has no gradient in s
    narrow = BoundedNLL(sigma_min=0.3, sigma_max=0.6, z_max=1.0)
    settings = {"prior_epochs": 300, "minibatches": 4, "lr": 1e-2, "prior_holdout": 0.0}

    def prior_sigma(policy: PbbPolicy) -> torch.Tensor:
        return torch.exp(policy.model.prior_log_std.double()).squeeze(0) * policy.standardizer.act_std

    everything = small(**settings, prior_loss="default").fit(data, progress=False, loss=narrow)
    weights_only = small(**settings, prior_loss="default", prior_loss_scope="weights").fit(
        data, progress=False, loss=narrow
    )
    assert bool((prior_sigma(everything) < 0.5 * narrow.sigma_min).all())
    assert bool((prior_sigma(weights_only) > 0.8 * narrow.sigma_min).all())
    # the weights still train on the prior's loss: not those of a prior trained on the run's
    own = small(**settings).fit(data, progress=False, loss=narrow)
    assert not torch.equal(weights_only.model.prior_weights, own.model.prior_weights)
    # the weights' gradient is the prior loss's alone: after one Adam step from the same start
    # (two narrow run losses with the same middle sigma, where sigma starts), the weights agree
    one_step = {"prior_epochs": 1, "minibatches": 1, "prior_holdout": 0.0, "lr": 1e-2}
    steps = [
        small(**one_step, prior_loss="default", prior_loss_scope="weights").fit(
            data, progress=False, loss=run
        )
        for run in (narrow, BoundedNLL(sigma_min=0.25, sigma_max=0.72, z_max=2.0))
    ]
    torch.testing.assert_close(steps[0].model.prior_weights, steps[1].model.prior_weights, rtol=0, atol=0)
    # without prior_loss the scope changes nothing, bit for bit
    scoped = small(**settings, prior_loss_scope="weights").fit(data, progress=False, loss=narrow)
    torch.testing.assert_close(scoped.model.means(), own.model.means(), rtol=0, atol=0)
    torch.testing.assert_close(scoped.model.stds(), own.model.stds(), rtol=0, atol=0)


def _committed_k(task: str) -> int:
    """K of a committed candidate file, counted here from its TOML, not by the code under test."""
    return len(tomllib.loads(candidates_path(task).read_text())["candidates"])


REFERENCE_K = sorted(
    {_committed_k(f"pbvi/{name}-v0") for name in ("Swimmer", "HalfCheetah", "Hopper", "Ant")}
)
"""The K of committed candidate files that are 12 or more (15, 18, 24): a ln K capped at ln 3 or ln 12 fails them."""


def test_the_reference_files_k_are_those_the_tests_use():
    assert min(REFERENCE_K) >= 12 and len(REFERENCE_K) >= 2
    for task in ("pbvi/Swimmer-v0", "pbvi/HalfCheetah-v0"):
        assert read_candidates(candidates_path(task), task).num_candidates == _committed_k(task)


@pytest.mark.parametrize("num_candidates", REFERENCE_K)
def test_ln_k_of_a_reference_candidate_file_enters_the_certificate_in_full(data, num_candidates):
    policy = small().fit(data, progress=False, num_candidates=num_candidates)
    arrays = [values.detach().double().numpy() for values in (policy.model.means(), policy.model.stds(),
                                                              policy.model.prior_means())]  # fmt: skip
    closed_form = bounds.gaussian_kl(*arrays, policy.config.prior_std)
    assert policy.kl_divergence() == pytest.approx(closed_form + math.log(num_candidates), rel=1e-12)
    spec = RunSpec("pbvi/Swimmer-v0", "pbb", posterior_samples=20)
    per_step, per_episode, _ = certificate(policy, data, spec)
    assert per_step.kl == per_episode.kl == pytest.approx(closed_form + math.log(num_candidates), rel=1e-12)


def test_ln_k_of_a_reference_candidate_file_enters_the_training_objective_in_full(data):
    # K changes nothing but the objective's KL term: a ln K capped below the smaller ln K would train both alike
    smaller, larger = (
        small(epochs=6).fit(data, progress=False, num_candidates=k) for k in (REFERENCE_K[0], REFERENCE_K[-1])
    )
    torch.testing.assert_close(smaller.model.prior_weights, larger.model.prior_weights, rtol=0, atol=0)
    assert not torch.equal(smaller.model.network.mean, larger.model.network.mean)
    gap = [b["kl"] - a["kl"] for a, b in zip(smaller.training_trace, larger.training_trace, strict=True)]
    assert gap[0] != pytest.approx(0.0)


def test_a_saved_policy_keeps_its_k(data, tmp_path):
    policy = small().fit(data, progress=False, num_candidates=REFERENCE_K[-1])
    loaded = policies.load(policy.save(tmp_path / "pbb"))
    assert loaded.num_candidates == REFERENCE_K[-1] and loaded.kl_divergence() == policy.kl_divergence()
    with pytest.raises(PbviError, match="num_candidates must be an integer >= 1, got 0"):
        small().fit(data, progress=False, num_candidates=0)
