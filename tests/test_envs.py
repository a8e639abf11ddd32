"""Environments: compiled bodies are what the specs state, nominal ids are the v5 envs, bad input."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pbvi_bench  # noqa: F401
from pbvi_bench import datasets
from pbvi_bench.envs import (
    HEADLESS_GL_LIBRARIES,
    default_mujoco_gl,
    describe_model,
    gl_backend_available,
    headless_gl_backend,
    validate_changes,
)
from pbvi_bench.errors import PbviError
from pbvi_bench.tasks import GYMNASIUM_BASE_ENVS, all_tasks

sys.path.insert(0, str(Path(__file__).parent / "golden"))
from generate import GOLDEN_IDS, fixed_actions, rollout  # noqa: E402

# The Gymnasium family; the DMC family has its own tests (tests/test_dmc.py).
ALL_IDS = sorted(t for t, spec in all_tasks().items() if spec.base_env in GYMNASIUM_BASE_ENVS)
NOMINAL = [t for t in ALL_IDS if all_tasks()[t].role == "nominal"]
CAPSULE_RADIUS = 0.1  # Swimmer segments
DENSITY = 1000.0
REPO = Path(__file__).resolve().parent.parent
DISPLAY_VARIABLES = ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")
RENDER_SCRIPT = """
import json, os
import gymnasium as gym
import pbvi_bench
env = gym.make("pbvi/Swimmer-v0", render_mode="rgb_array", width=64, height=48)
env.reset(seed=0)
frame = env.render()
env.close()
print(json.dumps({"shape": list(frame.shape), "dtype": str(frame.dtype), "std": float(frame.std()),
                  "MUJOCO_GL": os.environ.get("MUJOCO_GL")}))
