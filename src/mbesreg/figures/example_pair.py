"""The example-pair figure (the paper's Fig. 1): one pair, one row per method.

:func:`load_example_pair` reads one pair and each method's prediction of it;
:func:`plot_example_pair` draws per method its prediction (top view), its per-cell
consistency-error map and, for a method with features, a t-SNE of its descriptors
(:func:`tsne_of_features`, coloured by 3-D position: :func:`position_colors`);
:func:`adapter_feature_function` gives a feature-based adapter's descriptor function.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .. import plotstyle
from ..geometry import apply_transform
from ..metrics import DEFAULT_RESOLUTION_M, consistency_metrics, transformation_errors
from ..plotstyle import method_label
from ._common import save_figure

__all__ = [
    "MAX_MAP_CELLS",
    "ExamplePair",
    "FeatureFn",
    "adapter_feature_function",
    "load_example_pair",
    "plot_example_pair",
    "position_colors",
    "tsne_of_features",
    "write_example_pair_figure",
]

#: The example-pair figure skips drawing a consistency map larger than this many cells.
MAX_MAP_CELLS = 4_000_000

FeatureFn = Callable[[np.ndarray], np.ndarray]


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
    from ..geometry import from_matrix16
    from ..pairs import open_pairs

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

    from ..methods import MethodContext, adapter_info, get_adapter, resolve_params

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
