"""The swimmer6 demonstrator's recipe: the wave controller by hand, its search and distillation, and bad recipes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pbvi_bench import datasets, experts, tasks, wave_expert
from pbvi_bench.datasets import collect_episodes
from pbvi_bench.errors import PbviError
from pbvi_bench.expert_training import ExpertConfig, train_expert
from pbvi_bench.experts import EXPERTS_DIR, Expert, expert_name
from pbvi_bench.wave_expert import OBSERVATION_SLICES, WaveController

pytest.importorskip("dm_control")

TASK = "pbvi/dmc-swimmer6-v0"
CONTROLLER = WaveController(
    amplitude=0.5, delta=0.5, lead=0.3, steer_x=0.2, steer_y=-0.1, approach=2.0, taper=0.4
)
TINY = ExpertConfig(
    algorithm="CMA-ES",
    total_timesteps=2000,  # one generation of two candidates on one episode
    normalize_observations=False,
    hyperparameters={"popsize": 2, "episodes": 1, "dagger_rounds": 2, "dagger_episodes": 1, "fit_epochs": 1},
    policy={"net_arch": [8, 8], "activation": "tanh"},
)


def observation(joints: list[float], to_target: list[float]) -> np.ndarray:
    obs = np.zeros(25)
    obs[OBSERVATION_SLICES["body_velocities"]] = np.linspace(-1.0, 1.0, 18)  # ignored by the controller
    obs[OBSERVATION_SLICES["joints"]] = joints
    obs[OBSERVATION_SLICES["to_target"]] = to_target
    return obs


def test_the_wave_controller_by_hand():
    # joints (0.1, 0, 0, 0, 0): the body's phase is 0; target (0.3, 0.4): distance 0.5, direction (0.6, 0.8)
    # u_j = 0.5 tanh(2 * 0.5) (1 + 0.4 (j - 2) / 5) cos(0.3 - 0.5 j) + (0.2 * 0.6 - 0.1 * 0.8)
    action = CONTROLLER(observation([0.1, 0, 0, 0, 0], [0.3, 0.4]))
    assert action[0] == pytest.approx([0.345583, 0.38335, 0.33125, 0.189023, -0.016914], abs=1e-5)
    # the body's phase moves the wave: these joints read as phase pi/2 (cosine sum 0, sine sum cos(0.5) sin(1)
    # - cos(1) sin(0.5) = sin(0.5) > 0)
    quarter = CONTROLLER(observation([0, -np.cos(1.0), np.cos(0.5), 0, 0], [0.3, 0.4]))
    size, bias = 0.5 * np.tanh(1.0), 0.2 * 0.6 - 0.1 * 0.8
    expected = [size * (1 + 0.4 * (j - 2) / 5) * np.cos(np.pi / 2 + 0.3 - 0.5 * j) + bias for j in range(5)]
    assert quarter[0] == pytest.approx(expected, abs=1e-5)


def test_the_controller_clips_and_treats_each_row_alone():
    strong = dataclasses.replace(CONTROLLER, amplitude=50.0)
    rows = np.stack(
        [observation([0.1, 0, 0, 0, 0], [0.3, 0.4]), observation([0, 0.2, -0.1, 0, 0.3], [-1.0, 0.2])]
    )
    batch = strong(rows)
    assert np.abs(batch).max() == 1.0
    assert np.array_equal(batch, np.concatenate([strong(row) for row in rows]))
    assert WaveController.from_vector(strong.vector()) == strong


def test_bad_controllers_and_settings_are_refused_by_name():
    with pytest.raises(PbviError, match="has 7 numbers, got 3"):
        WaveController.from_vector([1, 2, 3])
    with pytest.raises(PbviError, match="25 observation numbers, got 17"):
        CONTROLLER(np.zeros((2, 17)))
    with pytest.raises(PbviError, match=r"unknown CMA-ES hyperparameters \['pop_size'\]"):
        wave_expert.settings_of({"pop_size": 4})


def test_bad_recipes_are_refused_before_any_episode(tmp_path, monkeypatch):
    with pytest.raises(PbviError, match="total_timesteps=1000 is less than one CMA-ES generation"):
        train_expert(TASK, dataclasses.replace(TINY, total_timesteps=1000), tmp_path, progress=False)
    with pytest.raises(PbviError, match="not resumable"):
        train_expert(TASK, TINY, tmp_path, progress=False, resume=True)
    with pytest.raises(PbviError, match="init_from='pbvi/dmc-cheetah-run-v0': no committed CMA-ES expert"):
        train_expert(
            TASK, dataclasses.replace(TINY, init_from="pbvi/dmc-cheetah-run-v0"), tmp_path, progress=False
        )
    with pytest.raises(
        PbviError,
        match=r"log_std_init=-1\.0: a CMA-ES expert's action noise is the hyperparameter action_std",
    ):
        train_expert(TASK, dataclasses.replace(TINY, policy={"log_std_init": -1.0}), tmp_path, progress=False)
    with pytest.raises(PbviError, match=r"unknown expert policy options \['net_archh'\]"):
        train_expert(TASK, dataclasses.replace(TINY, policy={"net_archh": [8]}), tmp_path, progress=False)
    monkeypatch.setattr(tasks, "max_episode_steps", lambda spec: None)
    with pytest.raises(PbviError, match="'pbvi/dmc-swimmer6-v0' has no step limit"):
        train_expert(TASK, TINY, tmp_path, progress=False)


def test_a_search_generation_scores_its_candidates_on_common_episodes():
    settings = wave_expert.settings_of({"popsize": 2, "episodes": 1})
    controller, history = wave_expert.search(TASK, settings, generations=1, seed=0, progress=False)
    assert [h["generation"] for h in history] == [1]
    assert history[0]["best"] >= history[0]["mean"] > 0  # swimmer6's reward is positive at every step
    assert controller.vector() != settings["initial"]  # the distribution's mean moved


@pytest.mark.slow
def test_a_tiny_run_is_an_sb3_expert_that_its_recipe_reproduces(tmp_path, monkeypatch):
    monkeypatch.setitem(experts.REFERENCE_EPISODES_BY_FAMILY, "dmc-swimmer6", 2)
    records = [train_expert(TASK, TINY, tmp_path / name, progress=False) for name in ("a", "b")]
    assert records[0]["controller"] == records[1]["controller"]
    assert [r["dagger_history"] for r in records[0:1]] == [r["dagger_history"] for r in records[1:]]
    assert [h["states"] for h in records[0]["dagger_history"]] == [1000, 2000]
    assert records[0]["judged"]["controller"]["episodes"] == 2
    loaded = [Expert.load(tmp_path / name) for name in ("a", "b")]
    assert loaded[0].distribution_kind == "gaussian"
    states = np.stack([observation([0.1 * j, 0, 0, 0, -0.1], [0.5, -0.2 * j]) for j in range(4)])
    (mean_a, std_a), (mean_b, _) = (expert.distribution(states) for expert in loaded)
    assert np.array_equal(mean_a, mean_b)
    assert std_a == pytest.approx(np.full((4, 5), 0.1))  # the recipe's action_std


DISTILLED_GAP = 0.1
"""Mean |expert mean - controller| (actions in [-1, 1]) a distilled demonstrator stays within on its
validation states: 0.056 for swimmer6's; 0.19-0.26 against the controller with one number changed."""
SWIMMER6_TASKS = ("pbvi/dmc-swimmer6-v0", "pbvi/dmc-swimmer6-Heavy-v0", "pbvi/dmc-swimmer6-LongHead-v0")


