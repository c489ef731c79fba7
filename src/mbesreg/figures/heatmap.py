"""The recall heat map: methods x overlap levels, one panel per terrain, every cell printed.

:func:`recall_matrices` takes, for each terrain of the summary (the pooled rows first, then
each terrain by name), a recall column (``recall_all`` by default: recalled successful pairs
over all pairs) and its 95 % interval (``<column>_ci_low`` / ``_ci_high``) into a
methods x levels matrix; :func:`plot_recall` draws each matrix as a heat map (colour:
recall in %, 0-100 on one scale for every panel) with the value and its interval printed
in each cell (``73`` over ``[52, 88]``; ``–`` where the summary has no row). Rows are the
methods grouped by family (:data:`~mbesreg.figures._common.FAMILIES`, baselines first,
a white line between families), in the given method order within a family; columns are the
levels, 50 -> 10 % effective overlap as in the line figures.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from .. import plotstyle
from ..plotstyle import effective_overlap_label, method_label
from ._common import (
    FAMILIES,
    method_family,
    method_order,
    percent,
    pick_split,
    save_figure,
    summary_frame,
)

__all__ = ["RecallMatrix", "plot_recall", "recall_matrices", "write_recall_figure"]

#: The colour map of the heat map (dark = low recall).
RECALL_CMAP = "viridis"


@dataclass(frozen=True)
class RecallMatrix:
    """One terrain's recall per method (rows) and level (columns).

    ``split`` and ``terrain``: the summary's rows it holds (terrain ``all``: pooled, or the
    one terrain of a table without a ``terrain`` column). ``methods`` and
    ``families`` (the family key of each row); ``levels``: the effective overlaps
    (fractions, descending). ``value``, ``low``, ``high``: (methods, levels) fractions, the
    recall and its 95 % interval; NaN where the summary has no row, or no interval.
    """

    split: str
    terrain: str
    methods: tuple[str, ...]
    families: tuple[str, ...]
    levels: np.ndarray
    value: np.ndarray
    low: np.ndarray
    high: np.ndarray


def _row_order(order: Sequence[str], adapters: Mapping[str, str] | None) -> list[str]:
    """``order`` stably sorted by family (:data:`FAMILIES` order)."""
    rank = {key: k for k, key in enumerate(FAMILIES)}
    adapters = adapters or {}
    return sorted(order, key=lambda m: rank[method_family(m, adapters.get(m))])


def recall_matrices(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    adapters: Mapping[str, str] | None = None,
    column: str = "recall_all",
) -> list[RecallMatrix]:
    """The :class:`RecallMatrix` of every terrain of ``summary`` (a table or ``summary.csv``).

    Terrains: the pooled rows (``all``) first, then the others alphabetically; a table
    without a ``terrain`` column is one terrain, ``all``. ``split`` defaults to the only
    split, else ``test``; ``methods`` fixes which methods and their order within a family;
    ``adapters`` maps a method to its adapter (its family). Every matrix has the rows and
    levels of the whole split, so the panels line up. Raises ValueError naming the file
    when ``column`` is missing or no method is left; without its ``_ci_low`` /
    ``_ci_high`` columns the intervals are NaN.
    """
    from ..tables import ALL_TERRAINS

    df, source = summary_frame(summary, [column])
    split = pick_split(df, split)
    df = df[df["split"] == split]
    if "terrain" not in df.columns:
        df = df.assign(terrain=ALL_TERRAINS)
    rows = _row_order(method_order(df, methods), adapters)
    if not rows:
        raise ValueError(f"{source}: none of the methods {list(methods or [])} in split {split}")
    adapters = adapters or {}
    families = tuple(method_family(m, adapters.get(m)) for m in rows)
    levels = np.array(sorted(set(df["effective_overlap"].astype(float)), reverse=True))
    names = sorted(set(df["terrain"].astype(str)), key=lambda t: (t != ALL_TERRAINS, t))
    out = []
    for terrain in names:
        sub = df[df["terrain"].astype(str) == terrain]
        grids = []
        for c in (column, f"{column}_ci_low", f"{column}_ci_high"):
            if c not in sub.columns:
                grids.append(np.full((len(rows), len(levels)), np.nan))
                continue
            wide = sub.pivot_table(
                index="method", columns="effective_overlap", values=c, aggfunc="first",
                dropna=False,
            )  # fmt: skip
            grids.append(wide.reindex(index=rows, columns=levels).to_numpy(np.float64))
        out.append(RecallMatrix(split, terrain, tuple(rows), families, levels, *grids))
    return out


def _cell_text(value: float, low: float, high: float) -> str:
    if not np.isfinite(value):
        return "–"
    text = f"{100 * value:.0f}"
    if np.isfinite(low) and np.isfinite(high):
        text += f"\n[{100 * low:.0f}, {100 * high:.0f}]"
    return text


def plot_recall(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    adapters: Mapping[str, str] | None = None,
    column: str = "recall_all",
    ncols: int = 4,
) -> Figure:
    """The heat maps of :func:`recall_matrices`, ``ncols`` panels per row of the figure.

    Only the first panel of each row names the methods. The arguments are those of
    :func:`recall_matrices`; ``column`` may be ``recall`` (over successful pairs) too.
    """
    from ..tables import ALL_TERRAINS

    mats = recall_matrices(summary, split=split, methods=methods, adapters=adapters,
                           column=column)  # fmt: skip
    first = mats[0]
    n_m, n_l = len(first.methods), len(first.levels)
    ncols = max(1, min(int(ncols), len(mats)))
    nrows = -(-len(mats) // ncols)
    norm = Normalize(0.0, 100.0)
    which = "all pairs" if column == "recall_all" else "successful pairs"
    with plotstyle.rc_context():
        fig = Figure(
            figsize=(
                max(5.0, 2.4 + ncols * (0.62 * n_l + 0.3)),
                0.9 + nrows * (0.36 * n_m + 0.7),
            ),
            layout="constrained",
        )
        axes = fig.subplots(nrows, ncols, squeeze=False)
        cmap = mpl.colormaps[RECALL_CMAP].with_extremes(bad="0.9")
        image = None
        for k, ax in enumerate(axes.ravel()):
            if k >= len(mats):
                fig.delaxes(ax)
                continue
            mat = mats[k]
            pct = percent(mat.value)
            image = ax.imshow(np.ma.masked_invalid(pct), cmap=cmap, norm=norm, aspect="auto",
                              interpolation="nearest")  # fmt: skip
            for i in range(n_m):
                for j in range(n_l):
                    v = pct[i, j]
                    dark = np.isfinite(v) and v < 60  # the dark end of viridis: white text
                    ax.text(j, i, _cell_text(mat.value[i, j], mat.low[i, j], mat.high[i, j]),
                            ha="center", va="center", fontsize=6, linespacing=1.0,
                            color="white" if dark else "black")  # fmt: skip
            for i in np.flatnonzero(np.array(mat.families[1:]) != np.array(mat.families[:-1])):
                ax.axhline(i + 0.5, color="white", linewidth=2.0)
            ax.grid(False)
            ax.set_xticks(range(n_l), effective_overlap_label(list(2 * mat.levels)))
            ax.set_yticks(range(n_m))
            if k % ncols == 0:
                ax.set_yticklabels([method_label(m) for m in mat.methods])
            else:
                ax.set_yticklabels([])
            ax.tick_params(length=0)
            ax.set_xlabel("Effective overlap")
            if mat.terrain != ALL_TERRAINS:
                ax.set_title(f"Terrain {mat.terrain}")
            else:
                ax.set_title("All terrains (pooled)" if len(mats) > 1 else "All pairs")
        cb = fig.colorbar(image, ax=axes.ravel()[: len(mats)].tolist(), shrink=0.6)
        cb.set_label(f"Recall of {which} (%)")
        fig.suptitle(
            f"Registration recall of {which}, {first.split} split\nvalue [95 % interval] in %"
        )
    return fig


def write_recall_figure(
    summary: pd.DataFrame | str | Path, png_path: str | Path, pdf_path: str | Path, **kwargs
) -> None:
    """Write :func:`plot_recall` (``kwargs`` passed on) as PNG and PDF."""
    save_figure(plot_recall(summary, **kwargs), png_path, pdf_path)
