"""The task pages' SVG figures: return against the shift, certified bound against held-out risk.

Drawn on a plain matplotlib `Figure` (no pyplot state) and saved as SVG with text kept as text
(`svg.fonttype` none: small files), a fixed `svg.hashsalt` (the ids of clip paths) and no date,
so the same rows give byte-identical files.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from pbvi_bench.report.figures import certificate_panel, generalization_panel, series_styles
from pbvi_bench.report.frames import one_protocol, shift_axis
from pbvi_bench.report.text import short
from pbvi_bench.site.methods import REFERENCE_PREFIX

if TYPE_CHECKING:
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


def _yours_marked(rows: pd.DataFrame) -> pd.DataFrame:
    """The rows with the policy of yours (any source but the reference) read `<policy> (yours)`, as
    `report --against` marks a folder's rows: a series of its own in the report's panels."""
    policy = rows["policy"].astype(str)
    yours = ~rows["source"].astype(str).str.startswith(REFERENCE_PREFIX)
    return rows.assign(policy=policy.where(~yours, policy + " (yours)"))


def generalization_svg(rows: pd.DataFrame, task: str, path: Path) -> bool:
    """Return against the shift's value, one panel per shift axis: the report's panels
    (`report.figures.generalization_panel`), your rows' series dashed beside the reference's.

    Each (source, policy, config) shows the protocol the report keeps (`frames.one_protocol`), so
    one line never pools two protocols; the series are the report's (`report.figures.series_styles`),
    with yours labelled `<policy> (yours)`.

    Args:
        rows: a task's rows (`methods.read_rows`).
        task: the nominal task.
        path: where the SVG goes.

    Returns:
        Whether a figure was written (False: no row of the figure's series on a shifted env with a
        known shift axis).
    """
    rows = rows[rows["return_mean"].notna()]
    kept = _yours_marked(pd.concat([one_protocol(part)[0] for _, part in rows.groupby("source", sort=True)]))
    axes_of = {env: shift_axis(env, task) for env in kept["env"].unique()}
    panels = sorted({a for a in axes_of.values() if a is not None})
    styles = series_styles(kept)
    if not panels or not styles:
        return False
    fig = _figure(5.5 * len(panels), 4.2)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for axis, name in zip(axes, panels, strict=True):
        in_panel = kept["env"].map(lambda env, name=name: env == task or axes_of[env] == name)
        generalization_panel(axis, kept[in_panel.to_numpy(dtype=bool)], task, name, styles)
    _save_svg(fig, path)
    return True


def certificate_svg(rows: pd.DataFrame, task: str, path: Path) -> bool:
    """The certified bound against the held-out risk, a point per row: the report's panel
    (`report.figures.certificate_panel`), a series per (policy, config), yours labelled `<policy> (yours)`.

    Returns:
        Whether a figure was written (False: no row has both a certified bound and a held-out risk).
    """
    rows = rows[rows["cert_bound"].notna() & rows["cert_risk_val"].notna()]
    if rows.empty:
        return False
    fig = _figure(6.5, 4.6)
    certificate_panel(
        fig.subplots(), _yours_marked(rows), f"{short(task)}: certified bound against held-out risk"
    )
    _save_svg(fig, path)
    return True
