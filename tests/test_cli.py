"""CLI: each subcommand is a thin wrapper, tested through typer's CliRunner."""

from __future__ import annotations

from typer.testing import CliRunner

from pbvi_bench import datasets
from pbvi_bench.cli import app
from pbvi_bench.leaderboard import append_rows

runner = CliRunner()


def test_tasks_lists_every_id_with_its_changes():
    result = runner.invoke(app, ["tasks"])
    assert result.exit_code == 0
    for task_id in (
        "pbvi/Swimmer-v0",
        "pbvi/SwimmerHeavy-v0",
        "pbvi/HalfCheetahLight-v0",
        "pbvi/Humanoid-v0",
    ):
        assert task_id in result.output
    assert "body_mass: mid=28" in result.output


def test_tasks_show_prints_compiled_bodies():
    result = runner.invoke(app, ["tasks", "--show", "pbvi/SwimmerHeavy-v0"])
    assert result.exit_code == 0
    assert "129.852496" in result.output and "28.000000" in result.output and "4.000000" in result.output


def test_unknown_task_lists_the_known_ones():
    result = runner.invoke(app, ["tasks", "--show", "pbvi/Swimer-v0"])
    assert result.exit_code == 2
    assert "Did you mean 'pbvi/Swimmer-v0'" in result.output and "pbvi/HalfCheetah-v0" in result.output


def test_datasets_list_path_and_verify():
    listing = runner.invoke(app, ["datasets", "list"])
    assert listing.exit_code == 0 and "pbvi/swimmer/expert-v0" in listing.output
    path = runner.invoke(app, ["datasets", "path"])
    assert path.output.strip() == str(datasets.data_dir())
    verify = runner.invoke(app, ["datasets", "verify"])
    assert verify.exit_code == 0
    assert f"{len(datasets.list())} files verified" in verify.output


def test_datasets_collect_refuses_a_task_without_expert(tmp_path):
    result = runner.invoke(
        app, ["datasets", "collect", "--task", "pbvi/SwimmerTorso2-v0", "--out", str(tmp_path)]
    )
    assert result.exit_code == 2 and "ladder task" in result.output


def test_experts_list_shows_committed_experts():
    result = runner.invoke(app, ["experts", "list"])
    assert result.exit_code == 0 and "pbvi/Swimmer-v0" in result.output and "PPO" in result.output


def test_leaderboard_formats(tmp_path):
    rows = [{"run_id": "r", "task": "pbvi/Swimmer-v0", "env": "pbvi/Swimmer-v0", "policy": p, "config": "default",
             "config_hash": "h", "seed": s, "return_mean": v} for p, s, v in [("dnn", 0, 1.0), ("dnn", 1, 3.0), ("bvi", 0, 5.0)]]  # fmt: skip
    append_rows(tmp_path, "pbvi/Swimmer-v0", rows)
    table = runner.invoke(app, ["leaderboard", "--leaderboard", str(tmp_path)])
    assert table.exit_code == 0 and "bvi" in table.output
    markdown = runner.invoke(app, ["leaderboard", "--leaderboard", str(tmp_path), "--format", "markdown"])
    assert "| task | env | policy |" in markdown.output
    csv = runner.invoke(
        app, ["leaderboard", "--leaderboard", str(tmp_path), "--format", "csv", "--task", "pbvi/Swimmer-v0"]
    )
    assert csv.output.splitlines()[0].startswith(
        "task,env,policy,config,overrides,config_hash,protocol_hash,seeds,n,mean"
    )
    assert len(csv.output.splitlines()) == 3
    bad = runner.invoke(app, ["leaderboard", "--leaderboard", str(tmp_path), "--metric", "reward"])
    assert bad.exit_code == 2 and "unknown metric 'reward'" in bad.output
    missing = runner.invoke(app, ["leaderboard", "--leaderboard", str(tmp_path), "--task", "pbvi/Hopper-v0"])
    assert missing.exit_code == 2 and "pbvi/Swimmer-v0" in missing.output
