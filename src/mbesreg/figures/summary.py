"""The summary's line figures (the paper's Figs. 3-5), as small multiples by method family.

Each figure draws columns of the summary table (:mod:`mbesreg.tables`) against the effective
overlap ``0.5 r`` in percent, x axis running 50 -> 10 % as in the paper:

* :func:`plot_consistency`: consistency error (m), predicted overlap (%) and success rate (%)
  (Fig. 3);
* :func:`plot_transformation`: registration recall (%), mean RRE (deg) and mean RTE (m) over
  the recalled pairs (Fig. 4);
* :func:`plot_correspondence`: feature match recall (%) of the feature-based methods, i.e.
  those with a finite ``fmr`` (Fig. 5).

**Layout.** One column per summary column, one row per method family
(:data:`~mbesreg.figures._common.FAMILIES`: local, classical features, learned, ours and
two-stage, other; the family comes from each method's adapter, ``adapters=``), so a row
holds a handful of lines however many methods the run has. The ``gt`` and ``null``
baselines are drawn in every row as references (alone, if there is no other method). The
rows of a column share the y axis; each row's legend, titled by its family, is on its right.

Each point carries its 95 % interval (the summary's ``<column>_ci_low`` / ``_ci_high``) as an
error bar; the lines of a row are offset sideways (a fixed offset per line, in legend order:
:func:`~mbesreg.figures._common.offsets`) so the bars do not hide each other. A figure shows
one terrain: the pooled rows by default (``terrain=``, :func:`mbesreg.tables.select_terrain`;
the title says how many terrains were pooled); :mod:`mbesreg.figures.heatmap` shows the
recall of every terrain.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .. import plotstyle
from ..plotstyle import method_styles
from ._common import (
    family_rows,
    method_order,
    offsets,
    percent,
    pick_split,
    save_figure,
    summary_frame,
    terrain_note,
)

__all__ = [
    "plot_consistency",
    "plot_correspondence",
    "plot_transformation",
    "write_consistency_figure",
    "write_correspondence_figure",
    "write_transformation_figure",
]


@dataclass(frozen=True)
class _Panel:
    column: str
    title: str
    ylabel: str
    scale: float  # multiply the column by this (100 for percentages)
    percent: bool = False


def _overlap_axis(ax, levels_pct: Sequence[float], margin: float = 0.0) -> None:
    """x axis of effective overlap in percent, decreasing from left to right; ``margin``
    (points) more room on each side (for points offset from their level)."""
    levels = sorted(set(levels_pct), reverse=True)
    ax.set_xticks(levels)
    ax.set_xticklabels([f"{v:g}" for v in levels])
    if len(levels) > 1:
        pad = 0.05 * (levels[0] - levels[-1]) + margin
        ax.set_xlim(levels[0] + pad, levels[-1] - pad)
    else:
        ax.set_xlim(levels[0] + 1 + margin, levels[0] - 1 - margin)


def _draw_method(ax, rows: pd.DataFrame, panel: _Panel, style, shift: float, bars: bool):
    """One method's line (and its interval bars) in one panel; returns the line."""
    x = percent(rows["effective_overlap"]) + (shift if bars else 0.0)
    y = panel.scale * rows[panel.column].to_numpy(np.float64)
    (line,) = ax.plot(x, y, **style.line_kwargs())
    if bars:
        lo = panel.scale * rows[f"{panel.column}_ci_low"].to_numpy(np.float64)
        hi = panel.scale * rows[f"{panel.column}_ci_high"].to_numpy(np.float64)
        ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(y)
        err = np.maximum(np.vstack([y[ok] - lo[ok], hi[ok] - y[ok]]), 0.0)
        ax.errorbar(x[ok], y[ok], yerr=err, fmt="none", ecolor=style.color, elinewidth=0.8,
                    alpha=0.5, capsize=0, zorder=style.zorder - 0.5)  # fmt: skip
    return line


