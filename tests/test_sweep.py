"""Sweeps: grids expand, the local and Ray executors write the same rows, reruns resume."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import read
from pbvi_bench.sweep import load_grid, pending, run_sweep

GRID = """
tasks = ["pbvi/Swimmer-v0"]
seeds = [0, 1]
episodes = 1
shifts = "none"

[[runs]]
policy = "dnn"
set = { epochs = 2 }
"""
VOLATILE = {"run_id", "time", "wall_seconds"}


def write_grid(tmp_path, text=GRID):
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path


def stable(frame):
    return frame.drop(columns=sorted(VOLATILE)).sort_values("seed").reset_index(drop=True)


def test_grid_expands_to_one_spec_per_task_policy_config_seed(tmp_path):
    text = GRID.replace("[[runs]]", '[[runs]]\npolicy = "bvi"\nconfigs = ["C1", "C3"]\n\n[[runs]]', 1)
    specs = load_grid(write_grid(tmp_path, text), leaderboard_dir=str(tmp_path / "b"))
    assert [(s.policy, s.config, s.seeds) for s in specs] == [
        ("bvi", "C1", (0,)), ("bvi", "C1", (1,)), ("bvi", "C3", (0,)), ("bvi", "C3", (1,)),
        ("dnn", None, (0,)), ("dnn", None, (1,)),
    ]  # fmt: skip


def test_a_runs_entry_can_name_the_tasks_it_runs_on(tmp_path):
    text = GRID.replace(
        'tasks = ["pbvi/Swimmer-v0"]', 'tasks = ["pbvi/Swimmer-v0", "pbvi/Hopper-v0"]'
    ).replace(
        "[[runs]]", '[[runs]]\npolicy = "bvi"\nconfigs = ["C1"]\ntasks = ["pbvi/Hopper-v0"]\n\n[[runs]]', 1
    )
    specs = load_grid(write_grid(tmp_path, text))
    assert [(s.task_id, s.policy, s.seeds) for s in specs] == [
        ("pbvi/Swimmer-v0", "dnn", (0,)), ("pbvi/Swimmer-v0", "dnn", (1,)),
        ("pbvi/Hopper-v0", "bvi", (0,)), ("pbvi/Hopper-v0", "bvi", (1,)),
        ("pbvi/Hopper-v0", "dnn", (0,)), ("pbvi/Hopper-v0", "dnn", (1,)),
    ]  # fmt: skip
    outside = GRID.replace("set = { epochs = 2 }", 'set = { epochs = 2 }\ntasks = ["pbvi/Ant-v0"]')
    with pytest.raises(PbviError) as error:
        load_grid(write_grid(tmp_path, outside))
    assert str(error.value) == (
        "grid.toml: [[runs]] of 'dnn' names task 'pbvi/Ant-v0', which is not in the grid's tasks "
        "['pbvi/Swimmer-v0']"
    )
    for bad in ('"pbvi/Swimmer-v0"', "[]"):
        with pytest.raises(PbviError, match=r"\[\[runs\]\] of 'dnn': 'tasks' must be a non-empty list, got"):
            load_grid(
                write_grid(
                    tmp_path, GRID.replace("set = { epochs = 2 }", f"set = {{ epochs = 2 }}\ntasks = {bad}")
                )
            )


def test_a_runs_entry_can_name_its_own_seeds(tmp_path):
    text = GRID.replace("set = { epochs = 2 }", "set = { epochs = 2 }\nseeds = [3, 4, 5]").replace(
        "[[runs]]", '[[runs]]\npolicy = "bvi"\nconfigs = ["C1"]\n\n[[runs]]', 1
    )
    specs = load_grid(write_grid(tmp_path, text))
    assert [(s.policy, s.seeds) for s in specs] == [
        ("bvi", (0,)), ("bvi", (1,)), ("dnn", (3,)), ("dnn", (4,)), ("dnn", (5,)),
    ]  # fmt: skip
    for bad in ("[]", "[1, 1]", "[-1]", '["0"]', "[true]", "2"):
        with pytest.raises(PbviError) as error:
            load_grid(
                write_grid(
                    tmp_path, GRID.replace("set = { epochs = 2 }", f"set = {{ epochs = 2 }}\nseeds = {bad}")
                )
            )
        assert str(error.value).startswith(
            "grid.toml: [[runs]] of 'dnn': 'seeds' must be a non-empty list of distinct integers >= 0, got"
        )
    with pytest.raises(
        PbviError, match=r"grid.toml: 'seeds' must be a non-empty list of distinct integers >= 0, got \['a'\]"
    ):
        load_grid(write_grid(tmp_path, GRID.replace("seeds = [0, 1]", 'seeds = ["a"]')))


def test_bad_grids_are_refused(tmp_path):
    with pytest.raises(PbviError, match="unknown grid key in grid.toml 'task'"):
        load_grid(write_grid(tmp_path, GRID.replace("tasks =", "task =")))
    with pytest.raises(PbviError, match="'seeds' must be a non-empty list"):
        load_grid(write_grid(tmp_path, GRID.replace("seeds = [0, 1]", "seeds = []")))
    with pytest.raises(PbviError, match="does not exist"):
        load_grid(tmp_path / "missing.toml")
    with pytest.raises(PbviError, match="unknown executor 'slurm'"):
        run_sweep(load_grid(write_grid(tmp_path)), executor="slurm")
    with pytest.raises(PbviError, match="grid.toml: loss must be one of .*got 'wide'"):
        load_grid(write_grid(tmp_path, 'loss = "wide"\n' + GRID))


def test_a_grid_names_its_bounded_loss_and_the_perturbed_certificate(tmp_path):
    from pbvi_bench.bounded_loss import LOSSES

    specs = load_grid(
        write_grid(tmp_path, 'loss = "expert-calibrated"\nperturbed_certificate = 500\n' + GRID)
    )
    assert {s.loss for s in specs} == {LOSSES["expert-calibrated"]}
    assert {s.perturbed_certificate for s in specs} == {500}
    assert {s.loss for s in load_grid(write_grid(tmp_path))} == {LOSSES["default"]}


def test_local_sweep_writes_rows_and_resumes(tmp_path):
    specs = load_grid(
        write_grid(tmp_path), out_dir=str(tmp_path / "runs"), leaderboard_dir=str(tmp_path / "b")
    )
    written = run_sweep(specs, executor="local", workers=2)
    assert sorted(r.seed for r in written) == [0, 1]
    assert len(read(tmp_path / "b", "pbvi/Swimmer-v0")) == 2
    assert pending(specs) == []
    assert run_sweep(specs, executor="local", workers=2) == []  # resumed: nothing left to run
    assert len(read(tmp_path / "b", "pbvi/Swimmer-v0")) == 2


@pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason="Ray is not installed (pip install 'pbvi-bench[ray]')"
)
@pytest.mark.slow
def test_ray_local_mode_writes_the_same_rows_as_the_local_executor(tmp_path):
    local = load_grid(
        write_grid(tmp_path), out_dir=str(tmp_path / "runs"), leaderboard_dir=str(tmp_path / "local")
    )
    on_ray = load_grid(
        write_grid(tmp_path), out_dir=str(tmp_path / "runs"), leaderboard_dir=str(tmp_path / "ray")
    )
    run_sweep(local, executor="local", workers=2)
    run_sweep(on_ray, executor="ray")
    assert stable(read(tmp_path / "ray")).equals(stable(read(tmp_path / "local")))


BASELINES = Path(__file__).resolve().parents[1] / "baselines"
FINISHED_GRIDS = [
    "paper.toml", "paper-other-tasks.toml", "reduced.toml", "reduced-other-tasks.toml", "variants-kept.toml",
    "variants.toml", "power-swimmer.toml", "power-halfcheetah.toml", "certify-apart.toml",
    "dmc.toml", "certify-episodes.toml", "power-dmc.toml", "perturbed.toml",
]  # fmt: skip
"""The committed grids whose every run has its row in the committed leaderboard."""
PREREGISTERED_GRIDS = ["pbb.toml"]
"""The grids whose pbb runs now name their task's candidate file: those wait for rows under it (the
committed pbb rows were made before candidate files, under their own config hashes and protocol); the
others have theirs."""
RECOLLECTED_GRIDS = ["certify.toml"]
"""The grids whose certify splits were collected again since their rows (another SHA-256 in the
manifest): every run waits, its rows being under the earlier split's protocol."""
COMMITTED_GRIDS = [
    *FINISHED_GRIDS, *PREREGISTERED_GRIDS, *RECOLLECTED_GRIDS,
]  # fmt: skip
"""Every committed grid: the finished ones, then those in progress."""


