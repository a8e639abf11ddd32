"""Task specs: files parse, ids follow the grammar, ladders are graded, specs round-trip; registration."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import pbvi_bench  # noqa: F401
from pbvi_bench.dmc import DMC_BASES
from pbvi_bench.errors import PbviError, UnknownNameError
from pbvi_bench.tasks import TASKS_DIR, TaskSpec, all_tasks, get_task, register_all, shifts_of

REPO = Path(__file__).resolve().parent.parent

# Run as a script, so that the spawned workers unpickle `obs_shape` from a module that does not
# import pbvi_bench (a function of this test module would import it, through this module's imports).
SPAWN_SCRIPT = """
import functools, json, multiprocessing, sys
import gymnasium as gym

def obs_shape(task_id):
    loaded_before = "pbvi_bench" in sys.modules
    try:
        env = gym.make(task_id)
    except Exception as error:
        return {"loaded_before": loaded_before, "error": type(error).__name__}
    obs, _ = env.reset(seed=0)
    env.close()
    return {"loaded_before": loaded_before, "shape": list(obs.shape)}

def vector_shape(env):
    obs, _ = env.reset(seed=0)
    env.close()
    return list(obs.shape)

if __name__ == "__main__":
    out = {}
    context = multiprocessing.get_context("spawn")
    for task_id in ("pbvi_bench:pbvi/Swimmer-v0", "pbvi/Swimmer-v0"):
        with context.Pool(1, maxtasksperchild=1) as pool:
            out[task_id] = pool.apply(obs_shape, (task_id,))
    factory = functools.partial(gym.make, "pbvi_bench:pbvi/Swimmer-v0")
    out["async"] = vector_shape(gym.vector.AsyncVectorEnv([factory, factory], context="spawn"))
    for task_id in ("pbvi_bench:pbvi/SwimmerHeavy-v0", "pbvi/SwimmerHeavy-v0"):
        spawn = {"context": "spawn"}
        out["make_vec " + task_id] = vector_shape(
            gym.make_vec(task_id, num_envs=2, vectorization_mode="async", vector_kwargs=spawn)
        )
    print(json.dumps(out))
