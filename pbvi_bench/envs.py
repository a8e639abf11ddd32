"""Environments: a task spec (plus user changes) -> an edited MuJoCo model -> a stock v5 env.

Bodies are edited with `mujoco.MjSpec`, in this order:

1. `segment_length`: the body's capsule segment is stretched along its axis about the point of
   the segment nearest the body's origin (its joint), so a hinge stays where it is; child bodies
   and the body's other geoms are carried along the stretch, so the chain stays connected. A
   geom with a density keeps it, so its mass follows its volume.
2. `mass_scale`: every geom mass (or density) of the body times the factor.
3. `body_mass`: the body's geoms rescaled so that the body's mass is exactly the given value.

Inertias are computed by MuJoCo from the geometry and the new masses (`inertiafromgeom`).
`make_env(..., inertia="kept")` gives the original code's physics instead: the model is compiled
with the segment lengths alone, then the bodies' masses are set to the edited ones at run time
(`model.body_mass`), so each body keeps the inertia it had before its mass changed.
Gymnasium's HalfCheetah model sets `settotalmass="14"`, which would rescale any edit away; it is
replaced by the equivalent density scale before editing, so unedited masses keep their values.

The edited model is written to a cache folder as XML named by the hash of its content and passed
to the stock v5 environment class as `xml_file`. A task with no changes uses the stock XML file
itself, so it is step-for-step identical to the v5 environment.

Observations: every id keeps its v5 env's `observation_space`, a float64 `Box`, and returns
float64 observations, exactly as the v5 env does (changing the dtype would break the step-for-step
identity). The shipped demonstrations store float32 casts of these observations
(`obs.astype(np.float32)`, exact to float32); compare an env observation with stored ones after
the same cast, or cast the stored ones to float64 to feed them where the space is checked.

Headless rendering: Gymnasium's MuJoCo renderer picks its OpenGL backend from `MUJOCO_GL` when
the first frame is rendered; unset, it tries GLFW first, which fails without a display. So when
an offscreen `render_mode` (`rgb_array`, `depth_array`, `rgbd_tuple`) is requested on Linux with
neither `MUJOCO_GL` nor `DISPLAY`/`WAYLAND_DISPLAY` set, `make_env` sets `MUJOCO_GL` for the
process (see `default_mujoco_gl`): to `egl` when libEGL can be loaded (Mesa's EGL renders on the
CPU without a GPU), else to `osmesa` when libOSMesa can; a `PYOPENGL_PLATFORM` of `egl` or
`osmesa` is followed instead. An explicit `MUJOCO_GL` is never changed. The value is inherited by
worker processes started afterwards; `mujoco.Renderer` (not Gymnasium's) chose its backend when
`mujoco` was imported, so for it set `MUJOCO_GL` before that. On Debian/Ubuntu, EGL needs
`libegl1 libegl-mesa0 libgl1-mesa-dri`, OSMesa `libosmesa6`. `default_mujoco_gl` and the
probes it uses live in `pbvi_bench.rendering`, which the DMC factory uses too; they are importable
from here.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os
import re
import tempfile
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from pbvi_bench.checks import check_choice, check_number
from pbvi_bench.errors import PbviError
from pbvi_bench.protocol import INERTIA
from pbvi_bench.rendering import HEADLESS_GL_LIBRARIES as HEADLESS_GL_LIBRARIES
from pbvi_bench.rendering import OFFSCREEN_RENDER_MODES as OFFSCREEN_RENDER_MODES
from pbvi_bench.rendering import default_mujoco_gl as default_mujoco_gl
from pbvi_bench.rendering import gl_backend_available as gl_backend_available
from pbvi_bench.rendering import headless_gl_backend as headless_gl_backend
from pbvi_bench.tasks import TaskSpec, get_task

CHANGE_KINDS = ("segment_length", "mass_scale", "body_mass")
SEGMENT_GEOM_TYPES = (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER)


def cache_dir() -> Path:
    """Folder of generated model files: `$PBVI_CACHE_DIR`, else a per-user temp folder."""
    folder = os.environ.get("PBVI_CACHE_DIR") or Path(tempfile.gettempdir()) / f"pbvi-bench-{os.getuid()}"
    path = Path(folder) / "models"
    path.mkdir(parents=True, exist_ok=True)
    return path


def base_xml_path(base_env: str) -> Path:
    """Path of the stock XML file of a Gymnasium v5 MuJoCo env."""
    env_cls = gym.envs.registration.load_env_creator(gym.spec(base_env).entry_point)
    default = inspect.signature(env_cls.__init__).parameters["xml_file"].default
    return Path(gym.envs.mujoco.__file__).parent / "assets" / default


def _body_names(spec: mujoco.MjSpec) -> list[str]:
    return [body.name for body in spec.bodies if body.name and body.name != "world" and body.geoms]


def _segment_index(body: mujoco.MjsBody) -> int | None:
    """Index in `body.geoms` of the body's segment: its capsule/cylinder geom named like the
    body, else its longest capsule/cylinder geom; None when there is none or the longest is tied."""
    candidates = [i for i, g in enumerate(body.geoms) if g.type in SEGMENT_GEOM_TYPES]
    named = [i for i in candidates if body.geoms[i].name == body.name]
    if named:
        return named[0]
    if len(candidates) == 1:
        return candidates[0]
    lengths = sorted(((_spec_length(body.geoms[i]), i) for i in candidates), reverse=True)
    if len(lengths) < 2 or math.isclose(lengths[0][0], lengths[1][0]):
        return None
    return lengths[0][1]


def _spec_length(geom: mujoco.MjsGeom) -> float:
    """A capsule/cylinder's segment length as the spec states it (fromto, else 2 x half-length)."""
    if not math.isnan(geom.fromto[0]):
        return float(np.linalg.norm(np.asarray(geom.fromto[3:]) - np.asarray(geom.fromto[:3])))
    return 2.0 * float(geom.size[1])


