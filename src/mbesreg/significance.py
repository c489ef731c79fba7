"""The significance figure: per level, which method is significantly better than which.

One matrix per effective overlap (50 -> 10 %) and one pooled over the levels, from
``comparisons.csv`` (:mod:`mbesreg.comparisons`): the cell in row A, column B is green
where A is significantly better than B (its Holm-adjusted p below 0.05), red where B is
better than A, grey where the test detects no difference, white on the diagonal. Rows and
columns keep the configured method order in every panel, so a method's row reads across
the levels. The default metric is ``recall`` (exact McNemar test); ``rte`` / ``rre``
(Wilcoxon over the pairs recalled by both) draw the same way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from . import plotstyle
from .comparisons import VERDICTS, read_comparisons
from .figures import save_figure
from .plotstyle import method_label

__all__ = ["plot_significance", "significance_matrix", "write_significance_figure"]

#: Cell colours: B better (-1), no detectable difference (0), A better (+1).
_COLORS = ("#d6604d", "#e6e6e6", "#4dac26")


def significance_matrix(rows: pd.DataFrame, methods: Sequence[str]) -> np.ndarray:
    """``(m, m)`` float: +1 where the row method is significantly better than the column
    method, -1 where worse, 0 where no difference is detected, NaN on the diagonal and for
    pairs without a comparison. ``rows``: comparisons of one level (and metric)."""
    k = {m: i for i, m in enumerate(methods)}
    out = np.full((len(methods), len(methods)), np.nan)
    for a, b, verdict in zip(rows["method_a"], rows["method_b"], rows["verdict"], strict=True):
        if a not in k or b not in k:
            continue
        v = 1.0 if verdict == VERDICTS[0] else -1.0 if verdict == VERDICTS[1] else 0.0
        out[k[a], k[b]], out[k[b], k[a]] = v, -v
    return out


def _level_title(eff: float, n_pairs: int) -> str:
    name = "all levels" if math.isnan(eff) else f"{100 * eff:.0f} % overlap"
    return f"{name} ({n_pairs} pairs)"


def plot_significance(
    comparisons: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    terrain: str | None = None,
    metric: str = "recall",
    methods: Sequence[str] | None = None,
) -> Figure:
    """One matrix per level (and one pooled) of the significant differences of ``metric``.

    ``comparisons``: a :func:`mbesreg.comparisons.comparison_table` or the path of
    ``comparisons.csv``. ``split`` defaults to the only split, else ``test``; ``terrain`` to
    the pooled rows (:func:`mbesreg.tables.select_terrain`); ``methods`` fixes the order
    (default: order of first appearance).
    """
    from .figures._common import pick_split
    from .tables import select_terrain

    df = comparisons if isinstance(comparisons, pd.DataFrame) else read_comparisons(comparisons)
    if metric not in set(df["metric"]):
        raise ValueError(
            f"metric {metric!r} is not in the comparisons ({sorted(set(df['metric']))})"
        )
    split = pick_split(df, split)
    df = select_terrain(df[(df["split"] == split) & (df["metric"] == metric)], terrain)
    present = list(dict.fromkeys([*df["method_a"], *df["method_b"]]))
    order = [m for m in methods if m in present] if methods is not None else present
    levels = sorted({e for e in df["effective_overlap"] if not math.isnan(e)}, reverse=True)
    panels = [*levels, math.nan]
    n_cols = min(3, len(panels))
    n_rows = math.ceil(len(panels) / n_cols)
    side = max(3.0, 0.2 * len(order) + 1.4)
    labels = [method_label(m) for m in order]
    cmap = ListedColormap(list(_COLORS)).with_extremes(bad="white")
    with plotstyle.rc_context():
        fig = Figure(figsize=(side * n_cols, side * n_rows + 0.6), layout="constrained")
        axes = fig.subplots(n_rows, n_cols, squeeze=False)
        for k, ax in enumerate(axes.ravel()):
            if k >= len(panels):
                fig.delaxes(ax)
                continue
            eff = panels[k]
            rows = (
                df[df["effective_overlap"].isna()]
                if math.isnan(eff)
                else df[np.isclose(df["effective_overlap"], eff)]
            )
            mat = significance_matrix(rows, order)
            ax.imshow(np.ma.masked_invalid(mat), cmap=cmap, vmin=-1.5, vmax=1.5,
                      interpolation="nearest")  # fmt: skip
            ax.grid(False)
            ticks = np.arange(len(order))
            ax.set_xticks(ticks, labels, rotation=90, fontsize=6)
            ax.set_yticks(ticks, labels, fontsize=6)
            ax.set_xticks(ticks[:-1] + 0.5, minor=True)
            ax.set_yticks(ticks[:-1] + 0.5, minor=True)
            ax.tick_params(which="minor", length=0)
            ax.grid(True, which="minor", color="white", linewidth=0.6)
            n_pairs = int(rows["n_pairs"].max()) if len(rows) else 0
            ax.set_title(_level_title(eff, n_pairs), fontsize=9)
        fig.legend(
            handles=[
                Patch(color=_COLORS[2], label="row better than column"),
                Patch(color=_COLORS[0], label="column better than row"),
                Patch(color=_COLORS[1], label="no detectable difference"),
            ],
            loc="outside lower center",
            ncols=3,
            frameon=False,
        )
        test = "exact McNemar" if metric == "recall" else "Wilcoxon signed-rank"
        shown = str(df["terrain"].iloc[0]) if "terrain" in df.columns and len(df) else "all"
        fig.suptitle(
            f"Paired {metric} tests ({test}, Holm-adjusted p < 0.05), {split} split"
            + ("" if shown == "all" else f", terrain {shown}")
        )
    return fig


def write_significance_figure(
    comparisons: pd.DataFrame | str | Path, png_path: str | Path, pdf_path: str | Path, **kwargs
) -> None:
    """Write :func:`plot_significance` (``kwargs`` passed on) as PNG and PDF."""
    save_figure(plot_significance(comparisons, **kwargs), png_path, pdf_path)
