"""The task pages' SVG figures: return against the shift, certified bound against held-out risk.

Drawn on a plain matplotlib `Figure` (no pyplot state) and saved as SVG with text kept as text
(`svg.fonttype` none: small files), a fixed `svg.hashsalt` (the ids of clip paths) and no date,
so the same rows give byte-identical files.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from pbvi_bench.report.figures import certificate_panel, distinct_colors
from pbvi_bench.report.frames import one_protocol, select, shift_axis, shift_value
from pbvi_bench.report.stats import estimate
from pbvi_bench.report.text import short
from pbvi_bench.site.methods import REFERENCE_PREFIX
from pbvi_bench.stats import natural_key

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["certificate_svg", "generalization_svg"]

_SVG_SETTINGS = {"svg.hashsalt": "pbvi-bench-site", "svg.fonttype": "none", "font.size": 9}


def _save_svg(fig: Figure, path: Path) -> None:
    import matplotlib
    from matplotlib.backends.backend_svg import FigureCanvasSVG

    with matplotlib.rc_context(_SVG_SETTINGS):
        FigureCanvasSVG(fig)
        fig.savefig(path, format="svg", metadata={"Date": None})


def _figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _colors(keys: list[tuple[str, ...]]) -> dict[tuple[str, ...], tuple]:
    return dict(zip(keys, distinct_colors(len(keys)), strict=True))


def _legend(fig: Figure) -> None:
    """One legend outside the panels, each label once."""
    handles = {}
    for axis in fig.axes:
        for handle, label in zip(*axis.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    fig.legend(list(handles.values()), list(handles), loc="outside right upper", fontsize=7)


def _label(source: str, policy: str, config: str) -> str:
    return f"{policy} {config}" + ("" if source.startswith(REFERENCE_PREFIX) else " (yours)")


def _generalization_panel(axis: Axes, rows: pd.DataFrame, title: str, colors: dict) -> None:
    for (source, policy, config), color in colors.items():
        group = select(rows, source=source, policy=policy, config=config)
        points = []
        for _, env_rows in group.groupby("env", sort=True):
            value = estimate(env_rows, "return_mean")
            if value is not None:
                points.append((shift_value(env_rows), value.mean, value.low, value.high))
        if not points:
            continue
        points.sort()
        xs, ys, lows, highs = (np.array(v, dtype=float) for v in zip(*points, strict=True))
        below, above = np.nan_to_num(ys - lows), np.nan_to_num(highs - ys)  # one seed: no interval
        mine = not source.startswith(REFERENCE_PREFIX)
        axis.errorbar(xs, ys, yerr=[below, above], fmt="s--" if mine else "o-", color=color, capsize=3,
                      markersize=4, label=_label(source, policy, config))  # fmt: skip
    axis.axvline(1.0, color="grey", linestyle=":", linewidth=1)
    axis.set_xlabel(f"{title} (nominal = 1)")
    axis.set_ylabel("return (mean, 95% CI)")


def generalization_svg(rows: pd.DataFrame, task: str, path: Path) -> bool:
    """Return against the shift's value, one panel per shift axis, a line per (source, policy, config).

    Each (source, policy, config) shows the protocol the report keeps (`frames.one_protocol`), so
    one line never pools two protocols.

    Args:
        rows: a task's rows (`methods.read_rows`).
        task: the nominal task.
        path: where the SVG goes.

    Returns:
        Whether a figure was written (False: no row on a shifted env with a known shift axis).
    """
    rows = rows[rows["return_mean"].notna()]
    kept = pd.concat([one_protocol(part)[0] for _, part in rows.groupby("source", sort=True)])
    axes_of = {env: shift_axis(env, task) for env in kept["env"].unique()}
    panels = sorted({a for a in axes_of.values() if a is not None})
    if not panels:
        return False
    series = sorted(set(zip(kept["source"], kept["policy"], kept["config"], strict=True)),
                    key=lambda k: (not k[0].startswith(REFERENCE_PREFIX), k[0], k[1], natural_key(k[2])))  # fmt: skip
    colors = _colors(series)
    fig = _figure(2.0 + 4.0 * len(panels), 3.8)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for axis, name in zip(axes, panels, strict=True):
        in_panel = kept["env"].map(lambda env, name=name: env == task or axes_of[env] == name)
        _generalization_panel(axis, kept[in_panel.to_numpy(dtype=bool)], name, colors)
    fig.suptitle(f"{short(task)}: return against the shift", fontsize=10)
    _legend(fig)
    _save_svg(fig, path)
    return True


def certificate_svg(rows: pd.DataFrame, task: str, path: Path) -> bool:
    """The certified bound against the held-out risk, a point per row: the report's panel
    (`report.figures.certificate_panel`), a series per (source, policy, config).

    Returns:
        Whether a figure was written (False: no row has both a certified bound and a held-out risk).
    """
    rows = rows[rows["cert_bound"].notna() & rows["cert_risk_val"].notna()]
    if rows.empty:
        return False
    labels = pd.Series([_label(*key) for key in zip(rows["source"], rows["policy"], rows["config"], strict=True)],
                       index=rows.index)  # fmt: skip
    fig = _figure(6.5, 4.6)
    certificate_panel(fig.subplots(), rows, f"{short(task)}: certified bound against held-out risk", labels)
    _save_svg(fig, path)
    return True
