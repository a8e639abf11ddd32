"""Task specs: one TOML file per task under `tasks/`, parsed into frozen `TaskSpec` records.

A task is a stock Gymnasium v5 MuJoCo environment or DeepMind Control Suite task plus body changes (absolute masses, mass
factors, segment lengths). `pbvi_bench.envs` turns a spec into a model; `register_all` puts every
spec into Gymnasium's registry.
"""

from __future__ import annotations

import json
import re
import tomllib
from dataclasses import asdict, dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from pbvi_bench.dmc_bases import DMC_BASES, is_dmc
from pbvi_bench.errors import PbviError, unknown_name

TASKS_DIR = Path(__file__).resolve().parent / "task_specs"
GYMNASIUM_BASE_ENVS = ("Swimmer-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5")
# DeepMind Control Suite bases are named as Shimmy registers them, e.g. `dm_control/cheetah-run-v0`.
BASE_ENVS = GYMNASIUM_BASE_ENVS + tuple(DMC_BASES)
ROLES = ("nominal", "paper-shift", "ladder")
ID_PATTERN = re.compile(r"^pbvi/(?P<name>[A-Za-z][\w.-]*)-v(?P<version>\d+)$")


@dataclass(frozen=True)
class TaskSpec:
    """One registered task.

    Attributes:
        id: Gymnasium id, `pbvi/<Name>-v<N>`.
        base_env: the stock env it modifies: a Gymnasium v5 id, e.g. `Swimmer-v5`, or a
            DeepMind Control Suite task as Shimmy names it, e.g. `dm_control/cheetah-run-v0`.
        family: lower-case family name shared by a nominal task and its shifts, e.g. `swimmer`.
        role: `nominal`, `paper-shift` (a modified task of the paper) or `ladder` (a graded shift).
        nominal: id of the nominal task this one shifts (itself for a nominal task).
        description: one line.
        source: where the task comes from (paper table, original code, ours).
        shift_axis: what the ladder varies, e.g. `torso length` (empty for nominal tasks).
        shift_value: the shift's value on that axis (1.0 for nominal tasks).
        body_mass: body name -> mass in kg, applied last.
        mass_scale: body name -> factor on the body's mass (and inertia).
        segment_length: body name -> length of the body's capsule segment, applied first.
    """

    id: str
    base_env: str
    family: str
    role: str
    nominal: str
    description: str
    source: str
    shift_axis: str = ""
    shift_value: float = 1.0
    body_mass: dict[str, float] = field(default_factory=dict)
    mass_scale: dict[str, float] = field(default_factory=dict)
    segment_length: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not ID_PATTERN.match(self.id):
            raise PbviError(f"task id {self.id!r} does not match 'pbvi/<Name>-v<N>'")
        if self.base_env not in BASE_ENVS:
            raise unknown_name("base env", self.base_env, BASE_ENVS)
        if self.role not in ROLES:
            raise unknown_name("task role", self.role, ROLES)

    @property
    def changes(self) -> dict[str, dict[str, float]]:
        """The body changes as keyword arguments of `pbvi_bench.envs.build_model`."""
        return {
            "segment_length": dict(self.segment_length),
            "mass_scale": dict(self.mass_scale),
            "body_mass": dict(self.body_mass),
        }

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> TaskSpec:
        return cls(**json.loads(text))

    @classmethod
    def from_toml(cls, path: Path) -> TaskSpec:
        """Parse one task file; unknown keys are an error that lists the allowed ones."""
        data: dict[str, Any] = tomllib.loads(path.read_text())
        allowed = set(cls.__dataclass_fields__)
        unknown = set(data) - allowed
        if unknown:
            raise PbviError(f"{path.name}: unknown keys {sorted(unknown)!r}; allowed: {sorted(allowed)}")
        return cls(**data)


