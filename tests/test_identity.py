"""What a row says produced it: the protocol and its hash, identities from the artefact, the plug-in contract."""

from __future__ import annotations

import dataclasses
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pbvi_bench import harness
from pbvi_bench.cli import app
from pbvi_bench.errors import PbviError
from pbvi_bench.harness import RunSpec, identify, protocol_of
from pbvi_bench.harness.runner import _fit_keywords
from pbvi_bench.leaderboard import read
from pbvi_bench.protocol import Protocol, fields, legacy_protocol

REPO = Path(__file__).resolve().parent.parent
PLUGINS = "tests/plugins/toy_policies.py"
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


# --- the protocol value -----------------------------------------------------------------------


def test_every_protocol_field_changes_the_hash():
    base = Protocol(envs=("pbvi/Swimmer-v0",))
    changed = [
        Protocol(training="epochs=30", envs=base.envs),
        Protocol(quick=True, envs=base.envs),
        Protocol(episodes=2, envs=base.envs),
        Protocol(envs=("pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0")),
        Protocol(posterior_samples=20, envs=base.envs),
        Protocol(delta=0.1, envs=base.envs),
        Protocol(loss=(0.05, 2.0, 3.0), envs=base.envs),
        Protocol(trace_points=10, envs=base.envs),
        Protocol(deterministic=False, envs=base.envs),
        Protocol(certify_episodes=1000, envs=base.envs),
        Protocol(perturbed_certificate=1000, envs=base.envs),
        Protocol(monte_carlo="bernstein", envs=base.envs),
        Protocol(certify_episodes=1000, certify_sha256="ab" * 32, envs=base.envs),
        Protocol(candidates="75cf4f1f1bf6", envs=base.envs),
        Protocol(candidates="75cf4f1f1bf7", envs=base.envs),
    ]
    hashes = {p.hash for p in changed}
    assert base.hash not in hashes and len(hashes) == len(changed)
    assert Protocol(envs=["pbvi/Swimmer-v0"]).hash == base.hash  # a list and a tuple are one protocol
    assert re.fullmatch("[0-9a-f]{12}", base.hash)


def test_the_readable_protocol_names_what_changed():
    text = Protocol(
        training="epochs=30", quick=True, episodes=2, envs=("a", "b"), posterior_samples=20
    ).describe()
    assert text.startswith("train[epochs=30];quick;episodes=2;envs=2;posterior_samples=20;delta=0.05")
    assert text.endswith("actions=deterministic;resets=paired:10000+i")


def test_the_protocol_says_which_resets_every_policy_shares_and_what_training_data_and_physics():
    base = Protocol(envs=("a",))
    changed = Protocol(envs=("a",), demos=1, inertia="kept", eval_seed=20_000)
    assert "resets=paired:20000+i" in changed.describe() and ";demos=1;inertia=kept" in changed.describe()
    hashes = {base.hash, *(dataclasses.replace(base, **{k: v}).hash for k, v in
              {"demos": 1, "inertia": "kept", "eval_seed": 20_000}.items())}  # fmt: skip
    assert len(hashes) == 4  # each field tells protocols apart
    with pytest.raises(PbviError, match="inertia must be one of recomputed, kept, got 'frozen'"):
        Protocol(envs=("a",), inertia="frozen")
    with pytest.raises(PbviError, match="candidates must be 12 lowercase hex digits of a SHA-256, got 'ABC'"):
        Protocol(envs=("a",), candidates="ABC")


def test_a_protocol_field_added_later_keeps_the_old_hashes_when_unset():
    base = Protocol(envs=("pbvi/Swimmer-v0",))
    assert set(base.to_dict()) == {
        "training", "quick", "episodes", "envs", "posterior_samples", "delta", "loss", "trace_points", "deterministic",
    }  # fmt: skip


