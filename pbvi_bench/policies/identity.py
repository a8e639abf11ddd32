"""What a row says produced it: the policy's label, config, training overrides and content hash.

The identity comes from the artefact. For a built-in learner it is its name, the named config
and the keys that differ from that config; for a plug-in, the name the class declares (class
attribute `name`; else `file.py:Class` or `module:Class`) and the SHA-256 of its source file
and of the files it declares it loads (`loaded_files`, see `pbvi_bench.policies.plugins`); for
`sb3:` and `expert`, the SHA-256 of the model zip and of the normalization statistics it is
scored with. An `sb3:` model's label carries 8 hex digits of that hash
(`sb3:model.zip@1a2b3c4d`), so two models never share one.

Identical runs get identical identities, however they are spelled:

- an override equal to the value it replaces is dropped before anything is hashed: for a
  learner, the named config's value or, for a key the config file does not set, the config
  class's default; for a plug-in, the constructor's default (`inspect.signature`); for `sb3:`
  and `expert`, `deterministic=true` and the `algorithm` the zip records. Values are equal
  when their JSON is (`epochs=5000` equals 5000, not 5000.0; `true` is not 1);
- a plug-in override that names one of its loaded files (a string path that resolves to it) is
  replaced, in the hashed config and the `overrides` column, by `sha256:` and 16 hex digits of
  the file's content; the class is still built with the path. The same weights at another path
  pool; other weights at the same path do not (the file's hash is also in `policy_hash`);
- an `sb3:` model's `normalization` path never enters the config: the statistics' content is
  in `policy_hash` (under a fixed name: `normalization.npz` for a `.npz`, `vecnormalize.pkl` for
  a pickle, whatever the file is called), so statistics named with `--set normalization=PATH`
  and the same ones found beside the zip are one run. The committed expert takes no
  `normalization` (its own statistics are part of the package).

Rows keep the hashes they were written with. A row made before these rules with an override
equal to its default, or of an `sb3:` model (labelled without the hash), does not pool with
new runs of the same thing; no committed row is either. A checkpoint carries the identity it
was trained under (`task.json`); evaluating it takes that identity, and a contradicting
`--policy`, `--config` or `--set` is an error.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pbvi_bench import policies
from pbvi_bench.checks import check_flag
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.experts import EXPERTS_DIR, expert_name, infer_algorithm
from pbvi_bench.policies.learner import read_config_file
from pbvi_bench.policies.plugins import (
    NORMALIZATION_FILE,
    SB3_CONFIG_KEYS,
    SB3_PREFIX,
    VECNORMALIZE_FILE,
    VECNORMALIZE_NAMES,
    model_file,
    normalization_files,
    resolve_class,
)
from pbvi_bench.protocol import QUICK, format_overrides

IDENTITY_FILE = "task.json"
"""The identity record written into every run checkpoint (with the task it was trained on)."""
RESERVED_NAMES = ("bvi", "dnn", "mcdropout", "ensemble", "pbb", "expert", "sb3")
LABEL_HASH_DIGITS = 8
"""Hex digits of `policy_hash` an `sb3:` model's label carries."""


@dataclass(frozen=True)
class PolicyIdentity:
    """The identifying columns of a row, and what to build.

    Attributes:
        task_id: the nominal task the policy is (or was) trained for.
        build: what `policies.make` builds: a learner name or a plug-in spec.
        policy: the row's `policy` label.
        config_name: the row's `config`: a named config, `default`, or a config file as given.
        config: the resolved config keys (without `seed`), as hashed.
        overrides: the keys that differ from the named config (`format_overrides`).
        policy_hash: SHA-256 prefix of the plug-in's source or the model files; empty for learners.
        trained: whether the harness fits it on the training split.
        arguments: the keyword arguments the policy is built with, where they differ from
            `config` (a plug-in's path to a loaded file, which `config` holds as the file's hash;
            an `sb3:` model's `normalization` path); None: `config`. Not hashed.
        warnings: what the rows' reader should know that no column says (an `sb3:` model scored
            without observation normalization); not recorded, not hashed.
    """

    task_id: str
    build: str
    policy: str
    config_name: str
    config: dict[str, Any] = field(default_factory=dict)
    overrides: str = ""
    policy_hash: str = ""
    trained: bool = True
    arguments: dict[str, Any] | None = None
    warnings: tuple[str, ...] = ()

    @property
    def build_arguments(self) -> dict[str, Any]:
        """The keyword arguments `policies.make(build, ...)` gets: `arguments`, else `config`."""
        return dict(self.config if self.arguments is None else self.arguments)

    @property
    def config_hash(self) -> str:
        """Short content hash of the policy label, its config (without seed) and a plug-in's content hash.

        The committed expert is versioned with the package (`git_commit`, `pbvi_bench_version`),
        so its file hash is recorded in the row but not hashed in: rows of schema 1, which did
        not record it, keep resuming and pooling with new ones.
        """
        payload: dict[str, Any] = {
            "policy": self.policy,
            "config": {k: v for k, v in sorted(self.config.items()) if k != "seed"},
        }
        if self.policy_hash and self.policy != "expert":
            payload["policy_hash"] = self.policy_hash
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:12]

    def record(self) -> dict[str, Any]:
        """The `task.json` record of a checkpoint (`arguments` only where it differs from `config`)."""
        record = {
            "task_id": self.task_id,
            "build": self.build,
            "policy": self.policy,
            "config_name": self.config_name,
            "config": self.config,
            "overrides": self.overrides,
            "policy_hash": self.policy_hash,
            "trained": self.trained,
        }
        if self.arguments is not None:
            record["arguments"] = self.arguments
        return record


