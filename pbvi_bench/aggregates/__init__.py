"""Aggregate performance across runs and tasks, as rliable defines it (Agarwal et al., NeurIPS 2021).

A score matrix is rliable's layout: `{method: array of shape (runs, tasks)}`, `scores[n, m]` the
score of run `n` on task `m`. Here a method is a `"policy config"` label (`"bvi C3"`), a run is a
training seed and a task is a column: one evaluated env of a task (`over="shifts"`) or the
nominal env of each task (`over="tasks"`). `score_matrix` builds it from leaderboard rows and
`export_rliable` writes it for rliable's own functions.

The definitions are those of rliable 1.2.0 (`rliable/metrics.py`, `rliable/library.py`):

- `iqm`: `scipy.stats.trim_mean(scores, 0.25, axis=None)`, over all runs x tasks at once;
- `mean`, `median`: of the per-task means (each column averaged over its runs first);
- `optimality_gap`: `gamma - mean(minimum(scores, gamma))` over all runs x tasks; `gamma=100`
  here, where a normalized score of 100 is the expert's (rliable's default 1 is for scores
  normalized to 1);
- `probability_of_improvement`: the mean over tasks of P(X > Y) + 1/2 P(X = Y) for a random run
  X of method x and Y of y on that task, i.e. the Mann-Whitney U statistic over nx * ny;
- `performance_profile`: the fraction of all runs x tasks whose score is > tau, for each tau;
- `stratified_bootstrap_ci`: the percentile interval of the statistic over `reps` resamples,
  each drawing, independently for every task, that task's runs with replacement (the tasks are
  kept; two score matrices, as in the probability of improvement, are resampled independently
  of each other); `np.percentile` (linear interpolation) at 100 (1 - c)/2 and 100 (1 + c)/2,
  arch's `percentile` method.

Random draws come from `np.random.RandomState(seed)`, in the order in which rliable draws them
from NumPy's global generator, so `seed=s` gives exactly the interval rliable gives right after
`np.random.seed(s)` (NumPy keeps the `RandomState` stream fixed across versions). Every interval
starts from its own generator: adding a method never changes another method's interval. rliable's
`get_interval_estimates` takes no seed, and the methods of one call share the global stream, so
seed it right before each call, one method per call; a function returning several aggregates
gives all of that method's intervals, drawn on the same resamples as each of ours. The
defaults follow rliable: `REPS` resamples for intervals, `PROFILE_REPS` for profiles.

Modules: `matrix` (score matrices of leaderboard rows, the export), `estimators` (the aggregates
of one matrix) and `intervals` (their stratified-bootstrap intervals, `summary`). Every public
name is re-exported here.
"""

from pbvi_bench.aggregates.estimators import (
    AGGREGATES,
    iqm,
    mean,
    median,
    optimality_gap,
    performance_profile,
    probability_of_improvement,
)
from pbvi_bench.aggregates.intervals import (
    PROFILE_REPS,
    REPS,
    performance_profile_ci,
    probability_of_improvement_ci,
    stratified_bootstrap_ci,
    summary,
)
from pbvi_bench.aggregates.matrix import OVER, ScoreMatrix, export_rliable, score_matrix

__all__ = [
    "AGGREGATES",
    "OVER",
    "PROFILE_REPS",
    "REPS",
    "ScoreMatrix",
    "export_rliable",
    "iqm",
    "mean",
    "median",
    "optimality_gap",
    "performance_profile",
    "performance_profile_ci",
    "probability_of_improvement",
    "probability_of_improvement_ci",
    "score_matrix",
    "stratified_bootstrap_ci",
    "summary",
]
