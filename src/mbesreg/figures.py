"""The paper's figures (protocol section 6), drawn with matplotlib, byte-stable on rerun.

Figures from the summary table (:mod:`mbesreg.tables`), one line per method against the
effective overlap ``0.5 r`` in percent, x axis running 50 -> 10 % as in the paper:

* :func:`plot_consistency`: consistency error (m), predicted overlap (%) and success rate (%)
  (the paper's Fig. 3), methods plus the ``gt`` and ``null`` baselines;
* :func:`plot_transformation`: registration recall (%), mean RRE (deg) and mean RTE (m) over
  the recalled pairs (Fig. 4);
* :func:`plot_correspondence`: feature match recall (%) of the feature-based methods, i.e.
  those with a finite ``fmr`` (Fig. 5).

Figures from the data:

* :func:`plot_example_pair`: one pair, per method its prediction (top view), its per-cell
  consistency-error map and, for a method with features, a t-SNE of its descriptors (Fig. 1);
* :func:`plot_trajectory`: the survey track coloured by depth with the test area outlined.

Each point of these line figures carries its 95 % interval (the summary's ``<column>_ci_low``
/ ``_ci_high``) as an error bar; the methods' points are offset sideways (a fixed offset per
method, in the order of the legend) so the bars do not hide each other. They show one
terrain: the pooled rows by default (``terrain=``, :func:`mbesreg.tables.select_terrain`).
The significance matrices of the paired tests are :mod:`mbesreg.significance`.

Every ``plot_*`` function is pure: it returns a :class:`matplotlib.figure.Figure` built
without pyplot (no global figure registry, no GUI backend; PNGs go through Agg). The thin
``write_*`` functions read the inputs and call :func:`save_figure`, which writes PNG and PDF
without timestamps or software versions, so a rerun gives identical bytes. Styles (colours,
markers, labels per method) come from :mod:`mbesreg.plotstyle`.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from . import plotstyle
from ._atomic import atomic_file
from .cube import Cube, open_cube
from .geometry import apply_transform
from .metrics import DEFAULT_RESOLUTION_M, consistency_metrics, transformation_errors
from .plotstyle import method_label, method_styles

__all__ = [
    "ExamplePair",
    "SurveyTrack",
    "adapter_feature_function",
    "load_example_pair",
    "ping_positions",
    "plot_consistency",
    "plot_correspondence",
    "plot_example_pair",
    "plot_trajectory",
    "plot_transformation",
    "position_colors",
    "save_figure",
    "survey_track",
    "tsne_of_features",
    "write_consistency_figure",
    "write_correspondence_figure",
    "write_example_pair_figure",
    "write_trajectory_figure",
    "write_transformation_figure",
]

#: Metadata that matplotlib would otherwise fill with dates and versions.
PNG_METADATA = {"Software": None}
PDF_METADATA = {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None}

#: The example-pair figure skips drawing a consistency map larger than this many cells.
MAX_MAP_CELLS = 4_000_000

FeatureFn = Callable[[np.ndarray], np.ndarray]


# ---------------------------------------------------------------------------------------------
# Saving


@contextlib.contextmanager
def _pdf_images_copied():
    """While active, matplotlib's PDF writer keeps a copy of each image it is given.

    For every rasterised artist, matplotlib's mixed-mode renderer paints a canvas the size
    of the whole figure, crops it with a slice and hands the PDF writer that view, which
    keeps it until the file is closed: every full-figure canvas stays alive. The example-pair
    figure (21 rows, about 80 rasterised point clouds) then needs about 3.2 GB to write
    its PDF; with the cropped pixels copied it needs 0.02 GB. The bytes written are the same.
    """
    from matplotlib.backends import backend_pdf

    original = backend_pdf.PdfFile.imageObject

    def image_object(self, image):
        if isinstance(image, np.ndarray) and image.base is not None:
            image = np.array(image)  # a copy, not a view that pins its whole canvas
        return original(self, image)

    backend_pdf.PdfFile.imageObject = image_object
    try:
        yield
    finally:
        backend_pdf.PdfFile.imageObject = original


def save_figure(fig: Figure, *paths: str | Path) -> None:
    """Write ``fig`` to each path (format from the suffix: ``.png``, ``.pdf``, ``.svg``).

    Dates, software and producer entries are left out and the rc settings of
    :func:`mbesreg.plotstyle.rc_context` apply, so the same figure gives the same bytes.
    Each file is written atomically. A PDF keeps only the cropped pixels of each rasterised
    artist in memory (:func:`_pdf_images_copied`).
    """
    if not paths:
        raise ValueError("no output path given")
    with plotstyle.rc_context():
        for path in paths:
            fmt = Path(path).suffix.lower().lstrip(".")
            if fmt == "png":
                meta = PNG_METADATA
            elif fmt == "pdf":
                meta = PDF_METADATA
            elif fmt == "svg":
                meta = {"Date": None, "Creator": None}
            else:
                raise ValueError(f"{path}: unsupported figure format {fmt!r}")
            copied = _pdf_images_copied() if fmt == "pdf" else contextlib.nullcontext()
            with atomic_file(path) as tmp, copied:
                fig.savefig(tmp, format=fmt, metadata=meta)


def _summary_df(summary: pd.DataFrame | str | Path, terrain: str | None = None) -> pd.DataFrame:
    from .tables import read_summary, select_terrain

    df = summary if isinstance(summary, pd.DataFrame) else read_summary(summary)
    return select_terrain(df, terrain)


# ---------------------------------------------------------------------------------------------
# Summary figures


@dataclass(frozen=True)
class _Panel:
    column: str
    title: str
    ylabel: str
    scale: float  # multiply the column by this (100 for percentages)
    percent: bool = False


def _pick_split(df: pd.DataFrame, split: str | None) -> str:
    splits = list(dict.fromkeys(df["split"]))
    if split is not None:
        if split not in splits:
            raise ValueError(f"split {split!r} is not in the summary (it has {splits})")
        return split
    if len(splits) == 1:
        return splits[0]
    if "test" in splits:
        return "test"
    raise ValueError(f"the summary holds several splits {splits}; pass split=")


def _method_order(df: pd.DataFrame, methods: Sequence[str] | None) -> list[str]:
    present = list(dict.fromkeys(df["method"]))
    if methods is None:
        return present
    return [m for m in methods if m in present]


def _percent(fraction: pd.Series) -> np.ndarray:
    """A fraction column in percent, rounded so that 0.3 gives exactly 30."""
    return np.round(100.0 * fraction.to_numpy(np.float64), 6)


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
    ax.set_xlabel("Effective overlap (%)")


def _line_figure(
    summary: pd.DataFrame | str | Path,
    panels: Sequence[_Panel],
    *,
    split: str | None,
    methods: Sequence[str] | None,
    title: str,
    keep: Callable[[pd.DataFrame], bool] | None = None,
    empty_text: str = "no data",
    figsize: tuple[float, float] | None = None,
    terrain: str | None = None,
) -> Figure:
    df_all = _summary_df(summary, terrain)
    split = _pick_split(df_all, split)
    styles = method_styles([*(methods or []), *df_all["method"]])
    df = df_all[df_all["split"] == split]
    order = _method_order(df, methods)
    with plotstyle.rc_context():
        fig = Figure(figsize=figsize or (3.4 * len(panels), 3.6), layout="constrained")
        axes = fig.subplots(1, len(panels), squeeze=False)[0]
        handles: dict[str, Line2D] = {}
        levels = sorted(set(_percent(df["effective_overlap"])))
        step = float(np.min(np.diff(levels))) if len(levels) > 1 else 10.0
        for ax, panel in zip(axes, panels, strict=True):
            lo_col, hi_col = f"{panel.column}_ci_low", f"{panel.column}_ci_high"
            bars = lo_col in df.columns and hi_col in df.columns
            for k, m in enumerate(order):
                rows = df[df["method"] == m].sort_values("effective_overlap", ascending=False)
                if keep is not None and not keep(rows):
                    continue
                shift = (k - (len(order) - 1) / 2) / max(len(order), 1) * 0.4 * step
                x = _percent(rows["effective_overlap"]) + (shift if bars else 0.0)
                y = panel.scale * rows[panel.column].to_numpy(np.float64)
                (line,) = ax.plot(x, y, **styles[m].line_kwargs())
                handles.setdefault(m, line)
                if bars:
                    lo = panel.scale * rows[lo_col].to_numpy(np.float64)
                    hi = panel.scale * rows[hi_col].to_numpy(np.float64)
                    ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(y)
                    err = np.maximum(np.vstack([y[ok] - lo[ok], hi[ok] - y[ok]]), 0.0)
                    ax.errorbar(x[ok], y[ok], yerr=err,
                                fmt="none", ecolor=styles[m].color, elinewidth=0.8, alpha=0.5,
                                capsize=0, zorder=styles[m].zorder - 0.5)  # fmt: skip
            ax.set_title(panel.title)
            ax.set_ylabel(panel.ylabel)
            if levels:
                _overlap_axis(ax, levels, 0.2 * step if bars else 0.0)
            else:
                ax.set_xlabel("Effective overlap (%)")
            if panel.percent:
                ax.set_ylim(-3, 103)
            else:  # from just below 0, so that a line at 0 (gt) stays visible
                top = ax.get_ylim()[1]
                top = top if np.isfinite(top) and top > 0 else 1.0
                ax.set_ylim(-0.03 * top, top)
        if handles:
            fig.legend(
                list(handles.values()),
                [styles[m].label for m in handles],
                loc="outside lower center",
                ncols=min(len(handles), 6),
                frameon=False,
            )
        else:
            for ax in axes:
                ax.text(0.5, 0.5, empty_text, transform=ax.transAxes, ha="center", va="center")
        fig.suptitle(title.format(split=split))
    return fig


def plot_consistency(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    terrain: str | None = None,
) -> Figure:
    """Consistency error (m), predicted overlap (%) and success rate (%) vs effective overlap.

    One line per method of ``summary`` (a summary table or the path of ``summary.csv``),
    ``gt`` and ``null`` included. Consistency and predicted overlap are means over the
    successful pairs, the success rate is over all pairs (see :mod:`mbesreg.tables`).
    ``split`` defaults to the only split, else ``test``; ``methods`` fixes the line order;
    ``terrain`` picks the rows of one terrain (default: pooled). Error bars: 95 % intervals.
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
        terrain=terrain,
        title="Consistency, predicted overlap and success ({split} split)",
    )


