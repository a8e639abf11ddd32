"""The evaluation protocol: everything besides the policy's config and seed that changes what a row means.

Two rows may be pooled across seeds only when they were made under the same protocol: the same
training overrides, the same number of rollouts on the same evaluated envs, the same posterior
samples, confidence and bounded loss, the same kind of actions. A `Protocol` is frozen; its
`hash` is the `protocol_hash` column and `describe()` the readable `protocol` column. The
leaderboard groups, and the sweep resumes, on (task, env, policy, config_hash, protocol_hash).
"""

from __future__ import annotations

import ast
import hashlib
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from pbvi_bench.errors import PbviError

DEFAULT_EPISODES = 100
"""Reward rollouts per evaluated env of the reference protocol (rows made before it used 10)."""
EVAL_SEED = 10_000
"""Reset seed of the first scoring episode: episode i of every policy on an env resets with
EVAL_SEED + i, so rows of one protocol pair episode by episode (common random numbers)."""
INERTIA = ("recomputed", "kept")
"""The shifted bodies' physics: inertias recomputed from the edited bodies (the default), or kept
from the body before its masses changed (the original code's run-time `body_mass` edit)."""
DEFAULT_POSTERIOR_SAMPLES = 100
DEFAULT_DELTA = 0.05
DEFAULT_LOSS = (0.05, 2.0, 4.0)
DEFAULT_TRACE_POINTS = 100
QUICK = {"epochs": 30, "episodes": 2, "posterior_samples": 20, "trace_points": 10}
"""What `--quick` changes: few epochs, few rollouts, few posterior samples, few traced epochs."""


def format_overrides(values: Mapping[str, Any]) -> str:
    """`{"epochs": 300, "lr": 0.01}` -> `epochs=300;lr=0.01` (sorted keys; the `overrides` column)."""
    return ";".join(f"{key}={values[key]}" for key in sorted(values))


def parse_value(raw: str) -> Any:
    """A `--set` or `overrides` value as typed: JSON where it parses (`300`, `2.5`, `[90, 30]`,
    `true`), a Python literal as `format_overrides` writes one (`True`, `None`), else the string.

    Integers stay integers and `2.5` a float, so a config check refuses `epochs=2.5` instead of
    truncating it.
    """
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        pass
    try:
        return ast.literal_eval(raw)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return raw


def parse_overrides(text: str) -> dict[str, Any]:
    """The inverse of `format_overrides`: `epochs=300;lr=0.01` -> `{"epochs": 300, "lr": 0.01}`."""
    values: dict[str, Any] = {}
    for item in text.split(";") if text else ():
        key, sep, raw = item.partition("=")
        if sep and key:
            values[key] = parse_value(raw)
    return values