def validate_changes(base_env: str, changes: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """Check body changes against the base model before MuJoCo compiles anything.

    Args:
        base_env: a stock v5 env id, e.g. `HalfCheetah-v5`.
        changes: `{kind: {body name: value}}` with kinds `segment_length`, `mass_scale`, `body_mass`.

    Returns:
        The same changes as plain `{kind: {body: float}}`, every kind present, bodies sorted.

    Raises:
        PbviError: an unknown kind or body name, a body without a capsule segment, or a value
            that is not a positive finite number; the message names the value and the allowed ones.
    """
    spec = _base_spec(base_env)
    bodies = _body_names(spec)
    segments = [name for name in bodies if _segment_index(spec.body(name)) is not None]
    clean: dict[str, dict[str, float]] = {}
    for kind in changes:
        if kind not in CHANGE_KINDS:
            raise PbviError(f"unknown body change {kind!r}; allowed: {', '.join(CHANGE_KINDS)}")
    for kind in CHANGE_KINDS:
        given = changes.get(kind) or {}
        if not isinstance(given, Mapping):
            raise PbviError(f"{kind} must be a dict of body name -> number, got {given!r}")
        allowed = segments if kind == "segment_length" else bodies
        for body, value in given.items():
            if body not in allowed:
                raise PbviError(
                    f"{kind}: unknown body {body!r} for {base_env}; allowed: {', '.join(allowed)}"
                )
            check_number(f"{kind}[{body!r}]", value, above=0.0)
        clean[kind] = {body: float(given[body]) for body in sorted(given)}
    return clean


@dataclass(frozen=True)
class ModelFamily:
    """Base envs that are not Gymnasium's v5 MuJoCo envs: where their models come from, how their env is built.

    A family registers itself with `register_family` (the DeepMind Control Suite's, `pbvi_bench.dmc`,
    when the package is imported), so this module edits and builds its bodies without importing it.

    Attributes:
        name: the family's name, for messages.
        owns: whether a base env id belongs to the family.
        model: base env -> (its XML text, the files it includes, keyed as the XML names them).
        make: (base env, edited XML or None for the unedited model, **env kwargs) -> the env.
    """

    name: str
    owns: Callable[[str], bool]
    model: Callable[[str], tuple[str, dict[str, bytes]]]
    make: Callable[..., gym.Env]


_FAMILIES: list[ModelFamily] = []


def register_family(family: ModelFamily) -> None:
    """Add a family of base envs (once per name; registering a name again replaces it)."""
    _FAMILIES[:] = [known for known in _FAMILIES if known.name != family.name]
    _FAMILIES.append(family)


def family_of(base_env: str) -> ModelFamily | None:
    """The registered family a base env belongs to; None for a Gymnasium v5 env."""
    return next((family for family in _FAMILIES if family.owns(base_env)), None)


@cache
def _base_spec_xml(base_env: str) -> str:
    family = family_of(base_env)
    if family is not None:
        return family.model(base_env)[0]
    return base_xml_path(base_env).read_text()


def _base_spec(base_env: str) -> mujoco.MjSpec:
    family = family_of(base_env)
    if family is not None:
        xml, include = family.model(base_env)
        return mujoco.MjSpec.from_string(xml, include=include)
    return mujoco.MjSpec.from_string(_base_spec_xml(base_env))


def _remove_settotalmass(spec: mujoco.MjSpec) -> None:
    """Replace `settotalmass` by the density/mass scale it implies, so later edits survive."""
    total = spec.compiler.settotalmass
    if total <= 0:
        return
    spec.compiler.settotalmass = -1
    unscaled = float(spec.compile().body_mass.sum())
    factor = total / unscaled
    for body in spec.bodies:
        _scale_body(body, factor)


def _scale_body(body: mujoco.MjsBody, factor: float) -> None:
    for geom in body.geoms:
        if math.isnan(geom.mass):
            geom.density *= factor
        else:
            geom.mass *= factor
    if body.explicitinertial:
        body.mass *= factor
        body.inertia = body.inertia * factor


def _stretch(
    point: np.ndarray, fixed: np.ndarray, axis: np.ndarray, span: tuple[float, float], factor: float
) -> np.ndarray:
    """Move `point` as the stretch of the segment `span` (along `axis`, about `fixed`) moves it.

    A point over the segment moves with its stretch (its coordinate along the axis times
    `factor`); a point beyond an end keeps its offset from that end; offsets perpendicular to the
    axis are kept.
    """
    along = float(np.dot(point - fixed, axis))
    low, high = span
    moved = min(max(along, low), high) * (factor - 1.0)
    return point + moved * axis


def _rotation(quat: np.ndarray) -> np.ndarray:
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, quat)
    return rotation.reshape(3, 3)