@pytest.mark.parametrize("task_id", SWIMMER6_TASKS)
def test_the_shipped_demonstrator_reproduces_the_first_steps_of_its_validation_split(task_id):
    folder = EXPERTS_DIR / expert_name(task_id)
    data = datasets.load(task_id, "validation")
    first = data.metadata["files"]["validation"]["episode_seeds"][0]
    again = collect_episodes(task_id, folder, first_seed=first, num_episodes=1, max_steps=20)
    for name in ("observations", "actions", "expert_mean", "expert_std"):
        np.testing.assert_array_equal(again[name], getattr(data, name)[:20])


@pytest.mark.parametrize("task_id", SWIMMER6_TASKS)
def test_the_shipped_demonstrator_is_its_recorded_controller_distilled(task_id):
    record = json.loads((EXPERTS_DIR / expert_name(task_id) / "expert.json").read_text())
    controller = WaveController(**record["controller"])
    data = datasets.load(task_id, "validation")
    gap = np.abs(data.expert_mean.clip(-1, 1) - controller(data.observations))
    assert gap.mean() < DISTILLED_GAP
    # and the search found a swimmer: over 100 reset seeds, above random actions on mean, median and IQM
    judged = record["judged"]
    assert judged["controller"]["episodes"] == judged["random"]["episodes"] == 100
    for statistic in ("mean", "median", "iqm"):
        assert judged["expert_stochastic"][statistic] > judged["random"][statistic]