def _line_figure(
    summary: pd.DataFrame | str | Path,
    panels: Sequence[_Panel],
    *,
    split: str | None,
    methods: Sequence[str] | None,
    adapters: Mapping[str, str] | None,
    terrain: str | None,
    title: str,
    keep: Callable[[pd.DataFrame], bool] | None = None,
    empty_text: str = "no data",
    panel_size: tuple[float, float] = (3.2, 2.4),
) -> Figure:
    """Rows of method families x columns of ``panels`` (see the module docstring)."""
    from ..tables import select_terrain

    table, _ = summary_frame(summary, [p.column for p in panels])
    note = terrain_note(table, terrain)
    df_all = select_terrain(table, terrain)
    split = pick_split(df_all, split)
    styles = method_styles([*(methods or []), *df_all["method"]])
    df = df_all[df_all["split"] == split]
    order = method_order(df, methods)
    if keep is not None:
        order = [m for m in order if keep(df[df["method"] == m])]
    groups = family_rows(order, adapters)
    n_rows = max(len(groups), 1)
    levels = sorted(set(percent(df["effective_overlap"])))
    step = float(np.min(np.diff(levels))) if len(levels) > 1 else 10.0
    width, height = panel_size
    with plotstyle.rc_context():
        fig = Figure(
            figsize=(width * len(panels) + 1.9, height * n_rows + 0.6), layout="constrained"
        )
        axes = fig.subplots(n_rows, len(panels), squeeze=False, sharex=True, sharey="col")
        bars = {
            p.column: f"{p.column}_ci_low" in df.columns and f"{p.column}_ci_high" in df.columns
            for p in panels
        }
        for i, group in enumerate(groups):
            handles: dict[str, Line2D] = {}
            shifts = offsets(len(group.drawn), step)
            for m, shift in zip(group.drawn, shifts, strict=True):
                rows = df[df["method"] == m].sort_values("effective_overlap", ascending=False)
                for ax, panel in zip(axes[i], panels, strict=True):
                    line = _draw_method(ax, rows, panel, styles[m], shift, bars[panel.column])
                    handles.setdefault(m, line)
            axes[i, -1].legend(
                list(handles.values()),
                [styles[m].label for m in handles],
                title=group.title,
                loc="center left",
                bbox_to_anchor=(1.02, 0.5),
                frameon=False,
            )
        for j, panel in enumerate(panels):
            axes[0, j].set_title(panel.title)
            for ax in axes[:, j]:
                ax.set_ylabel(panel.ylabel)
                if not groups:
                    ax.text(0.5, 0.5, empty_text, transform=ax.transAxes, ha="center", va="center")
            axes[-1, j].set_xlabel("Effective overlap (%)")
            if levels:
                _overlap_axis(axes[-1, j], levels, 0.2 * step if bars[panel.column] else 0.0)
            if panel.percent:
                axes[0, j].set_ylim(-3, 103)
            else:  # from just below 0, so that a line at 0 (gt) stays visible
                top = axes[0, j].get_ylim()[1]
                top = top if np.isfinite(top) and top > 0 else 1.0
                axes[0, j].set_ylim(-0.03 * top, top)
        fig.suptitle(title.format(split=split, note=note))
    return fig


def plot_consistency(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    adapters: Mapping[str, str] | None = None,
    terrain: str | None = None,
) -> Figure:
    """Consistency error (m), predicted overlap (%) and success rate (%) vs effective overlap.

    One line per method of ``summary`` (a summary table or the path of ``summary.csv``),
    in rows by family, ``gt`` and ``null`` in every row. Consistency and predicted overlap
    are means over the successful pairs, the success rate is over all pairs (see
    :mod:`mbesreg.tables`). ``split`` defaults to the only split, else ``test``; ``methods``
    fixes the line order (and which methods are drawn); ``adapters`` maps a method to its
    adapter, which gives its family (default: the method's name); ``terrain`` picks the rows
    of one terrain (default: pooled). Error bars: 95 % intervals.
    """
    panels = [
        _Panel("consistency", "Consistency error", "Consistency error (m)", 1.0),
        _Panel("predicted_overlap", "Predicted overlap", "Predicted overlap (%)", 100.0, True),
        _Panel("success_rate", "Success rate", "Success rate (%)", 100.0, True),
    ]
    return _line_figure(
        summary,
        panels,
        split=split,
        methods=methods,
        adapters=adapters,
        terrain=terrain,
        title="Consistency, predicted overlap and success ({split} split{note})",
    )