def test_every_committed_grid_is_checked():
    assert sorted(COMMITTED_GRIDS) == sorted(path.name for path in BASELINES.glob("*.toml"))


@pytest.mark.parametrize("name", COMMITTED_GRIDS)
def test_committed_grids_name_real_tasks_policies_and_config_keys(name):
    from pbvi_bench import policies
    from pbvi_bench.harness import identify
    from pbvi_bench.tasks import get_task

    specs = load_grid(BASELINES / name)
    assert specs
    for spec in specs:
        get_task(spec.task_id)
        if spec.policy == "expert":
            continue
        identity = identify(spec)
        policies.make(identity.policy, **identity.config)  # unknown keys and bad values raise


def test_a_run_under_another_protocol_does_not_stand_in_for_the_grids(tmp_path):
    from pbvi_bench import harness
    from pbvi_bench.harness import RunSpec

    board = str(tmp_path / "b")
    quick = RunSpec("pbvi/Swimmer-v0", "expert", quick=True, episodes=2, shifts="none",
                    out_dir=str(tmp_path / "runs"), leaderboard_dir=board, progress=False)  # fmt: skip
    harness.run(quick)
    grid = GRID.replace('policy = "dnn"\nset = { epochs = 2 }', 'policy = "expert"').replace("[0, 1]", "[0]")
    full = load_grid(write_grid(tmp_path, grid), out_dir=str(tmp_path / "runs"), leaderboard_dir=board)
    assert len(pending(full)) == 1  # the quick two-episode run does not count as the grid's one-episode run
    assert pending([quick]) == []  # the same protocol does


