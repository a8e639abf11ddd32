"""The report's figures, each returning the Markdown that embeds it (or says why it was omitted).

PNGs are drawn on a plain `Figure` (no pyplot state) and saved without software metadata, so the
same rows give byte-identical files. `plot_trace` draws one training trace the way the report
does; the harness uses it for each seed's `trace.png`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from pbvi_bench.errors import PbviError
from pbvi_bench.report import paper
from pbvi_bench.report.frames import reference_rows, select, shift_axis, shift_value, variant_columns
from pbvi_bench.report.stats import BOOTSTRAP_SEED, estimate
from pbvi_bench.report.text import DASH, count, format_fraction, markdown, short
from pbvi_bench.report.traces import MONITOR_COLUMN, read_traces, trace_r, with_monitor
from pbvi_bench.stats import natural_key
from pbvi_bench.tasks import get_task

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from pbvi_bench.paired import PairedEstimate

    DemosPoints = dict[tuple[str, str], list[tuple[int, PairedEstimate]]]
    """Per (policy, config): (training episodes, retained fraction) of each point."""
    DemosPanel = tuple[paper.ShiftRow, str, DemosPoints]

__all__ = [
    "FIGURE_FILES",
    "SeriesStyle",
    "certificate_figure",
    "certificate_panel",
    "demos_figure",
    "distinct_colors",
    "generalization_figure",
    "generalization_panel",
    "plot_trace",
    "profile_figure",
    "series_styles",
    "trace_figure",
]

FIGURE_FILES = MappingProxyType(
    {
        "trace": "report_elbo_bound.png",
        "generalization": "report_generalization.png",
        "dmc_generalization": "report_dmc_generalization.png",
        "certificate": "report_certificate.png",
        "demos": "report_demos.png",
        "profile": "report_profile.png",
    }
)
"""Figure name -> PNG file written beside the report."""
_MARKERS = ("s", "D", "^", "v", "P", "X")
FIGURE_SERIES = (
    ("expert", "default"), ("dnn", "default"), ("bvi", "C3"), ("bvi", "original"), ("ensemble", "default"),
    ("mcdropout", "default"),
)  # fmt: skip
"""The (policy, config) series of the generalization and profile figures, in legend order: six, each its own
colour (the other configs are in the tables per task)."""


def _save(fig: Figure, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100, metadata={"Software": None})


def _figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def distinct_colors(number: int) -> list[tuple[float, float, float, float]]:
    """`number` colours, each its own for up to 20 (tab10, then tab20); the report's and the site's figures."""
    from matplotlib import colormaps

    name, size = ("tab10", 10) if number <= 10 else ("tab20", 20)
    palette = colormaps[name]
    return [palette(i % size) for i in range(number)]


def _series_colors() -> dict[tuple[str, str], tuple[float, float, float, float]]:
    """Each of `FIGURE_SERIES` its fixed colour, the same in every figure whichever series have rows."""
    return dict(zip(FIGURE_SERIES, distinct_colors(len(FIGURE_SERIES)), strict=True))


@dataclass(frozen=True)
class SeriesStyle:
    """How a figure draws one (policy, config) series."""

    color: tuple[float, float, float, float]
    dashed: bool


def _base_policy(policy: str) -> str:
    """The policy less the folder its rows came from (`report --against`: `mcdropout (mine)`)."""
    return policy.split(" (", 1)[0]


def series_styles(frame: pd.DataFrame) -> dict[tuple[str, str], SeriesStyle]:
    """The (policy, config) series a figure draws of these rows, in legend order, with their styles.

    Each of `FIGURE_SERIES` with rows, in its fixed colour; then every series that is not a built-in
    policy's: a plug-in's, and each of a folder's set beside the reference (`report --against`, whose
    policies read `<policy> (<folder>)`), dashed, in the colour of its base series where that is one
    of the six, else in one of its own. The built-ins' other configs are left to the tables.
    """
    from pbvi_bench.policies import available

    fixed = _series_colors()
    built_in = {*available(), "expert"}
    present = sorted(set(zip(frame["policy"].astype(str), frame["config"].astype(str), strict=True)),
                     key=lambda key: natural_key(" ".join(key)))  # fmt: skip
    styles = {key: SeriesStyle(fixed[key], dashed=False) for key in FIGURE_SERIES if key in present}
    # tab10's last four, then tab20's light shades: none is one of the six series' colours
    spare = itertools.cycle([*distinct_colors(10)[len(FIGURE_SERIES) :], *distinct_colors(20)[1::2]])
    for policy, config in present:
        if policy in built_in:
            continue  # the reference's: its six are drawn, its other configs are in the tables
        base = (_base_policy(policy), config)
        styles[(policy, config)] = SeriesStyle(fixed.get(base) or next(spare), dashed=policy != base[0])
    return styles


def _line(**style: object) -> Line2D:
    """A legend entry without data."""
    from matplotlib.lines import Line2D

    return Line2D([], [], **style)


def _relative(path: Path, folder: Path) -> str:
    try:
        return str(path.resolve().relative_to(folder.resolve()))
    except ValueError:
        return str(path)


# ---------------------------------------------------------------------------------------------
# Training traces


def _set_scale(axis: Axes, values: np.ndarray) -> None:
    finite = values[np.isfinite(values)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        axis.set_yscale("log")


def _has_monitor(data: pd.DataFrame) -> bool:
    return bool(MONITOR_COLUMN in data and data[MONITOR_COLUMN].notna().any())


def _r_text(r: float) -> str:
    return f"{r:.3f}" if math.isfinite(r) else "n/a"


def _draw_trace(top: Axes, bottom: Axes | None, data: pd.DataFrame, label: str) -> None:
    """−ELBO and the paper's bound (a second y axis) against epoch on `top`; the certificate monitor on `bottom`."""
    epoch = data["epoch"].to_numpy(dtype=float)
    negative_elbo = -data["elbo"].to_numpy(dtype=float)
    top.plot(epoch, negative_elbo, color="tab:blue", label="−ELBO")
    _set_scale(top, negative_elbo)
    top.set_xlabel("epoch")
    top.set_ylabel("−ELBO (nats, summed over steps)", color="tab:blue")
    title = label
    if "paper_bound" in data:
        right = top.twinx()
        bound = data["paper_bound"].to_numpy(dtype=float)
        right.plot(epoch, bound, color="tab:orange", linestyle="--", label="paper bound")
        _set_scale(right, bound)
        right.set_ylabel("paper bound (eq. 8, nats per step)", color="tab:orange")
        title = f"{label}\nPearson r(−ELBO, paper bound) = {_r_text(trace_r(data))}"
    top.set_title(title, fontsize=9)
    if bottom is None:
        return
    if _has_monitor(data):
        points = data[["epoch", MONITOR_COLUMN]].dropna()
        bottom.plot(points["epoch"], points[MONITOR_COLUMN], "o-", color="tab:green", markersize=3)
        bottom.set_ylim(0, 1)
        bottom.set_xlabel("epoch")
        bottom.set_ylabel("certificate monitor (bounded NLL)", color="tab:green")
    else:
        bottom.set_axis_off()
        bottom.text(0.5, 0.5, "no certificate monitor in this trace", ha="center", va="center")


