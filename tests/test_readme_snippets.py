"""The README's "Use it with your tools" snippets, run as written in an empty folder."""

from __future__ import annotations

import contextlib
import io
import os
import re
import runpy
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pbvi_bench.cli import app
from pbvi_bench.leaderboard import read

README = Path(__file__).resolve().parent.parent / "README.md"


def snippet(name: str) -> tuple[str, str]:
    """(language, code) of the fenced block after `<!-- snippet: name -->`."""
    match = re.search(
        re.escape(f"<!-- snippet: {name} -->") + r"\n```(python|bash)\n(.*?)```",
        README.read_text(),
        re.DOTALL,
    )
    assert match, f"README has no snippet {name!r}"
    return match.group(1), match.group(2)


def run_snippet(name: str, folder: Path) -> str:
    """Run a snippet in `folder`: Python with runpy, each `pbvi-bench` line through the CLI; returns stdout."""
    language, code = snippet(name)
    if language == "python":
        path = folder / f"{name}.py"
        path.write_text(code)
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer):
            runpy.run_path(str(path), run_name="__main__")
        return buffer.getvalue()
    outputs = []
    for line in code.strip().splitlines():
        args = shlex.split(line)
        assert args[0] == "pbvi-bench", line
        result = CliRunner().invoke(app, args[1:], catch_exceptions=False)
        assert result.exit_code == 0, (line, result.output)
        outputs.append(result.output)
    return "\n".join(outputs)


def test_every_snippet_in_the_readme_is_tested():
    names = re.findall(r"<!-- snippet: ([\w-]+) -->", README.read_text())
    tested = {
        "sb3",
        "sb3-score",
        "torch-bc",
        "minari-export",
        "minari-load",
        "rliable",
        "rliable-compare",
        "rliable-itself",
    }
    assert set(names) <= tested, set(names) - tested


def test_the_sb3_snippets_train_save_and_score_a_shifted_task_model(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_snippet("sb3", tmp_path)
    assert (tmp_path / "heavy" / "vecnormalize.pkl").exists()
    run_snippet("sb3-score", tmp_path)
    rows = read(tmp_path / "runs" / "leaderboard", "pbvi/SwimmerHeavy-v0")
    [label] = rows["policy"].unique()  # one model, one label with its content hash
    assert re.fullmatch(r"sb3:model\.zip@[0-9a-f]{8}", label)
    assert rows["protocol"].str.contains("actions=deterministic;", regex=False).tolist() == [True, False]
    assert rows["nll_gibbs"].notna().all()  # a PPO model has a Gaussian: scored on NLL too


def test_the_torch_bc_snippet_learns_from_the_aligned_transitions(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    output = run_snippet("torch-bc", tmp_path)
    mse = float(re.search(r"behaviour-cloning MSE ([\d.]+)", output).group(1))
    assert mse < 0.5  # the sampled actions' variance is 1.7 and 2.2 per dimension: a fit does better


def test_the_minari_snippets_export_and_load(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    run_snippet("minari-export", tmp_path)
    output = run_snippet("minari-load", tmp_path)
    assert output.strip() == "10 (1000, 2) (1001, 2)"


def test_the_rliable_snippets_aggregate_and_compare_the_reference_rows(tmp_path, monkeypatch):
    import numpy as np

    monkeypatch.chdir(tmp_path)
    (tmp_path / "leaderboard").symlink_to(README.parent / "leaderboard")
    output = run_snippet("rliable", tmp_path)
    iqm, low, high = map(
        float, re.search(r"IQM over Swimmer's shifts ([\d.]+) \[([\d.]+), ([\d.]+)\]", output).groups()
    )
    assert low < iqm < high
    exported = dict(np.load(tmp_path / "swimmer_shifts.npz"))
    assert exported["dnn default"].shape == (5, 7)  # 5 seeds x the 7 shifts
    compared = run_snippet("rliable-compare", tmp_path)
    assert re.search(r"P\(bvi C3 > dnn default\) = 0\.\d+ \[0\.\d+, 0\.\d+\]", compared)


def test_the_rliable_itself_snippet_gives_our_seed_0_interval(tmp_path, monkeypatch):
    # rliable does not install beside pandas 3; .ci/run runs this in its rliable environment with
    # PBVI_REQUIRE_RLIABLE=1, where a missing rliable is a failure, not a skip
    if os.environ.get("PBVI_REQUIRE_RLIABLE"):
        import rliable  # noqa: F401
    else:
        pytest.importorskip("rliable")
    import numpy as np

    from pbvi_bench import aggregates

    monkeypatch.chdir(tmp_path)
    (tmp_path / "leaderboard").symlink_to(README.parent / "leaderboard")
    ours = run_snippet("rliable", tmp_path)
    _, code = snippet("rliable-itself")
    path = tmp_path / "rliable-itself.py"
    path.write_text(code)
    np.random.seed(12345)  # the snippet's own np.random.seed(0) must be what makes the interval ours
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        namespace = runpy.run_path(str(path), run_name="__main__")
    line = re.compile(r"dnn IQM over Swimmer's shifts [\d.]+ \[[\d.]+, [\d.]+\]")
    assert line.search(buffer.getvalue()).group() == line.search(ours).group()
    scores = dict(np.load(tmp_path / "swimmer_shifts.npz"))["dnn default"]
    interval = aggregates.stratified_bootstrap_ci(scores, aggregates.iqm, seed=0)
    assert (namespace["low"], namespace["high"]) == interval  # exactly, not only to one decimal