"""

PAPER_TASKS = ("Swimmer", "HalfCheetah", "Hopper", "Walker2d", "Ant", "Humanoid")


def test_the_papers_six_nominal_tasks_and_its_shifted_ones_are_registered():
    for name in PAPER_TASKS:
        assert f"pbvi/{name}-v0" in gym.registry
        assert get_task(f"pbvi/{name}-v0").base_env == f"{name}-v5"
    for task_id in ("pbvi/SwimmerHeavy-v0", "pbvi/SwimmerLongTorso-v0", "pbvi/HalfCheetahLight-v0"):
        assert get_task(task_id).role == "paper-shift"
        assert task_id in gym.registry


@pytest.mark.parametrize(
    ("nominal", "axis"), [("pbvi/Swimmer-v0", "torso length"), ("pbvi/HalfCheetah-v0", "back-leg mass")]
)
def test_shift_ladders_have_at_least_five_graded_levels(nominal, axis):
    ladder = [t for t in shifts_of(nominal) if t.role == "ladder" and t.shift_axis == axis]
    values = sorted(t.shift_value for t in ladder)
    assert len(values) >= 5
    assert len(set(values)) == len(values)
    assert min(values) < 1.0 < max(values) or all(v > 1 for v in values) or all(v < 1 for v in values)


def test_specs_round_trip_through_json():
    for spec in all_tasks().values():
        assert TaskSpec.from_json(spec.to_json()) == spec


def test_one_file_per_task():
    assert len(list(TASKS_DIR.glob("*.toml"))) == len(all_tasks())


def test_unknown_task_suggests_the_closest_id():
    with pytest.raises(UnknownNameError, match="Did you mean 'pbvi/Swimmer-v0'"):
        get_task("pbvi/Swimer-v0")


def test_bad_spec_files_are_refused(tmp_path):
    path = tmp_path / "Bad.toml"
    path.write_text(
        'id = "pbvi/Bad-v0"\nbase_env = "Swimmer-v5"\nfamily = "swimmer"\nrole = "nominal"\n'
        'nominal = "pbvi/Bad-v0"\ndescription = "x"\nsource = "x"\nmasses = 3\n'
    )
    with pytest.raises(PbviError, match="unknown keys \\['masses'\\]"):
        TaskSpec.from_toml(path)
    with pytest.raises(PbviError, match="unknown base env 'Swimmer-v9'"):
        TaskSpec(
            id="pbvi/Bad-v0",
            base_env="Swimmer-v9",
            family="s",
            role="nominal",
            nominal="pbvi/Bad-v0",
            description="",
            source="",
        )
    with pytest.raises(PbviError, match="does not match"):
        TaskSpec(
            id="Bad",
            base_env="Swimmer-v5",
            family="s",
            role="nominal",
            nominal="Bad",
            description="",
            source="",
        )


@pytest.mark.slow
def test_the_wheel_ships_task_specs_configs_and_data(tmp_path):
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(repo), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path)], check=True, capture_output=True)  # fmt: skip
    names = zipfile.ZipFile(next(tmp_path.glob("*.whl"))).namelist()
    assert len([n for n in names if n.startswith("pbvi_bench/task_specs/")]) == len(all_tasks())
    assert "pbvi_bench/baseline_configs/policies/bvi.toml" in names
    assert "pbvi_bench/baseline_configs/experts/swimmer.toml" in names
    assert "pbvi_bench/data/datasets/manifest.json" in names


@pytest.mark.parametrize("task_id", sorted(all_tasks()))
def test_nominal_ids_carry_the_v5_reward_threshold_and_shifted_ids_none(task_id):
    spec = get_task(task_id)
    threshold = gym.spec(task_id).reward_threshold
    if spec.base_env in DMC_BASES:  # the Control Suite defines no thresholds; 1000 control steps
        assert threshold is None
        assert gym.spec(task_id).max_episode_steps == DMC_BASES[spec.base_env].max_episode_steps == 1000
        return
    if spec.role == "nominal":
        assert threshold == gym.spec(spec.base_env).reward_threshold
    else:
        assert threshold is None
    assert gym.spec(task_id).max_episode_steps == gym.spec(spec.base_env).max_episode_steps


def test_known_v5_thresholds_reach_the_nominal_ids():
    assert gym.spec("pbvi/Swimmer-v0").reward_threshold == 360
    assert gym.spec("pbvi/HalfCheetah-v0").reward_threshold == 4800
    assert gym.spec("pbvi/Hopper-v0").reward_threshold == 3800


def test_reward_threshold_is_read_from_gymnasiums_registry_at_registration(monkeypatch):
    base = gym.spec("Swimmer-v5")
    monkeypatch.setitem(gym.registry, "Swimmer-v5", dataclasses.replace(base, reward_threshold=123.5))
    monkeypatch.delitem(gym.registry, "pbvi/Swimmer-v0")
    monkeypatch.delitem(gym.registry, "pbvi/SwimmerHeavy-v0")
    register_all()
    assert gym.spec("pbvi/Swimmer-v0").reward_threshold == 123.5
    assert gym.spec("pbvi/SwimmerHeavy-v0").reward_threshold is None


@pytest.fixture(scope="module")
def spawned(tmp_path_factory) -> dict:
    """What fresh `spawn` workers (a Pool of 1, async vector envs) got from Gymnasium."""
    folder = tmp_path_factory.mktemp("spawn")
    script = folder / "spawn_check.py"
    script.write_text(SPAWN_SCRIPT)
    env = {
        **os.environ,
        "MUJOCO_GL": "disable",
        "PBVI_CACHE_DIR": str(folder / "cache"),
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }
    result = subprocess.run(
        [sys.executable, str(script)], cwd=folder, env=env, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.splitlines()[-1])


@pytest.mark.slow
def test_the_prefixed_id_makes_an_env_in_a_fresh_spawned_process(spawned):
    assert spawned["pbvi_bench:pbvi/Swimmer-v0"] == {"loaded_before": False, "shape": [8]}


@pytest.mark.slow
def test_the_plain_id_is_unknown_in_a_spawned_process_that_never_imported_pbvi_bench(spawned):
    # Why the prefix is documented: the error is Gymnasium's, raised before any pbvi code runs.
    assert spawned["pbvi/Swimmer-v0"] == {"loaded_before": False, "error": "NamespaceNotFound"}


@pytest.mark.slow
def test_spawned_async_vector_envs_work_with_the_prefixed_id(spawned):
    assert spawned["async"] == [2, 8]
    assert spawned["make_vec pbvi_bench:pbvi/SwimmerHeavy-v0"] == [2, 8]
    # make_vec sends its workers the spec, whose entry point imports pbvi_bench: the plain id works too.
    assert spawned["make_vec pbvi/SwimmerHeavy-v0"] == [2, 8]


USER_SHIFT = (
    'id = "pbvi/SwimmerTorso5-v0"\nbase_env = "Swimmer-v5"\nfamily = "swimmer"\nrole = "ladder"\n'
    'nominal = "pbvi/Swimmer-v0"\ndescription = "torso 5 long"\nsource = "a user"\nshift_axis = "torso length"\n'
    "shift_value = 5.0\n\n[segment_length]\ntorso = 5.0\n"
)
BAD_USER_FILES = {
    "UnknownKey.toml": ("masses = 3\n" + USER_SHIFT.replace("Torso5", "Torso7"), "unknown keys ['masses']"),
    "WrongType.toml": (
        USER_SHIFT.replace("Torso5", "Torso8").replace("shift_value = 5.0", 'shift_value = "big"'),
        "shift_value must be a number, got 'big'",
    ),
    "WrongBodyType.toml": (
        USER_SHIFT.replace("Torso5", "Torso9").replace("torso = 5.0", 'torso = "long"'),
        "segment_length.torso must be a number, got 'long'",
    ),
    "Syntax.toml": (USER_SHIFT.replace('"torso length"', '"torso length'), "not valid TOML"),
    "NominalTypo.toml": (
        USER_SHIFT.replace("Torso5", "Torso11").replace(
            'nominal = "pbvi/Swimmer-v0"', 'nominal = "pbvi/Swimer-v0"'
        ),
        "nominal: unknown nominal task id 'pbvi/Swimer-v0'. Did you mean 'pbvi/Swimmer-v0'?",
    ),
    "Redefined.toml": (
        (TASKS_DIR / "SwimmerHeavy.toml").read_text().replace("mid = 28.0", "mid = 30.0"),
        "id 'pbvi/SwimmerHeavy-v0' is already defined by",
    ),
}


@pytest.fixture
def user_tasks(tmp_path, monkeypatch):
    """A user task folder in place of the checkout's, read afresh (and the real one read again after)."""
    import pbvi_bench.tasks as tasks_module

    folder = tmp_path / "tasks"
    folder.mkdir()
    monkeypatch.setattr(tasks_module, "USER_TASKS_DIR", folder)
    all_tasks.cache_clear()
    yield folder
    all_tasks.cache_clear()