def _set_segment_length(spec: mujoco.MjSpec, body_name: str, length: float) -> None:
    model = spec.compile()
    body = spec.body(body_name)
    index = _segment_index(body)
    geom = body.geoms[index]
    # Compiled geoms of a body keep the spec's order, starting at body_geomadr.
    first = int(model.body(body_name).geomadr[0])
    gid = first + index
    axis = _rotation(model.geom_quat[gid])[:, 2]
    center, half = model.geom_pos[gid].copy(), float(model.geom_size[gid][1])
    ends = (center - half * axis, center + half * axis)
    # The fixed point: the point of the segment nearest the body's first joint (its origin if it
    # has none), so a hinge stays where it is.
    joint = np.asarray(body.joints[0].pos, dtype=float) if body.joints else np.zeros(3)
    t = float(np.clip(np.dot(joint - ends[0], axis), 0.0, 2 * half))
    fixed = ends[0] + t * axis
    span = (-t, 2 * half - t)
    factor = length / (2 * half)

    def move(point: np.ndarray) -> np.ndarray:
        return _stretch(np.asarray(point, dtype=float), fixed, axis, span, factor)

    new_ends = [move(e) for e in ends]
    if math.isnan(geom.fromto[0]):  # defined by pos, orientation and half-length
        geom.pos = (new_ends[0] + new_ends[1]) / 2
        geom.size = [geom.size[0], length / 2, geom.size[2]]
    else:
        geom.fromto = np.concatenate(new_ends)
    stretched = [geom]
    for i, other in enumerate(body.geoms):
        if i == index:
            continue
        if not math.isnan(other.fromto[0]):
            other.fromto = np.concatenate([move(other.fromto[:3]), move(other.fromto[3:])])
            continue
        other.pos = move(other.pos)
        if other.type == mujoco.mjtGeom.mjGEOM_BOX:
            # A box spanning the segment (DMC's swimmer keeps each link's mass in one) is
            # stretched with it.
            box_axes = _rotation(model.geom_quat[first + i])
            for k in range(3):
                aligned = abs(float(np.dot(box_axes[:, k], axis))) > 1 - 1e-9
                if aligned and math.isclose(2 * float(model.geom_size[first + i][k]), 2 * half, rel_tol=1e-9):
                    size = np.array(other.size, dtype=float)
                    size[k] *= factor
                    other.size = size
                    stretched.append(other)
    for part in stretched:
        # A density keeps the mass following the volume; an explicit mass follows the length,
        # as a rod of uniform density would.
        if not math.isnan(part.mass):
            part.mass *= factor
    for child in body.bodies:
        # The child moves with its attachment point (its first joint), not its origin.
        anchor = np.asarray(child.pos, dtype=float)
        if child.joints:
            rotation = _rotation(model.body(child.name).quat if child.name else np.asarray(child.quat))
            anchor = anchor + rotation @ np.asarray(child.joints[0].pos, dtype=float)
        child.pos = np.asarray(child.pos, dtype=float) + (move(anchor) - anchor)


