"""Recall against registrability: which methods need relief, and how much.

A pair's registrability (:func:`mbesreg.registrability.registrability`, ``docs/seafloors.md``)
is the squared relief slope of its true overlap in the least constrained direction of
motion (m^2/m^2), from the ``registrability`` column of ``pairs.parquet``; whether a method
registers the pair is its per-pair metrics' ``success`` and ``recalled`` (recalled
successful pairs, as the summary's ``recall_all``).

**Bins** (:func:`registrability_bins`): quantile bins over all pairs of the split, each pair
counted once, levels and terrains pooled: ``n_bins`` bins holding about equally many pairs,
their edges the registrability quantiles ``k / n_bins`` (equal edges, from tied values,
merged, so there may be fewer bins). Bins are half open, ``[low, high)``, the last one
closed. Pairs with a registrability of 0 (no relief left after removing a plane, or too
small an overlap) or NaN are in no bin: a log axis has no place for them, and the figure's
title says how many there are.

**Recall per bin** (:func:`recall_by_registrability`): per method and bin, the recalled
successful pairs over the method's pairs in the bin, with the 95 % Wilson score interval
(:func:`mbesreg.metrics.intervals.wilson_interval`). Wilson treats the pairs as
independent; neighbouring pairs share pings, so the interval is, if anything, narrow (the
summary's cluster bootstrap needs a group of one level and terrain, which a bin is not).

**Figure** (:func:`plot_registrability`): x the registrability on a log scale (each point
at the median of its bin's pairs; the bin edges as faint vertical lines), y the recall in %
with its interval. One panel per method family (:func:`~mbesreg.figures._common.family_rows`),
``gt`` and ``null`` in every panel as references, the methods of a panel offset sideways
(by a fixed factor per method) so their bars do not hide each other.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from .. import plotstyle
from ..metrics.intervals import wilson_interval
from ..plotstyle import method_styles
from ._common import family_rows, offsets, save_figure

__all__ = [
    "RECALL_BY_BIN_COLUMNS",
    "RegistrabilityBins",
    "bin_index",
    "plot_registrability",
    "read_registrability_inputs",
    "recall_by_registrability",
    "registrability_bins",
    "write_registrability_figure",
]

#: Columns of the table of :func:`recall_by_registrability`, one row per (method, bin).
RECALL_BY_BIN_COLUMNS = (
    "method",
    "bin",
    "registrability_low",
    "registrability_high",
    "registrability_median",
    "n_pairs",
    "n_recalled",
    "recall",
    "recall_ci_low",
    "recall_ci_high",
)

#: Default number of registrability bins.
DEFAULT_BINS = 6


@dataclass(frozen=True)
class RegistrabilityBins:
    """Quantile bins of registrability (m^2/m^2; see the module docstring).

    ``edges`` (n_bins + 1,), increasing; ``median`` (n_bins,), the median registrability of
    each bin's pairs; ``n_pairs`` (n_bins,), the pairs in each bin; ``n_unbinned``, the
    pairs with a registrability of 0 or NaN (in no bin).
    """

    edges: np.ndarray
    median: np.ndarray
    n_pairs: np.ndarray
    n_unbinned: int

    @property
    def n_bins(self) -> int:
        return len(self.median)


def bin_index(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The bin of each value (``[edges[k], edges[k + 1])``, the last bin closed); -1 for a
    value that is not positive and finite or lies outside the edges."""
    v = np.asarray(values, dtype=np.float64)
    out = np.full(len(v), -1, dtype=np.int64)
    nb = len(edges) - 1
    if nb < 1:
        return out
    ok = np.isfinite(v) & (v > 0) & (v >= edges[0]) & (v <= edges[-1])
    out[ok] = np.clip(np.searchsorted(edges, v[ok], side="right") - 1, 0, nb - 1)
    return out


def registrability_bins(values: np.ndarray, n_bins: int = DEFAULT_BINS) -> RegistrabilityBins:
    """Quantile bins of the positive, finite ``values`` (one per pair; see the module
    docstring). No such value gives no bin."""
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    v = np.asarray(values, dtype=np.float64)
    pos = v[np.isfinite(v) & (v > 0)]
    if not len(pos):
        return RegistrabilityBins(np.empty(0), np.empty(0), np.empty(0, np.int64), len(v))
    edges = np.unique(np.quantile(pos, np.linspace(0.0, 1.0, n_bins + 1)))
    if len(edges) == 1:  # one value: one bin around it
        edges = np.repeat(edges, 2)
    idx = bin_index(pos, edges)
    nb = len(edges) - 1
    median = np.array([np.median(pos[idx == k]) for k in range(nb)])
    return RegistrabilityBins(
        edges, median, np.bincount(idx, minlength=nb).astype(np.int64), len(v) - len(pos)
    )


