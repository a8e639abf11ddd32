"""Task specs: one TOML file per task, parsed into frozen `TaskSpec` records.

A task is a stock Gymnasium v5 MuJoCo environment or DeepMind Control Suite task plus body changes (absolute masses, mass
factors, segment lengths). `pbvi_bench.envs` turns a spec into a model; `register_all` puts every
spec into Gymnasium's registry.

The packaged specs are in `pbvi_bench/task_specs/` (a bad one is an error); a checkout's own
`tasks/` folder may add tasks: a bad file there is a warning naming the file and the key, and
only that task is left out.
"""

from __future__ import annotations

import json
import re
import tomllib
import warnings
from dataclasses import MISSING, asdict, dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from pbvi_bench.dmc_bases import DMC_BASES, is_dmc
from pbvi_bench.errors import PbviError, unknown_name

TASKS_DIR = Path(__file__).resolve().parent / "task_specs"
USER_TASKS_DIR = Path(__file__).resolve().parent.parent / "tasks"
"""The checkout's task folder: files there that are not packaged specs add tasks (read when it exists)."""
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
        """Parse one task file.

        Raises:
            PbviError: one line naming the file and what is wrong: not TOML, an unknown or
                missing key (the allowed ones listed), a value of the wrong type, or a bad id,
                base env or role.
        """
        try:
            data: dict[str, Any] = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise PbviError(f"{path}: not valid TOML: {error}") from None
        fields = cls.__dataclass_fields__
        unknown = set(data) - set(fields)
        if unknown:
            raise PbviError(f"{path}: unknown keys {sorted(unknown)!r}; allowed: {sorted(fields)}")
        required = [
            name for name, f in fields.items() if f.default is MISSING and f.default_factory is MISSING
        ]
        missing = [name for name in required if name not in data]
        if missing:
            raise PbviError(f"{path}: missing keys {missing!r}; required: {required}")
        for key, value in data.items():
            _check_value(path, key, value, fields[key].type)
        try:
            return cls(**data)
        except PbviError as error:
            raise PbviError(f"{path}: {error}") from None


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_value(path: Path, key: str, value: object, annotation: object) -> None:
    """Refuse a task file value of the wrong type: a string, a number, or a table of body -> number."""
    if annotation in ("str", str) and not isinstance(value, str):
        raise PbviError(f"{path}: {key} must be a string, got {value!r}")
    if annotation in ("float", float) and not _is_number(value):
        raise PbviError(f"{path}: {key} must be a number, got {value!r}")
    if str(annotation).startswith("dict"):
        if not isinstance(value, dict):
            raise PbviError(f"{path}: {key} must be a table of body = number, got {value!r}")
        for body, number in value.items():
            if not _is_number(number):
                raise PbviError(f"{path}: {key}.{body} must be a number, got {number!r}")


@cache
def all_tasks() -> dict[str, TaskSpec]:
    """Every task, keyed by id (read once): the packaged specs, then the checkout's `tasks/` files.

    A bad packaged spec raises. A bad file in `tasks/` (not TOML, an unknown key, a wrong type,
    a `nominal` that is no nominal task, an id defined otherwise already) is a warning naming the
    file and the key, and that task is left out; a file identical to a packaged spec is that spec.
    """
    specs: dict[str, TaskSpec] = {}
    sources: dict[str, Path] = {}
    for path in sorted(TASKS_DIR.glob("*.toml")):
        spec = TaskSpec.from_toml(path)
        if spec.id in specs:
            raise PbviError(f"task id {spec.id!r} is defined twice (second time in {path.name})")
        specs[spec.id], sources[spec.id] = spec, path
    for spec in specs.values():
        _check_nominal(spec, specs, sources[spec.id])
    user = USER_TASKS_DIR if USER_TASKS_DIR.resolve() != TASKS_DIR.resolve() else None
    added: dict[str, TaskSpec] = {}
    for path in sorted(user.glob("*.toml")) if user is not None and user.is_dir() else []:
        try:
            spec = TaskSpec.from_toml(path)
            if spec.id in specs or spec.id in added:
                if specs.get(spec.id) == spec:
                    continue  # a copy of a packaged spec
                raise PbviError(f"{path}: id {spec.id!r} is already defined by {sources[spec.id]}")
        except PbviError as error:
            warnings.warn(f"{error}; this task is not registered", stacklevel=2)
            continue
        added[spec.id], sources[spec.id] = spec, path
    # nominal tasks first, so that a shift of a left-out nominal task is left out too
    for spec in sorted(added.values(), key=lambda t: t.role != "nominal"):
        try:
            _check_nominal(spec, specs, sources[spec.id])
        except PbviError as error:
            warnings.warn(f"{error}; this task is not registered", stacklevel=2)
            continue
        specs[spec.id] = spec
    return specs


def _check_nominal(spec: TaskSpec, specs: dict[str, TaskSpec], path: Path) -> None:
    """A nominal task names itself as `nominal`; a shifted one names a nominal task of `specs`."""
    if spec.role == "nominal":
        if spec.nominal != spec.id:
            raise PbviError(
                f"{path}: nominal {spec.nominal!r} must be the task's own id {spec.id!r} (role nominal)"
            )
        return
    nominals = [t.id for t in specs.values() if t.role == "nominal"]
    if spec.nominal not in nominals:
        raise PbviError(f"{path}: nominal: {unknown_name('nominal task id', spec.nominal, nominals)}")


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
