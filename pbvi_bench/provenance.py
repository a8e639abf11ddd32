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
    import torch  # lazy: slow to import, and only collection records it

    return {
        "architecture": platform.machine(),
        "processor": _cpu_model(),
        "torch_cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
        "torch_threads": str(torch.get_num_threads()),
    }


def _cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what `platform` knows, else `unknown`."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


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
