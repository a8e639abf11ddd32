"""Ctrl-C stops the test run itself at the first press, even inside a test that invokes the CLI."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_pytest_options() -> list[str]:
    """The options of the README's test command's pytest (its workers), so the run stands for it."""
    lines = (ROOT / "README.md").read_text().splitlines()
    command = lines[lines.index("<!-- test-command -->") + 1]
    options = shlex.split(command.rpartition("&& pytest")[2])
    assert "-n" in options, command  # the README's run is the parallel one this test stands for
    return options


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["one process", "the README's workers"])
def test_one_ctrl_c_stops_a_pytest_run_of_the_cli_tests(workers):
    # the CLI tests run typer commands in-process: a command that caught KeyboardInterrupt would
    # swallow the first Ctrl-C (seen in one process; with workers the controller stops them all).
    # The run stands for one in a terminal: its own process group, the default SIGINT disposition
    # (a script's `cmd &` would pass an ignored one).
    options = readme_pytest_options() if workers == "the README's workers" else []
    command = [sys.executable, "-m", "pytest", *options, "-v", "-p", "no:cacheprovider", "tests/test_cli.py"]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    assert process.stdout is not None
    deadline = time.monotonic() + 300  # bounds a hang only: the test waits for the first passed tests
    seen = ""
    while "PASSED" not in seen and process.poll() is None and time.monotonic() < deadline:
        seen += process.stdout.read(1)
    assert process.poll() is None, seen + process.stdout.read()
    os.killpg(process.pid, signal.SIGINT)  # what the terminal sends on Ctrl-C
    output = seen + process.communicate(timeout=120)[0]
    assert process.returncode == 2, output  # pytest's "interrupted": the first press ended the session
    assert "KeyboardInterrupt" in output