@pytest.mark.parametrize(
    "protocol",
    [
        Protocol(envs=("a",)),
        Protocol(
            training="epochs=300;lr=0.01", quick=True, episodes=2, envs=("a", "b"), posterior_samples=20
        ),
        Protocol(envs=("a",), delta=0.1, loss=(0.1773, 0.4357, 1.0), trace_points=10, deterministic=False),
        Protocol(envs=("a", "b", "c"), certify_episodes=1000, perturbed_certificate=500),
        Protocol(envs=("a",), monte_carlo="bernstein"),
        Protocol(envs=("a",), perturbed_certificate=500, monte_carlo="bernstein"),
        Protocol(envs=("a", "b"), demos=2, inertia="kept"),
        Protocol(envs=("a",), eval_seed=123, monte_carlo="bernstein", demos=5),
        Protocol(envs=("a", "b"), monte_carlo="bernstein", inertia="kept", candidates="0123456789ab"),
    ],
)
def test_a_described_protocol_parses_back_to_itself(protocol):
    assert Protocol.parse(protocol.describe(), protocol.envs) == protocol


def test_a_protocol_with_a_certify_split_parses_back_with_its_checksum():
    protocol = Protocol(envs=("a", "b"), certify_episodes=1000, certify_step="bernstein", monte_carlo="bernstein",
                        candidates="0123456789ab", certify_sha256="d7f011b294a3" + "0" * 52)  # fmt: skip
    assert (
        Protocol.parse(protocol.describe(), protocol.envs, certify_sha256=protocol.certify_sha256) == protocol
    )
    with pytest.raises(
        PbviError, match="names certify split d7f011b294a3: give the SHA-256 that begins with it"
    ):
        Protocol.parse(protocol.describe(), protocol.envs, certify_sha256="e" * 64)
    with pytest.raises(PbviError, match="names no certify split, got certify_sha256='eee"):
        Protocol.parse(Protocol(envs=("a",)).describe(), ("a",), certify_sha256="e" * 64)


def test_a_protocol_descriptions_fields_are_its_parts_values():
    protocol = Protocol(envs=("a",), training="epochs=2", quick=True, episodes=7, loss=(0.1, 3.0, 5.0),
                        certify_episodes=1000, monte_carlo="bernstein")  # fmt: skip
    parts = fields(protocol.describe())
    assert parts["train"] == "[epochs=2]"
    assert parts["quick"] == ""
    assert parts["episodes"] == "7"
    assert parts["loss"] == "sigma[0.1:3]z5"
    assert parts["certify_episodes"] == "1000"
    assert parts["monte_carlo"] == "bernstein"
    assert "quick" not in fields(Protocol(envs=("a",)).describe())
    assert fields("episodes=10")["resets"] == fields(Protocol(envs=("a",)).describe())["resets"]


def test_every_committed_row_reproduces_its_protocol_hash_from_its_text():
    rows = read(REPO / "leaderboard")
    assert rows["protocol"].str.contains("certify_sha256=", regex=False).any()
    for (_, _), run in rows.groupby(["run_id", "seed"], sort=False):
        for description, recorded, checksum in zip(
            run["protocol"], run["protocol_hash"], run["certify_sha256"].fillna(""), strict=True
        ):
            assert Protocol.parse(description, list(run["env"]), certify_sha256=checksum).hash == recorded


@pytest.mark.parametrize(
    ("text", "envs", "message"),
    [
        ("train[config];episodes=ten", ("a",), "not a protocol description"),
        (Protocol(envs=("a", "b")).describe(), ("a",), "has 2 envs, got 1"),
        (
            Protocol(envs=("a",), certify_episodes=5, certify_sha256="f" * 64).describe(),
            ("a",),
            "names certify split ffffffffffff: give the SHA-256",
        ),
    ],
)
def test_a_text_parse_cannot_rebuild_is_named(text, envs, message):
    with pytest.raises(PbviError, match=message):
        Protocol.parse(text, envs)


