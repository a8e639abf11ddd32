"""The leaderboard row: its fields (`ScoreResult`), the schema versions the reader accepts, the column kinds."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

SCHEMA_VERSION = 6
"""The leaderboard schema written by this version (1: before protocol identity; 2: before the
paper bound's λ, the certificate's validity and the fresh-episode certificate; 3: before the
certify split's checksum and the perturbed-network certificate; 4: before the per-step
certificate's effective sample size; 5: before the machine)."""


@dataclass(frozen=True, kw_only=True)
class ScoreResult:
    """One leaderboard row: a policy trained with one seed, evaluated on one env.

    Units: returns are undiscounted episode sums; NLLs are nats per step in the actions' own
    units (summed over action dimensions) unless named `paper_units` (z-scored actions, the
    paper's); bounded-loss risks and certified bounds lie in [0, 1]. `None` means "does not
    apply" (e.g. no certificate for a policy without a posterior) and is written as an empty cell.
    The paper's bound carries λ (`paper_bound_lambda`) and is compared with λ times the NLL; a
    certificate whose predictor uses the certified data beyond Q has `cert_valid` false, its
    reasons in `cert_invalid_reason` and no `cert_bound_holds`.
    The identifiers say exactly what produced the row: rows pool across seeds only when their
    (task, env, policy, config, config_hash, protocol_hash) agree.
    """

    # identifiers
    schema_version: int = SCHEMA_VERSION
    run_id: str
    time: str
    task: str
    env: str
    env_role: str
    shift_value: float
    policy: str
    config: str
    overrides: str
    config_hash: str
    policy_hash: str = ""
    trained: bool | None = None
    protocol: str | None = None
    protocol_hash: str | None = None
    seed: int
    # reward
    episodes: int
    failed_episodes: int
    failure: str | None = None
    return_mean: float
    return_std: float
    returns: str | None = None
    normalized_score: float | None
    score_reference: str | None
    # validation NLL of the demonstrator's executed actions
    validation_steps: int | None = None
    nll_gibbs: float | None = None
    nll_predictive: float | None = None
    nll_gibbs_per_dim: str | None = None
    nll_predictive_per_dim: str | None = None
    nll_expert: float | None = None
    action_rmse: float | None = None
    coverage90: float | None = None
    # the paper's heuristic bound, in its units (z-scored actions); the bound carries λ
    nll_paper_units: float | None = None
    paper_bound: float | None = None
    paper_bound_lambda: float | None = None
    paper_bound_holds: bool | None = None
    paper_bound_margin: float | None = None
    # the certified bound on the bounded NLL
    cert_bound: float | None = None
    cert_bound_episodes: float | None = None
    cert_risk_train: float | None = None
    cert_risk_val: float | None = None
    cert_valid: bool | None = None
    cert_invalid_reason: str | None = None
    cert_bound_holds: bool | None = None
    cert_gap: float | None = None
    cert_kl: float | None = None
    cert_assumption: str | None = None
    # how many i.i.d. steps the certified steps are worth (`bounds.effective_sample_size`)
    cert_effective_steps: float | None = None
    heldout_bound: float | None = None
    # the fresh-episode certificate: the task's certify split, one draw per episode (KL 0)
    certify_episodes: int | None = None
    certify_risk: float | None = None
    certify_bound: float | None = None
    certify_sha256: str | None = None
    # the perturbed-network certificate: the Gaussian-perturbed policy around a point network
    perturbed_bound: float | None = None
    perturbed_risk_train: float | None = None
    perturbed_risk_val: float | None = None
    perturbed_bound_holds: bool | None = None
    perturbed_kl: float | None = None
    perturbed_prior_std: float | None = None
    perturbed_return_mean: float | None = None
    # the training trace: Pearson r of the training loss (-ELBO) with each bound over epochs
    trace_r_paper: float | None = None
    trace_r_cert: float | None = None
    # provenance
    pbvi_bench_version: str = ""
    git_commit: str = ""
    gymnasium_version: str = ""
    mujoco_version: str = ""
    torch_version: str = ""
    # the CPU and torch threads that computed the row (`provenance.machine_text`): another CPU can
    # round apart, and a chaotic episode amplifies the last bits
    machine: str = ""
    dataset_sha256: str = ""
    wall_seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ScoreResult:
        return cls(**data)


COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(ScoreResult))
"""The schema, in file order (the fields of `ScoreResult`)."""
_ADDED_IN_2 = {"schema_version", "policy_hash", "trained", "protocol", "protocol_hash", "failure", "returns"}
_ADDED_IN_3 = {
    "paper_bound_lambda", "cert_valid", "cert_invalid_reason", "certify_episodes", "certify_risk", "certify_bound",
}  # fmt: skip
_ADDED_IN_4 = {
    "certify_sha256", "perturbed_bound", "perturbed_risk_train", "perturbed_risk_val", "perturbed_bound_holds",
    "perturbed_kl", "perturbed_prior_std", "perturbed_return_mean",
}  # fmt: skip
_ADDED_IN_5 = {"cert_effective_steps"}
_ADDED_IN_6 = {"machine"}
_ADDED = (_ADDED_IN_2, _ADDED_IN_3, _ADDED_IN_4, _ADDED_IN_5, _ADDED_IN_6)
SCHEMAS: dict[int, tuple[str, ...]] = {
    version: tuple(c for c in COLUMNS if not any(c in added for added in _ADDED[version - 1 :]))
    for version in range(1, SCHEMA_VERSION + 1)
}
"""The columns of every schema version this reader accepts."""


_TEXT_COLUMNS = {
    "run_id", "time", "task", "env", "env_role", "policy", "config", "overrides", "config_hash", "policy_hash",
    "protocol", "protocol_hash", "failure", "returns", "score_reference", "certify_sha256", "nll_gibbs_per_dim",
    "nll_predictive_per_dim", "cert_invalid_reason", "cert_assumption", "pbvi_bench_version", "git_commit", "gymnasium_version",
    "mujoco_version", "torch_version", "machine", "dataset_sha256",
}  # fmt: skip
NUMERIC_COLUMNS: tuple[str, ...] = tuple(c for c in COLUMNS if c not in _TEXT_COLUMNS)
"""The schema's numeric columns, in file order: the metrics that can be aggregated."""
BOOLEAN_COLUMNS: tuple[str, ...] = (
    "trained", "paper_bound_holds", "cert_valid", "cert_bound_holds", "perturbed_bound_holds",
)  # fmt: skip
"""The columns written `true`/`false` (numeric for aggregation: the fraction of rows where true)."""