def test_a_bad_user_task_file_is_a_warning_naming_it_and_the_other_tasks_load(user_tasks):
    from typer.testing import CliRunner

    from pbvi_bench.cli import app

    packaged = len(list(TASKS_DIR.glob("*.toml")))
    (user_tasks / "Swimmer.toml").write_text((TASKS_DIR / "Swimmer.toml").read_text())  # a copy: no warning
    (user_tasks / "SwimmerTorso5.toml").write_text(USER_SHIFT)
    for name, (text, _) in BAD_USER_FILES.items():
        (user_tasks / name).write_text(text)
    with pytest.warns(UserWarning) as caught:
        tasks = all_tasks()
    messages = sorted(str(warning.message) for warning in caught)
    assert len(messages) == len(BAD_USER_FILES), messages
    for name, (_, problem) in BAD_USER_FILES.items():
        (message,) = [m for m in messages if m.startswith(f"{user_tasks / name}: ")]
        assert problem in message and message.endswith("; this task is not registered")
        assert "\n" not in message
    assert len(tasks) == packaged + 1 and tasks["pbvi/SwimmerTorso5-v0"].segment_length == {"torso": 5.0}
    assert not {"pbvi/SwimmerTorso7-v0", "pbvi/SwimmerTorso11-v0"} & set(tasks)
    assert tasks["pbvi/SwimmerHeavy-v0"].body_mass == {"mid": 28.0}  # the packaged spec stands
    assert "pbvi/SwimmerTorso5-v0" in [t.id for t in shifts_of("pbvi/Swimmer-v0")]
    listing = CliRunner().invoke(app, ["tasks"])
    assert listing.exit_code == 0 and "pbvi/SwimmerTorso5-v0" in listing.output
    assert "pbvi/Swimmer-v0" in listing.output and "pbvi/Humanoid-v0" in listing.output


def test_import_works_with_a_bad_user_task_file(user_tasks):
    import importlib

    (user_tasks / "Syntax.toml").write_text(BAD_USER_FILES["Syntax.toml"][0])
    with pytest.warns(UserWarning, match=re.escape(f"{user_tasks / 'Syntax.toml'}: not valid TOML")):
        importlib.reload(pbvi_bench)
    assert "pbvi/Swimmer-v0" in gym.registry and len(all_tasks()) == len(list(TASKS_DIR.glob("*.toml")))


def test_a_packaged_spec_with_a_bad_value_still_raises(tmp_path, monkeypatch):
    import pbvi_bench.tasks as tasks_module

    folder = tmp_path / "task_specs"
    folder.mkdir()
    (folder / "Bad.toml").write_text(USER_SHIFT.replace("shift_value = 5.0", "shift_value = true"))
    monkeypatch.setattr(tasks_module, "TASKS_DIR", folder)
    all_tasks.cache_clear()
    try:
        with pytest.raises(PbviError, match="Bad.toml: shift_value must be a number, got True"):
            all_tasks()
    finally:
        monkeypatch.undo()
        all_tasks.cache_clear()