def plot_transformation(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    terrain: str | None = None,
    recall_column: str = "recall",
) -> Figure:
    """Registration recall (%), RRE (deg) and RTE (m) over the recalled pairs vs overlap.

    ``recall_column`` is ``recall`` (over successful pairs, the authors' number; default) or
    ``recall_all`` (over all pairs). RRE and RTE are the means over the recalled successful
    pairs (a method without a recalled pair at a level has no point there).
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
        terrain=terrain,
        title="Transformation errors, {split} split (recalled: RRE < 5 deg and RTE < 10 m)",
    )


def _has_fmr(rows: pd.DataFrame) -> bool:
    return bool(np.isfinite(rows["fmr"].to_numpy(np.float64)).any())


def plot_correspondence(
    summary: pd.DataFrame | str | Path,
    *,
    split: str | None = None,
    methods: Sequence[str] | None = None,
    terrain: str | None = None,
) -> Figure:
    """Feature match recall (%) vs effective overlap, for the feature-based methods.

    Only methods with a finite ``fmr`` at some level are drawn (and in the legend); FMR is the
    fraction of all pairs whose inlier ratio exceeds 5 % at 2 m. A table without a feature
    method gives an empty panel saying so.
    """
    panels = [_Panel("fmr", "Feature match recall", "FMR (%)", 100.0, True)]
    fig = _line_figure(
        summary,
        panels,
        split=split,
        methods=methods,
        terrain=terrain,
        title="Feature matching ({split} split)",
        keep=_has_fmr,
        empty_text="no feature-based method",
        figsize=(5.0, 3.9),
    )
    return fig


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


# ---------------------------------------------------------------------------------------------
# Example pair


@dataclass
class ExamplePair:
    """One pair and each method's prediction on it.

    ``src`` and ``ref`` are (N, 3) / (M, 3) float64 clouds in the pair frame (m);
    ``predictions`` maps a method name to ``(T_ref_src_pred 4x4, success)``.
    """

    pair_id: str
    src: np.ndarray
    ref: np.ndarray
    T_ref_src_gt: np.ndarray
    predictions: dict[str, tuple[np.ndarray, bool]] = field(default_factory=dict)


def load_example_pair(
    pairs_path: str | Path,
    clouds_path: str | Path,
    predictions_paths: Mapping[str, str | Path],
    index: int,
) -> ExamplePair:
    """Read pair ``index`` (the ``index`` column of ``pairs.parquet``) and its predictions.

    ``predictions_paths`` maps each method to its prediction parquet of the same
    (split, level); the order of the mapping is kept. Raises ValueError when the pair or a
    method's prediction of it is missing.
    """
    from .geometry import from_matrix16
    from .pairs import open_pairs

    data = open_pairs(pairs_path, clouds_path)
    rows = np.flatnonzero(data.table["index"].to_numpy() == int(index))
    if len(rows) != 1:
        raise ValueError(f"{pairs_path}: no pair with index {index} ({len(data)} pairs)")
    j = int(rows[0])
    pair_id = str(data.table["pair_id"].iloc[j])
    preds: dict[str, tuple[np.ndarray, bool]] = {}
    for method, path in predictions_paths.items():
        df = pd.read_parquet(path, columns=["pair_id", "T_ref_src_pred", "success"])
        hit = df[df["pair_id"] == pair_id]
        if len(hit) != 1:
            raise ValueError(f"{path}: {len(hit)} predictions of pair {pair_id} (want 1)")
        T = from_matrix16(np.asarray(hit["T_ref_src_pred"].iloc[0], dtype=np.float64))
        preds[method] = (T, bool(hit["success"].iloc[0]))
    return ExamplePair(
        pair_id=pair_id,
        src=np.asarray(data.src[j], dtype=np.float64),
        ref=np.asarray(data.ref[j], dtype=np.float64),
        T_ref_src_gt=data.T_ref_src_gt(j),
        predictions=preds,
    )


def _call_features(fn, params, context, points):
    return fn(points, params, context)


def adapter_feature_function(
    adapter: str, params: dict | None = None, model=None
) -> FeatureFn | None:
    """A ``points -> (N, D) descriptors`` callable of a feature-based adapter, else None.

    Uses the adapter module's ``features(points, params, context)`` (FPFH has one; learned
    adapters pass their loaded ``model`` through the context). None for adapters that are
    not feature-based or have no ``features`` function. The callable is picklable.
    """
    import functools

    from .methods import MethodContext, adapter_info, get_adapter, resolve_params

    info = adapter_info(adapter)
    if not info.feature_based:
        return None
    fn = getattr(get_adapter(adapter), "features", None)
    if fn is None:
        return None
    context = MethodContext(model=model)
    return functools.partial(_call_features, fn, resolve_params(adapter, params), context)


def position_colors(points: np.ndarray) -> np.ndarray:
    """RGB colours (N, 3) in [0, 1] coding 3-D position: x, y, z each scaled to [0, 1].

    A flat axis (all values equal) maps to 0.5.
    """
    p = np.asarray(points, dtype=np.float64)
    lo = p.min(axis=0)
    span = p.max(axis=0) - lo
    safe = np.where(span > 0, span, 1.0)
    out = np.where(span > 0, (p - lo) / safe, 0.5)
    return np.clip(out, 0.0, 1.0)


def tsne_of_features(
    features_src: np.ndarray,
    features_ref: np.ndarray,
    *,
    n_points: int = 1500,
    seed: int = 0,
    threads: int | None = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint 2-D t-SNE of a fixed random subset of both clouds' descriptors.

    ``n_points`` is the total subset size, half from each cloud (fewer if a cloud is
    smaller), drawn without replacement with ``numpy.random.default_rng(seed)``; scikit-learn's
    ``TSNE`` (PCA init, automatic learning rate, perplexity ``min(30, (n - 1) / 3)``,
    ``random_state=seed``) embeds them. Non-finite descriptor values are set to 0. ``threads``
    caps the OpenMP/BLAS threads (1 by default: with more threads than free cores, the
    Barnes-Hut iterations slow down many times over); None leaves the libraries' default.

    Returns:
        ``(embedding (k, 2), is_src (k,) bool, index (k,) int)``: the source rows first, then
        the reference rows; ``index`` points into the respective cloud.
    """
    from sklearn.manifold import TSNE
    from threadpoolctl import threadpool_limits

    f_src = np.asarray(features_src, dtype=np.float64)
    f_ref = np.asarray(features_ref, dtype=np.float64)
    if f_src.ndim != 2 or f_ref.ndim != 2 or f_src.shape[1] != f_ref.shape[1]:
        raise ValueError(f"descriptors must be (N, D) alike, got {f_src.shape} and {f_ref.shape}")
    rng = np.random.default_rng(seed)
    k_src = min(len(f_src), n_points // 2)
    k_ref = min(len(f_ref), n_points - k_src)
    idx_src = np.sort(rng.choice(len(f_src), k_src, replace=False))
    idx_ref = np.sort(rng.choice(len(f_ref), k_ref, replace=False))
    X = np.nan_to_num(np.concatenate([f_src[idx_src], f_ref[idx_ref]]), nan=0.0)
    n = len(X)
    if n < 5:
        raise ValueError(f"t-SNE needs at least 5 points, got {n}")
    tsne = TSNE(
        n_components=2,
        perplexity=min(30.0, (n - 1) / 3.0),
        init="pca",
        learning_rate="auto",
        random_state=seed,
    )
    with threadpool_limits(limits=threads):
        emb = tsne.fit_transform(X)
    is_src = np.r_[np.ones(k_src, dtype=bool), np.zeros(k_ref, dtype=bool)]
    return emb, is_src, np.r_[idx_src, idx_ref]


def _overlay_panel(ax, pair: ExamplePair, T: np.ndarray, legend: bool) -> None:
    src_t = apply_transform(T, pair.src)
    n = max(len(pair.src), len(pair.ref), 1)
    kw = {"s": float(np.clip(1500.0 / n, 0.3, 4.0)), "linewidths": 0, "rasterized": True}
    ax.scatter(pair.ref[:, 0], pair.ref[:, 1], c=plotstyle.CLOUD_COLORS["ref"], **kw)
    ax.scatter(src_t[:, 0], src_t[:, 1], c=plotstyle.CLOUD_COLORS["src"], **kw)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m, pair frame)")
    ax.set_ylabel("y (m, pair frame)")
    if legend:
        handles = [
            Line2D([], [], linestyle="", marker="o", color=plotstyle.CLOUD_COLORS[k], label=lab)
            for k, lab in (("ref", "reference"), ("src", "source, predicted pose"))
        ]
        ax.legend(handles=handles, loc="upper right", fontsize=7, markerscale=0.8)