@pytest.mark.parametrize("name", FINISHED_GRIDS)
def test_committed_grids_find_their_committed_rows(name):
    """A change of the protocol value or of a hash would orphan the reference rows: migrate them then."""
    specs = load_grid(BASELINES / name, leaderboard_dir=str(BASELINES.parent / "leaderboard"))
    assert pending(specs) == []


@pytest.mark.parametrize("name", PREREGISTERED_GRIDS)
def test_the_pbb_runs_of_the_preregistered_grids_wait_or_have_valid_rows_under_their_candidate_files(name):
    from pbvi_bench import datasets

    specs = load_grid(BASELINES / name, leaderboard_dir=str(BASELINES.parent / "leaderboard"))
    waiting = pending(specs)
    assert all(spec.policy == "pbb" for spec in waiting) and any(spec.policy == "pbb" for spec in specs)
    board = read(BASELINES.parent / "leaderboard")
    for spec in (spec for spec in specs if spec not in waiting):
        rows = board[(board["task"] == spec.task_id) & (board["policy"] == "pbb") & board["seed"].isin(spec.seeds)
                     & board["protocol"].str.contains(";candidates=", regex=False)
                     & (board["config"] == spec.config)]  # fmt: skip
        # each config is its file's pre-registered choice (the envs with validation episodes carry
        # the certificate), scored on the manifest's certify split
        certified = rows[rows["cert_bound"].notna()]
        assert len(certified) and certified["cert_valid"].eq(True).all(), (spec.task_id, spec.seeds)
        assert set(rows["certify_sha256"].dropna()) == {datasets.recorded_sha256(spec.task_id, "certify")}


@pytest.mark.parametrize("name", RECOLLECTED_GRIDS)
def test_rows_on_an_earlier_certify_split_do_not_stand_in_for_the_recollected_ones(name):
    specs = load_grid(BASELINES / name, leaderboard_dir=str(BASELINES.parent / "leaderboard"))
    from pbvi_bench import datasets

    board = read(BASELINES.parent / "leaderboard")
    tasks = {spec.task_id for spec in specs}
    earlier = board[
        board["task"].isin(tasks) & board["protocol"].str.contains(";certify_episodes=1000;certify_sha")
    ]
    assert len(earlier) and pending(specs) == specs  # the rows exist, under the earlier split's protocol
    for task in tasks:
        assert datasets.recorded_sha256(task, "certify") not in set(earlier["certify_sha256"])


def test_sweep_logs_a_line_per_finished_run_off_a_terminal(tmp_path):
    from typer.testing import CliRunner

    from pbvi_bench.cli import app

    grid = write_grid(tmp_path)
    args = [
        "sweep",
        str(grid),
        "--workers",
        "1",
        "--out",
        str(tmp_path / "runs"),
        "--leaderboard",
        str(tmp_path / "b"),
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("[")]
    assert [line.split(" seed ")[0] for line in lines] == [
        "[1/2] pbvi/Swimmer-v0 dnn -",
        "[2/2] pbvi/Swimmer-v0 dnn -",
    ]
    assert sorted(line.split(" seed ")[1].split(" ")[0] for line in lines) == ["0", "1"]
    assert all("elapsed 0:" in line and "remaining 0:" in line for line in lines)
    assert lines[-1].endswith("remaining 0:00:00")

    again = CliRunner().invoke(app, args)
    assert "2 already in the leaderboard, 0 to run" in again.output
    assert not [line for line in again.output.splitlines() if line.startswith("[")]