def _edited_spec(base_env: str, changes: Mapping[str, Mapping[str, float]]) -> mujoco.MjSpec:
    spec = _base_spec(base_env)
    _remove_settotalmass(spec)
    for body, length in changes["segment_length"].items():
        _set_segment_length(spec, body, length)
    for body, factor in changes["mass_scale"].items():
        _scale_body(spec.body(body), factor)
    if changes["body_mass"]:
        model = spec.compile()
        for body, mass in changes["body_mass"].items():
            geoms = spec.body(body).geoms
            if len(geoms) == 1 and not spec.body(body).explicitinertial:
                geoms[0].mass = mass  # exact, rather than a rescaled density
            else:
                _scale_body(spec.body(body), mass / float(model.body(body).mass[0]))
    return spec


def model_path(base_env: str, changes: Mapping[str, Any] | None = None) -> Path | None:
    """XML file of the base model with `changes` applied (the stock file when there are none).

    The file is generated once per content hash (base XML, changes, MuJoCo version) and reused.
    An unedited DMC base has no file (None): the suite builds it from its own XML string.
    """
    clean = validate_changes(base_env, changes or {})
    if not any(clean.values()):
        return None if family_of(base_env) is not None else base_xml_path(base_env)
    key = json.dumps({"base": _base_spec_xml(base_env), "changes": clean, "mujoco": mujoco.__version__})
    path = (
        cache_dir()
        / f"{re.sub(r'[^a-z0-9]+', '_', base_env.split('-')[0].lower())}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.xml"
    )
    if not path.exists():
        xml = _edited_spec(base_env, clean).to_xml()
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(xml)
        os.replace(tmp, path)  # atomic: concurrent makers never see a half-written file
    return path


def merge_changes(spec: TaskSpec, **user: Mapping[str, float] | None) -> dict[str, dict[str, float]]:
    """The task's body changes with the user's on top (user values win per body)."""
    merged = spec.changes
    for kind, given in user.items():
        if given is None:
            continue
        if not isinstance(given, Mapping):
            raise PbviError(f"{kind} must be a dict of body name -> number, got {given!r}")
        merged[kind] = {**merged[kind], **given}
    return merged


KNOWN_MUJOCO_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)
"""MuJoCo warnings that building a pbvi env silences: Gymnasium's HalfCheetah XML sets
`settotalmass`, which MuJoCo 4 still applies but calls deprecated, printing it and writing it to
`MUJOCO_LOG.TXT` in the working folder at every load (edited models replace it, see above)."""


def forward_mujoco_warning(message: str) -> None:
    """MuJoCo's warning callback while a pbvi env is built: a known warning is dropped, any other
    becomes a Python `RuntimeWarning` (instead of MuJoCo's print and log file)."""
    if not any(known in message for known in KNOWN_MUJOCO_WARNINGS):
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


@contextmanager
def _mujoco_warnings_forwarded() -> Iterator[None]:
    """`forward_mujoco_warning` as MuJoCo's callback for the block, the previous one restored after."""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(forward_mujoco_warning)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


