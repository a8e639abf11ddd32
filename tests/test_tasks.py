"""Task specs: files parse, ids follow the grammar, ladders are graded, specs round-trip."""

from __future__ import annotations

import gymnasium as gym
import pytest

import pbvi_bench  # noqa: F401
from pbvi_bench.errors import PbviError, UnknownNameError
from pbvi_bench.tasks import TASKS_DIR, TaskSpec, all_tasks, get_task, shifts_of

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
