"""Environments: compiled bodies are what the specs state, nominal ids are the v5 envs, bad input."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pbvi_bench  # noqa: F401
from pbvi_bench.envs import describe_model, validate_changes
from pbvi_bench.errors import PbviError
from pbvi_bench.tasks import all_tasks

sys.path.insert(0, str(Path(__file__).parent / "golden"))
from generate import GOLDEN_IDS, fixed_actions, rollout  # noqa: E402

ALL_IDS = sorted(all_tasks())
NOMINAL = [t for t in ALL_IDS if all_tasks()[t].role == "nominal"]
CAPSULE_RADIUS = 0.1  # Swimmer segments
DENSITY = 1000.0


def bodies(task_id: str, **kwargs) -> dict[str, tuple[float, float]]:
    env = gym.make(task_id, **kwargs)
    reports = {r.name: (r.mass, r.segment_length) for r in describe_model(env.unwrapped.model)}
    env.close()
    return reports


def capsule_mass(length: float, radius: float = CAPSULE_RADIUS) -> float:
    return DENSITY * (math.pi * radius**2 * length + 4.0 / 3.0 * math.pi * radius**3)


@pytest.mark.parametrize("task_id", ALL_IDS)
def test_every_id_passes_check_env_and_resets_deterministically(task_id):
    env = gym.make(task_id)
    check_env(env.unwrapped, skip_render_check=True)
    base = gym.make(all_tasks()[task_id].base_env)
    assert env.observation_space == base.observation_space
    assert env.action_space == base.action_space
    first, _ = env.reset(seed=3)
    second, _ = env.reset(seed=3)
    np.testing.assert_array_equal(first, second)
    env.close()
    base.close()


@pytest.mark.parametrize("task_id", NOMINAL)
def test_nominal_ids_replay_v5_exactly(task_id):
    ours, stock = gym.make(task_id), gym.make(all_tasks()[task_id].base_env)
    rng = np.random.default_rng(0)
    obs_a, _ = ours.reset(seed=11)
    obs_b, _ = stock.reset(seed=11)
    np.testing.assert_array_equal(obs_a, obs_b)
    for _ in range(100):
        action = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
        step_a, step_b = ours.step(action), stock.step(action)
        np.testing.assert_array_equal(step_a[0], step_b[0])
        assert step_a[1:4] == step_b[1:4]
        if step_a[2] or step_a[3]:
            break


def test_swimmer_heavy_has_the_papers_bodies():
    reports = bodies("pbvi/SwimmerHeavy-v0")
    assert reports["torso"][1] == pytest.approx(4.0, abs=1e-6)
    assert reports["torso"][0] == pytest.approx(capsule_mass(4.0), abs=1e-6)
    assert reports["torso"][0] == pytest.approx(129.85, abs=0.01)
    assert reports["mid"][0] == pytest.approx(28.0, abs=1e-6)
    assert reports["back"][0] == pytest.approx(capsule_mass(1.0), abs=1e-6)


def test_swimmer_long_torso_changes_length_only():
    reports = bodies("pbvi/SwimmerLongTorso-v0")
    assert reports["torso"] == pytest.approx((capsule_mass(4.0), 4.0), abs=1e-6)
    assert reports["mid"] == pytest.approx((capsule_mass(1.0), 1.0), abs=1e-6)
    assert "never applied" in all_tasks()["pbvi/SwimmerLongTorso-v0"].description


def test_long_torso_keeps_its_hinge_and_the_chain_connected():
    model = gym.make("pbvi/SwimmerTorso10-v0").unwrapped.model
    stock = gym.make("Swimmer-v5").unwrapped.model
    np.testing.assert_allclose(model.body_pos, stock.body_pos, atol=1e-12)  # mid hinge stays at 0.5
    torso = model.body("torso").geomadr[0]
    center, half = model.geom_pos[torso][0], model.geom_size[torso][1]
    assert center - half == pytest.approx(0.5, abs=1e-6)  # segment still ends at the hinge
    assert center + half == pytest.approx(10.5, abs=1e-6)


def test_segment_length_moves_children_of_a_middle_segment():
    model = gym.make("pbvi/Swimmer-v0", segment_length={"mid": 2.5}).unwrapped.model
    assert model.body("back").pos[0] == pytest.approx(-2.5, abs=1e-6)
    assert bodies("pbvi/Swimmer-v0", segment_length={"mid": 2.5})["mid"][1] == pytest.approx(2.5, abs=1e-6)


def test_halfcheetah_light_sets_two_masses_and_keeps_the_rest():
    light, stock = bodies("pbvi/HalfCheetahLight-v0"), bodies("HalfCheetah-v5")
    assert stock["bthigh"][0] == pytest.approx(1.5435, abs=1e-3)
    assert stock["bshin"][0] == pytest.approx(1.5874, abs=1e-3)
    assert light["bthigh"][0] == pytest.approx(0.7, abs=1e-6)
    assert light["bshin"][0] == pytest.approx(0.4, abs=1e-6)
    for name in ("torso", "bfoot", "fthigh", "fshin", "ffoot"):
        # unchanged masses go through MuJoCo's XML writer, which keeps 6 significant digits
        assert light[name][0] == pytest.approx(stock[name][0], rel=2e-6)


def test_inertia_follows_the_new_mass():
    light = gym.make("pbvi/HalfCheetahLight-v0").unwrapped.model
    stock = gym.make("HalfCheetah-v5").unwrapped.model
    ratio = light.body("bthigh").mass[0] / stock.body("bthigh").mass[0]
    np.testing.assert_allclose(light.body("bthigh").inertia, stock.body("bthigh").inertia * ratio, rtol=1e-5)


def test_mass_scale_ladder_scales_the_back_leg():
    scaled, stock = bodies("pbvi/HalfCheetahBackLeg0.25-v0"), bodies("HalfCheetah-v5")
    for name in ("bthigh", "bshin"):
        assert scaled[name][0] == pytest.approx(0.25 * stock[name][0], rel=2e-6)
    assert scaled["bfoot"][0] == pytest.approx(stock["bfoot"][0], rel=2e-6)


def test_user_changes_merge_with_the_task_changes():
    reports = bodies("pbvi/SwimmerHeavy-v0", body_mass={"back": 10.0})
    assert reports["back"][0] == pytest.approx(10.0, abs=1e-6)
    assert reports["mid"][0] == pytest.approx(28.0, abs=1e-6)
    scaled = bodies("pbvi/HalfCheetah-v0", mass_scale={"bthigh": 0.5, "bshin": 0.25})
    stock = bodies("HalfCheetah-v5")
    assert scaled["bthigh"][0] == pytest.approx(0.5 * stock["bthigh"][0], rel=2e-6)
    assert scaled["bshin"][0] == pytest.approx(0.25 * stock["bshin"][0], rel=2e-6)


@pytest.mark.parametrize("task_id", GOLDEN_IDS)
def test_fixed_actions_match_the_golden_trajectory(task_id):
    golden = np.load(Path(__file__).parent / "golden" / "trajectories.npz")[task_id]
    np.testing.assert_allclose(rollout(task_id), golden, rtol=0, atol=1e-8)
    assert fixed_actions(gym.make(task_id)).shape[0] == golden.shape[0] - 1


def test_module_prefix_form_registers_without_import():
    env = gym.make("pbvi_bench:pbvi/SwimmerHeavy-v0")
    assert env.spec.id == "pbvi/SwimmerHeavy-v0"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"body_mass": {"tail": 1.0}}, "unknown body 'tail'.*allowed: torso, mid, back"),
        ({"body_mass": {"mid": -1.0}}, r"body_mass\['mid'\] must be a positive finite number, got -1.0"),
        ({"segment_length": {"torso": 0}}, r"segment_length\['torso'\] must be a positive"),
        ({"mass_scale": {"mid": "heavy"}}, r"mass_scale\['mid'\] must be a positive number, got 'heavy'"),
        ({"mass_scale": {"mid": float("nan")}}, "positive finite number, got nan"),
        ({"mass_scale": {"mid": True}}, "must be a positive number, got True"),
        ({"body_mass": [("mid", 2.0)]}, "must be a dict of body name -> number"),
        ({"xml_file": "x.xml"}, "xml_file cannot be set"),
    ],
)
def test_bad_body_changes_raise_before_mujoco(kwargs, message):
    with pytest.raises(PbviError, match=message):
        gym.make("pbvi/Swimmer-v0", **kwargs)


def test_unknown_change_kind_is_named():
    with pytest.raises(PbviError, match="unknown body change 'lengths'"):
        validate_changes("Swimmer-v5", {"lengths": {"torso": 2.0}})


def test_segment_length_needs_a_capsule_segment():
    with pytest.raises(PbviError, match="unknown body 'world'"):
        validate_changes("Swimmer-v5", {"segment_length": {"world": 2.0}})