@dataclass(frozen=True)
class Protocol:
    """How a row was produced, apart from the policy's config and the seed.

    Attributes:
        training: the training overrides as resolved (from the checkpoint when one is given):
            the config keys that differ from the named config's committed values, formatted by
            `format_overrides` (`epochs=30` for a `--quick` fit); empty for the config's own values.
        quick: the run was made with `--quick`.
        episodes: reward rollouts per evaluated env.
        envs: the evaluated env ids, in order (the task first).
        posterior_samples: posterior samples m of the certificate's Monte-Carlo step.
        delta: the certificate's confidence parameter (confidence 1 - delta).
        loss: the bounded NLL's (sigma_min, sigma_max, z_max).
        trace_points: epochs of training that get a monitored bound in the trace.
        deterministic: actions are the policy's deterministic `act` (False: sampled actions).
        certify_episodes: episodes of the task's certify split the fresh-episode certificate
            uses (0: none). A field added after the others: it enters the hash only when set,
            so the rows made before it keep theirs.
        certify_step: the fresh-episode certificate's bound, "kl" or "bernstein"
            (`bounds.fresh_episode_bound`); in the hash only when not "kl".
        perturbed_certificate: networks m of the perturbed-network certificate's Monte-Carlo
            step (0: none); like `certify_episodes`, in the hash only when set.
        monte_carlo: the certificates' Monte-Carlo step, "kl" or "bernstein"
            (`bounds.certified_bound`); in the hash only when not "kl".
        certify_sha256: the SHA-256 of the certify split the fresh-episode certificate used
            (empty without one), so rows of re-collected splits never pool; in the hash only
            when set.
        eval_seed: episode i of every evaluated env resets with `eval_seed + i`, whatever the
            policy: two rows of one protocol on one env saw the same starts, episode by episode
            (paired). Every row so far used `EVAL_SEED`, so it enters the hash only when another;
            `describe()` always states it.
        demos: the policy was trained on the first `demos` episodes of the training split
            (0: all of them); in the hash only when set.
        inertia: the shifted envs' physics (`INERTIA`): "recomputed" (the default), or "kept",
            the original code's (masses set at run time, inertias of the body before its mass
            changes); in the hash only when "kept".
        candidates: the first 12 hex digits of the SHA-256 of the pbb candidate file the run's
            certificate was chosen from and pays ln K for (`policies.pbb_candidates`; empty for
            other policies and for pbb rows made before candidate files); in the hash only when set.
    """

    training: str = ""
    quick: bool = False
    episodes: int = DEFAULT_EPISODES
    envs: tuple[str, ...] = ()
    posterior_samples: int = DEFAULT_POSTERIOR_SAMPLES
    delta: float = DEFAULT_DELTA
    loss: tuple[float, float, float] = DEFAULT_LOSS
    trace_points: int = DEFAULT_TRACE_POINTS
    deterministic: bool = True
    certify_episodes: int = 0
    certify_step: str = "kl"
    perturbed_certificate: int = 0
    monte_carlo: str = "kl"
    certify_sha256: str = ""
    eval_seed: int = EVAL_SEED
    demos: int = 0
    inertia: str = "recomputed"
    candidates: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "envs", tuple(self.envs))
        object.__setattr__(self, "loss", tuple(float(v) for v in self.loss))
        object.__setattr__(self, "delta", float(self.delta))
        if self.inertia not in INERTIA:
            raise PbviError(f"inertia must be one of {', '.join(INERTIA)}, got {self.inertia!r}")
        if self.candidates and not _SHORT_SHA256.fullmatch(self.candidates):
            raise PbviError(
                f"candidates must be 12 lowercase hex digits of a SHA-256, got {self.candidates!r}"
            )
        for name in ("demos", "eval_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise PbviError(f"{name} must be an integer >= 0, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (tuples become lists)."""
        values = asdict(self)
        values["envs"] = list(self.envs)
        values["loss"] = list(self.loss)
        for name, unset in OPTIONAL_FIELDS.items():
            if values[name] == unset:
                del values[name]
        return values

    @property
    def hash(self) -> str:
        """A stable 12-hex content hash of every field (the `protocol_hash` column)."""
        payload = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(payload.encode()).hexdigest()[:12]

    def describe(self) -> str:
        """A readable one-line form without commas (the `protocol` column); the hash tells protocols apart exactly."""
        parts = [f"train[{self.training}]" if self.training else "train[config]"]
        if self.quick:
            parts.append("quick")
        parts += [
            f"episodes={self.episodes}",
            f"envs={len(self.envs)}",
            f"posterior_samples={self.posterior_samples}",
            f"delta={self.delta:g}",
            f"loss={loss_text(self.loss)}",
            f"trace_points={self.trace_points}",
            "actions=deterministic" if self.deterministic else "actions=stochastic",
            f"resets=paired:{self.eval_seed}+i",
        ]
        if self.certify_episodes:
            parts.append(f"certify_episodes={self.certify_episodes}")
        if self.certify_step != "kl":
            parts.append(f"certify_step={self.certify_step}")
        if self.perturbed_certificate:
            parts.append(f"perturbed_certificate={self.perturbed_certificate}")
        if self.monte_carlo != "kl":
            parts.append(f"monte_carlo={self.monte_carlo}")
        if self.demos:
            parts.append(f"demos={self.demos}")
        if self.inertia != "recomputed":
            parts.append(f"inertia={self.inertia}")
        if self.candidates:
            parts.append(f"candidates={self.candidates}")
        if self.certify_sha256:
            parts.append(f"certify_sha256={self.certify_sha256[:12]}")
        return ";".join(parts)

    @classmethod
    def parse(cls, description: str, envs: Sequence[str], *, certify_sha256: str = "") -> Protocol:
        """The protocol that `describe()` wrote as `description`, its envs given (the text has their count).

        The text holds 12 hex digits of a certify split's SHA-256: a description with them needs
        the full checksum as `certify_sha256` (a row's `certify_sha256` column), which must begin
        with them. Compare the result's hash with the recorded one before relying on it.

        Raises:
            PbviError: text that `describe()` cannot have written, another number of envs, or a
                certify split's digits without the checksum they begin (or a checksum without them).
        """
        match = _DESCRIPTION.fullmatch(description)
        if match is None:
            raise PbviError(f"not a protocol description pbvi-bench can parse: {description!r}")
        fields = match.groupdict()
        if int(fields["envs"]) != len(envs):
            raise PbviError(
                f"protocol {description!r} has {fields['envs']} envs, got {len(envs)}: {list(envs)!r}"
            )
        short = fields["certify_sha256"] or ""
        if short and not certify_sha256.startswith(short):
            raise PbviError(
                f"protocol {description!r} names certify split {short}: give the SHA-256 that begins with it "
                f"(the row's certify_sha256), got {certify_sha256!r}"
            )
        if certify_sha256 and not short:
            raise PbviError(
                f"protocol {description!r} names no certify split, got certify_sha256={certify_sha256!r}"
            )
        return cls(
            training="" if fields["training"] == "config" else fields["training"],
            quick=bool(fields["quick"]),
            episodes=int(fields["episodes"]),
            envs=tuple(envs),
            posterior_samples=int(fields["posterior_samples"]),
            delta=float(fields["delta"]),
            loss=(float(fields["sigma_min"]), float(fields["sigma_max"]), float(fields["z_max"])),
            trace_points=int(fields["trace_points"]),
            deterministic=fields["actions"] == "deterministic",
            certify_episodes=int(fields["certify_episodes"] or 0),
            certify_step=fields["certify_step"] or "kl",
            perturbed_certificate=int(fields["perturbed_certificate"] or 0),
            monte_carlo=fields["monte_carlo"] or "kl",
            demos=int(fields["demos"] or 0),
            inertia=fields["inertia"] or "recomputed",
            eval_seed=int(fields["eval_seed"] or EVAL_SEED),
            candidates=fields["candidates"] or "",
            certify_sha256=certify_sha256,
        )


OPTIONAL_FIELDS = {
    "certify_episodes": 0,
    "certify_step": "kl",
    "perturbed_certificate": 0,
    "monte_carlo": "kl",
    "certify_sha256": "",
    "eval_seed": EVAL_SEED,
    "demos": 0,
    "inertia": "recomputed",
    "candidates": "",
}
"""Fields added after the first protocols, with their unset values: each enters the hash only when set."""
_NUMBER = r"[-+0-9.eE]+"
_DESCRIPTION = re.compile(
    rf"train\[(?P<training>.*?)\](?P<quick>;quick)?;episodes=(?P<episodes>\d+);envs=(?P<envs>\d+)"
    rf";posterior_samples=(?P<posterior_samples>\d+);delta=(?P<delta>{_NUMBER})"
    rf";loss=sigma\[(?P<sigma_min>{_NUMBER}):(?P<sigma_max>{_NUMBER})\]z(?P<z_max>{_NUMBER})"
    rf";trace_points=(?P<trace_points>\d+);actions=(?P<actions>deterministic|stochastic)"
    r"(?:;resets=paired:(?P<eval_seed>\d+)\+i)?"
    rf"(?:;certify_episodes=(?P<certify_episodes>\d+))?(?:;certify_step=(?P<certify_step>[a-z]+))?"
    rf"(?:;perturbed_certificate=(?P<perturbed_certificate>\d+))?"
    r"(?:;monte_carlo=(?P<monte_carlo>[a-z]+))?(?:;demos=(?P<demos>\d+))?(?:;inertia=(?P<inertia>[a-z]+))?"
    r"(?:;candidates=(?P<candidates>[0-9a-f]{12}))?(?:;certify_sha256=(?P<certify_sha256>[0-9a-f]{12}))?"
)
_SHORT_SHA256 = re.compile(r"[0-9a-f]{12}")
VARIANT_PARTS = re.compile(r";(?:demos=\d+|inertia=\w+)")
"""The parts of a protocol description (`describe()`) that make its rows a variant of the experiment:
training on the first k demonstrations (`demos`), the shifted bodies' kept inertia (`inertia`)."""


def loss_text(loss: tuple[float, float, float]) -> str:
    """A bounded loss's (sigma_min, sigma_max, z_max) as a protocol description writes it: `sigma[0.05:2]z4`."""
    sigma_min, sigma_max, z_max = loss
    return f"sigma[{sigma_min:g}:{sigma_max:g}]z{z_max:g}"


def named_loss(text: str) -> str | None:
    """The name in `bounded_loss.LOSSES` of a bounded loss written as a protocol writes it (`loss_text`);
    None for a loss no name has."""
    # imported here: the modules that read protocols (stats among them) stay free of the metrics
    from pbvi_bench.bounded_loss import LOSSES

    for name, loss in LOSSES.items():
        if loss_text((loss.sigma_min, loss.sigma_max, loss.z_max)) == text:
            return name
    return None


def loss_name(description: str) -> str:
    """The name in `bounded_loss.LOSSES` of a protocol description's bounded loss (`default` where the
    description names none, as a schema-1 row's); the loss's own text where no name has it."""
    text = fields(description).get("loss", "")
    if not text:
        return "default"
    return named_loss(text) or text


def is_variant(description: str) -> bool:
    """Whether a protocol description is a variant's (`VARIANT_PARTS`): such rows never stand in for
    the experiment's own where a choice of protocol is made."""
    return VARIANT_PARTS.search(description) is not None


def evaluated_envs(description: str) -> int:
    """The number of envs a protocol description says its run scored (0 where it does not say)."""
    found = re.search(r";envs=(\d+)", description)
    return int(found.group(1)) if found else 0


def preference(
    description: str, *, covers: bool, seeds: int, episodes: Sequence[float], overrides: str
) -> tuple[bool, bool, bool, int, int, float, bool, str]:
    """The key that orders one (task, policy, config)'s protocols where one of them is kept (smallest first).

    The one rule of the report (`report.frames.one_protocol`) and the score matrices
    (`aggregates.score_matrix`): the experiment's own protocol before a variant's (`is_variant`);
    then one that `covers` the envs asked for; then the reference protocol's episodes
    (`DEFAULT_EPISODES` on every row); then most `seeds`; then the run that scored more envs, then
    more episodes per env; then the config's own values (no `overrides`), then the overrides' text.

    Args:
        description: the protocol's description (`Protocol.describe()`).
        covers: whether its rows score every env the caller needs (a task's paper shifts; a matrix's columns).
        seeds: its seeds (complete ones, where the caller counts them so).
        episodes: each row's episodes per env (NaN where a row has none; empty where no row says).
        overrides: its rows' overrides (`format_overrides`), `""` for the config's own values.
    """
    known = [float(value) for value in episodes if value == value]  # NaN != NaN
    reference = len(known) == len(episodes) > 0 and all(value == DEFAULT_EPISODES for value in known)
    return (
        is_variant(description), not covers, not reference, -seeds,
        -evaluated_envs(description), -max(known, default=0.0), overrides != "", overrides,
    )  # fmt: skip


def legacy_protocol(overrides: str, episodes: int, envs: Sequence[str], *, learner: bool) -> Protocol:
    """The protocol of a schema-1 row, which recorded only `overrides` and `episodes`.

    Schema-1 rows were made with the defaults of their time for everything they do not record
    (100 posterior samples, delta 0.05, the default bounded loss, 100 trace points, deterministic
    actions), `--quick` marked as `quick` in `overrides` (30 epochs for a learner, 20 posterior
    samples, 10 trace points), and the envs of a run are the rows sharing its run id and seed.
    """
    tokens = [token for token in (overrides or "").split(";") if token]
    quick = "quick" in tokens
    training = {key: value for key, _, value in (t.partition("=") for t in tokens if t != "quick")}
    if quick and learner:
        training["epochs"] = str(min(int(training.get("epochs", QUICK["epochs"])), QUICK["epochs"]))
    return Protocol(
        training=format_overrides(training),
        quick=quick,
        episodes=int(episodes),
        envs=tuple(envs),
        posterior_samples=QUICK["posterior_samples"] if quick else DEFAULT_POSTERIOR_SAMPLES,
        trace_points=QUICK["trace_points"] if quick else DEFAULT_TRACE_POINTS,
    )


def _parts(description: str) -> dict[str, str]:
    """`train[epochs=2];quick;episodes=2;...` -> {"train": "train[epochs=2]", "quick": "quick", "episodes": ...}.

    A description written before the resets were stated gets the shared resets every row used.
    """
    parts = {re.split(r"[=\[]", part, maxsplit=1)[0]: part for part in description.split(";") if part}
    parts.setdefault("resets", f"resets=paired:{EVAL_SEED}+i")
    return parts


def fields(description: str) -> dict[str, str]:
    """A protocol description's parts by name, each with its value: the text after the name's `=`.

    Example: `train[epochs=2];quick;episodes=10;loss=sigma[0.05:2]z4` ->
    `{"train": "[epochs=2]", "quick": "", "episodes": "10", "loss": "sigma[0.05:2]z4", "resets": ...}`.
    A description written before the resets were stated gets the shared resets every row used.
    """
    return {name: part[len(name) :].removeprefix("=") for name, part in _parts(description).items()}


def differences(description: str, other: str) -> list[tuple[str, str, str]]:
    """What two protocol descriptions (`Protocol.describe()`) set differently, part by part.

    Args:
        description: one protocol's `protocol` text, e.g. `train[epochs=2];episodes=2;envs=1;...`.
        other: the protocol it is compared with.

    Returns:
        (name, its part, the other's part) for each part that differs, in the order of
        `description` then `other`; a part one side lacks is `""` there (`quick`, `demos=3`).
        Empty when the texts agree (the hashes may still differ: another set of as many envs).
        A text without the `resets` part (written before it was stated) has the shared resets.
    """
    ours, theirs = _parts(description), _parts(other)
    names = [*ours, *(name for name in theirs if name not in ours)]
    return [(n, ours.get(n, ""), theirs.get(n, "")) for n in names if ours.get(n, "") != theirs.get(n, "")]