def test_the_sweeps_time_left_is_the_mean_pace_so_far():
    from pbvi_bench.cli.runs import _clock, _remaining

    assert _remaining(100.0, 0, 4) is None
    assert _remaining(100.0, 1, 4) == 300.0
    assert _remaining(300.0, 3, 4) == 100.0 and _remaining(400.0, 4, 4) == 0.0
    assert _clock(3 * 3600 + 62.4) == "3:01:02"


@pytest.mark.parametrize("workers", ["0", "-2"])
def test_zero_or_negative_workers_are_refused_before_any_run(tmp_path, workers):
    from typer.testing import CliRunner

    from pbvi_bench.cli import app

    result = CliRunner().invoke(app, ["sweep", str(write_grid(tmp_path)), "--workers", workers,
                                      "--out", str(tmp_path / "runs"), "--leaderboard", str(tmp_path / "b")])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert f"--workers must be an integer >= 1, got {workers}" in result.output
    assert not (tmp_path / "runs").exists() and not (tmp_path / "b").exists()
    grid = load_grid(
        write_grid(tmp_path), out_dir=str(tmp_path / "runs"), leaderboard_dir=str(tmp_path / "b")
    )
    with pytest.raises(PbviError, match="workers must be an integer >= 1, got 0"):
        run_sweep(grid, workers=0)


@pytest.mark.parametrize("option", ["--leaderboard", "--out"])
def test_a_file_given_as_the_sweeps_leaderboard_or_out_is_refused_before_any_run(tmp_path, option):
    from typer.testing import CliRunner

    from pbvi_bench.cli import app

    taken = tmp_path / "taken.txt"
    taken.write_text("not a folder\n")
    paths = {"--leaderboard": str(tmp_path / "b"), "--out": str(tmp_path / "runs"), option: str(taken)}
    result = CliRunner().invoke(app, ["sweep", str(write_grid(tmp_path)), "--workers", "1",
                                      *(item for pair in paths.items() for item in pair)])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert f"{option} {str(taken)!r} is a file; it must be a folder" in " ".join(result.output.split())
    assert not (tmp_path / "runs").exists() and not (tmp_path / "b").exists()
    with pytest.raises(PbviError, match="--leaderboard .* lies under the file"):
        load_grid(write_grid(tmp_path), leaderboard_dir=str(taken / "board"))


def test_dry_run_shows_each_cells_seeds_done_and_runs_nothing(tmp_path):
    from typer.testing import CliRunner

    from pbvi_bench.cli import app
    from pbvi_bench.sweep import grid_progress

    grid = write_grid(
        tmp_path, GRID + '\n[[runs]]\npolicy = "dnn"\nset = { epochs = 2 }\ndemos = 1\nseeds = [3]\n'
    )
    specs = load_grid(grid, out_dir=str(tmp_path / "runs"), leaderboard_dir=str(tmp_path / "b"))
    run_sweep([spec for spec in specs if spec.seeds == (1,)], executor="local", workers=1)
    cells = grid_progress(specs)
    assert [(c.policy, c.config, c.variant, c.seeds, c.done) for c in cells] == [
        ("dnn", "-", "-", (0, 1), (1,)),
        ("dnn", "-", "demos=1", (3,), ()),
    ]
    before = (tmp_path / "b" / "Swimmer-v0.csv").read_bytes()
    runs = sorted((tmp_path / "runs").iterdir())
    args = [
        "sweep",
        str(grid),
        "--out",
        str(tmp_path / "runs"),
        "--leaderboard",
        str(tmp_path / "b"),
        "--dry-run",
    ]
    result = CliRunner().invoke(app, args, env={"COLUMNS": "120"})
    assert result.exit_code == 0, result.output
    assert "3 runs in the grid, 1 already in the leaderboard, 2 to run" in result.output
    lines = [
        line.split() for line in result.output.splitlines() if line.strip().startswith("pbvi/Swimmer-v0")
    ]
    assert lines == [["pbvi/Swimmer-v0", "dnn", "-", "-", "1", "of", "2", "0"],
                     ["pbvi/Swimmer-v0", "dnn", "-", "demos=1", "0", "of", "1", "3"]]  # fmt: skip
    # nothing ran: the leaderboard and the runs folder are as they were
    assert (tmp_path / "b" / "Swimmer-v0.csv").read_bytes() == before
    assert sorted((tmp_path / "runs").iterdir()) == runs