def recall_by_registrability(
    metrics: pd.DataFrame,
    pairs: pd.DataFrame,
    *,
    n_bins: int = DEFAULT_BINS,
    methods: Sequence[str] | None = None,
) -> tuple[RegistrabilityBins, pd.DataFrame]:
    """The bins of ``pairs`` and each method's recall per bin.

    Args:
        metrics: per-pair rows of every method: ``method``, ``pair_id``, ``success``,
            ``recalled`` (bool).
        pairs: ``pair_id`` (unique) and ``registrability`` of every pair (the bins are
            over these rows).
        n_bins: bins asked for (:func:`registrability_bins`).
        methods: which methods, in which order (default: as in ``metrics``).

    Returns:
        the bins, and a table of :data:`RECALL_BY_BIN_COLUMNS`, one row per method and bin
        (``recall`` and its interval NaN where the method has no pair in the bin).
        Raises ValueError for a metrics pair that ``pairs`` does not hold.
    """
    if pairs["pair_id"].duplicated().any():
        dup = pairs.loc[pairs["pair_id"].duplicated(), "pair_id"].iloc[0]
        raise ValueError(f"pair {dup} appears twice in the pairs")
    bins = registrability_bins(pairs["registrability"].to_numpy(np.float64), n_bins)
    pos = pd.Index(pairs["pair_id"]).get_indexer(metrics["pair_id"])
    if (pos < 0).any():
        missing = list(metrics["pair_id"][pos < 0].iloc[:3])
        raise ValueError(f"pairs {missing} of the metrics are not in the pairs")
    reg = pairs["registrability"].to_numpy(np.float64)[pos]
    idx = bin_index(reg, bins.edges)
    hit = metrics["success"].to_numpy(bool) & metrics["recalled"].to_numpy(bool)
    order = list(dict.fromkeys(metrics["method"])) if methods is None else list(methods)
    rows = []
    for m in order:
        own = metrics["method"].to_numpy() == m
        for k in range(bins.n_bins):
            sel = own & (idx == k)
            n, r = int(sel.sum()), int(hit[sel].sum())
            lo, hi = wilson_interval(r, n)
            rows.append((m, k, bins.edges[k], bins.edges[k + 1], bins.median[k], n, r,
                         r / n if n else np.nan, lo, hi))  # fmt: skip
    return bins, pd.DataFrame(rows, columns=list(RECALL_BY_BIN_COLUMNS))


def _require(names: Sequence[str], columns: Sequence[str], path) -> None:
    missing = [c for c in columns if c not in names]
    if missing:
        raise ValueError(f"{path}: no column {', '.join(missing)}")


