"""FPFH features + a 4-DoF (yaw + translation) RANSAC that uses the INS's roll and pitch.

Features as :mod:`mbesreg.methods.fpfh` (normals 3 m / 30 NN, FPFH 7 m / 100 NN, 33-D). The
putative correspondences are feature nearest neighbours, not mutual (as the authors'
RANSAC): each source point with its ``feature_knn`` nearest reference descriptors;
``mutual_filter`` uses the mutual nearest neighbours instead. The estimator is
:func:`mbesreg.registration4dof.ransac_4dof` (its parameters are passed through, see there):
2-point samples through the 4-DoF checker (equal horizontal distances and equal vertical
differences in both clouds), vectorised scoring (inliers: 3-D residual below 1.5 m, counted
once per 3 m reference cell, then by count and MSAC sum), adaptive stop at ``confidence``
with a ``max_iterations`` cap on the samples, closed-form 4-DoF refits on the inliers.
Deterministic for a given ``context.seed``.

The correspondences recorded for IR/FMR are the mutual nearest neighbours in FPFH space: as
``fpfh``, the result carries the descriptors and the runner derives them with
:func:`mbesreg.metrics.mutual_nearest_neighbours` outside the timed call
(:meth:`MethodResult.with_correspondences`).

Result: ``status`` is ``"ok"``; ``"no_consensus"`` (identity returned) when the best
hypothesis has fewer than ``min_inliers`` inliers; ``"no_correspondences"`` when there are
no putative matches. ``iterations`` is the number of minimal samples RANSAC drew,
``fitness`` the inlier fraction of the putative correspondences, ``inlier_rmse`` the RMS 3-D
residual of the inliers (m).
"""

from __future__ import annotations

import numpy as np

from ..registration4dof import Ransac4DofParams, ransac_4dof, yaw_deg_of
from .base import MethodResult
from .fpfh import compute_features

#: Parameters and their defaults: FPFH as :mod:`mbesreg.methods.fpfh`, the matching, and
#: the settings of :func:`mbesreg.registration4dof.ransac_4dof` with the defaults of
#: :class:`~mbesreg.registration4dof.Ransac4DofParams` (``batch_size`` and ``n_candidates``
#: are not configurable).
DEFAULTS = {
    "normal_radius_m": 3.0,
    "normal_max_nn": 30,
    "feature_radius_m": 7.0,
    "feature_max_nn": 100,
    "feature_knn": 3,
    "mutual_filter": False,
    "inlier_distance_m": Ransac4DofParams.inlier_distance_m,
    "confidence": Ransac4DofParams.confidence,
    "max_iterations": Ransac4DofParams.max_iterations,
    "min_inliers": 6,
    "refine_iterations": Ransac4DofParams.refine_iterations,
    "checker_horizontal_m": Ransac4DofParams.checker_horizontal_m,
    "checker_vertical_m": Ransac4DofParams.checker_vertical_m,
    "min_separation_m": Ransac4DofParams.min_separation_m,
    "inlier_cell_m": Ransac4DofParams.inlier_cell_m,
    "guided": Ransac4DofParams.guided,
    "partners_per_sample": Ransac4DofParams.partners_per_sample,
    "partner_candidates": Ransac4DofParams.partner_candidates,
}


def features(points: np.ndarray, params: dict, context=None) -> np.ndarray:
    """The (N, 33) FPFH descriptors of a cloud (for figures and feature metrics)."""
    return np.asarray(compute_features(points, params)[1].data).T.copy()


