"""DeepMind Control Suite bases: the suite's own XML, task class and time limit, behind Shimmy.

A DMC task of pbvi-bench is a suite domain's model (`suite.<domain>.get_model_and_assets()`),
edited by the same MjSpec code as the Gymnasium family (`pbvi_bench.envs`), with the suite's own
task class (`cheetah.Cheetah`, `swimmer.Swimmer`) on the edited physics: rewards, observations,
initial-state randomisation and time limits are the suite's. A nominal task uses the suite's XML
string itself, so it is step-for-step `dm_control.suite.load(domain, task)`.

The dm_env environment is exposed to Gymnasium by Shimmy's `DmControlCompatibilityV0` with its
observation flattened (`pbvi_bench.dmc_wrapper.FlatDmControlEnv`): a float64 `Box` whose entries
are the suite's observation arrays concatenated in the *sorted* order of their keys (the order of
Gymnasium's `Dict` space and `FlattenObservation`), each flattened in C order. `OBSERVATION_KEYS` lists that order per base; e.g. cheetah-run:
`position` (8), `velocity` (9); swimmer6: `body_velocities` (18), `joints` (5), `to_target` (2).
`reset(seed=s)` seeds the task's `random` with `np.random.RandomState(s)`, exactly as
`suite.load(domain, task, task_kwargs={"random": s})` does.

dm_control chooses its OpenGL backend once, when its renderer is first imported. On a headless
Linux machine `make_dmc_env` sets `MUJOCO_GL` before that import, by the same rule as the
Gymnasium family's offscreen render modes (`pbvi_bench.rendering.default_mujoco_gl`), so
`render_mode="rgb_array"` works without a display.

dm-control and Shimmy are the optional `dmc` extra (`pip install 'pbvi-bench[dmc]'`): this module
imports them only when a DMC env or model is built, so `import pbvi_bench` registers every id
without them, and building a DMC task without them raises a `PbviError` naming the extra
(`MISSING_DMC`).

The table of bases (`DmcBase`, `DMC_BASES`, `OBSERVATION_KEYS`, `is_dmc`) lives in
`pbvi_bench.dmc_bases`, which imports nothing of the package, so that `pbvi_bench.tasks` can
validate a spec without importing this module; the names are importable from here too.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache
from typing import TYPE_CHECKING, Any

from pbvi_bench.dmc_bases import DMC_BASES as DMC_BASES
from pbvi_bench.dmc_bases import OBSERVATION_KEYS as OBSERVATION_KEYS
from pbvi_bench.dmc_bases import DmcBase as DmcBase
from pbvi_bench.dmc_bases import is_dmc as is_dmc
from pbvi_bench.envs import ModelFamily, register_family
from pbvi_bench.errors import PbviError
from pbvi_bench.rendering import default_mujoco_gl

if TYPE_CHECKING:
    from pbvi_bench.dmc_wrapper import FlatDmControlEnv

RENDER_MODES = ("rgb_array", "depth_array")
ENV_KWARGS = ("render_mode", "render_kwargs")
# The top-level modules of the `dmc` extra's distributions (dm-control brings dm-env).
DMC_MODULES = ("dm_control", "dm_env", "shimmy")
MISSING_DMC = "the DeepMind Control Suite tasks need dm-control and Shimmy: pip install 'pbvi-bench[dmc]'"


@contextmanager
def _dmc_extra() -> Iterator[None]:
    """Turn a missing module of the `dmc` extra, imported inside the block, into `PbviError(MISSING_DMC)`.

    Any other import error (a dependency of dm-control that is broken, not absent) propagates.
    """
    try:
        yield
    except ModuleNotFoundError as error:
        if (error.name or "").partition(".")[0] not in DMC_MODULES:
            raise
        raise PbviError(MISSING_DMC) from None


def _set_headless_gl() -> None:
    backend = default_mujoco_gl("rgb_array")
    if backend is not None:
        os.environ["MUJOCO_GL"] = backend


def _domain(base: DmcBase) -> Any:
    _set_headless_gl()
    with _dmc_extra():
        from dm_control import suite

    return getattr(suite, base.domain)


@cache
def suite_model(base_env: str) -> tuple[str, dict[str, bytes]]:
    """The suite's XML text of a base and the files it includes (keys as the XML names them).

    Raises:
        PbviError: dm-control is not installed (`MISSING_DMC`).
    """
    base = DMC_BASES[base_env]
    xml, assets = _domain(base).get_model_and_assets(*base.model_args)
    return xml.decode() if isinstance(xml, bytes) else xml, dict(assets)


def make_dmc_env(base_env: str, xml: str | None, **env_kwargs: Any) -> FlatDmControlEnv:
    """A Gymnasium env of a DMC base on `xml` (None: the suite's own XML, unedited).

    Args:
        base_env: a key of `DMC_BASES`.
        xml: an edited model from `pbvi_bench.envs` (includes already inlined), or None.
        **env_kwargs: `render_mode` (`rgb_array` or `depth_array`) and `render_kwargs` (`width`,
            `height`, `camera_id`, passed to `physics.render`).

    Raises:
        PbviError: an unknown keyword or render mode, or dm-control or Shimmy is not installed.
    """
    unknown = sorted(set(env_kwargs) - set(ENV_KWARGS))
    if unknown:
        raise PbviError(
            f"unknown keyword {unknown[0]!r} for a DMC task ({base_env}); allowed: "
            f"{', '.join(ENV_KWARGS)}, body_mass, mass_scale, segment_length"
        )
    render_mode = env_kwargs.get("render_mode")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise PbviError(
            f"render_mode {render_mode!r} is not available on a DMC task; allowed: {', '.join(RENDER_MODES)}"
        )
    base = DMC_BASES[base_env]
    domain = _domain(base)  # sets MUJOCO_GL first: dm_control picks its backend when imported
    with _dmc_extra():
        from dm_control.rl import control

        from pbvi_bench.dmc_wrapper import FlatDmControlEnv

    suite_xml, assets = suite_model(base_env)
    physics = domain.Physics.from_xml_string(suite_xml if xml is None else xml, assets=assets)
    task = getattr(domain, base.task_class)(random=None)
    timing = {} if base.control_timestep is None else {"control_timestep": base.control_timestep}
    environment = control.Environment(physics, task, time_limit=base.time_limit, **timing)
    return FlatDmControlEnv(
        environment,
        base.observation_keys,
        render_mode=render_mode,
        render_kwargs=dict(env_kwargs.get("render_kwargs") or {}),
    )


register_family(ModelFamily(name="DMC", owns=is_dmc, model=suite_model, make=make_dmc_env))
