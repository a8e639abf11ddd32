"""CLI: each subcommand is a thin wrapper, tested through typer's CliRunner."""

from __future__ import annotations

import re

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


def _rows(policy: str, env: str, values: list[float]) -> list[dict]:
    return [{"run_id": f"r-{policy}", "task": "pbvi/Swimmer-v0", "env": env, "policy": policy, "config": "default",
             "config_hash": "h", "protocol_hash": "p", "seed": s, "return_mean": v} for s, v in enumerate(values)]  # fmt: skip


def test_leaderboard_ranks_your_rows_against_the_reference_and_filters_envs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    missing = runner.invoke(app, ["leaderboard"])
    assert missing.exit_code == 2 and "'runs/leaderboard' does not exist" in missing.output
    append_rows("runs/leaderboard", "pbvi/Swimmer-v0", _rows("mine", "pbvi/Swimmer-v0", [9.0, 11.0]))
    append_rows("runs/leaderboard", "pbvi/Swimmer-v0", _rows("mine", "pbvi/SwimmerHeavy-v0", [1.0, 2.0]))
    append_rows("ref", "pbvi/Swimmer-v0", _rows("dnn", "pbvi/Swimmer-v0", [1.0, 3.0]))
    result = runner.invoke(
        app, ["leaderboard", "--against", "ref", "--leaderboard", "runs/leaderboard", "--env", "pbvi/Swimmer-v0",
              "--format", "csv"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].startswith("source,task,env,policy")
    assert [line.split(",")[0] for line in lines[1:]] == ["runs/leaderboard", "reference:ref"]
    default = runner.invoke(
        app, ["leaderboard", "--against", "ref", "--env", "pbvi/Swimmer-v0", "--format", "csv"]
    )
    assert [line.split(",")[0] for line in default.output.splitlines()[1:]] == [
        "runs/leaderboard",
        "reference:ref",
    ]
    bad_env = runner.invoke(app, ["leaderboard", "--env", "pbvi/SwimmerHeavy"])
    assert bad_env.exit_code == 2 and "Did you mean 'pbvi/SwimmerHeavy-v0'" in bad_env.output


def test_leaderboard_migrate_rewrites_an_old_file(tmp_path):
    from pbvi_bench.leaderboard import SCHEMA_VERSION, SCHEMAS

    header = SCHEMAS[1]
    cells = {"run_id": "r", "task": "pbvi/Swimmer-v0", "env": "pbvi/Swimmer-v0", "policy": "dnn", "seed": "0",
             "episodes": "10", "return_mean": "1.5", "config_hash": "h"}  # fmt: skip
    path = tmp_path / "Swimmer-v0.csv"
    path.write_text(",".join(header) + "\n" + ",".join(cells.get(c, "") for c in header) + "\n")
    result = runner.invoke(app, ["leaderboard", "--migrate", "--leaderboard", str(tmp_path)])
    assert result.exit_code == 0 and f"schema 1 -> {SCHEMA_VERSION}" in result.output
    assert path.read_text().startswith("schema_version,")
    again = runner.invoke(app, ["leaderboard", "--migrate", "--leaderboard", str(tmp_path)])
    assert again.exit_code == 0 and again.output == ""


def test_messages_keep_their_brackets():
    import contextlib
    import io

    from pbvi_bench.cli import fail
    from pbvi_bench.errors import PbviError

    buffer = io.StringIO()
    with contextlib.redirect_stderr(buffer):
        fail(PbviError("protocol train[epochs=30] differs"))
    assert "train[epochs=30]" in buffer.getvalue()


def test_version_prints_the_package_version():
    import pbvi_bench

    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == f"pbvi-bench {pbvi_bench.__version__}"


def test_help_shows_conventional_metavars():
    for command in (["run"], ["sweep"], ["datasets", "collect"], []):
        result = runner.invoke(app, [*command, "--help"])
        assert result.exit_code == 0, result.output
        for typer_style in ("<str>", "<int>", "<bool>", "<path>", "<list[str]>"):
            assert typer_style not in result.output, (command, typer_style)
    run_help = runner.invoke(app, ["run", "--help"]).output
    rows = (re.match(r"^│\s*\*?\s*(--[\w-]+)", line) for line in run_help.splitlines())
    lines = {row[1]: row.string for row in rows if row}
    assert " TEXT " in lines["--task"] and " INTEGER " in lines["--episodes"] and " PATH " in lines["--out"]
    assert " TEXT " in lines["--set"]
    for flag in ("--quick", "--help"):
        assert not {"TEXT", "INTEGER", "BOOLEAN"} & set(lines[flag].split()), lines[flag]