def test_the_certify_split_checksum_enters_the_protocol_from_the_manifest():
    from pbvi_bench import datasets

    spec = RunSpec("pbvi/Swimmer-v0", "dnn", certify_episodes=1000, shifts="none")
    protocol = protocol_of(spec, identify(spec))
    recorded = datasets.recorded_sha256("pbvi/Swimmer-v0", "certify")
    assert len(recorded) == 64 and protocol.certify_sha256 == recorded
    assert protocol.describe().endswith(f"certify_episodes=1000;certify_sha256={recorded[:12]}")
    without = RunSpec("pbvi/Swimmer-v0", "dnn", shifts="none")
    assert protocol_of(without, identify(without)).certify_sha256 == ""


def test_the_bounded_loss_is_part_of_the_protocol_and_named_on_the_command_line(tmp_path):
    from pbvi_bench.bounded_loss import LOSSES

    spec = RunSpec("pbvi/Swimmer-v0", "dnn", loss=LOSSES["expert-calibrated"], shifts="none")
    protocol = protocol_of(spec, identify(spec))
    assert protocol.loss == (0.1773, 0.4357, 1.0) and "loss=sigma[0.1773:0.4357]z1" in protocol.describe()
    result = runner.invoke(app, ["run", "--task", "pbvi/Swimmer-v0", "--policy", "dnn", "--loss", "wide"])
    assert result.exit_code != 0 and "'wide'" in result.output and "expert-calibrated" in result.output


def test_a_schema_1_row_gets_the_protocol_a_run_of_its_time_had():
    envs = ("pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0")
    spec = RunSpec(
        "pbvi/Swimmer-v0", "bvi", config="C1", overrides={"epochs": 300}, shifts=envs[1:], episodes=10
    )
    assert legacy_protocol("epochs=300", 10, envs, learner=True) == protocol_of(spec, identify(spec))
    quick = RunSpec("pbvi/Swimmer-v0", "bvi", quick=True, shifts=envs[1:])
    assert legacy_protocol("quick", 2, envs, learner=True) == protocol_of(quick, identify(quick))
    expert = RunSpec("pbvi/Swimmer-v0", "expert", shifts="none", episodes=10)
    assert legacy_protocol("", 10, envs[:1], learner=False) == protocol_of(expert, identify(expert))


def test_quick_and_episodes_and_shifts_are_part_of_the_protocol():
    full = RunSpec("pbvi/Swimmer-v0", "dnn")
    hashes = {
        protocol_of(spec, identify(spec)).hash
        for spec in (
            full,
            RunSpec("pbvi/Swimmer-v0", "dnn", episodes=2),
            RunSpec("pbvi/Swimmer-v0", "dnn", shifts="none"),
            RunSpec("pbvi/Swimmer-v0", "dnn", quick=True),
        )
    }
    assert len(hashes) == 4


# --- identities -------------------------------------------------------------------------------


def test_a_learner_identity_lists_only_the_keys_that_differ_from_its_config():
    same = identify(RunSpec("pbvi/Swimmer-v0", "bvi", config="C3", overrides={"epochs": 5000}))
    assert same.overrides == "" and same.config_name == "C3"
    reduced = identify(RunSpec("pbvi/Swimmer-v0", "bvi", config="C1", overrides={"epochs": 300}))
    assert reduced.overrides == "epochs=300" and reduced.config_hash != same.config_hash
    assert identify(RunSpec("pbvi/Swimmer-v0", "bvi", quick=True)).overrides == "epochs=30"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [({"epochs": "abc"}, "epochs must be an integer >= 1, got 'abc'"), ({"epochs": 2.5}, "got 2.5")],
)
def test_a_bad_config_value_is_refused_before_training(overrides, message):
    with pytest.raises(PbviError, match=re.escape(message)):
        identify(RunSpec("pbvi/Swimmer-v0", "dnn", overrides=overrides))
    with pytest.raises(PbviError, match=re.escape(message)):
        identify(RunSpec("pbvi/Swimmer-v0", "dnn", overrides=overrides, quick=True))


def _plugin_file(folder: Path, body: str, name: str = "my_policy.py") -> Path:
    path = folder / name
    path.write_text("import numpy as np\n\n\nclass Mine:\n" + body)
    return path


ACT = "    def act(self, observations):\n        return np.zeros((len(observations), 2), np.float32)\n"