def read_registrability_inputs(
    metrics_paths: Mapping[str, str | Path],
    pairs_paths: Sequence[str | Path],
    split: str,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rows of ``split``: per-pair metrics of every method and the pairs' registrability.

    ``metrics_paths`` maps a method to its ``metrics/{method}.parquet`` (all levels; the
    rows of ``split`` are kept, the method named by the mapping); ``pairs_paths`` are the
    split's ``pairs.parquet`` files (one per level). Raises ValueError naming the file when
    a column is missing or a metrics pair is in none of the pairs files.
    """
    import pyarrow.parquet as pq

    frames = []
    for path in pairs_paths:
        _require(pq.read_schema(path).names, ["pair_id", "registrability"], path)
        frames.append(pd.read_parquet(path, columns=["pair_id", "registrability"]))
    pairs = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        {"pair_id": pd.Series(dtype=str), "registrability": pd.Series(dtype=np.float64)}
    )  # fmt: skip
    known = pd.Index(pairs["pair_id"])
    metrics = []
    for method, path in metrics_paths.items():
        _require(pq.read_schema(path).names, ["split", "pair_id", "success", "recalled"], path)
        df = pd.read_parquet(path, columns=["split", "pair_id", "success", "recalled"])
        df = df[df["split"] == split]
        unknown = df["pair_id"][known.get_indexer(df["pair_id"]) < 0]
        if len(unknown):
            raise ValueError(
                f"{path}: pairs {list(unknown.iloc[:3])} are in none of the {split} pairs files"
            )
        metrics.append(df.assign(method=method))
    cols = ["method", "split", "pair_id", "success", "recalled"]
    out = pd.concat(metrics, ignore_index=True)[cols] if metrics else pd.DataFrame(columns=cols)
    return out, pairs


def plot_registrability(
    metrics: pd.DataFrame,
    pairs: pd.DataFrame,
    *,
    methods: Sequence[str] | None = None,
    adapters: Mapping[str, str] | None = None,
    n_bins: int = DEFAULT_BINS,
    ncols: int = 2,
) -> Figure:
    """Recall (%) against registrability (log x) per method, one panel per method family.

    ``metrics`` and ``pairs`` as :func:`recall_by_registrability` takes them (a ``split``
    column of ``metrics``, if any, names the split in the title); ``methods`` fixes which
    methods and their order; ``adapters`` maps a method to its adapter (its family).
    """
    order = list(dict.fromkeys(metrics["method"]))
    if methods is not None:
        order = [m for m in methods if m in order]
    bins, table = recall_by_registrability(metrics, pairs, n_bins=n_bins, methods=order)
    styles = method_styles([*(methods or []), *order])
    groups = family_rows(order, adapters)
    ncols = max(1, min(int(ncols), len(groups)))
    nrows = max(-(-len(groups) // ncols), 1)
    logs = np.log10(bins.median)
    spacing = float(np.min(np.diff(logs))) if bins.n_bins > 1 else 0.5
    with plotstyle.rc_context():
        fig = Figure(figsize=(max(5.6 * ncols, 8.0), 2.9 * nrows + 0.8), layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
        for k, ax in enumerate(axes.ravel()):
            if k >= max(len(groups), 1):
                fig.delaxes(ax)
                continue
            ax.set_ylim(-3, 103)
            ax.set_ylabel("Recall of all pairs (%)")
            if not bins.n_bins or not groups:
                ax.text(0.5, 0.5, "no pair with a positive registrability" if groups else
                        "no method", transform=ax.transAxes, ha="center", va="center")  # fmt: skip
                continue
            group = groups[k]
            ax.set_xscale("log")
            for edge in bins.edges:
                ax.axvline(edge, color="0.8", linewidth=0.6, zorder=0.5)
            for m, shift in zip(group.drawn, offsets(len(group.drawn), spacing), strict=True):
                rows = table[table["method"] == m]
                x = rows["registrability_median"].to_numpy() * 10.0**shift
                y = 100.0 * rows["recall"].to_numpy(np.float64)
                lo = 100.0 * rows["recall_ci_low"].to_numpy(np.float64)
                hi = 100.0 * rows["recall_ci_high"].to_numpy(np.float64)
                ok = np.isfinite(y) & np.isfinite(lo) & np.isfinite(hi)
                ax.plot(x, y, **styles[m].line_kwargs())
                err = np.maximum(np.vstack([y[ok] - lo[ok], hi[ok] - y[ok]]), 0.0)
                ax.errorbar(x[ok], y[ok], yerr=err, fmt="none", ecolor=styles[m].color,
                            elinewidth=0.8, alpha=0.5, capsize=0,
                            zorder=styles[m].zorder - 0.5)  # fmt: skip
            ax.set_title(group.title)
            ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), frameon=False)
            pad = 10.0 ** (0.6 * spacing)
            ax.set_xlim(bins.edges[0] / pad, bins.edges[-1] * pad)
        for ax in axes[-1]:
            ax.set_xlabel("Registrability (squared relief slope, m²/m², log scale)")
        splits = list(dict.fromkeys(metrics["split"])) if "split" in metrics.columns else []
        where = f"{', '.join(splits)} split, " if splits else ""
        unbinned = (
            f"\n{bins.n_unbinned} pairs without a positive registrability not shown"
            if bins.n_unbinned
            else ""
        )
        fig.suptitle(
            f"Recall against registrability\n({where}{len(pairs)} pairs, levels and terrains "
            f"pooled, {bins.n_bins} quantile bins){unbinned}"
        )
    return fig


def write_registrability_figure(
    metrics_paths: Mapping[str, str | Path],
    pairs_paths: Sequence[str | Path],
    png_path: str | Path,
    pdf_path: str | Path,
    *,
    split: str,
    methods: Sequence[str] | None = None,
    adapters: Mapping[str, str] | None = None,
    n_bins: int = DEFAULT_BINS,
) -> None:
    """Read the inputs (:func:`read_registrability_inputs`) and write
    :func:`plot_registrability` as PNG and PDF."""
    metrics, pairs = read_registrability_inputs(metrics_paths, pairs_paths, split)
    fig = plot_registrability(metrics, pairs, methods=methods, adapters=adapters, n_bins=n_bins)
    save_figure(fig, png_path, pdf_path)