def _map_panel(
    ax, fig: Figure, pair: ExamplePair, T: np.ndarray, resolution: float, vmax: float | None
) -> float:
    """The per-cell consistency map; returns the pair's consistency (m), NaN if none."""
    big = _grid_cells(pair, T, resolution) > MAX_MAP_CELLS
    res = consistency_metrics(pair.src, pair.ref, T, resolution=resolution, return_grid=not big)
    if big or res["grid"] is None:
        ax.text(0.5, 0.5, "no map (transform far off)", transform=ax.transAxes, ha="center")
        ax.set_axis_off()
        return float(res["consistency"])
    grid = np.where(res["grid"] > 0, res["grid"], np.nan)
    x0, y0 = res["grid_min_xy"]
    rows, cols = grid.shape
    extent = (x0, x0 + rows * resolution, y0, y0 + cols * resolution)
    finite = grid[np.isfinite(grid)]
    top = float(finite.max()) if len(finite) else 1.0
    extend = "max" if vmax is not None and top > vmax else "neither"
    vmax = top if vmax is None else float(vmax)
    im = ax.imshow(
        grid.T,
        origin="lower",
        extent=extent,
        cmap=plotstyle.ERROR_CMAP,
        norm=Normalize(vmin=0.0, vmax=vmax),
        interpolation="nearest",
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(False)
    ax.set_xlabel("x (m, pair frame)")
    ax.set_ylabel("y (m, pair frame)")
    cb = fig.colorbar(im, ax=ax, shrink=0.85, extend=extend)
    cb.set_label("Consistency error (m)")
    return float(res["consistency"])


def _grid_cells(pair: ExamplePair, T: np.ndarray, resolution: float) -> int:
    if not np.isfinite(T).all():
        return 0
    xy = np.concatenate([apply_transform(T, pair.src)[:, :2], pair.ref[:, :2]])
    span = xy.max(axis=0) - xy.min(axis=0)
    return (int(span[0] / resolution) + 1) * (int(span[1] / resolution) + 1)


def _tsne_panel(
    ax,
    pair: ExamplePair,
    fn: FeatureFn,
    n_points: int,
    seed: int,
    threads: int | None,
    cache: dict | None = None,
) -> None:
    f_src = np.ascontiguousarray(fn(pair.src))
    f_ref = np.ascontiguousarray(fn(pair.ref))
    # methods that share a network (fcgf, its 4-DoF variant, DGR's frozen FCGF) give the
    # same descriptors: embed them once (t-SNE is deterministic for a fixed seed)
    key = hashlib.sha256(f_src.tobytes() + b"|" + f_ref.tobytes()).hexdigest()
    key = f"{f_src.shape}{f_src.dtype}{f_ref.shape}:{key}"
    if cache is not None and key in cache:
        emb, is_src, idx = cache[key]
    else:
        emb, is_src, idx = tsne_of_features(
            f_src, f_ref, n_points=n_points, seed=seed, threads=threads
        )
        if cache is not None:
            cache[key] = (emb, is_src, idx)
    # colour by 3-D position in the reference frame (source mapped by the ground truth), so
    # corresponding points of the two clouds share a colour
    pos = np.empty((len(idx), 3))
    pos[is_src] = apply_transform(pair.T_ref_src_gt, pair.src[idx[is_src]])
    pos[~is_src] = pair.ref[idx[~is_src]]
    colors = position_colors(pos)
    size = float(np.clip(3000.0 / max(len(idx), 1), 2.0, 8.0))
    handles = []
    for mask, marker, label in ((~is_src, "o", "reference"), (is_src, "^", "source")):
        ax.scatter(
            emb[mask, 0],
            emb[mask, 1],
            c=colors[mask],
            s=size,
            marker=marker,
            linewidths=0,
            rasterized=True,
        )
        handles.append(
            Line2D([], [], linestyle="", marker=marker, color="0.35", markersize=4, label=label)
        )
    ax.grid(False)
    ax.set_xlabel("t-SNE 1")
    ax.set_ylabel("t-SNE 2")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(
        handles=handles,
        loc="upper right",
        fontsize=7,
        title="colour = 3-D position",
        title_fontsize=7,
    )


def plot_example_pair(
    pair: ExamplePair,
    feature_fns: Mapping[str, FeatureFn] | None = None,
    *,
    methods: Sequence[str] | None = None,
    resolution: float = DEFAULT_RESOLUTION_M,
    tsne_points: int = 1500,
    seed: int = 0,
    threads: int | None = 1,
    map_vmax: float | None = None,
) -> Figure:
    """One pair, one row per method: prediction overlay, consistency map, feature t-SNE.

    Args:
        pair: the clouds and each method's prediction (:func:`load_example_pair`).
        feature_fns: method -> ``points (N, 3) -> descriptors (N, D)``; a method without an
            entry (or with None) gets no t-SNE panel.
        methods: row order (default: the order of ``pair.predictions``); names without a
            prediction are an error.
        resolution: consistency grid cell size (m).
        tsne_points: total number of points (half per cloud) embedded by t-SNE.
        seed: seed of the t-SNE subset and of ``TSNE``.
        threads: thread cap of the t-SNE (see :func:`tsne_of_features`).
        map_vmax: upper end (m) of every consistency map's colour scale, so the maps share
            one scale; None (default) scales each map to its own maximum.

    Panels: (1) top view of the reference and of the source moved by ``T_ref_src_pred``
    (title: RRE, RTE, success); (2) the per-cell consistency error of that prediction
    (:func:`mbesreg.metrics.consistency_metrics` with ``return_grid=True``; empty cells
    blank, colour bar in m); (3) for methods with features, a joint t-SNE of a fixed random
    subset of both clouds' descriptors coloured by 3-D position (corresponding points alike;
    methods with identical descriptors share one embedding).
    """
    feature_fns = {m: f for m, f in (feature_fns or {}).items() if f is not None}
    order = list(methods) if methods is not None else list(pair.predictions)
    missing = [m for m in order if m not in pair.predictions]
    if missing:
        raise ValueError(f"no prediction of pair {pair.pair_id} for {missing}")
    if not order:
        raise ValueError("no method to plot")
    n_cols = 3 if any(m in feature_fns for m in order) else 2
    tsne_cache: dict = {}
    with plotstyle.rc_context():
        fig = Figure(figsize=(3.6 * n_cols, 3.2 * len(order) + 0.4), layout="constrained")
        axes = fig.subplots(len(order), n_cols, squeeze=False)
        for k, m in enumerate(order):
            T, success = pair.predictions[m]
            T = np.asarray(T, dtype=np.float64)
            err = transformation_errors(T, pair.T_ref_src_gt)
            ax_o, ax_c = axes[k, 0], axes[k, 1]
            _overlay_panel(ax_o, pair, T, legend=k == 0)
            state = "" if success else ", failed"
            ax_o.set_title(
                f"{method_label(m)}: RRE {err['rre_deg']:.2f} deg, RTE {err['rte_m']:.2f} m{state}"
            )
            cons = _map_panel(ax_c, fig, pair, T, resolution, map_vmax)
            ax_c.set_title(f"{method_label(m)}: consistency error, mean {cons:.2f} m")
            if n_cols == 3:
                ax_t = axes[k, 2]
                if m in feature_fns:
                    _tsne_panel(ax_t, pair, feature_fns[m], tsne_points, seed, threads, tsne_cache)
                    ax_t.set_title(f"{method_label(m)}: t-SNE of features")
                else:
                    fig.delaxes(ax_t)
        fig.suptitle(f"Example pair {pair.pair_id}")
    return fig


def write_example_pair_figure(
    pairs_path: str | Path,
    clouds_path: str | Path,
    predictions_paths: Mapping[str, str | Path],
    png_path: str | Path,
    pdf_path: str | Path,
    *,
    index: int,
    feature_fns: Mapping[str, FeatureFn] | None = None,
    resolution: float = DEFAULT_RESOLUTION_M,
    tsne_points: int = 1500,
    seed: int = 0,
    threads: int | None = 1,
    map_vmax: float | None = None,
) -> None:
    """Read pair ``index`` and the methods' predictions, write :func:`plot_example_pair`.

    The rows follow the order of ``predictions_paths``; see :func:`plot_example_pair`.
    """
    pair = load_example_pair(pairs_path, clouds_path, predictions_paths, index)
    fig = plot_example_pair(
        pair,
        feature_fns,
        resolution=resolution,
        tsne_points=tsne_points,
        seed=seed,
        threads=threads,
        map_vmax=map_vmax,
    )
    save_figure(fig, png_path, pdf_path)


# ---------------------------------------------------------------------------------------------
# Trajectory


def ping_positions(cube: Cube, pings: np.ndarray) -> pd.DataFrame:
    """Position and depths of the given pings of a cube.

    Returns one row per ping (in the given order): ``ping``, ``x``, ``y`` (m, the cube's
    CRS: the vehicle position from ``nav`` where known, else the mean of the ping's
    soundings), ``position_from_nav`` (bool), ``vehicle_depth`` (``-nav z``, m, positive
    down; NaN where unknown) and ``seafloor_depth`` (minus the mean sounding elevation, m;
    NaN for a ping without soundings). Only the cube chunks holding the given pings are read.
    """
    pings = np.asarray(pings, dtype=np.int64)
    nav = cube.array("nav")[pings] if len(pings) else np.empty((0, 6))
    mean = np.full((len(pings), 3), np.nan)
    step = int(cube.xyz.chunks[0])
    chunk_of = pings // step
    for c in np.unique(chunk_of):
        sel = np.flatnonzero(chunk_of == c)
        a = int(c) * step
        b = min(a + step, cube.n_pings)
        block = cube.xyz[a:b][pings[sel] - a]  # (k, beams, 3)
        ok = np.isfinite(block).all(axis=2)
        count = ok.sum(axis=1)
        sums = np.where(ok[..., None], block, 0.0).sum(axis=1)
        has = count > 0
        mean[sel[has]] = sums[has] / count[has, None]
    from_nav = np.isfinite(nav[:, 0]) & np.isfinite(nav[:, 1])
    return pd.DataFrame(
        {
            "ping": pings,
            "x": np.where(from_nav, nav[:, 0], mean[:, 0]),
            "y": np.where(from_nav, nav[:, 1], mean[:, 1]),
            "position_from_nav": from_nav,
            "vehicle_depth": -nav[:, 2],
            "seafloor_depth": -mean[:, 2],
        }
    )


@dataclass
class SurveyTrack:
    """The track of a survey for :func:`plot_trajectory`.

    ``track``: :func:`ping_positions` of every ``every``-th ping plus ``split`` and ``depth``
    (m, positive down: the vehicle depth or the mean seafloor depth, see ``depth_source``).
    ``area``: ``(x_min, x_max, y_min, y_max)`` (m) of the outlined split's pings +- margin,
    None if that split has no pings. ``crs``: the cube's CRS (e.g. ``EPSG:32712``) or None.
    """

    survey: str
    track: pd.DataFrame
    depth_source: str
    area: tuple[float, float, float, float] | None
    area_split: str
    margin_m: float
    every: int
    crs: str | None = None


def survey_track(
    cube: Cube | str | Path,
    *,
    every: int | None = None,
    area_split: str = "test",
    margin_m: float = 100.0,
    depth: str = "auto",
) -> SurveyTrack:
    """Every ``every``-th ping's position and depth, and the outlined area of ``area_split``.

    Args:
        cube: a :class:`~mbesreg.cube.Cube` or its path.
        every: ping stride of the track (the authors plotted every 100th nav record); None
            picks a stride giving about 3000 plotted pings (every ping of a short survey).
        area_split: the split whose area is outlined (the test split, as the authors did).
        margin_m: margin around that split's bounding box (m; 100 m as the authors).
        depth: ``"vehicle"`` (``-nav z``), ``"seafloor"`` (mean sounding depth) or ``"auto"``
            (vehicle where the nav holds a depth for every plotted ping, else seafloor).

    The area is the bounding box of the positions of **all** pings of ``area_split`` (nav,
    else the soundings' mean), enlarged by ``margin_m`` on each side.
    """
    if not isinstance(cube, Cube):
        cube = open_cube(cube)
    if every is None:
        every = max(1, cube.n_pings // 3000)
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if depth not in ("auto", "vehicle", "seafloor"):
        raise ValueError(f"depth must be auto, vehicle or seafloor, got {depth!r}")
    track = ping_positions(cube, np.arange(0, cube.n_pings, every, dtype=np.int64))
    codes = cube.array("split")[track["ping"].to_numpy()]
    names = np.array(["none", *cube.attrs.get("split_names", ["train", "val", "test"])])
    track["split"] = names[codes.astype(np.int64) + 1]
    if depth == "auto":
        depth = "vehicle" if np.isfinite(track["vehicle_depth"]).all() else "seafloor"
    track["depth"] = track[f"{depth}_depth"]
    area = None
    ranges = cube.split_ranges()
    if area_split in ranges:
        a, b = ranges[area_split]
        pos = ping_positions(cube, np.arange(a, b, dtype=np.int64))
        x, y = pos["x"].to_numpy(), pos["y"].to_numpy()
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.any():
            area = (
                float(x[ok].min()) - margin_m,
                float(x[ok].max()) + margin_m,
                float(y[ok].min()) - margin_m,
                float(y[ok].max()) + margin_m,
            )
    return SurveyTrack(
        survey=str(cube.attrs.get("survey", "")),
        track=track,
        depth_source=depth,
        area=area,
        area_split=area_split,
        margin_m=float(margin_m),
        every=int(every),
        crs=cube.attrs.get("crs"),
    )


def _round_offset(values: np.ndarray) -> float:
    """A round number (multiple of 1000 m) at or below the minimum of ``values``."""
    finite = values[np.isfinite(values)]
    if not len(finite):
        return 0.0
    return float(np.floor(finite.min() / 1000.0) * 1000.0)


def plot_trajectory(track: SurveyTrack) -> Figure:
    """The survey track coloured by depth (``viridis_r``, m), the split's area outlined.

    Axes are easting / northing in metres minus a round offset (stated in the axis labels),
    with equal aspect. Pings without a position are left out.
    """
    t = track.track
    ok = np.isfinite(t["x"]) & np.isfinite(t["y"])
    x = t["x"].to_numpy()[ok]
    y = t["y"].to_numpy()[ok]
    d = t["depth"].to_numpy()[ok]
    xs = np.r_[x, [track.area[0]] if track.area else []]
    ys = np.r_[y, [track.area[2]] if track.area else []]
    x0, y0 = _round_offset(xs), _round_offset(ys)
    crs = f", {track.crs}" if track.crs else ""
    with plotstyle.rc_context():
        fig = Figure(figsize=(6.4, 5.6), layout="constrained")
        ax = fig.subplots()
        finite_d = d[np.isfinite(d)]
        norm = (
            Normalize(float(finite_d.min()), float(finite_d.max()))
            if len(finite_d)
            else Normalize(0.0, 1.0)
        )
        sc = ax.scatter(
            x - x0, y - y0, c=d, cmap=plotstyle.DEPTH_CMAP, norm=norm, s=4, linewidths=0
        )
        cb = fig.colorbar(sc, ax=ax, shrink=0.85)
        cb.set_label(f"{'Vehicle' if track.depth_source == 'vehicle' else 'Seafloor'} depth (m)")
        if track.area is not None:
            xa, xb, ya, yb = track.area
            ax.add_patch(
                Rectangle(
                    (xa - x0, ya - y0),
                    xb - xa,
                    yb - ya,
                    fill=False,
                    edgecolor="tab:orange",
                    linewidth=1.5,
                    label=f"{track.area_split} area (± {track.margin_m:g} m)",
                )
            )
            ax.legend(loc="best")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"Easting − {x0:.0f} (m{crs})")
        ax.set_ylabel(f"Northing − {y0:.0f} (m{crs})")
        name = f"{track.survey} " if track.survey else ""
        stride = "every ping" if track.every == 1 else f"1 ping in {track.every}"
        ax.set_title(f"{name}survey track ({stride})")
    return fig


def write_trajectory_figure(
    cube_path: str | Path,
    png_path: str | Path,
    pdf_path: str | Path,
    *,
    every: int | None = None,
    area_split: str = "test",
    margin_m: float = 100.0,
    depth: str = "auto",
) -> None:
    """Read the cube's track (:func:`survey_track`) and write :func:`plot_trajectory`."""
    track = survey_track(
        cube_path, every=every, area_split=area_split, margin_m=margin_m, depth=depth
    )
    save_figure(plot_trajectory(track), png_path, pdf_path)


def submap_track(
    manifest: pd.DataFrame | str | Path,
    *,
    area_split: str = "test",
    margin_m: float = 100.0,
    crs: str | None = None,
    survey: str = "",
) -> SurveyTrack:
    """The survey track from the submaps' origins, for surveys without a ping cube (the
    released DotsonEast patches): one point per submap at the mean of its soundings,
    coloured by seafloor depth; the area of ``area_split``'s submaps +- ``margin_m``."""
    m = manifest if isinstance(manifest, pd.DataFrame) else pd.read_parquet(manifest)
    m = m.sort_values("ping_start")
    track = pd.DataFrame(
        {
            "ping": m["ping_start"].to_numpy(),
            "x": m["origin_x"].to_numpy(),
            "y": m["origin_y"].to_numpy(),
            "position_from_nav": False,
            "vehicle_depth": np.nan,
            "seafloor_depth": -m["origin_z"].to_numpy(),
            "split": m["split"].to_numpy(),
        }
    )
    track["depth"] = track["seafloor_depth"]
    sel = m[m["split"] == area_split]
    area = None
    if len(sel):
        area = (
            float(sel["min_x"].min()) - margin_m,
            float(sel["max_x"].max()) + margin_m,
            float(sel["min_y"].min()) - margin_m,
            float(sel["max_y"].max()) + margin_m,
        )
    step = int(np.median(np.diff(m["ping_start"]))) if len(m) > 1 else 1
    return SurveyTrack(
        survey=survey,
        track=track,
        depth_source="seafloor",
        area=area,
        area_split=area_split,
        margin_m=float(margin_m),
        every=max(step, 1),
        crs=crs,
    )


def write_submap_trajectory_figure(
    manifest_path: str | Path,
    png_path: str | Path,
    pdf_path: str | Path,
    *,
    area_split: str = "test",
    crs: str | None = None,
    survey: str = "",
) -> None:
    """:func:`submap_track` of a manifest, drawn by :func:`plot_trajectory`."""
    track = submap_track(manifest_path, area_split=area_split, crs=crs, survey=survey)
    save_figure(plot_trajectory(track), png_path, pdf_path)
