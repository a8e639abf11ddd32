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


def _protocol_rows(policy: str, protocol_hash: str, protocol: str, values: list[float]) -> list[dict]:
    return [{**row, "protocol_hash": protocol_hash, "protocol": protocol, "config": "f-quad-prior-30-refit-qlr4"}
            for row in _rows(policy, "pbvi/SwimmerLongTorso-v0", values)]  # fmt: skip


def _table_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if not line.startswith(("protocol ", "source: "))]


def test_leaderboard_tables_rank_each_protocol_apart_and_fit_80_columns(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    append_rows("runs/leaderboard", "pbvi/Swimmer-v0", _protocol_rows("mine", "p2", "train[config];episodes=2", [-123.456789, -98.7654321]))  # fmt: skip
    append_rows("ref", "pbvi/Swimmer-v0", _protocol_rows("dnn", "pfull", "train[config];episodes=100", [359.123456, 358.98765]))  # fmt: skip
    append_rows("ref", "pbvi/Swimmer-v0", _protocol_rows("bvi", "p300", "train[epochs=300];episodes=10", [1000.5, 1001.5]))  # fmt: skip
    result = runner.invoke(app, ["leaderboard", "--against", "ref"], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    assert all(len(line) <= 80 for line in _table_lines(result.output)), result.output
    # one table per protocol, each naming it, each ranked from 1: the epochs=300 rows rank 1 in their own
    for protocol in (
        "p2: train[config];episodes=2",
        "pfull: train[config];episodes=100",
        "p300: train[epochs=300]",
    ):
        assert f"protocol {protocol}" in result.output
    assert "source: reference = ref, yours = runs/leaderboard" in result.output
    ranked = [
        line.split() for line in result.output.splitlines() if line.startswith((" yours", " reference"))
    ]
    assert [(cells[2], cells[-1]) for cells in ranked] == [("mine", "1"), ("bvi", "1"), ("dnn", "1")]
    # numbers are never folded across lines: each mean and interval stands whole on its row
    assert (
        "-111.1" in result.output
        and "[-123.5, -98.8]" in result.output
        and "[1000.5, 1001.5]" in result.output
    )
    wide = runner.invoke(app, ["leaderboard", "--against", "ref", "--wide"], env={"COLUMNS": "200"})
    assert wide.exit_code == 0 and "config_hash" in wide.output and "ci_high" in wide.output
    assert "config_hash" not in result.output


def test_run_summary_fits_80_columns_and_names_what_leaves_the_reference_protocol(tmp_path):
    plugin = tmp_path / "gain_policy.py"
    plugin.write_text(
        "import numpy as np\n\n\nclass GainPolicy:\n    def __init__(self, gain=0.0):\n        self.gain = gain\n\n"
        "    def act(self, observations):\n        return np.full((len(observations), 2), self.gain, dtype=np.float32)\n"
    )
    command = ["run", "--task", "pbvi/Swimmer-v0", "--policy", f"{plugin}:GainPolicy", "--episodes", "1",
               "--shifts", "none", "--out", str(tmp_path / "runs"), "--leaderboard", str(tmp_path / "board")]  # fmt: skip
    result = runner.invoke(app, [*command, "--set", "gain=0.5"], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    table = result.stdout[: result.stdout.index("protocol ")]
    assert all(len(line) <= 80 for line in table.splitlines()), table
    assert "NLL gibbs" in table and "paper bound" not in table
    assert (
        "note: not the reference protocol (" in result.output
        and "train[gain=0.5] (reference: train[config]), episodes=1 (reference: episodes=100), envs=1 "
        "(reference: envs=8)"
        in result.output
    )
    wide = runner.invoke(app, [*command, "--wide"], env={"COLUMNS": "200"})
    assert (
        wide.exit_code == 0 and "paper bound" in wide.output and "train[" not in wide.output.split("note:")[1]
    )


def test_the_reference_protocol_gets_no_note():
    from pbvi_bench.cli.runs import protocol_note, reference_protocol

    reference = reference_protocol("pbvi/Swimmer-v0")
    assert reference.episodes == 100 and len(reference.envs) == 8 and reference.training == ""
    assert protocol_note("pbvi/Swimmer-v0", reference.describe(), reference.hash) is None
    assert "quick (reference: no quick)" in protocol_note(
        "pbvi/Swimmer-v0", reference.describe().replace(";episodes", ";quick;episodes"), "other"
    )


def _help_text(command: list[str]) -> str:
    """A command's `--help` as one line of words: the panels' borders dropped, the wrapping undone."""
    result = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", result.output).split())


def _commands() -> list[tuple[list[str], object]]:
    """Every command of the app, as (its words, its click command)."""
    import typer

    found, todo = [], [([], typer.main.get_command(app))]
    while todo:
        words, command = todo.pop()
        found.append((words, command))
        todo.extend(([*words, name], sub) for name, sub in getattr(command, "commands", {}).items())
    return found


def test_every_leaderboard_option_defaults_to_runs_leaderboard_and_names_the_reference_rows():
    from pathlib import Path

    from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD

    with_option = {
        " ".join(words): command
        for words, command in _commands()
        if any(param.name == "leaderboard" for param in command.params)
    }
    assert set(with_option) == {"run", "sweep", "leaderboard", "compare", "report", "site", "verify"}
    for name, command in with_option.items():
        [param] = [param for param in command.params if param.name == "leaderboard"]
        # None: the command picks runs/leaderboard itself (tested below for report)
        assert param.default in (None, Path(DEFAULT_LEADERBOARD), [Path(DEFAULT_LEADERBOARD)]), name
        text = _help_text(name.split())
        assert "default runs/leaderboard; the committed reference rows are in leaderboard/" in text, name


def test_report_writes_into_runs_leaderboard_unless_told(tmp_path, monkeypatch):
    import pbvi_bench.report
    import pbvi_bench.site

    monkeypatch.chdir(tmp_path)
    written = []
    monkeypatch.setattr(pbvi_bench.report, "write_report", lambda folder: written.append(folder) or folder)
    monkeypatch.setattr(
        pbvi_bench.site, "build_site", lambda folder, out, **_: type("Site", (), {"pages": [], "folder": out})
    )
    missing = runner.invoke(app, ["report"])
    assert missing.exit_code == 2
    message = " ".join(missing.output.split())
    assert "'runs/leaderboard' does not exist" in message and "--leaderboard leaderboard" in message
    (tmp_path / "runs" / "leaderboard").mkdir(parents=True)
    (tmp_path / "leaderboard").mkdir()
    assert runner.invoke(app, ["report"]).exit_code == 0
    assert runner.invoke(app, ["report", "--leaderboard", "leaderboard"]).exit_code == 0
    assert [str(folder) for folder in written] == ["runs/leaderboard", "leaderboard"]


def test_site_shows_runs_leaderboard_unless_told_and_refuses_it_as_its_own_reference(tmp_path, monkeypatch):
    from pathlib import Path

    import pbvi_bench.site

    monkeypatch.chdir(tmp_path)
    built = []

    def build_site(leaderboard, out, *, against=None):
        built.append((leaderboard, against))
        return type("Site", (), {"pages": [], "figures": [], "folder": Path(out)})

    monkeypatch.setattr(pbvi_bench.site, "build_site", build_site)
    assert runner.invoke(app, ["site"]).exit_code == 0
    assert built == [(Path("runs/leaderboard"), None)]
    same = runner.invoke(app, ["site", "--against", "runs/leaderboard"])
    assert same.exit_code == 2 and "is the folder the site shows" in same.output
    assert len(built) == 1


def test_experts_train_writes_under_runs_unless_out_names_another_folder(tmp_path, monkeypatch):
    from pathlib import Path

    import pbvi_bench.expert_training
    from pbvi_bench.experts import EXPERTS_DIR

    monkeypatch.chdir(tmp_path)
    outs = []

    def train_expert(task, recipe, out, **_):
        outs.append(Path(out))
        return {"return_stochastic_mean": 1.0}

    monkeypatch.setattr(pbvi_bench.expert_training, "train_expert", train_expert)
    result = runner.invoke(app, ["experts", "train", "--task", "pbvi/Swimmer-v0"])
    assert result.exit_code == 0, result.output
    assert outs == [Path("runs/experts/Swimmer-v0")]
    assert "wrote the expert to runs/experts/Swimmer-v0" in result.stderr
    shipped = EXPERTS_DIR / "Swimmer-v0"
    assert (
        runner.invoke(app, ["experts", "train", "--task", "pbvi/Swimmer-v0", "--out", str(shipped)]).exit_code
        == 0
    )
    assert outs[1] == shipped
    assert "runs/experts/<task name>" in _help_text(["experts", "train"])


def test_help_texts_keep_their_brackets():
    assert "pip install 'pbvi-bench[minari]'" in _help_text(["datasets", "export-minari"])
    assert "pip install 'pbvi-bench[minari]'" in _help_text(["datasets"])
    for words, command in _commands():
        texts = [command.help or "", *(getattr(param, "help", None) or "" for param in command.params)]
        bracketed = {m for text in texts for m in re.findall(r"\S*\[[^\]\s]*\]\S*", text.replace("\\[", "["))}
        shown = _help_text(words)
        for word in bracketed:
            assert word in shown, (words, word)


def test_the_minari_install_hint_prints_its_brackets(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "minari", None)  # as if minari were not installed
    result = runner.invoke(
        app, ["datasets", "export-minari", "--task", "pbvi/Swimmer-v0", "--out", str(tmp_path)]
    )
    assert result.exit_code == 2
    assert "pip install 'pbvi-bench[minari]'" in " ".join(result.output.split())


def test_certify_noise_refuses_a_policy_without_point_networks_before_training():
    result = runner.invoke(
        app, ["certify", "noise", "--task", "pbvi/Swimmer-v0", "--policy", "bvi", "--quick"]
    )
    assert result.exit_code == 2, result.output
    assert "'bvi' has no point_networks()" in result.output and "dnn, ensemble, mcdropout" in result.output


def test_certify_noise_prints_each_level_with_its_floor():
    args = ["certify", "noise", "--task", "pbvi/Swimmer-v0", "--quick", "--episodes", "1", "--networks", "8"]
    result = runner.invoke(app, args, env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    levels = re.findall(r"^\s*(0\.001|0\.003|0\.01|0\.03|0\.1)\s+-?\d", result.output, flags=re.M)
    assert levels == ["0.001", "0.003", "0.01", "0.03", "0.1"]
    assert "3874 parameters per member" in result.output and "not a certificate" in result.output