def test_a_plugin_is_named_by_its_declaration_or_file_and_hashed_by_its_source(tmp_path):
    path = _plugin_file(tmp_path, ACT)
    first = identify(RunSpec("pbvi/Swimmer-v0", f"{path}:Mine"))
    assert first.policy == "my_policy.py:Mine"  # not the absolute path
    assert str(tmp_path) not in first.policy
    assert re.fullmatch("[0-9a-f]{16}", first.policy_hash)
    other = tmp_path / "elsewhere"
    other.mkdir()
    moved = identify(RunSpec("pbvi/Swimmer-v0", f"{_plugin_file(other, ACT)}:Mine"))
    assert moved.config_hash == first.config_hash  # the same source elsewhere is the same policy
    edited = _plugin_file(other, "    name = 'zeros'\n" + ACT + "    # edited\n", name="edited.py")
    identity = identify(RunSpec("pbvi/Swimmer-v0", f"{edited}:Mine"))
    assert identity.policy == "zeros"
    assert identity.policy_hash != first.policy_hash and identity.config_hash != first.config_hash


def test_a_plugin_may_not_take_a_builtin_name(tmp_path):
    path = _plugin_file(tmp_path, "    name = 'dnn'\n" + ACT)
    with pytest.raises(PbviError, match="declares name = 'dnn', a built-in policy's name"):
        identify(RunSpec("pbvi/Swimmer-v0", f"{path}:Mine"))


def test_sb3_and_expert_rows_carry_the_model_hash():
    expert = identify(RunSpec("pbvi/Swimmer-v0", "expert"))
    zip_path = REPO / "pbvi_bench" / "data" / "experts" / "Swimmer-v0" / "model.zip"
    sb3 = identify(RunSpec("pbvi/Swimmer-v0", f"sb3:{zip_path}"))
    assert expert.policy_hash == sb3.policy_hash and len(sb3.policy_hash) == 16
    assert sb3.policy == f"sb3:model.zip@{sb3.policy_hash[:8]}" and not sb3.trained and not expert.trained


def test_two_sb3_models_of_one_file_name_are_told_apart_by_their_label(tmp_path):
    experts = REPO / "pbvi_bench" / "data" / "experts"
    labels = []
    for task in ("Swimmer-v0", "HalfCheetah-v0"):
        folder = tmp_path / task
        folder.mkdir()
        (folder / "model.zip").write_bytes((experts / task / "model.zip").read_bytes())
        labels.append(identify(RunSpec("pbvi/Swimmer-v0", f"sb3:{folder / 'model.zip'}")).policy)
    assert labels[0] != labels[1]
    assert all(re.fullmatch(r"sb3:model\.zip@[0-9a-f]{8}", label) for label in labels)


# --- identical runs, identical identities -----------------------------------------------------


def _hashes(policy: str, config: str | None = None, **overrides) -> tuple[str, str, str]:
    spec = RunSpec("pbvi/Swimmer-v0", policy, config=config, overrides=overrides, shifts="none")
    identity = identify(spec)
    return identity.config_hash, protocol_of(spec, identity).hash, identity.overrides


@pytest.mark.parametrize(
    ("policy", "config", "overrides"),
    [
        ("dnn", None, {"time_feature": False}),  # the config class's default; dnn.toml does not set it
        ("dnn", None, {"keep_best": False, "epochs": 5000, "lr": 0.001, "hidden": [90, 30, 10]}),
        ("dnn", "paper", {"time_feature": True}),  # the named config's value
        ("bvi", "C1", {"closed_form_kl": False, "likelihood_weight": 1.0}),
        ("expert", None, {"deterministic": True}),
        ("expert", None, {"algorithm": "PPO", "deterministic": True}),  # the algorithm the zip records
        (f"sb3:{REPO}/pbvi_bench/data/experts/Swimmer-v0/model.zip", None, {"deterministic": True}),
    ],
)
def test_an_override_equal_to_the_value_it_replaces_is_the_same_run(policy, config, overrides):
    assert _hashes(policy, config, **overrides) == _hashes(policy, config)


