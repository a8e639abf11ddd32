"""The `pbvi-bench run` command that reproduces a method's rows, built from the rows' own columns."""

from __future__ import annotations

import shlex

from pbvi_bench.errors import PbviError
from pbvi_bench.protocol import DEFAULT_EPISODES, fields, named_loss
from pbvi_bench.site.methods import Method
from pbvi_bench.tasks import shifts_of

__all__ = ["reproduce_command"]


def _shifts_option(task: str, envs: tuple[str, ...]) -> list[str]:
    """`--shifts` for the evaluated envs: nothing for the task's default family, else `none` or the list."""
    shifted = [env for env in envs if env != task]
    try:
        default = {spec.id for spec in shifts_of(task)}
    except PbviError:
        default = None  # a task this install does not register: name its envs
    if default is not None and set(shifted) == default:
        return []
    return ["--shifts", ",".join(shifted) if shifted else "none"]


def reproduce_command(method: Method) -> str:
    """The shell command that reruns a method: task, policy, config, overrides, seeds and protocol options.

    Built from the rows' `task`, `policy`, `config`, `overrides`, `seed` and evaluated envs, and
    from the `protocol` text: `--quick`, `--episodes`, `--loss`, `--monte-carlo`,
    `--certify-episodes` and `--perturbed-certificate` where they differ from the defaults.
    Values are shell-quoted.

    Returns:
        e.g. `pbvi-bench run --task pbvi/Swimmer-v0 --policy bvi --config C1 --set epochs=300 --seeds 0,1,2`.
    """
    parts = fields(method.protocol)
    words = ["pbvi-bench", "run", "--task", method.task, "--policy", method.policy]
    if method.config != "default":
        words += ["--config", method.config]
    if "quick" in parts:
        words.append("--quick")
    elif method.overrides:
        # a --quick run's overrides are what --quick sets; others are --set values
        for item in method.overrides.split(";"):
            words += ["--set", item]
    words += ["--seeds", ",".join(str(seed) for seed in method.seeds)]
    if parts.get("episodes", str(DEFAULT_EPISODES)) != str(DEFAULT_EPISODES) and "quick" not in parts:
        words += ["--episodes", parts["episodes"]]
    words += _shifts_option(method.task, method.envs)
    loss = named_loss(parts.get("loss", ""))
    if loss not in (None, "default"):
        words += ["--loss", loss]
    if parts.get("monte_carlo", "kl") != "kl":
        words += ["--monte-carlo", parts["monte_carlo"]]
    for option in ("certify_episodes", "perturbed_certificate"):
        if parts.get(option, "0") != "0":
            words += [f"--{option.replace('_', '-')}", parts[option]]
    command = " ".join(shlex.quote(word) for word in words)
    if loss is None and "loss" in parts:
        command += f"  # the bounded loss {parts['loss']} has no --loss name"
    return command