def putative_correspondences(
    f_src: np.ndarray, f_ref: np.ndarray, k: int, *, workers: int = 1, search: str = "kdtree"
) -> tuple[np.ndarray, np.ndarray]:
    """Each source descriptor with its ``k`` nearest reference descriptors (L2).

    ``search``: ``"kdtree"`` (scipy's k-d tree, ``workers`` threads; FPFH's) or ``"brute"``
    (:func:`mbesreg.metrics.features.nearest_rows`: exact, by matrix products, ties to the
    lower index; the same neighbours 1.2-1.5x faster for the learned methods' 32-D
    descriptors, while on FPFH's histograms it is no faster and orders their many exact ties
    differently). Returns ``(idx_src, idx_ref)``, int64 arrays of length ``N * min(k, M)``,
    source-major, the k neighbours of a source point in order of increasing distance.
    """
    from scipy.spatial import cKDTree

    from mbesreg.metrics.features import nearest_rows

    if search not in ("kdtree", "brute"):
        raise ValueError(f"search must be 'kdtree' or 'brute', got {search!r}")
    f_src = np.asarray(f_src, dtype=np.float64)
    f_ref = np.asarray(f_ref, dtype=np.float64)
    k = int(min(k, len(f_ref)))
    if k < 1 or len(f_src) == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty
    if not (np.isfinite(f_src).all() and np.isfinite(f_ref).all()):
        raise ValueError("features hold non-finite values")
    if search == "kdtree" or f_src.shape[1] <= 4:
        _, nn = cKDTree(f_ref).query(f_src, k=k, workers=workers)
        nn = np.asarray(nn, dtype=np.int64).reshape(len(f_src), k)
    else:
        nn = nearest_rows(f_src, f_ref, k)
    return np.repeat(np.arange(len(f_src), dtype=np.int64), k), nn.reshape(-1)


def register_features(
    points_src, points_ref, f_src, f_ref, params, *, threads=1, seed: int = 0,
    search: str = "kdtree",
) -> MethodResult:  # fmt: skip
    """Matching + 4-DoF RANSAC given the two clouds' (N, 33) / (M, 33) descriptors
    (``search``: how :func:`putative_correspondences` finds the nearest ones).

    Everything of :func:`register` after the FPFH features (for stage timings). The result
    carries the descriptors (``features_src``/``features_ref``) for the runner to derive the
    mutual nearest neighbours outside the timed call, as ``fpfh`` does; with
    ``mutual_filter`` it carries those correspondences themselves (computed here anyway).
    """
    from ..metrics import mutual_nearest_neighbours

    points_src = np.asarray(points_src, dtype=np.float64)
    points_ref = np.asarray(points_ref, dtype=np.float64)
    workers = max(1, int(threads))
    corr = {"features_src": f_src, "features_ref": f_ref}
    if params["mutual_filter"]:
        put_src, put_ref = mutual_nearest_neighbours(f_src, f_ref, workers=workers)
        corr = {"corr_src": put_src, "corr_ref": put_ref}
        put_src, put_ref = put_src.astype(np.int64), put_ref.astype(np.int64)
    else:
        put_src, put_ref = putative_correspondences(
            f_src, f_ref, int(params["feature_knn"]), workers=workers, search=search
        )
    T, mask, n_iter = ransac_4dof(
        points_src,
        points_ref,
        put_src,
        put_ref,
        Ransac4DofParams.from_params(params),
        rng=np.random.default_rng(seed),
    )
    n_inliers = int(mask.sum())
    rmse = 0.0
    if n_inliers:
        r = points_src[put_src[mask]] @ T[:3, :3].T + T[:3, 3] - points_ref[put_ref[mask]]
        rmse = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    diagnostics = {"n_inliers": n_inliers, "n_putative": len(put_src), "yaw_deg": yaw_deg_of(T)}
    status = "ok"
    if len(put_src) == 0:
        status, T = "no_correspondences", np.eye(4)
    elif n_inliers < int(params["min_inliers"]):
        status, T = "no_consensus", np.eye(4)
    return MethodResult(
        T_ref_src_pred=T,
        status=status,
        iterations=int(n_iter),
        fitness=n_inliers / len(put_src) if len(put_src) else 0.0,
        inlier_rmse=rmse,
        diagnostics=diagnostics,
        **corr,
    )


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """FPFH + 4-DoF RANSAC from scratch (no initial guess); seeded by ``context.seed``."""
    f_src = features(points_src, params)
    f_ref = features(points_ref, params)
    return register_features(
        points_src,
        points_ref,
        f_src,
        f_ref,
        params,
        threads=threads,
        seed=context.seed if context else 0,
    )