def plot_transformation(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    adapters: Mapping[str, str] | None = None,
    terrain: str | None = None,
    recall_column: str = "recall",
) -> Figure:
    """Registration recall (%), RRE (deg) and RTE (m) over the recalled pairs vs overlap.

    ``recall_column`` is ``recall`` (over successful pairs, the authors' number; default) or
    ``recall_all`` (over all pairs). RRE and RTE are the means over the recalled successful
    pairs (a method without a recalled pair at a level has no point there). The other
    arguments are those of :func:`plot_consistency`.
    """
    if recall_column not in ("recall", "recall_all"):
        raise ValueError(f"recall_column must be 'recall' or 'recall_all', got {recall_column!r}")
    which = "successful" if recall_column == "recall" else "all"
    panels = [
        _Panel(recall_column, f"Recall (of {which} pairs)", "Registration recall (%)", 100.0, True),
        _Panel("rre_deg_mean", "RRE of recalled pairs", "Mean RRE (deg)", 1.0),
        _Panel("rte_m_mean", "RTE of recalled pairs", "Mean RTE (m)", 1.0),
    ]
    return _line_figure(
        summary,
        panels,
        split=split,
        methods=methods,
        adapters=adapters,
        terrain=terrain,
        title="Transformation errors, {split} split{note} (recalled: RRE < 5 deg and RTE < 10 m)",
    )


def _has_fmr(rows: pd.DataFrame) -> bool:
    return bool(np.isfinite(rows["fmr"].to_numpy(np.float64)).any())


def plot_correspondence(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    adapters: Mapping[str, str] | None = None,
    terrain: str | None = None,
) -> Figure:
    """Feature match recall (%) vs effective overlap, for the feature-based methods.

    Only methods with a finite ``fmr`` at some level are drawn (and in the legends; the
    baselines have none); FMR is the fraction of all pairs whose inlier ratio exceeds 5 %
    at 2 m. A table without a feature method gives an empty panel saying so. The arguments
    are those of :func:`plot_consistency`.
    """
    panels = [_Panel("fmr", "Feature match recall", "FMR (%)", 100.0, True)]
    return _line_figure(
        summary,
        panels,
        split=split,
        methods=methods,
        adapters=adapters,
        terrain=terrain,
        title="Feature matching ({split} split{note})",
        keep=_has_fmr,
        empty_text="no feature-based method",
        panel_size=(4.2, 2.4),
    )


def write_consistency_figure(
    summary: pd.DataFrame | str | Path, png_path: str | Path, pdf_path: str | Path, **kwargs
) -> None:
    """Write :func:`plot_consistency` (``kwargs`` passed on) as PNG and PDF."""
    save_figure(plot_consistency(summary, **kwargs), png_path, pdf_path)


def write_transformation_figure(
    summary: pd.DataFrame | str | Path, png_path: str | Path, pdf_path: str | Path, **kwargs
) -> None:
    """Write :func:`plot_transformation` (``kwargs`` passed on) as PNG and PDF."""
    save_figure(plot_transformation(summary, **kwargs), png_path, pdf_path)


def write_correspondence_figure(
    summary: pd.DataFrame | str | Path, png_path: str | Path, pdf_path: str | Path, **kwargs
) -> None:
    """Write :func:`plot_correspondence` (``kwargs`` passed on) as PNG and PDF."""
    save_figure(plot_correspondence(summary, **kwargs), png_path, pdf_path)
