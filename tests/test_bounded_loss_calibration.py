"""Tests of the named bounded losses and of `calibrate_loss`, the rule behind `"expert-calibrated"`."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pbvi_bench import datasets
from pbvi_bench.bounded_loss import (
    CALIBRATION_SPLIT,
    CALIBRATION_TASKS,
    LOSSES,
    BoundedNLL,
    calibrate_loss,
    expert_action_gaussian,
    loss_by_name,
)
from pbvi_bench.demonstrations import Demonstrations
from pbvi_bench.errors import PbviError


@pytest.fixture(scope="module")
def splits() -> dict[str, Demonstrations]:
    """The calibration split of each calibration task, loaded once for the module."""
    return {task_id: datasets.load(task_id, CALIBRATION_SPLIT) for task_id in CALIBRATION_TASKS}


def _risk(loss: BoundedNLL, mean: np.ndarray, std: np.ndarray, actions: np.ndarray) -> float:
    """Mean bounded loss of the per-step Gaussian N(mean, std^2) (broadcast to the actions)."""
    mean = np.broadcast_to(mean, actions.shape)
    variance = np.broadcast_to(std, actions.shape) ** 2
    return float(loss(mean[None], variance[None], actions).mean())


@pytest.fixture(scope="module")
def risks(splits: dict[str, Demonstrations]) -> dict[str, dict[str, dict[str, float]]]:
    """risks[task_id][loss name][predictor]: the expert's, the trivial and the zero predictor's risk."""
    table: dict[str, dict[str, dict[str, float]]] = {}
    for task_id, split in splits.items():
        actions = split.actions.astype(np.float64)
        expert_mean, expert_std = expert_action_gaussian(split)
        predictors = {
            "expert": (expert_mean, expert_std),
            "trivial": (actions.mean(axis=0), actions.std(axis=0)),
            "zero": (np.zeros(split.act_dim), np.ones(split.act_dim)),
        }
        table[task_id] = {
            name: {key: _risk(loss, mean, std, actions) for key, (mean, std) in predictors.items()}
            for name, loss in LOSSES.items()
        }
    return table


def _split(
    expert_std: list[list[float]],
    actions: list[list[float]],
    *,
    expert_mean: list[list[float]] | None = None,
    bounds: tuple[list[float], list[float]] | None = None,
) -> Demonstrations:
    """A small hand-made split; squashed (SAC-like) when `bounds` is given."""
    std = np.asarray(expert_std, np.float32)
    steps = std.shape[0]
    metadata: dict = {"task_id": "hand-made", "split": "train"}
    if bounds is not None:
        metadata["expert"] = {
            "distribution": "squashed_gaussian",
            "action_low": bounds[0],
            "action_high": bounds[1],
        }
    return Demonstrations(
        observations=np.zeros((steps, 1), np.float32),
        actions=np.asarray(actions, np.float32),
        expert_mean=np.zeros_like(std) if expert_mean is None else np.asarray(expert_mean, np.float32),
        expert_std=std,
        rewards=np.zeros(steps, np.float32),
        terminated=np.zeros(steps, bool),
        truncated=np.zeros(steps, bool),
        episode_ids=np.zeros(steps, np.int64),
        metadata=metadata,
    )


# ---------------------------------------------------------------------------------------------
# The named losses


def test_default_loss_is_the_unchanged_original():
    assert LOSSES["default"] == BoundedNLL() == BoundedNLL(sigma_min=0.05, sigma_max=2.0, z_max=4.0)
    assert loss_by_name("default") is LOSSES["default"]


def test_loss_by_name_returns_the_calibrated_loss():
    assert loss_by_name("expert-calibrated") == BoundedNLL(sigma_min=0.1773, sigma_max=0.4357, z_max=1.0)
    assert loss_by_name("calibrated-apart") == BoundedNLL(sigma_min=0.1790, sigma_max=0.4375, z_max=1.0)
    assert set(LOSSES) == {"default", "expert-calibrated", "calibrated-apart"}


@pytest.mark.parametrize("bad", ["calibrated", "Default", ""])
def test_loss_by_name_names_the_bad_value_and_the_allowed_ones(bad):
    with pytest.raises(PbviError) as caught:
        loss_by_name(bad)
    message = str(caught.value)
    assert repr(bad) in message
    assert "'default'" in message and "'expert-calibrated'" in message


def test_calibration_uses_exactly_the_six_gymnasium_train_splits():
    assert CALIBRATION_SPLIT == "train"
    assert CALIBRATION_TASKS == (
        "pbvi/Swimmer-v0",
        "pbvi/HalfCheetah-v0",
        "pbvi/Hopper-v0",
        "pbvi/Walker2d-v0",
        "pbvi/Ant-v0",
        "pbvi/Humanoid-v0",
    )


# ---------------------------------------------------------------------------------------------
# The committed constants and what they do on the shipped data


def test_calibrate_loss_on_the_shipped_splits_gives_the_committed_constants(splits):
    computed = calibrate_loss(list(splits.values()))
    committed = LOSSES["expert-calibrated"]
    for name in ("sigma_min", "sigma_max", "z_max"):
        assert f"{getattr(computed, name):.4g}" == f"{getattr(committed, name):.4g}", name


@pytest.mark.parametrize("task_id", CALIBRATION_TASKS)
def test_calibrated_loss_separates_the_expert_from_the_trivial_predictor(risks, task_id):
    calibrated = risks[task_id]["expert-calibrated"]
    assert calibrated["trivial"] - calibrated["expert"] >= 0.4, calibrated
    assert calibrated["zero"] >= calibrated["expert"] + 0.4, calibrated


@pytest.mark.parametrize("task_id", CALIBRATION_TASKS)
def test_default_loss_barely_separates_them(risks, task_id):
    default, calibrated = risks[task_id]["default"], risks[task_id]["expert-calibrated"]
    default_margin = default["trivial"] - default["expert"]
    assert 0.0 < default_margin < 0.2, default
    assert default_margin < calibrated["trivial"] - calibrated["expert"] - 0.2


def test_calibrated_loss_puts_the_experts_low_and_the_trivial_predictors_high(risks):
    calibrated = [risks[task_id]["expert-calibrated"] for task_id in CALIBRATION_TASKS]
    assert np.median([r["expert"] for r in calibrated]) <= 0.2
    assert np.median([r["trivial"] for r in calibrated]) >= 0.85
    assert max(r["expert"] for r in calibrated) < min(r["trivial"] for r in calibrated)


# ---------------------------------------------------------------------------------------------
# The rule, on hand-made and on perturbed data


def test_doubling_every_expert_std_doubles_sigma_min_only(splits):
    base = calibrate_loss(list(splits.values()))
    doubled = calibrate_loss(
        [dataclasses.replace(split, expert_std=split.expert_std * 2) for split in splits.values()]
    )
    assert doubled.sigma_min == pytest.approx(2 * base.sigma_min, rel=1e-12)
    assert doubled.sigma_max == base.sigma_max
    assert doubled.z_max == base.z_max == 1.0


def test_scaling_the_actions_scales_sigma_max_only(splits):
    base = calibrate_loss(list(splits.values()))
    scaled = calibrate_loss(
        [dataclasses.replace(split, actions=split.actions * 1.5) for split in splits.values()]
    )
    assert scaled.sigma_max == pytest.approx(1.5 * base.sigma_max, rel=1e-6)
    assert scaled.sigma_min == base.sigma_min


def test_calibrate_loss_pools_steps_dims_and_splits_by_hand():
    # Expert stds 1..12 over both splits: linear 0.75 quantile 1 + 0.75 * 11 = 9.25.
    # Action stds (population, ddof 0) 10, 20, 30: median 20.
    one = _split([[1.0], [2.0], [3.0], [4.0]], [[-10.0], [10.0], [-10.0], [10.0]])
    two = _split(
        [[5.0, 6.0], [7.0, 8.0], [9.0, 10.0], [11.0, 12.0]],
        [[5.0, -30.0], [45.0, 30.0], [5.0, -30.0], [45.0, 30.0]],
    )
    loss = calibrate_loss([one, two])
    assert loss.sigma_min == pytest.approx(9.25, rel=1e-12)
    assert loss.sigma_max == pytest.approx(20.0, rel=1e-12)
    assert loss.z_max == 1.0


def test_expert_action_gaussian_of_a_gaussian_expert_is_its_own():
    split = _split([[0.5, 0.25]], [[0.0, 0.0]], expert_mean=[[1.5, -2.0]])
    mean, std = expert_action_gaussian(split)
    np.testing.assert_array_equal(mean, [[1.5, -2.0]])
    np.testing.assert_array_equal(std, [[0.5, 0.25]])


def test_expert_action_gaussian_of_a_squashed_expert_uses_the_slope_at_the_mean():
    # Half ranges 2 and 0.5; slope h (1 - tanh(mu)^2) is 2 at mu = 0 and 0.5 (1 - tanh(1)^2) at mu = 1.
    split = _split([[0.5, 0.2]], [[0.0, 0.5]], expert_mean=[[0.0, 1.0]], bounds=([-2.0, 0.0], [2.0, 1.0]))
    mean, std = expert_action_gaussian(split)
    np.testing.assert_allclose(mean, [[0.0, 0.5 * (math.tanh(1.0) + 1.0)]], rtol=1e-7)
    np.testing.assert_allclose(std, [[1.0, 0.2 * 0.5 * (1.0 - math.tanh(1.0) ** 2)]], rtol=1e-6)


def test_calibrate_loss_uses_the_squashed_experts_effective_std():
    # Pre-squash std 0.4 everywhere; with half range 0.5 and mu = 0 the effective std is 0.2.
    squashed = _split([[0.4], [0.4]], [[-0.5], [0.5]], expert_mean=[[0.0], [0.0]], bounds=([-0.5], [0.5]))
    assert calibrate_loss([squashed]).sigma_min == pytest.approx(0.2, rel=1e-6)


def test_calibrate_loss_needs_a_split():
    with pytest.raises(PbviError, match="at least one split"):
        calibrate_loss([])


def test_calibrate_loss_rejects_a_range_it_cannot_clip_to():
    # Expert stds larger than the actions' spread: sigma_min >= sigma_max.
    with pytest.raises(PbviError, match="sigma_min < sigma_max"):
        calibrate_loss([_split([[5.0], [5.0]], [[-1.0], [1.0]])])


# ---------------------------------------------------------------------------------------------
# The loss calibrated apart: fresh expert episodes no learner trains, selects or certifies on


def test_calibration_episodes_are_fresh_seeded_expert_episodes():
    from pbvi_bench import collect
    from pbvi_bench.protocol import EVAL_SEED

    first = collect.calibration_episodes("pbvi/Swimmer-v0", episodes=1)
    again = collect.calibration_episodes("pbvi/Swimmer-v0", episodes=1)
    assert first.num_episodes == 1 and first.metadata["split"] == "calibration"
    assert np.array_equal(first.actions, again.actions) and np.array_equal(first.expert_std, again.expert_std)
    train = datasets.load("pbvi/Swimmer-v0", "train")
    assert not np.array_equal(first.observations[:50], train.observations[:50])
    # its reset seeds lie apart from every split's, the evaluation's and the certify split's
    used = [*collect.SPLIT_SEEDS.values(), EVAL_SEED, collect.CERTIFY_FIRST_SEED]
    assert all(abs(collect.CALIBRATION_FIRST_SEED - seed) >= 1_000_000 for seed in used)
    with pytest.raises(PbviError, match="episodes must be a whole number of at least 1, got 0"):
        collect.calibration_episodes("pbvi/Swimmer-v0", episodes=0)
    with pytest.raises(PbviError, match="no expert data in the manifest"):
        collect.calibration_episodes("pbvi/HalfCheetahBackLeg0.1-v0", episodes=1)


@pytest.mark.slow
def test_the_loss_calibrated_apart_is_the_rule_on_fresh_episodes():
    import torch

    from pbvi_bench.bounded_loss import CALIBRATION_APART_EPISODES
    from pbvi_bench.collect import calibration_episodes

    threads = torch.get_num_threads()
    fresh = [
        calibration_episodes(task_id, episodes=CALIBRATION_APART_EPISODES) for task_id in CALIBRATION_TASKS
    ]
    computed, committed = calibrate_loss(fresh), LOSSES["calibrated-apart"]
    # Fresh rollouts of chaotic bodies change with another machine's last bits, so a recomputed
    # range agrees to about 1% (0.1801 against 0.1790 under two threads), not digit for digit.
    assert computed.sigma_min == pytest.approx(committed.sigma_min, rel=0.02)
    assert computed.sigma_max == pytest.approx(committed.sigma_max, rel=0.02)
    assert computed.z_max == committed.z_max
    assert torch.get_num_threads() == threads  # the caller's threads are restored
