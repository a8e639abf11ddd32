"""The scoring harness: fit a policy on a task's training split, evaluate it, make leaderboard rows.

For each seed: the policy is trained on the task's training demonstrations (or loaded from a
checkpoint), then evaluated on the task and on each shift:

- reward: `episodes` rollouts run as one vectorized env with batched policy calls; episode i
  resets with seed `EVAL_SEED + i` (the same initial states for every policy); actions are
  clipped to the action space; an action batch of the wrong shape, or NaN/infinite actions, ends
  the affected episodes, which are counted in `failed_episodes`.
- validation NLL on the env's held-out expert episodes, where it has any (`metrics`).
- bounds (policies with a posterior): the paper's heuristic bound and the certified bound, both
  computed on the training split (`bounds`), compared with held-out risk: the paper's bound,
  which carries λ, with λ times the NLL; the certificate only where it is valid (the policy
  declares that its predictor uses the training split through the posterior alone).
"""

from pbvi_bench.harness.runner import (
    RunFailed,
    RunInterrupted,
    build_policy,
    failures_of,
    run,
    score_seed,
)
from pbvi_bench.harness.scoring import (
    CERT_SEED,
    Certificate,
    certificate,
    env_columns,
    has_posterior,
    nll_metrics,
    paper_terms,
    reward_columns,
    sample_risks,
)
from pbvi_bench.harness.spec import RunSpec, identify, protocol_of
from pbvi_bench.harness.trace import (
    finish_trace,
    publish_traces,
    save_trace,
    trace_callback,
    trace_correlations,
)
from pbvi_bench.leaderboard import DEFAULT_LEADERBOARD
from pbvi_bench.rollout import EVAL_SEED, RolloutResult, rollout

__all__ = [
    "CERT_SEED",
    "Certificate",
    "DEFAULT_LEADERBOARD",
    "EVAL_SEED",
    "RolloutResult",
    "RunFailed",
    "RunInterrupted",
    "RunSpec",
    "build_policy",
    "certificate",
    "env_columns",
    "failures_of",
    "finish_trace",
    "has_posterior",
    "identify",
    "nll_metrics",
    "paper_terms",
    "protocol_of",
    "publish_traces",
    "reward_columns",
    "rollout",
    "run",
    "sample_risks",
    "save_trace",
    "score_seed",
    "trace_callback",
    "trace_correlations",
]