@_mujoco_warnings_forwarded()
def make_env(
    task_id: str,
    *,
    body_mass: Mapping[str, float] | None = None,
    segment_length: Mapping[str, float] | None = None,
    mass_scale: Mapping[str, float] | None = None,
    inertia: str = "recomputed",
    **env_kwargs: Any,
) -> gym.Env:
    """Entry point of every pbvi id: the task's stock env on the task's edited model.

    A Gymnasium-family task gets its v5 env class with the edited XML file; a DMC task the
    suite's task class on the edited physics behind Shimmy (see `pbvi_bench.dmc`).

    Args:
        task_id: the registered pbvi id (filled in by the registration).
        body_mass: body name -> mass in kg, on top of the task's changes.
        segment_length: body name -> capsule segment length, on top of the task's changes.
        mass_scale: body name -> mass factor, on top of the task's changes.
        inertia: "recomputed" (MuJoCo computes every inertia from the edited bodies) or "kept"
            (the original code's physics: masses written into the compiled model at run time, so
            a body whose mass changed keeps the inertia of its unedited mass; Gymnasium-family
            tasks only). Segment lengths are compiled either way.
        **env_kwargs: other keyword arguments of the v5 env (e.g. `ctrl_cost_weight`, `render_mode`);
            for a DMC task only `render_mode` and `render_kwargs`. An offscreen `render_mode` on a headless Linux machine may set `MUJOCO_GL` for the
            process (see the module docstring and `default_mujoco_gl`).

    Raises:
        PbviError: bad body changes (see `validate_changes`), `xml_file` given, or an unknown
            `inertia` (or "kept" on a DMC task).
    """
    spec = get_task(task_id)
    if "xml_file" in env_kwargs:
        raise PbviError("xml_file cannot be set on a pbvi task; use body_mass, mass_scale or segment_length")
    check_choice("inertia", inertia, INERTIA)
    changes = merge_changes(spec, body_mass=body_mass, segment_length=segment_length, mass_scale=mass_scale)
    family = family_of(spec.base_env)
    if family is not None and inertia == "kept":
        raise PbviError(f"inertia='kept' applies to Gymnasium-family tasks, not {task_id!r} ({family.name})")
    if inertia == "kept" and (changes["body_mass"] or changes["mass_scale"]):
        return _with_masses_at_run_time(spec.base_env, changes, env_kwargs)
    if family is not None:
        path = model_path(spec.base_env, changes)
        return family.make(spec.base_env, None if path is None else path.read_text(), **env_kwargs)
    env_cls = gym.envs.registration.load_env_creator(gym.spec(spec.base_env).entry_point)
    backend = default_mujoco_gl(env_kwargs.get("render_mode"))
    if backend is not None:
        # Read by Gymnasium's renderer when it creates its OpenGL context, at the first render().
        os.environ["MUJOCO_GL"] = backend
    return env_cls(xml_file=str(model_path(spec.base_env, changes)), **env_kwargs)


def _with_masses_at_run_time(
    base_env: str, changes: Mapping[str, Mapping[str, float]], env_kwargs: Mapping[str, Any]
) -> gym.Env:
    """The env compiled with the segment lengths only, its body masses then set to the edited model's."""
    geometry = {**changes, "body_mass": {}, "mass_scale": {}}
    edited = mujoco.MjModel.from_xml_path(str(model_path(base_env, changes)))
    env_cls = gym.envs.registration.load_env_creator(gym.spec(base_env).entry_point)
    env = env_cls(xml_file=str(model_path(base_env, geometry)), **env_kwargs)
    model = env.unwrapped.model
    for body in {*changes["body_mass"], *changes["mass_scale"]}:
        model.body(body).mass[:] = edited.body(body).mass
    return env


@dataclass(frozen=True)
class BodyReport:
    """Compiled mass and segment length of one body (length 0.0 where it has no segment)."""

    name: str
    mass: float
    segment_length: float


def describe_model(model: mujoco.MjModel) -> list[BodyReport]:
    """Masses and segment lengths of every body of a compiled model, read from the model itself.

    A body's segment is chosen as `validate_changes` chooses it: its capsule/cylinder geom named
    like the body, else its longest one.
    """
    segment_types = {int(t) for t in SEGMENT_GEOM_TYPES}
    spec_lengths: dict[str, tuple[bool, float]] = {}
    for gid in range(model.ngeom):
        if int(model.geom_type[gid]) not in segment_types:
            continue
        body = model.body(model.geom_bodyid[gid]).name
        candidate = (model.geom(gid).name == body, 2.0 * float(model.geom_size[gid][1]))
        spec_lengths[body] = max(spec_lengths.get(body, candidate), candidate)
    reports = []
    for bid in range(1, model.nbody):
        name = model.body(bid).name
        reports.append(BodyReport(name, float(model.body_mass[bid]), spec_lengths.get(name, (False, 0.0))[1]))
    return reports
