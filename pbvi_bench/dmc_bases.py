"""The DeepMind Control Suite bases pbvi tasks can modify: suite domain, task class, time limit.

Plain data, importing nothing of the package: `pbvi_bench.tasks` reads it to validate a spec and
to register an id's episode length, `pbvi_bench.dmc` to build an env (and re-exports every name
here). The env factory itself, with dm_control and Shimmy, is in `pbvi_bench.dmc`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DmcBase:
    """One suite domain and task that pbvi tasks can modify.

    Attributes:
        domain: suite domain, e.g. `cheetah`.
        task: suite task name, e.g. `run`.
        model_args: positional arguments of the domain's `get_model_and_assets` (swimmer: links).
        task_class: the domain's task class, built with `random=None` (seeded at reset).
        time_limit: seconds per episode, as the suite's loader passes it.
        control_timestep: seconds per control step as the loader passes it (None: one physics step).
        max_episode_steps: control steps per episode (time limit / control timestep).
        observation_keys: the suite's observation keys in the flattened order (sorted).
    """

    domain: str
    task: str
    model_args: tuple[int, ...]
    task_class: str
    time_limit: float
    control_timestep: float | None
    max_episode_steps: int
    observation_keys: tuple[str, ...]

    @property
    def suite_id(self) -> str:
        """`domain-task`, as Shimmy names the env (`dm_control/<suite_id>-v0`)."""
        return f"{self.domain}-{self.task}"


DMC_BASES: dict[str, DmcBase] = {
    # cheetah.run(): physics timestep 0.01, time limit 10 s, no control_timestep.
    "dm_control/cheetah-run-v0": DmcBase(
        "cheetah", "run", (), "Cheetah", 10.0, None, 1000, ("position", "velocity")
    ),
    # swimmer.swimmer6(): 6 links, time limit 30 s, control timestep 0.03 s (15 physics steps).
    "dm_control/swimmer-swimmer6-v0": DmcBase(
        "swimmer", "swimmer6", (6,), "Swimmer", 30.0, 0.03, 1000, ("body_velocities", "joints", "to_target")
    ),
}
OBSERVATION_KEYS = {name: base.observation_keys for name, base in DMC_BASES.items()}


def is_dmc(base_env: str) -> bool:
    """Whether `base_env` names a DeepMind Control Suite base."""
    return base_env in DMC_BASES