def plot_trace(frame: pd.DataFrame, path: Path, *, label: str = "training trace") -> None:
    """Draw one training trace as a PNG: −ELBO and the paper's bound over epochs, the certificate monitor below.

    The panel is the one the report's ELBO-against-bound figure draws per trace.

    Args:
        frame: the trace, one row per epoch: `epoch`, `elbo`, optionally `paper_bound` and
            `cert_monitor` (empty at epochs without one; an older trace's `cert_bound` is read as it).
        path: the PNG to write.
        label: the panel's title.
    """
    data = with_monitor(frame).sort_values("epoch", kind="mergesort").reset_index(drop=True)
    rows = 2 if _has_monitor(data) else 1
    fig = _figure(4.2, 3.2 * rows)
    axes = fig.subplots(rows, 1, squeeze=False)
    _draw_trace(axes[0][0], axes[1][0] if rows == 2 else None, data, label)
    _save(fig, path)


def trace_figure(frame: pd.DataFrame, folder: Path, traces_dir: Path, path: Path) -> list[str]:
    """−ELBO against the paper's bound over training, for a few traces of `traces_dir`."""
    heading = ["", "### ELBO against the bound over training", ""]
    shown = _relative(traces_dir, folder)
    if not traces_dir.is_dir():
        return [*heading, f"No traces folder `{shown}`: figure omitted."]
    traces, found = read_traces(traces_dir, frame)
    if not traces:
        return [
            *heading,
            f"No trace in `{shown}` ({found} trace files) has an ELBO and the paper's bound: figure omitted.",
        ]
    with_cert = any(_has_monitor(trace.frame) for trace in traces)
    rows = 2 if with_cert else 1
    fig = _figure(4.2 * len(traces), 3.2 * rows)
    axes = fig.subplots(rows, len(traces), squeeze=False)
    for column, trace in enumerate(traces):
        _draw_trace(axes[0][column], axes[1][column] if with_cert else None, trace.frame, trace.label)
    _save(fig, path)
    correlations = "; ".join(f"r = {_r_text(trace_r(trace.frame))} for {trace.label}" for trace in traces)
    return [
        *heading,
        f"![−ELBO and the paper's bound against epoch]({path.name})",
        "",
        "−ELBO (left axis) and the paper's bound (right axis) over training"
        + (
            ", with the certificate monitor below (in [0, 1]; the per-step certificate's formula on a "
            "2000-step subsample with 10 posterior samples but n = all training steps: a monitor of its "
            "shape, not a certificate)"
            if with_cert
            else ""
        )
        + f"; {len(traces)} of {found} trace files, one per (task, policy, config) first. The paper reports "
        "r = 1 for every task; here " + correlations + ". With λ = 1 the trace's paper bound is "
        "−ELBO/N plus a constant, so r = 1 there by construction. With λ > 1 the bound weighs the training NLL "
        "λ times while the ELBO (plotted unweighted) weighs it once against the KL, so the two move together "
        "only while N times the fall of the NLL outweighs the growth of the KL; r < 0 means it did not.",
    ]