def test_an_override_that_changes_something_still_changes_the_hashes():
    plain = _hashes("dnn")
    for overrides in ({"time_feature": True}, {"epochs": 300}):
        changed = _hashes("dnn", **overrides)
        assert changed[0] != plain[0] and changed[1] != plain[1] and changed[2]
    assert _hashes("expert", deterministic=False)[:2] != _hashes("expert")[:2]
    with pytest.raises(PbviError, match="epochs must be an integer >= 1, got 5000.0"):
        _hashes("dnn", epochs=5000.0)  # equal in Python, not the same value


def test_a_plugin_override_equal_to_its_constructor_default_is_the_same_run(tmp_path):
    path = _plugin_file(tmp_path, "    def __init__(self, width=3, *, scale=1.0):\n        pass\n\n" + ACT)
    plain = _hashes(f"{path}:Mine")
    assert _hashes(f"{path}:Mine", width=3, scale=1.0) == plain
    assert _hashes(f"{path}:Mine", width=4)[:2] != plain[:2]
    assert _hashes(f"{path}:Mine", scale=1)[2] == "scale=1"  # 1 is not the float default 1.0


LOADING = """
    def __init__(self, weights="weights.npy"):
        self.bias = float(np.load(weights)[0])

    @classmethod
    def loaded_files(cls, weights="weights.npy"):
        return [weights]

    def act(self, observations):
        return np.full((len(observations), 2), self.bias, np.float32)
"""


def test_a_plugins_loaded_files_enter_its_hash_by_content_not_by_path(tmp_path, monkeypatch):
    path = _plugin_file(tmp_path, LOADING)
    here, there = tmp_path / "here", tmp_path / "there"
    for folder in (here, there):
        folder.mkdir()
        np.save(folder / "w.npy", np.array([0.25]))
    first = identify(RunSpec("pbvi/Swimmer-v0", f"{path}:Mine", overrides={"weights": str(here / "w.npy")}))
    moved = identify(RunSpec("pbvi/Swimmer-v0", f"{path}:Mine", overrides={"weights": str(there / "w.npy")}))
    token = first.config["weights"]
    assert re.fullmatch("sha256:[0-9a-f]{16}", token) and first.overrides == f"weights={token}"
    assert str(tmp_path) not in json.dumps(first.config)
    assert (moved.config_hash, moved.policy_hash, moved.overrides) == (
        first.config_hash, first.policy_hash, first.overrides,
    )  # fmt: skip
    assert first.build_arguments == {"weights": str(here / "w.npy")}  # built with the path
    np.save(here / "w.npy", np.array([0.5]))  # overwritten in place
    edited = identify(RunSpec("pbvi/Swimmer-v0", f"{path}:Mine", overrides={"weights": str(here / "w.npy")}))
    assert edited.policy_hash != first.policy_hash and edited.config_hash != first.config_hash

    monkeypatch.chdir(here)  # the default, weights.npy, relative to the working directory
    with pytest.raises(PbviError, match="declares loaded file 'weights.npy', which is not a file"):
        identify(RunSpec("pbvi/Swimmer-v0", f"{path}:Mine"))
    np.save(here / "weights.npy", np.array([0.5]))
    spelled = identify(
        RunSpec("pbvi/Swimmer-v0", f"{path}:Mine", overrides={"weights": str(here / "weights.npy")})
    )
    default = identify(RunSpec("pbvi/Swimmer-v0", f"{path}:Mine"))
    assert spelled.config == default.config == {} and spelled.config_hash == default.config_hash
    assert default.policy_hash == edited.policy_hash  # the same source and the same bytes


def test_a_plugin_with_loaded_files_is_built_with_the_path(tmp_path):
    path = _plugin_file(tmp_path, LOADING)
    np.save(tmp_path / "w.npy", np.array([0.25]))
    spec = RunSpec("pbvi/Swimmer-v0", f"{path}:Mine", overrides={"weights": str(tmp_path / "w.npy")},
                   episodes=1, shifts="none", leaderboard_dir=str(tmp_path / "b"), out_dir=str(tmp_path / "r"),
                   progress=False)  # fmt: skip
    [row] = harness.run(spec)
    assert row.failed_episodes == 0 and row.overrides.startswith("weights=sha256:")
    assert row.policy_hash == identify(spec).policy_hash


