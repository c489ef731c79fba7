"""Per-cell reference implementation of the consistency metrics (the speed and exactness baseline).

Written in the shape of the authors' ``compute_consistency_metrics`` (reference notes 4.1): a
Python loop over every grid cell, scipy k-d tree ball queries on the XY columns at each cell
centre (0.5 and 1.5 resolution), then scipy ``cdist`` between the members in 3-D. It is
deliberately straightforward: :func:`mbesreg.metrics.consistency_metrics` must reproduce it to
1e-9 and beat it by the benchmark's speed target.

The only liberty taken against the authors' code: one ``query_ball_point`` per centre and
cloud instead of ``query_ball_tree`` (the same closed-disc semantics, ``distance <= r``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from mbesreg.geometry import apply_transform

__all__ = ["consistency_metrics_percell"]


def consistency_metrics_percell(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    T_ref_src: np.ndarray,
    resolution: float = 2.0,
    return_grid: bool = False,
) -> dict:
    """Same inputs and outputs as :func:`mbesreg.metrics.consistency_metrics` (metres)."""
    src = apply_transform(T_ref_src, points_src)
    ref = np.asarray(points_ref, dtype=np.float64)
    tree_src = cKDTree(src[:, :2])
    tree_ref = cKDTree(ref[:, :2])

    all_xy = np.concatenate([src[:, :2], ref[:, :2]])
    min_x, min_y = all_xy.min(axis=0)
    max_x, max_y = all_xy.max(axis=0)
    num_rows = int((max_x - min_x) / resolution) + 1
    num_cols = int((max_y - min_y) / resolution) + 1
    centres_x = min_x + (np.arange(num_rows) + 0.5) * resolution
    centres_y = min_y + (np.arange(num_cols) + 0.5) * resolution

    consistency = np.zeros((num_rows, num_cols))
    std_of_mean = np.zeros((num_rows, num_cols))
    std_of_points = np.zeros((num_rows, num_cols))
    hit_by_both = np.zeros((num_rows, num_cols), dtype=bool)
    hit_by_one = np.zeros((num_rows, num_cols), dtype=bool)

    for row in range(num_rows):
        for col in range(num_cols):
            q = np.array([centres_x[row], centres_y[col]])
            std_src = tree_src.query_ball_point(q, 0.5 * resolution)
            std_ref = tree_ref.query_ball_point(q, 0.5 * resolution)
            cons_src = tree_src.query_ball_point(q, 1.5 * resolution)
            cons_ref = tree_ref.query_ball_point(q, 1.5 * resolution)

            ref_to_src = 0.0
            if len(cons_src) > 0 and len(std_ref) > 0:
                ref_to_src = cdist(ref[std_ref], src[cons_src]).min(axis=1).max()
            src_to_ref = 0.0
            if len(cons_ref) > 0 and len(std_src) > 0:
                src_to_ref = cdist(src[std_src], ref[cons_ref]).min(axis=1).max()
            consistency[row, col] = max(src_to_ref, ref_to_src)

            if len(std_src) == 0 and len(std_ref) == 0:
                continue
            z_all = np.concatenate([src[std_src, 2], ref[std_ref, 2]])
            std_of_points[row, col] = np.std(z_all)
            hit_by_one[row, col] = True
            if len(std_src) > 0 and len(std_ref) > 0:
                std_of_mean[row, col] = np.std([src[std_src, 2].mean(), ref[std_ref, 2].mean()])
                hit_by_both[row, col] = True

    def mean_positive(grid):
        pos = grid[grid > 0]
        return float(pos.mean()) if len(pos) else 0.0

    n_one = int(hit_by_one.sum())
    out = {
        "consistency": mean_positive(consistency),
        "std_of_mean": mean_positive(std_of_mean),
        "std_of_points": mean_positive(std_of_points),
        "hit_by_both": float(hit_by_both.mean()),
        "hit_by_one": float(hit_by_one.mean()),
        "hit_ratio": int(hit_by_both.sum()) / n_one if n_one else float("nan"),
    }
    if return_grid:
        out.update(grid=consistency, grid_min_xy=np.array([min_x, min_y]), resolution=resolution)
    return out