# ---------------------------------------------------------------------------------------------
# Reward against the shift


def generalization_panel(
    axis: Axes, rows: pd.DataFrame, task: str, axis_name: str, styles: dict[tuple[str, str], SeriesStyle]
) -> None:
    """One (task, shift axis): a line per series over the ladder, hollow markers for the paper's shifts,
    and the paper's own Table 2 returns; the report's generalization figure and the site's draw it.

    Args:
        axis: the panel.
        rows: the task's rows on its nominal env and on the envs of this shift axis.
        task: the nominal task.
        axis_name: the shift axis (`frames.shift_axis`).
        styles: the series to draw, in legend order (`series_styles`).
    """
    special = sorted(rows.loc[rows["env_role"] == "paper-shift", "env"].unique())
    handles = []
    for key, style in styles.items():
        group = select(rows, policy=key[0], config=key[1])
        if group.empty:
            continue
        line_points, special_points = [], []
        for env, env_rows in group.groupby("env", sort=True):
            value = estimate(env_rows, "return_mean")
            if value is None:
                continue
            point = (shift_value(env_rows), value.mean, value.mean - value.low, value.high - value.mean, env)
            (special_points if env in special else line_points).append(point)
        line_points.sort()
        linestyle = "--" if style.dashed else "-"
        if line_points:
            xs, ys, below, above, _ = zip(*line_points, strict=True)
            axis.errorbar(xs, ys, yerr=[below, above], fmt=f"o{linestyle}", color=style.color, capsize=3,
                          markersize=4)  # fmt: skip
        for x, y, below, above, env in special_points:
            axis.errorbar([x], [y], yerr=[[below], [above]], fmt=_MARKERS[special.index(env) % len(_MARKERS)],
                          color=style.color, capsize=3, markersize=6, fillstyle="none")  # fmt: skip
        handles.append(_line(color=style.color, marker="o", linestyle=linestyle, label=f"{key[0]} {key[1]}"))
    for index, env in enumerate(special):
        handles.append(_line(color="grey", marker=_MARKERS[index % len(_MARKERS)], linestyle="none",
                             fillstyle="none", label=short(env)))  # fmt: skip
    axis.axvline(1.0, color="grey", linestyle=":", linewidth=1)
    axis.set_xlabel(f"{axis_name} (nominal = 1)")
    handles += _paper_points(axis, task, axis_name, {key: style.color for key, style in styles.items()})
    axis.set_ylabel("return (mean, 95% CI)")
    axis.set_title(f"{short(task)}: {axis_name}", fontsize=10)
    axis.legend(handles=handles, fontsize=7)


