"""The DeepMind Control Suite family: nominal ids are the suite step for step, edited bodies are
what the task files state, the Gymnasium interface holds, bad input is named."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pbvi_bench  # noqa: F401
from pbvi_bench.dmc import DMC_BASES, OBSERVATION_KEYS
from pbvi_bench.envs import describe_model, headless_gl_backend, validate_changes
from pbvi_bench.errors import PbviError
from pbvi_bench.tasks import all_tasks, shifts_of

DMC_IDS = sorted(t for t, spec in all_tasks().items() if spec.base_env in DMC_BASES)
SUITE = {"pbvi/dmc-cheetah-run-v0": ("cheetah", "run"), "pbvi/dmc-swimmer6-v0": ("swimmer", "swimmer6")}
REPO = Path(__file__).resolve().parent.parent
HEAD_MASS, LINK_MASS, HEAD_LENGTH = 0.01, 0.01, 0.1  # swimmer6: each link's inertial box, visual capsule


def physics_model(task_id: str, **kwargs) -> mujoco.MjModel:
    env = gym.make(task_id, **kwargs)
    model = env.unwrapped.physics.model.ptr
    env.close()
    return model


def bodies(task_id: str, **kwargs) -> dict[str, tuple[float, float]]:
    return {r.name: (r.mass, r.segment_length) for r in describe_model(physics_model(task_id, **kwargs))}


def suite_observation(timestep) -> np.ndarray:
    return np.concatenate(
        [np.asarray(timestep.observation[k], dtype=np.float64).ravel() for k in sorted(timestep.observation)]
    )


def test_the_family_has_both_domains_their_paper_shifts_and_ladders():
    assert {"pbvi/dmc-cheetah-run-v0", "pbvi/dmc-swimmer6-v0"} <= set(DMC_IDS)
    for nominal, paper_shifts in (
        ("pbvi/dmc-cheetah-run-v0", {"pbvi/dmc-cheetah-run-Light-v0"}),
        ("pbvi/dmc-swimmer6-v0", {"pbvi/dmc-swimmer6-LongHead-v0", "pbvi/dmc-swimmer6-Heavy-v0"}),
    ):
        shifts = shifts_of(nominal)
        assert {s.id for s in shifts if s.role == "paper-shift"} == paper_shifts
        assert len([s for s in shifts if s.role == "ladder"]) >= 5


@pytest.mark.parametrize("task_id", sorted(SUITE))
def test_nominal_ids_are_the_suite_step_for_step(task_id):
    from dm_control import suite

    domain, task = SUITE[task_id]
    ours = gym.make(task_id)
    reference = suite.load(domain, task, task_kwargs={"random": 11})
    obs, _ = ours.reset(seed=11)
    timestep = reference.reset()
    np.testing.assert_allclose(obs, suite_observation(timestep), rtol=0, atol=1e-8)
    actions = np.random.default_rng(0).uniform(-1, 1, (1000, *ours.action_space.shape))
    for step, action in enumerate(actions):
        obs, reward, terminated, truncated, _ = ours.step(action)
        timestep = reference.step(action)
        np.testing.assert_allclose(obs, suite_observation(timestep), rtol=0, atol=1e-8)
        assert reward == pytest.approx(timestep.reward, abs=1e-8)
        assert not terminated
        assert truncated == timestep.last() == (step == 999)


@pytest.mark.parametrize("task_id", DMC_IDS)
def test_every_dmc_id_passes_check_env_and_seeds_its_task(task_id):
    env = gym.make(task_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite Box bounds and the wrapper notice are expected
        check_env(env, skip_render_check=True)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box) and space.dtype == np.float64
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, env.action_space.shape, np.float64)
    first, _ = env.reset(seed=3)
    second, _ = env.reset(seed=3)
    other, _ = env.reset(seed=4)
    np.testing.assert_array_equal(first, second)
    assert first.dtype == np.float64 and first.shape == space.shape
    assert not np.array_equal(first, other)  # the seed reaches the task's random initial state
    env.close()


@pytest.mark.parametrize("task_id", sorted(SUITE))
def test_flattened_observation_follows_the_documented_key_order(task_id):
    from dm_control import suite

    base = all_tasks()[task_id].base_env
    keys = OBSERVATION_KEYS[base]
    domain, task = SUITE[task_id]
    timestep = suite.load(domain, task, task_kwargs={"random": 5}).reset()
    assert keys == tuple(sorted(timestep.observation))
    obs, _ = gym.make(task_id).reset(seed=5)
    expected = np.concatenate([np.ravel(timestep.observation[k]) for k in keys])
    np.testing.assert_array_equal(obs, expected)


def test_light_cheetah_changes_only_the_back_leg():
    nominal, light = bodies("pbvi/dmc-cheetah-run-v0"), bodies("pbvi/dmc-cheetah-run-Light-v0")
    assert nominal["bthigh"][0] == pytest.approx(1.5435, abs=1e-4)
    assert nominal["bshin"][0] == pytest.approx(1.5874, abs=1e-4)
    assert light["bthigh"][0] == pytest.approx(0.7, abs=1e-9)
    assert light["bshin"][0] == pytest.approx(0.4, abs=1e-9)
    for name in set(nominal) - {"bthigh", "bshin"}:
        assert light[name] == pytest.approx(nominal[name], rel=1e-5), name


def test_heavy_swimmer_is_the_papers_change_mapped_onto_six_links():
    nominal, heavy = bodies("pbvi/dmc-swimmer6-v0"), bodies("pbvi/dmc-swimmer6-Heavy-v0")
    assert nominal["head"] == pytest.approx((HEAD_MASS, HEAD_LENGTH))
    assert heavy["head"] == pytest.approx((4 * HEAD_MASS, 4 * HEAD_LENGTH), abs=1e-9)
    assert heavy["segment_0"][0] == pytest.approx(LINK_MASS * 28 / 34.558, rel=1e-5)
    for link in ("segment_1", "segment_2", "segment_3", "segment_4"):
        assert heavy[link] == pytest.approx(nominal[link])
    long_head = bodies("pbvi/dmc-swimmer6-LongHead-v0")
    assert long_head["head"] == pytest.approx((4 * HEAD_MASS, 4 * HEAD_LENGTH), abs=1e-9)
    assert long_head["segment_0"] == pytest.approx(nominal["segment_0"])


@pytest.mark.parametrize("factor", [1.5, 4.0, 10.0])
def test_a_longer_head_stays_attached_to_the_next_link(factor):
    model = physics_model("pbvi/dmc-swimmer6-v0", segment_length={"head": HEAD_LENGTH * factor})
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    visual = model.geom("visual")
    rear_end = (
        data.geom_xpos[visual.id]
        + data.geom_xmat[visual.id].reshape(3, 3)[:, 2] * model.geom_size[visual.id][1]
    )
    front_end = (
        data.geom_xpos[visual.id]
        - data.geom_xmat[visual.id].reshape(3, 3)[:, 2] * model.geom_size[visual.id][1]
    )
    joint_0 = data.xanchor[model.joint("joint_0").id]
    root = data.xanchor[model.joint("rootz").id]
    ends = sorted([rear_end, front_end], key=lambda p: np.linalg.norm(p - root))
    np.testing.assert_allclose(ends[0], root, atol=1e-9)  # stretched about the front joint
    np.testing.assert_allclose(ends[1], joint_0, atol=1e-9)  # the next link hangs on the rear end
    inertial = model.geom("inertial")
    assert 2 * model.geom_size[inertial.id][1] == pytest.approx(HEAD_LENGTH * factor)
    assert model.body("head").mass[0] == pytest.approx(HEAD_MASS * factor)


def test_ladders_grow_monotonically_along_their_axis():
    head = [bodies(s.id)["head"][1] for s in shifts_of("pbvi/dmc-swimmer6-v0") if s.role == "ladder"]
    assert head == sorted(head) and len(set(head)) == len(head)
    thigh = [bodies(s.id)["bthigh"][0] for s in shifts_of("pbvi/dmc-cheetah-run-v0") if s.role == "ladder"]
    assert thigh == sorted(thigh) and len(set(thigh)) == len(thigh)


def test_user_body_changes_apply_on_top_of_the_task():
    assert bodies("pbvi/dmc-cheetah-run-v0", body_mass={"torso": 8.0})["torso"][0] == pytest.approx(8.0)
    light = bodies("pbvi/dmc-cheetah-run-Light-v0", mass_scale={"ffoot": 2.0})
    assert light["bthigh"][0] == pytest.approx(0.7)
    assert light["ffoot"][0] == pytest.approx(2 * bodies("pbvi/dmc-cheetah-run-v0")["ffoot"][0], rel=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"body_mass": {"tail": 1.0}},
            r"body_mass: unknown body 'tail' for dm_control/cheetah-run-v0; allowed: .*bthigh",
        ),
        ({"mass_scale": {"bthigh": -1.0}}, r"mass_scale\['bthigh'\]"),
        ({"segment_length": {"bthigh": float("nan")}}, r"segment_length\['bthigh'\]"),
        (
            {"ctrl_cost_weight": 0.1},
            r"unknown keyword 'ctrl_cost_weight' for a DMC task.*allowed: render_mode",
        ),
        ({"render_mode": "human"}, r"render_mode 'human' is not available on a DMC task; allowed: rgb_array"),
        ({"xml_file": "x.xml"}, r"xml_file cannot be set"),
    ],
)
def test_bad_input_is_named(kwargs, message):
    with pytest.raises(PbviError, match=message):
        gym.make("pbvi/dmc-cheetah-run-v0", **kwargs)


def test_segment_length_needs_a_capsule_segment_on_dmc_bodies():
    with pytest.raises(PbviError, match="segment_length: unknown body 'world'"):
        validate_changes("dm_control/swimmer-swimmer6-v0", {"segment_length": {"world": 0.2}})


RENDER_SCRIPT = """
import json, os
import gymnasium as gym
import pbvi_bench
env = gym.make("pbvi/dmc-swimmer6-Heavy-v0", render_mode="rgb_array", render_kwargs={"width": 64, "height": 48})
env.reset(seed=0)
frame = env.render()
print(json.dumps({"shape": list(frame.shape), "std": float(frame.std()), "MUJOCO_GL": os.environ.get("MUJOCO_GL")}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the headless default is for Linux only")
def test_rgb_array_renders_headless(tmp_path):
    backend = headless_gl_backend()
    if backend is None:
        pytest.skip("no libEGL or libOSMesa loads here")
    variables = ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")
    env = {k: v for k, v in os.environ.items() if k not in variables}
    env.update(PBVI_CACHE_DIR=str(tmp_path / "cache"))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    result = subprocess.run(
        [sys.executable, "-c", RENDER_SCRIPT],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    frame = json.loads(result.stdout.splitlines()[-1])
    assert frame["shape"] == [48, 64, 3] and frame["MUJOCO_GL"] == backend
    assert frame["std"] > 0


@pytest.mark.parametrize(
    ("task_id", "shifted"),
    [
        ("pbvi/dmc-cheetah-run-v0", "pbvi/dmc-cheetah-run-Light-v0"),
        ("pbvi/dmc-swimmer6-v0", "pbvi/dmc-swimmer6-Heavy-v0"),
    ],
)
def test_a_quick_run_on_a_dmc_task_scores_it_and_its_paper_shift(tmp_path, task_id, shifted):
    from pbvi_bench.harness import RunSpec, run

    rows = run(
        RunSpec(
            task_id=task_id,
            policy="dnn",
            quick=True,
            shifts=(shifted,),
            out_dir=str(tmp_path / "runs"),
            leaderboard_dir=str(tmp_path / "board"),
            progress=False,
        )  # fmt: skip
    )
    nominal, changed = rows
    assert (nominal.env, changed.env) == (task_id, shifted)
    for row in rows:  # DMC returns: 1000 steps of a per-step reward in [0, 1]
        assert 0 <= row.return_mean <= 1000 and row.failed_episodes == 0
        assert row.nll_gibbs is not None  # both have validation episodes of their experts
    assert nominal.normalized_score is not None and nominal.score_reference == task_id


def test_a_dmc_split_exports_to_minari(tmp_path, monkeypatch):
    minari = pytest.importorskip(
        "minari", reason="minari is not installed (pip install 'pbvi-bench[minari]')"
    )
    from pbvi_bench import datasets

    dataset_id = datasets.export_minari("pbvi/dmc-cheetah-run-v0", "validation", tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    exported = minari.load_dataset(dataset_id)
    shipped = datasets.load("pbvi/dmc-cheetah-run-v0", "validation")
    assert exported.total_episodes == 10 and exported.total_steps == shipped.num_steps
    first = next(exported.iterate_episodes())
    np.testing.assert_array_equal(first.actions, shipped.actions[shipped.episode_ids == 0])


WITHOUT_DMC_SCRIPT = """
import json, sys
for name in sys.argv[1].split(","):
    sys.modules[name] = None  # an import of it raises ModuleNotFoundError, as when it is not installed
import gymnasium as gym
import pbvi_bench
from pbvi_bench.errors import PbviError
from pbvi_bench.tasks import all_tasks
registered = sorted(i for i in gym.registry if i.startswith("pbvi/"))
env = gym.make("pbvi/SwimmerHeavy-v0")
env.reset(seed=0)
env.close()
errors = {}
for task_id in ("pbvi/dmc-cheetah-run-v0", "pbvi/dmc-swimmer6-Heavy-v0"):
    try:
        gym.make(task_id)
    except PbviError as error:
        errors[task_id] = str(error)
from pbvi_bench import harness
from pbvi_bench.harness import RunSpec, runner
def reached(*args, **kwargs):
    raise RuntimeError("the run went on to load its data")
runner.datasets.splits_for = reached  # the step before training: a run must fail before it
try:
    harness.run(RunSpec("pbvi/dmc-cheetah-run-v0", "dnn", quick=True, episodes=1, out_dir="runs", progress=False))
    run_error = "none"
except (PbviError, RuntimeError) as error:
    run_error = f"{type(error).__name__}: {error}"
print(json.dumps({"registered": registered, "tasks": sorted(all_tasks()), "errors": errors, "run": run_error}))
"""


def without_modules(names: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    """`WITHOUT_DMC_SCRIPT` in a fresh interpreter in which the modules `names` cannot be imported."""
    env = dict(os.environ, PBVI_CACHE_DIR=str(tmp_path / "cache"))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return subprocess.run(
        [sys.executable, "-c", WITHOUT_DMC_SCRIPT, names],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize("missing", ["dm_control,dm_env,shimmy", "shimmy"])
def test_without_the_dmc_extra_every_id_registers_and_a_dmc_task_names_the_extra(missing, tmp_path):
    from pbvi_bench.dmc import MISSING_DMC

    result = without_modules(missing, tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.splitlines()[-1])
    assert report["registered"] == report["tasks"] and set(DMC_IDS) <= set(report["registered"])
    assert report["errors"] == {
        "pbvi/dmc-cheetah-run-v0": MISSING_DMC,
        "pbvi/dmc-swimmer6-Heavy-v0": MISSING_DMC,
    }
    assert report["run"] == f"PbviError: {MISSING_DMC}"  # a run fails before its data and training
    assert MISSING_DMC == (
        "the DeepMind Control Suite tasks need dm-control and Shimmy: pip install 'pbvi-bench[dmc]'"
    )