def file_hash(*paths: Path) -> str:
    """SHA-256 prefix (16 hex) of the names and bytes of `paths`, in order (missing files are skipped)."""
    return _named_hash([(path.name, path) for path in paths if path.is_file()])


def _named_hash(entries: Sequence[tuple[str, Path]]) -> str:
    """SHA-256 prefix (16 hex) of `name NUL bytes` for each (name, file), in order."""
    digest = hashlib.sha256()
    for name, path in entries:
        digest.update(name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def content_token(path: Path) -> str:
    """`sha256:` and the first 16 hex digits of the SHA-256 of the file's bytes (not its name)."""
    return "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def _same(a: Any, b: Any) -> bool:
    """Whether two config values are one value: their JSON is the same (a tuple is its list)."""
    return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


def sb3_files(path: str | Path, normalization: str | Path | None = None) -> list[Path]:
    """The model zip of an `sb3:` path (a zip or a folder holding `model.zip`) and the normalization files it is scored with."""
    model = model_file(path)
    return [model, *normalization_files(model, normalization)]


def _sb3_hash(files: Sequence[Path]) -> str:
    """The model's `policy_hash`: the zip by its name, each normalization file by a fixed name of its kind."""
    model, *side = files
    kinds = [(NORMALIZATION_FILE if path.suffix == ".npz" else VECNORMALIZE_FILE, path) for path in side]
    return _named_hash([(model.name, model), *kinds])


def learner_identity(
    task_id: str, name: str, config_name: str | None, overrides: dict[str, Any], *, quick: bool
) -> PolicyIdentity:
    """The identity of a built-in learner; the config is validated here, before any training.

    An override equal to the value it replaces (the named config's, else the config class's
    default) is dropped first, so it changes neither the config nor the overrides.
    """
    base = policies.load_config(name, config_name)
    _validated(name, policies.load_config(name, config_name, overrides or None))
    config_class = policies.LEARNERS[name].config_class
    resolved = config_class.from_dict(base, learner=name).to_dict()
    kept = {key: value for key, value in overrides.items() if not _same(value, resolved[key])}
    config = policies.load_config(name, config_name, kept or None)
    if quick and "epochs" in config:
        config["epochs"] = min(config["epochs"], QUICK["epochs"])
    _validated(name, config)
    changed = {k: v for k, v in config.items() if k != "seed" and base.get(k) != v}
    return PolicyIdentity(
        task_id=task_id,
        build=name,
        policy=name,
        config_name=config_name or "default",
        config={k: v for k, v in config.items() if k != "seed"},
        overrides=format_overrides(changed),
    )


def _validated(name: str, config: dict[str, Any]) -> None:
    policies.LEARNERS[name].config_class.from_dict(config, learner=name)


def plugin_identity(task_id: str, spec: str, overrides: dict[str, Any]) -> PolicyIdentity:
    """The identity of a plug-in class (`module:Class`, `file.py:Class`) or an `sb3:` model.

    Overrides equal to the constructor's defaults are dropped; one that names a loaded file
    (`loaded_files`) is hashed as `sha256:...` of its content (the module docstring's rules).
    """
    if spec.startswith(SB3_PREFIX):
        return _model_identity(task_id, model_file(spec[len(SB3_PREFIX) :]), spec, overrides, expert=False)
    cls = resolve_class(spec)
    location, _, class_name = spec.rpartition(":")
    declared = inspect.getattr_static(cls, "name", None)
    if declared is not None:
        if not isinstance(declared, str) or not declared.strip() or any(c in declared for c in ",\n\r"):
            raise PbviError(f"plug-in {spec!r} declares name = {declared!r}: it must be a one-line string")
        if declared in RESERVED_NAMES:
            raise PbviError(
                f"plug-in {spec!r} declares name = {declared!r}, a built-in policy's name; "
                f"choose another (reserved: {', '.join(RESERVED_NAMES)})"
            )
        label = declared
    elif location.endswith(".py") or "/" in location or "\\" in location:
        label = f"{Path(location).name}:{class_name}"
    else:
        label = spec
    files = loaded_files(cls, spec, overrides)
    tokens = {path.resolve(): content_token(path) for path in files}

    def hashed(value: Any) -> Any:
        if not tokens or not isinstance(value, str | os.PathLike) or not str(value):
            return value
        try:
            return tokens.get(Path(value).expanduser().resolve(), value)
        except (OSError, ValueError, RuntimeError):  # not a path this system can resolve
            return value

    defaults = _constructor_defaults(cls)
    kept = {
        key: value
        for key, value in overrides.items()
        if not (key in defaults and _same(hashed(value), hashed(defaults[key])))
    }
    config = {key: hashed(value) for key, value in kept.items()}
    source = inspect.getsourcefile(cls)
    entries = [(Path(source).name, Path(source))] if source and Path(source).is_file() else []
    entries += [("loaded", path) for path in files]
    return PolicyIdentity(
        task_id=task_id,
        build=spec,
        policy=label,
        config_name="default",
        config=config,
        overrides=format_overrides(config),
        policy_hash=_named_hash(entries) if entries else "",
        trained=callable(getattr(cls, "fit", None)),
        arguments=None if config == kept else kept,
    )


def loaded_files(cls: type, spec: str, arguments: Mapping[str, Any]) -> list[Path]:
    """The files a plug-in class declares it loads when built with `arguments` (`loaded_files`).

    Returns:
        The paths as declared (relative ones relative to the working directory); empty when the
        class declares none.

    Raises:
        PbviError: when `loaded_files` raises, returns something other than a list of paths,
            or names a file that does not exist.
    """
    declared = getattr(cls, "loaded_files", None)
    if declared is None:
        return []
    if callable(declared):
        try:
            declared = declared(**arguments)
        except Exception as error:
            raise PbviError(
                f"plug-in {spec!r}: loaded_files(**{dict(arguments)!r}) raised {type(error).__name__}: {error}"
            ) from error
    if isinstance(declared, str | os.PathLike) or not isinstance(declared, Sequence):
        raise PbviError(
            f"plug-in {spec!r}: loaded_files must be (or return) a list of file paths, got {declared!r}"
        )
    paths = []
    for item in declared:
        if not isinstance(item, str | os.PathLike) or not Path(item).expanduser().is_file():
            raise PbviError(
                f"plug-in {spec!r} declares loaded file {item!r}, which is not a file "
                f"(relative paths are taken from the working directory {os.getcwd()!r})"
            )
        paths.append(Path(item).expanduser())
    return paths


def _constructor_defaults(cls: type) -> dict[str, Any]:
    """The keyword parameters of `cls(...)` that have a default, with it."""
    try:
        parameters = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return {}
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return {p.name: p.default for p in parameters if p.kind in kinds and p.default is not p.empty}


def expert_identity(task_id: str, overrides: dict[str, Any]) -> PolicyIdentity:
    """The identity of a task's committed expert (an SB3 model shipped with the package)."""
    model = EXPERTS_DIR / expert_name(task_id) / "model.zip"
    if not model.exists():
        raise PbviError(f"no committed expert for {task_id!r} at {str(model)!r}")
    return _model_identity(task_id, model, f"sb3:{model}", overrides, expert=True)


def _model_identity(
    task_id: str, model: Path, build: str, overrides: Mapping[str, Any], *, expert: bool
) -> PolicyIdentity:
    """The identity of an SB3 model (`sb3:` or the committed expert), its defaults dropped."""
    for key in overrides:
        if key not in SB3_CONFIG_KEYS:
            raise unknown_name("sb3 plug-in config key", key, SB3_CONFIG_KEYS)
    check_flag("deterministic", overrides.get("deterministic", True))
    if expert and "normalization" in overrides:
        raise PbviError(
            f"normalization={overrides['normalization']!r}: the committed expert is scored with its own "
            f"statistics; score the model as --policy sb3:{model} with --set normalization=PATH"
        )
    named = overrides.get("normalization")
    files = sb3_files(model, named)
    policy_hash = _sb3_hash(files)
    try:
        recorded: str | None = infer_algorithm(model)
    except PbviError:
        recorded = None
    defaults = {"deterministic": True, "algorithm": recorded}
    config = {
        key: value
        for key, value in overrides.items()
        if key != "normalization" and not _same(value, defaults[key])
    }
    arguments = None if named is None else {**config, "normalization": named}
    label = "expert" if expert else f"{SB3_PREFIX}{model.name}@{policy_hash[:LABEL_HASH_DIGITS]}"
    warnings = () if files[1:] or _trained_unnormalized(model) else (_unnormalized_warning(label, model),)
    return PolicyIdentity(
        task_id=task_id,
        build=build,
        policy=label,
        config_name="default",
        config=config,
        overrides=format_overrides(config),
        policy_hash=policy_hash,
        trained=False,
        arguments=arguments,
        warnings=warnings,
    )


def _trained_unnormalized(model: Path) -> bool:
    """Whether the model's `expert.json` (a pbvi-bench expert's record) says it saw raw observations."""
    record = model.parent / "expert.json"
    try:
        return json.loads(record.read_text())["config"]["normalize_observations"] is False
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _unnormalized_warning(label: str, model: Path) -> str:
    names = [NORMALIZATION_FILE, *dict.fromkeys(n.format(stem=model.stem) for n in VECNORMALIZE_NAMES)]
    return (
        f"{label} was scored on raw observations: no normalization statistics beside {str(model)!r} "
        f"(looked for {', '.join(names)}); a model trained under VecNormalize scores wrongly without "
        "them: name them with --set normalization=PATH"
    )


def checkpoint_identity(folder: str | Path) -> PolicyIdentity:
    """The identity a checkpoint was trained under, from its `task.json` (and `config.json`).

    Checkpoints written before identities were recorded hold only the task id; their identity
    is rebuilt from `config.json`: the learner's name, and the named config that its values
    differ least from (ties: the default, then file order).

    Raises:
        PbviError: when the folder is not a pbvi-bench run checkpoint.
    """
    folder = Path(folder)
    path = folder / IDENTITY_FILE
    if not path.is_file():
        raise PbviError(
            f"checkpoint {str(folder)!r} has no {IDENTITY_FILE} (not a pbvi-bench run checkpoint)"
        )
    try:
        record = json.loads(path.read_text())
        task_id = record["task_id"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as error:
        raise PbviError(
            f"{str(path)!r} is not a checkpoint record: {type(error).__name__}: {error}"
        ) from None
    if "policy" in record:
        return PolicyIdentity(
            task_id=task_id,
            build=record["build"],
            policy=record["policy"],
            config_name=record["config_name"],
            config=dict(record["config"]),
            overrides=record["overrides"],
            policy_hash=record["policy_hash"],
            trained=bool(record["trained"]),
            arguments=record.get("arguments"),
        )
    return _legacy_checkpoint_identity(folder, task_id)


def _legacy_checkpoint_identity(folder: Path, task_id: str) -> PolicyIdentity:
    saved = read_config_file(folder)
    name = saved["name"]
    if name not in policies.LEARNERS:
        identity = plugin_identity(task_id, name, {})
        return PolicyIdentity(**{**identity.record(), "config": saved["config"]})
    config_class = policies.LEARNERS[name].config_class
    full = config_class.from_dict(saved["config"], learner=name).to_dict()
    named = [None, *policies._read_toml(policies.config_path(name)).get("configs", {})]
    best: tuple[int, str | None, dict[str, Any], dict[str, Any]] | None = None
    for candidate in named:
        resolved = policies.load_config(name, candidate)
        base = config_class.from_dict(resolved, learner=name).to_dict()
        diff = {k: full[k] for k in full if k != "seed" and full[k] != base[k]}
        if best is None or len(diff) < best[0]:
            best = (len(diff), candidate, resolved, diff)
    _, candidate, resolved, diff = best
    config = {k: v for k, v in {**resolved, **diff}.items() if k != "seed"}
    return PolicyIdentity(
        task_id=task_id,
        build=name,
        policy=name,
        config_name=candidate or "default",
        config=config,
        overrides=format_overrides(diff),
    )