def _paper_points(
    axis: Axes, task: str, axis_name: str, colors: dict[tuple[str, str], tuple]
) -> list[Line2D]:
    """The paper's Table 2 returns (ours and DNN, original and modified) where the panel's axis has them."""
    handles = []
    for row in paper.TABLE2:
        if row.task != task:
            continue
        modified = [get_task(env.env) for env in row.modified_envs if shift_axis(env.env, task) == axis_name]
        if not modified:
            continue
        x = [1.0, float(modified[0].shift_value)]
        for label, values, key, marker in (
            ("paper: ours", (row.ours_original, row.ours_modified), ("bvi", "C3"), "*"),
            ("paper: DNN", (row.dnn_original, row.dnn_modified), ("dnn", "default"), "X"),
        ):
            color = colors.get(key, "black")
            axis.plot(x, values, linestyle="none", marker=marker, markersize=11, color=color,
                      markeredgecolor="black", zorder=5)  # fmt: skip
            handles.append(_line(color=color, marker=marker, markeredgecolor="black", linestyle="none",
                                 markersize=9, label=label))  # fmt: skip
    return handles


def generalization_figure(frame: pd.DataFrame, path: Path, *, family: str = "") -> list[str]:
    """Return against the shift's value, one panel per (task, shift axis); `family` names the
    tasks' family in the heading (the caller selects its rows)."""
    heading = ["", f"### Generalization{f' ({family})' if family else ''}: reward against the shift", ""]
    frame = frame[frame["return_mean"].notna()]
    pairs = list(zip(frame["task"], frame["env"], strict=True))
    panels = sorted({(t, a) for t, e in pairs if (a := shift_axis(e, t)) is not None})
    if not panels:
        return [*heading, "No rows on a shifted env with a known shift axis: figure omitted."]
    styles = series_styles(frame)
    if not styles:
        return [*heading, "No rows of the figure's policies on a shifted env: figure omitted."]
    fig = _figure(5.5 * len(panels), 4.0)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for axis, (task, axis_name) in zip(axes, panels, strict=True):
        in_panel = [t == task and (e == t or shift_axis(e, t) == axis_name) for t, e in pairs]
        generalization_panel(axis, frame[np.array(in_panel, dtype=bool)], task, axis_name, styles)
    _save(fig, path)
    names = ", ".join(f"{policy} {config}" for policy, config in FIGURE_SERIES)
    return [
        *heading,
        f"![Return against the shift value, each policy a colour, the paper's points as stars and crosses]({path.name})",
        "",
        "Return (mean and 95% CI across seeds) against the shift's value, one panel per (task, shift axis), "
        f"the reference's {len(FIGURE_SERIES)} series ({names}; the other configs are in the tables per task) "
        "and each of a plug-in's or of your folder's (`--against`: dashed); "
        "the nominal env sits at 1 (dotted line), ladder envs are joined by lines, the paper's modified tasks "
        "are the hollow markers, and the paper's own Table 2 returns are the stars (ours) and crosses (DNN).",
    ]