"""
NO_GL = "no libEGL or libOSMesa loads here (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6)"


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


def test_kept_inertia_sets_the_new_mass_and_leaves_the_unedited_inertia():
    kept = gym.make("pbvi/HalfCheetahLight-v0", inertia="kept").unwrapped.model
    recomputed = gym.make("pbvi/HalfCheetahLight-v0").unwrapped.model
    stock = gym.make("HalfCheetah-v5").unwrapped.model
    for name in ("bthigh", "bshin"):
        assert kept.body(name).mass[0] == recomputed.body(name).mass[0] != stock.body(name).mass[0]
        np.testing.assert_array_equal(kept.body(name).inertia, stock.body(name).inertia)
        assert not np.allclose(recomputed.body(name).inertia, stock.body(name).inertia)
    np.testing.assert_array_equal(kept.body_mass[[1, 4, 5, 6, 7]], stock.body_mass[[1, 4, 5, 6, 7]])
    # a length edit is compiled either way: the swimmer's torso is long, its mid segment keeps its inertia
    heavy = gym.make("pbvi/SwimmerHeavy-v0", inertia="kept").unwrapped.model
    long_torso = gym.make("pbvi/SwimmerLongTorso-v0").unwrapped.model
    np.testing.assert_array_equal(heavy.body_inertia, long_torso.body_inertia)
    assert heavy.body("mid").mass[0] == pytest.approx(28.0)


def test_inertia_is_one_of_two_and_kept_only_for_gymnasium_bodies():
    with pytest.raises(PbviError, match="inertia must be one of \\['recomputed', 'kept'\\], got 'frozen'"):
        gym.make("pbvi/HalfCheetahLight-v0", inertia="frozen")
    with pytest.raises(PbviError, match="Gymnasium-family tasks, not 'pbvi/dmc-cheetah-run-Light-v0'"):
        gym.make("pbvi/dmc-cheetah-run-Light-v0", inertia="kept")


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
        ({"body_mass": {"mid": -1.0}}, r"body_mass\['mid'\] must be > 0, got -1.0"),
        ({"segment_length": {"torso": 0}}, r"segment_length\['torso'\] must be > 0, got 0"),
        (
            {"mass_scale": {"mid": "heavy"}},
            r"mass_scale\['mid'\] must be a real number > 0, got 'heavy' \(str\)",
        ),
        ({"mass_scale": {"mid": float("nan")}}, r"must be finite \(no NaN or inf\), got nan"),
        ({"mass_scale": {"mid": True}}, r"must be a real number > 0, got True \(bool\)"),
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


def render_in_fresh_process(tmp_path: Path, **variables: str) -> dict:
    """Render one Swimmer frame in a new interpreter with no display and only `variables` set."""
    env = {k: v for k, v in os.environ.items() if k not in DISPLAY_VARIABLES}
    env.update(variables, PBVI_CACHE_DIR=str(tmp_path / "cache"))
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
    return json.loads(result.stdout.splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the headless default is for Linux only")
def test_rgb_array_renders_headless_without_any_gl_setting(tmp_path):
    backend = headless_gl_backend()
    if backend is None:
        pytest.skip(NO_GL)
    frame = render_in_fresh_process(tmp_path)
    assert frame == {"shape": [48, 64, 3], "dtype": "uint8", "std": frame["std"], "MUJOCO_GL": backend}
    assert frame["std"] > 0  # something was drawn


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="EGL and OSMesa are Linux backends")
@pytest.mark.parametrize("backend", sorted(HEADLESS_GL_LIBRARIES))
def test_an_explicit_mujoco_gl_is_kept(tmp_path, backend):
    if not gl_backend_available(backend):
        pytest.skip(
            f"{backend} is not available here (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri / libosmesa6)"
        )
    frame = render_in_fresh_process(tmp_path, MUJOCO_GL=backend)
    assert (frame["shape"], frame["dtype"], frame["MUJOCO_GL"]) == ([48, 64, 3], "uint8", backend)


@pytest.mark.parametrize(
    ("render_mode", "environ", "system", "expected"),
    [
        ("rgb_array", {}, "linux", "probe"),
        ("depth_array", {"MUJOCO_GL": ""}, "linux", "probe"),
        ("rgb_array", {"MUJOCO_GL": "glfw"}, "linux", None),
        ("rgb_array", {"MUJOCO_GL": "disable"}, "linux", None),
        ("rgb_array", {"DISPLAY": ":0"}, "linux", None),
        ("rgb_array", {"WAYLAND_DISPLAY": "wayland-0"}, "linux", None),
        ("rgb_array", {"PYOPENGL_PLATFORM": "osmesa"}, "linux", "osmesa"),
        ("rgb_array", {"PYOPENGL_PLATFORM": "glx"}, "linux", None),
        ("human", {}, "linux", None),
        (None, {}, "linux", None),
        ("rgb_array", {}, "darwin", None),
        ("rgb_array", {}, "win32", None),
    ],
)
def test_default_mujoco_gl_only_fills_in_a_missing_setting_on_headless_linux(
    render_mode, environ, system, expected
):
    expected = headless_gl_backend() if expected == "probe" else expected
    assert default_mujoco_gl(render_mode, environ, system) == expected


@pytest.mark.parametrize(
    ("available", "expected"), [({"egl", "osmesa"}, "egl"), ({"osmesa"}, "osmesa"), (set(), None)]
)
def test_egl_is_preferred_and_osmesa_the_fallback(monkeypatch, available, expected):
    # headless_gl_backend looks the probe up in pbvi_bench.rendering, where it is defined.
    monkeypatch.setattr(pbvi_bench.rendering, "gl_backend_available", lambda backend: backend in available)
    assert headless_gl_backend() == expected
    assert default_mujoco_gl("rgb_array", {}, "linux") == expected


def test_an_unknown_gl_backend_is_named():
    with pytest.raises(PbviError, match="unknown headless OpenGL backend 'glx'; allowed: egl, osmesa"):
        gl_backend_available("glx")


def test_make_sets_mujoco_gl_only_when_nothing_is_set(monkeypatch):
    gym.make("pbvi/Swimmer-v0", render_mode="rgb_array").close()
    assert os.environ["MUJOCO_GL"] == "disable"  # conftest's explicit setting is kept
    for name in DISPLAY_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    gym.make("pbvi/Swimmer-v0").close()
    assert "MUJOCO_GL" not in os.environ  # no render mode, nothing set
    gym.make("pbvi/Swimmer-v0", render_mode="rgb_array").close()
    expected = headless_gl_backend() if sys.platform.startswith("linux") else None
    assert os.environ.get("MUJOCO_GL") == expected


def test_observations_are_float64_and_the_stored_ones_their_exact_float32_casts():
    data = datasets.load("pbvi/Swimmer-v0", "train")
    env = gym.make("pbvi/Swimmer-v0")
    assert env.observation_space.dtype == np.float64
    assert data.observations.dtype == np.float32
    seed = data.metadata["files"]["train"]["episode_seeds"][0]
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=seed)
    for stored, action in zip(data.observations[:200], data.actions[:200], strict=True):
        assert obs.dtype == np.float64
        np.testing.assert_array_equal(obs.astype(np.float32), stored)
        assert env.observation_space.contains(stored.astype(np.float64))
        obs, *_ = env.step(np.clip(action.astype(np.float64), low, high).astype(np.float32))
    env.close()


def test_building_halfcheetah_prints_no_deprecation_and_leaves_no_mujoco_log(tmp_path, monkeypatch, capfd):
    import mujoco

    monkeypatch.chdir(tmp_path)
    before = mujoco.get_mju_user_warning()
    for task_id in ("pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0"):
        gym.make(task_id).close()
    out, err = capfd.readouterr()
    assert "settotalmass" not in out + err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is before  # the caller's callback is restored


def test_other_mujoco_warnings_become_python_warnings():
    import warnings

    from pbvi_bench.envs import forward_mujoco_warning

    with pytest.warns(RuntimeWarning, match="MuJoCo: Nan, Inf or huge value in QACC"):
        forward_mujoco_warning("Nan, Inf or huge value in QACC at DOF 0.")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        forward_mujoco_warning("compiler attribute 'settotalmass' is deprecated and will be removed")