# --- checkpoints carry their identity ---------------------------------------------------------


@pytest.fixture(scope="module")
def quick_checkpoint(tmp_path_factory):
    folder = tmp_path_factory.mktemp("quick")
    result = invoke("run", "--task", "pbvi/Swimmer-v0", "--policy", "bvi", "--config", "C3", "--quick",
                    "--set", "epochs=3", "--shifts", "none", "--leaderboard", str(folder / "board"),
                    "--out", str(folder / "runs"))  # fmt: skip
    assert result.exit_code == 0, result.output
    run_dir = next((folder / "runs").iterdir())
    return run_dir / "seed0" / "checkpoint", read(folder / "board", "pbvi/Swimmer-v0").iloc[0]


def test_a_contradicting_policy_config_or_set_is_refused(quick_checkpoint, tmp_path):
    checkpoint, _ = quick_checkpoint
    base = [
        "run",
        "--task",
        "pbvi/Swimmer-v0",
        "--checkpoint",
        str(checkpoint),
        "--leaderboard",
        str(tmp_path),
    ]
    for extra, message in (
        (["--policy", "dnn"], "--policy 'dnn' contradicts checkpoint"),
        (["--config", "C1"], "--config 'C1' contradicts checkpoint"),
        (["--set", "epochs=5000"], "--set {'epochs': 5000} contradicts checkpoint"),
    ):
        result = runner.invoke(app, [*base, *extra])
        assert result.exit_code == 2, result.output
        assert message in result.output and "Traceback" not in result.output
    assert not list(tmp_path.glob("*.csv"))


def test_a_checkpoint_row_takes_the_checkpoints_identity(quick_checkpoint, tmp_path):
    checkpoint, trained_row = quick_checkpoint
    result = invoke("run", "--task", "pbvi/Swimmer-v0", "--checkpoint", str(checkpoint), "--episodes", "2",
                    "--shifts", "none", "--leaderboard", str(tmp_path / "b"), "--out", str(tmp_path / "r"))  # fmt: skip
    assert result.exit_code == 0, result.output
    row = read(tmp_path / "b", "pbvi/Swimmer-v0").iloc[0]
    assert (row["policy"], row["config"], row["overrides"]) == ("bvi", "C3", "epochs=3")
    assert row["config_hash"] == trained_row["config_hash"]
    assert row["protocol"].startswith("train[epochs=3];episodes=2")  # evaluated without --quick
    assert row["protocol_hash"] != trained_row["protocol_hash"]


def test_a_checkpoint_without_an_identity_record_gets_the_closest_named_config(quick_checkpoint, tmp_path):
    import shutil

    checkpoint, trained_row = quick_checkpoint
    old = tmp_path / "old"
    shutil.copytree(checkpoint, old)
    (old / "task.json").write_text(json.dumps({"task_id": "pbvi/Swimmer-v0"}) + "\n")
    identity = identify(RunSpec("pbvi/Swimmer-v0", None, checkpoint=str(old)))
    # C3 is bvi's default: on a tie the default is named
    assert (identity.policy, identity.config_name, identity.overrides) == ("bvi", "default", "epochs=3")
    assert identity.config_hash == trained_row["config_hash"]
    config = json.loads((old / "config.json").read_text())
    config["config"]["likelihood_weight"] = 1e6
    (old / "config.json").write_text(json.dumps(config))
    c2 = identify(RunSpec("pbvi/Swimmer-v0", None, checkpoint=str(old)))
    assert (c2.config_name, c2.overrides) == ("C2", "epochs=3")


# --- the plug-in contract ---------------------------------------------------------------------