# ---------------------------------------------------------------------------------------------
# Retained fraction against the number of demonstrations

DEMOS_SERIES = (("dnn", "default"), ("bvi", "C3"), ("ensemble", "default"))
"""The (policy, config) series of the demonstrations figure (the `demos` grid's), each one of `FIGURE_SERIES`
(its colour there)."""


DEMOS_COLUMNS = (1, 2, 5, 10)
"""The numbers of training episodes the demonstrations figure marks (10: every training episode)."""


def _demos_of(rows: pd.DataFrame) -> pd.Series:
    """Each row's training episodes: its protocol's `demos=k`, else every episode of the split (10)."""
    demos = variant_columns(rows)["demos"]
    return demos.where(demos > 0, 10)


def demos_figure(everything: pd.DataFrame, path: Path) -> list[str]:
    """Retained fraction (modified / nominal return, seeds paired) against the number of training
    episodes, per policy, one panel per task's paper shift; the reference protocol's rows only
    (`frames.reference_rows`: 100 episodes, no overrides, recomputed inertia)."""
    from pbvi_bench.report import claims

    heading = ["", "### Retained fraction against the number of demonstrations", ""]
    rows = reference_rows(everything, inertia="recomputed")
    rows = rows.assign(demos=_demos_of(rows))
    panels: list[DemosPanel] = []
    for row in paper.TABLE2:
        env = row.modified_envs[0].env
        points: DemosPoints = {}
        for key in DEMOS_SERIES:
            for demos, group in select(rows, task=row.task, policy=key[0], config=key[1]).groupby("demos"):
                value = claims.retained(group, row.task, env, *key)
                if value is not None:
                    points.setdefault(key, []).append((int(demos), value))
        if any(len(found) > 1 for found in points.values()):
            panels.append((row, env, points))
    if not panels:
        return [*heading, "No policy has rows for two numbers of demonstrations yet: figure omitted."]
    colors = _series_colors()
    fig = _figure(5.5 * len(panels), 4.0)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for axis, (row, env, points) in zip(axes, panels, strict=True):
        for key, found in points.items():
            found.sort(key=lambda item: item[0])
            xs = [demos for demos, _ in found]
            ys = [value.value for _, value in found]
            below = [value.value - value.low for _, value in found]
            above = [value.high - value.value for _, value in found]
            axis.errorbar(xs, ys, yerr=[below, above], fmt="o-", color=colors[key], capsize=3, markersize=4,
                          label=f"{key[0]} {key[1]}")  # fmt: skip
        for label, fraction, marker in (("paper: ours", row.retained("ours"), "*"),
                                        ("paper: DNN", row.retained("dnn"), "X")):  # fmt: skip
            axis.axhline(
                fraction, color="grey", linestyle="--" if marker == "*" else ":", linewidth=1, label=label
            )
        axis.set_xscale("log")
        axis.set_xticks(list(DEMOS_COLUMNS), labels=[str(k) for k in DEMOS_COLUMNS])
        axis.set_xlabel("training episodes (demonstrations)")
        axis.set_ylabel("retained: modified / nominal return")
        axis.set_title(f"{short(env)} / {short(row.task)}", fontsize=10)
        axis.legend(fontsize=7)
    _save(fig, path)
    return [
        *heading,
        f"![Retained fraction against the number of demonstrations per policy]({path.name})",
        "",
        "Each policy's modified / nominal return (seeds paired, two-level 95% interval) when trained on the first "
        "1, 2, 5 or all 10 training episodes (`--demos`), on the paper's modified task; the dashed and dotted "
        "lines are the paper's retained fractions of ours and of the DNN. The figure's points:",
        "",
        _demos_table(panels),
    ]