@cache
def all_tasks() -> dict[str, TaskSpec]:
    """Every task in `tasks/`, keyed by id (read once; the files are package data)."""
    specs = {}
    for path in sorted(TASKS_DIR.glob("*.toml")):
        spec = TaskSpec.from_toml(path)
        if spec.id in specs:
            raise PbviError(f"task id {spec.id!r} is defined twice (second time in {path.name})")
        specs[spec.id] = spec
    return specs


def get_task(task_id: str) -> TaskSpec:
    """The spec of `task_id`; an unknown id raises an error listing the known ones."""
    tasks = all_tasks()
    if task_id not in tasks:
        raise unknown_name("task id", task_id, tasks)
    return tasks[task_id]


def shifts_of(task_id: str) -> list[TaskSpec]:
    """The paper-shift and ladder tasks of a nominal task, the paper's first, then by shift value."""
    nominal = get_task(task_id)
    shifted = [t for t in all_tasks().values() if t.nominal == nominal.id and t.id != nominal.id]
    return sorted(shifted, key=lambda t: (t.role != "paper-shift", t.shift_axis, t.shift_value, t.id))


def reward_threshold(spec: TaskSpec) -> float | None:
    """The `reward_threshold` registered for a task: its base v5 env's for a nominal task, else None.

    A nominal task is its base env step for step, so Gymnasium's threshold (read from Gymnasium's
    registry, e.g. 360 for `Swimmer-v5`; None where v5 defines none, as for `Walker2d-v5`) means
    the same thing there. A paper-shift or ladder task has a different body, and a threshold of
    the nominal body says nothing about what return "solves" it (a heavier swimmer may never reach
    it, a lighter cheetah may pass it easily), so those ids register None. The Control Suite
    defines no thresholds, so DMC ids register None.
    """
    import gymnasium as gym  # lazy: reading task specs (e.g. for the data store) needs no Gymnasium

    if spec.role != "nominal" or is_dmc(spec.base_env):
        return None
    return gym.spec(spec.base_env).reward_threshold


def max_episode_steps(spec: TaskSpec) -> int | None:
    """Steps per episode: the base v5 env's limit, or a DMC base's time limit in control steps."""
    import gymnasium as gym

    if is_dmc(spec.base_env):
        return DMC_BASES[spec.base_env].max_episode_steps
    return gym.spec(spec.base_env).max_episode_steps


def register_all() -> None:
    """Register every task with Gymnasium (idempotent); `import pbvi_bench` calls it.

    Each id gets its base env's `max_episode_steps` (see `max_episode_steps`) and, for nominal ids,
    its `reward_threshold` (see `reward_threshold`), read at registration.

    Registration lives in the importing process only. A worker started with the `spawn` method
    (the default on macOS and Windows; `SubprocVecEnv(start_method="spawn")`,
    `multiprocessing.get_context("spawn")`, `AsyncVectorEnv(context="spawn")`) is a fresh
    interpreter that has not imported pbvi_bench, so `gymnasium.make("pbvi/Swimmer-v0")` there
    raises `gymnasium.error.NamespaceNotFound` (the parent often sees only a broken pipe or
    `ConnectionResetError`). Give such workers the module-prefixed id,
    `gymnasium.make("pbvi_bench:pbvi/Swimmer-v0")`: Gymnasium imports `pbvi_bench` (and so
    registers every id) before it looks the id up. `gymnasium.make_vec` hands its workers the
    spec itself, whose entry point imports pbvi_bench, so it works with either form. pbvi-bench
    cannot give a clearer error in such a worker: the error is raised by Gymnasium before any
    code of ours runs there (Gymnasium >= 1.0 has no plug-in entry point that would import us).
    """
    import gymnasium as gym  # lazy: reading task specs (e.g. for the data store) needs no Gymnasium

    for spec in all_tasks().values():
        if spec.id in gym.registry:
            continue
        gym.register(
            id=spec.id,
            entry_point="pbvi_bench.envs:make_env",
            reward_threshold=reward_threshold(spec),
            max_episode_steps=max_episode_steps(spec),
            kwargs={"task_id": spec.id},
        )
