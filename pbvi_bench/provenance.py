"""Versions and commit recorded with every result, so a number can be traced to its code."""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from pathlib import Path

RECORDED_PACKAGES = ("pbvi-bench", "gymnasium", "mujoco", "torch", "stable-baselines3", "numpy", "pandas")


def package_versions() -> dict[str, str]:
    """Installed versions of the packages that determine pbvi-bench's numbers, plus Python's."""
    versions = {"python": platform.python_version()}
    for name in RECORDED_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def machine() -> dict[str, str]:
    """The CPU and the torch threads that computed a result: its floating point, and with it a
    chaotic episode, can differ on another CPU or thread count under the same package versions."""
    import torch  # lazy: slow to import, and only collection and scoring record it

    return {
        "architecture": platform.machine(),
        "processor": _cpu_model(),
        "cpu": cpu_identity(),
        "torch_cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
        "torch_threads": str(torch.get_num_threads()),
    }


def machine_text() -> str:
    """`machine()` on one line, as a leaderboard row records it, e.g. `x86_64; AMD EPYC;
    AuthenticAMD family 26 model 2; AVX512; 1 torch thread`."""
    info = machine()
    threads = info["torch_threads"]
    return (
        f"{info['architecture']}; {info['processor']}; {info['cpu']}; {info['torch_cpu_capability']}; "
        f"{threads} torch thread{'' if threads == '1' else 's'}"
    )


def cpu_identity() -> str:
    """The CPU's vendor, family and model (Linux's /proc/cpuinfo), else what `platform` knows.

    Two CPUs with one model name and one torch kernel set can still round apart (a virtual
    machine may name every generation `AMD EPYC`); the family and model tell them apart.
    """
    fields = _cpuinfo()
    if "vendor_id" in fields:
        return (
            f"{fields['vendor_id']} family {fields.get('cpu family', '?')} model {fields.get('model', '?')}"
        )
    return platform.processor() or platform.machine() or "unknown"


def _cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what `platform` knows, else `unknown`."""
    return _cpuinfo().get("model name") or platform.processor() or "unknown"


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields in /proc/cpuinfo (keys lower-case); {} where there is none."""
    fields: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return fields
    for line in text.splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip().lower(), value.strip())
    return fields


# What decides a row's numbers. Results (`leaderboard/`) are left out: a sweep rewrites them
# while it runs, and counting them would mark every row after the first as `+dirty`.
SOURCE_PATHS = ("pbvi_bench", "tasks", "baselines", "pyproject.toml")


def git_commit(root: Path | None = None) -> str:
    """The commit of the pbvi-bench checkout, or `unknown` outside a git checkout.

    `+dirty` is appended when the code, task specs, configs or packaged data (`SOURCE_PATHS`)
    differ from that commit; changes elsewhere (leaderboard results) do not count.
    """
    root = root or Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *SOURCE_PATHS],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def committed_bytes(path: Path, root: Path | None = None) -> bytes | None:
    """The bytes of `path` as the checkout's HEAD holds them; None when HEAD has no such file.

    Args:
        path: a file inside the checkout (a symlinked folder is resolved).
        root: a folder of the checkout (default: the package's).

    Returns:
        The committed bytes, or None (also outside a git checkout: `git_commit` is then `unknown`).
    """
    root = root or Path(__file__).resolve().parent.parent
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        relative = Path(path).resolve().relative_to(Path(top).resolve()).as_posix()
        return subprocess.run(
            ["git", "show", f"HEAD:{relative}"], cwd=root, capture_output=True, check=True, timeout=10
        ).stdout
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