def _demos_table(panels: list[DemosPanel]) -> str:
    """The demonstrations figure's points as a table: a row per (modified env, policy), a column per
    number of training episodes, each cell the retained fraction with its interval and seeds × episodes."""
    labels = {k: count(k, "episode") + (" (all)" if k == max(DEMOS_COLUMNS) else "") for k in DEMOS_COLUMNS}
    columns = ["modified env", "policy", *labels.values()]
    records = []
    for _, env, points in panels:
        for key, found in points.items():
            cells = dict(found)
            record = {"modified env": short(env), "policy": f"{key[0]} {key[1]}"}
            for k in DEMOS_COLUMNS:
                value = cells.get(k)
                record[labels[k]] = (
                    DASH if value is None else f"{format_fraction(value)} ({value.seeds} × {value.episodes})"
                )
            records.append(record)
    return markdown(records, columns)


# ---------------------------------------------------------------------------------------------
# Performance profiles


def profile_figure(frame: pd.DataFrame, path: Path) -> list[str]:
    """rliable's performance profiles of the normalized score over each task's shifted envs."""
    from pbvi_bench.aggregates import PROFILE_REPS, performance_profile, performance_profile_ci, score_matrix

    heading = ["", "### Performance profiles over the shifts", ""]
    styles = series_styles(frame)
    keys = pd.Series(list(zip(frame["policy"], frame["config"], strict=True)), index=frame.index)
    frame = frame[keys.isin(list(styles))]
    panels = []
    for task in sorted(set(frame["task"]), key=natural_key):
        try:
            panels.append((task, score_matrix(frame, metric="normalized_score", over="shifts", task=task)))
        except PbviError:
            continue  # no normalized score on a shifted env of this task
    if not panels:
        return [
            *heading,
            "No task has normalized scores of the figure's series on a shifted env: figure omitted.",
        ]
    # Each series in its style of the generalization figure (`series_styles`).
    by_label = {f"{policy} {config}": style for (policy, config), style in styles.items()}
    fig = _figure(5.5 * len(panels), 4.0)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for axis, (task, scores) in zip(axes, panels, strict=True):
        values = np.concatenate([matrix.ravel() for matrix in scores.values()])
        taus = np.linspace(math.floor(values.min()), math.ceil(values.max()), 101)
        for label in (label for label in by_label if label in scores):
            matrix, style = scores[label], by_label[label]
            low, high = performance_profile_ci(matrix, taus, seed=BOOTSTRAP_SEED)
            axis.fill_between(taus, low, high, color=style.color, alpha=0.2, linewidth=0)
            axis.plot(taus, performance_profile(matrix, taus), color=style.color,
                      linestyle="--" if style.dashed else "-", label=f"{label} ({count(matrix.shape[0], 'run')})")  # fmt: skip
        axis.set_ylim(0, 1.02)
        axis.set_xlabel("normalized score τ (random = 0, expert = 100)")
        axis.set_ylabel("fraction of seeds × shifts with score > τ")
        axis.set_title(f"{short(task)}: {count(len(scores.columns), 'shift')}", fontsize=10)
        axis.legend(fontsize=7)
    _save(fig, path)
    return [
        *heading,
        f"![Performance profiles of normalized score over the shifts]({path.name})",
        "",
        "Per task, rliable's performance profile (`aggregates.performance_profile`) of each of the generalization "
        "figure's series: the fraction of its (seed, shifted env) scores above each normalized "
        f"score τ, shaded: its 95% stratified-bootstrap band ({PROFILE_REPS:,} resamples); a curve above another "
        "scores higher across the shifts.",
    ]


# ---------------------------------------------------------------------------------------------
# Certified bound against held-out risk


CERTIFICATE_COLUMNS = 3
"""Panels per row of the certificate figure (one panel per task)."""


