"""Registration MSE over ground-truth mutual nearest neighbours (reference notes 4.4).

The authors' ``registration_mse`` pairs the clouds with mutual 3-D nearest neighbours under the
ground truth (a Python loop there, two k-d tree queries here) and scores the prediction on
those correspondences. The paper does not report it; the benchmark keeps it as an extra.
"""

from __future__ import annotations

import numpy as np

from mbesreg.geometry import apply_transform
from mbesreg.metrics.features import mutual_nearest_neighbours

__all__ = ["gt_mutual_nearest_neighbours", "registration_mse"]


def gt_mutual_nearest_neighbours(
    points_src: np.ndarray, points_ref: np.ndarray, T_ref_src_gt: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mutual 3-D nearest neighbours between ``T_gt * src`` and ``ref`` (no distance threshold).

    For each reference point i, j is its nearest transformed source point; the pair is kept if
    i is in turn j's nearest reference point. Non-overlapping boundary points pair up too, as
    in the authors' code. Ties between equidistant neighbours are broken by scipy's k-d tree
    (:func:`mbesreg.metrics.features.mutual_nearest_neighbours` on the coordinates, every
    point matched).

    Returns:
        ``(idx_src, idx_ref)``: int64 index arrays into the two clouds, ordered by ``idx_ref``.
    """
    src_gt = apply_transform(T_ref_src_gt, points_src)
    ref = np.asarray(points_ref, dtype=np.float64)
    if len(src_gt) == 0 or len(ref) == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty
    return mutual_nearest_neighbours(
        src_gt, ref, search="kdtree", dedupe=False, index_dtype=np.int64
    )


def registration_mse(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    T_ref_src_gt: np.ndarray,
    T_ref_src_pred: np.ndarray,
) -> tuple[float, int]:
    """Mean squared residual of the prediction on the ground-truth correspondences.

    Args:
        points_src, points_ref: (N, 3) and (M, 3) clouds in the pair frame (metres).
        T_ref_src_gt: the ground truth, used only to find the correspondences
            (:func:`gt_mutual_nearest_neighbours`).
        T_ref_src_pred: the transform being scored.

    Returns:
        ``(mse, n_corr)``: mse in m^2 is the mean over the correspondences **and** over the 3
        coordinates of ``((T_pred src_j) - ref_i)^2`` (so ``||d||^2 / 3`` on average, as the
        authors compute it); the per-pair RMSE is ``sqrt(mse)``. ``n_corr`` is the number of
        correspondences. NaN (with ``n_corr = 0``) when a cloud is empty; NaN when the
        prediction is not finite.
    """
    idx_src, idx_ref = gt_mutual_nearest_neighbours(points_src, points_ref, T_ref_src_gt)
    if len(idx_src) == 0:
        return float("nan"), 0
    src_pred = apply_transform(T_ref_src_pred, np.asarray(points_src)[idx_src])
    diff = src_pred - np.asarray(points_ref, dtype=np.float64)[idx_ref]
    return float(np.mean(diff * diff)), len(idx_src)