class RecordingPolicy:
    """Records what the harness gives it."""

    name = "recording"
    seen: list = []

    def __init__(self, offset: float = 0.0):
        self.offset = offset

    def fit(self, demonstrations):  # the README's minimal signature: no on_epoch, progress, seed
        RecordingPolicy.seen.append((self.offset, float(np.random.random())))

    def act(self, observations):
        return np.full((len(observations), 2), self.offset, np.float32)


def test_fit_gets_only_the_keywords_its_signature_names():
    def plain(demonstrations): ...
    def some(demonstrations, *, seed=0, progress=True): ...
    def anything(demonstrations, **kwargs): ...

    offered = {"on_epoch": None, "progress": False, "seed": 3}
    assert _fit_keywords(plain, offered) == {}
    assert _fit_keywords(some, offered) == {"seed": 3, "progress": False}
    assert _fit_keywords(anything, offered) == offered


def test_a_plugin_is_built_with_its_set_values_and_seeded_per_seed(tmp_path, monkeypatch):
    monkeypatch.setattr(RecordingPolicy, "seen", [])
    import dataclasses

    spec = RunSpec("pbvi/Swimmer-v0", f"{__name__}:RecordingPolicy", overrides={"offset": 0.5}, seeds=(0, 1),
                   episodes=1, shifts="none", leaderboard_dir=None, out_dir=str(tmp_path), progress=False)  # fmt: skip
    with pytest.raises(
        PbviError,
        match=re.escape(
            "seeds must be a non-empty list of distinct integers >= 0, got [0, 1, 0] (repeated: [0])"
        ),
    ):
        dataclasses.replace(spec, seeds=(0, 1, 0))

    rows = harness.run(dataclasses.replace(spec, seeds=(0, 1)))
    rows += harness.run(dataclasses.replace(spec, seeds=(0,)))
    offsets, draws = zip(*RecordingPolicy.seen, strict=True)
    assert offsets == (0.5, 0.5, 0.5)
    assert draws[0] == draws[2] != draws[1]  # numpy's global generator is seeded per seed
    assert rows[0].policy == "recording" and rows[0].trained is True


def _readme_block(marker: str) -> str:
    text = (REPO / "README.md").read_text()
    match = re.search(re.escape(f"<!-- {marker} -->") + r"\n```(?:python|bash)\n(.*?)```", text, re.DOTALL)
    assert match, f"README has no fenced block after <!-- {marker} -->"
    return match.group(1)


def test_the_readme_plugin_example_runs_as_written(tmp_path, monkeypatch):
    code, command = _readme_block("plugin-example"), _readme_block("plugin-command").strip()
    assert len(code.strip().splitlines()) <= 25
    args = shlex.split(command)
    assert args[0] == "pbvi-bench"
    file_name = next(a for a in args if ".py:" in a).split(":")[0]
    monkeypatch.chdir(tmp_path)
    Path(file_name).write_text(code)
    result = runner.invoke(app, args[1:], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    frame = read(tmp_path / "runs" / "leaderboard", "pbvi/Swimmer-v0")  # the default folder, not leaderboard/
    assert not (tmp_path / "leaderboard").exists()
    assert frame["failed_episodes"].eq(0).all()
    assert frame["nll_gibbs"].notna().all() and frame["policy_hash"].notna().all()


def test_overrides_text_parses_back_to_the_values_that_wrote_it():
    from pbvi_bench.protocol import format_overrides, parse_overrides, parse_value

    values = {"epochs": 300, "lr": 0.01, "hidden": [90, 30], "deterministic": False, "weights": "sha256:ab12",
              "config": "C3", "prior_loss": None}  # fmt: skip
    text = format_overrides(values)
    assert (
        text
        == "config=C3;deterministic=False;epochs=300;hidden=[90, 30];lr=0.01;prior_loss=None;weights=sha256:ab12"
    )
    assert parse_overrides(text) == values
    assert parse_overrides("") == {}
    # JSON spellings from the command line, and a float that must stay a float
    assert (parse_value("true"), parse_value("2.5"), parse_value("2"), parse_value("[1,2]")) == (
        True,
        2.5,
        2,
        [1, 2],
    )
    assert isinstance(parse_value("2"), int) and isinstance(parse_value("2.5"), float)