def certificate_panel(axis: Axes, rows: pd.DataFrame, title: str) -> None:
    """One task's certified bound against its held-out risk, a point per row: a colour per series,
    filled on the nominal env, hollow on a shifted one; each label says how many rows are valid.

    The report's certificate figure and the site's task pages draw their panels with it.

    Args:
        axis: the panel.
        rows: one task's rows with a `cert_bound` and a `cert_risk_val`.
        title: the panel's title.
    """
    labels = rows["policy"].astype(str) + " " + rows["config"].astype(str)
    values = np.concatenate(
        [rows["cert_bound"].to_numpy(dtype=float), rows["cert_risk_val"].to_numpy(dtype=float)]
    )
    pad = 0.05 * max(float(values.max() - values.min()), 0.05)
    low, high = max(0.0, float(values.min()) - pad), min(1.02, float(values.max()) + pad)
    axis.plot([low, high], [low, high], color="black", linewidth=1)
    handles = [_line(color="black", linewidth=1, label="y = x (above: bound > held-out risk)")]
    series = sorted(set(labels), key=natural_key)
    for name, color in zip(series, distinct_colors(len(series)), strict=True):
        group = rows[(labels == name).to_numpy()]
        on_nominal = (group["env"] == group["task"]).to_numpy()
        for part, face in ((group[on_nominal], color), (group[~on_nominal], "none")):
            axis.scatter(part["cert_risk_val"].to_numpy(dtype=float), part["cert_bound"].to_numpy(dtype=float),
                         s=18, color=face, edgecolors=color)  # fmt: skip
        valid = int(sum(value is True for value in group["cert_valid"]))
        label = name + ("" if valid == len(group) else " (not valid)" if valid == 0
                        else f" ({valid} of {len(group)} valid)")  # fmt: skip
        handles.append(_line(color=color, marker="o", linestyle="none", label=label))
    if (rows["env"] != rows["task"]).any():
        handles.append(_line(color="grey", marker="o", fillstyle="none", linestyle="none",
                             label="shifted env (outside the assumption)"))  # fmt: skip
    axis.set_xlim(low, high)
    axis.set_ylim(low, high)
    axis.set_xlabel("held-out bounded risk (cert_risk_val)")
    axis.set_ylabel("certified bound (cert_bound)")
    axis.set_title(title, fontsize=10)
    # Bounds lie above y = x, so the lower right is where the legend hides no point that holds.
    axis.legend(handles=handles, fontsize=6, loc="lower right")


def certificate_figure(frame: pd.DataFrame, path: Path) -> list[str]:
    """The certified bound against the held-out risk, one panel per task and one point per row; above y = x
    the bound is above the risk."""
    heading = ["", "### Certified bound against held-out risk", ""]
    rows = frame[frame["cert_bound"].notna() & frame["cert_risk_val"].notna()]
    if rows.empty:
        return [*heading, "No row has both a certified bound and a held-out risk: figure omitted."]
    tasks = sorted(set(rows["task"]), key=natural_key)
    columns = min(CERTIFICATE_COLUMNS, len(tasks))
    lines = math.ceil(len(tasks) / columns)
    fig = _figure(4.6 * columns, 4.6 * lines)
    axes = fig.subplots(lines, columns, squeeze=False).ravel()
    for axis, task in zip(axes, tasks, strict=False):
        certificate_panel(axis, select(rows, task=task), short(task))
    for axis in axes[len(tasks) :]:
        axis.set_axis_off()
    _save(fig, path)
    return [
        *heading,
        f"![Certified bound against held-out risk]({path.name})",
        "",
        "One panel per task, one point per leaderboard row (run, seed, env), a colour per (policy, config); "
        "filled: the nominal env, hollow: a shifted env, outside the certificate's assumption; `(not valid)`: "
        "a config none of whose rows has a valid certificate (`cert_valid`), `(k of n valid)` where some have. "
        "Points above the line are rows where the bound lies above the held-out risk; only a valid certificate "
        "(`cert_valid`) makes that a bound that held, and the section above says how many are.",
    ]
