"""Generalized ICP through small_gicp, with the parameters of the paper's GICP.

Same inputs as :mod:`mbesreg.methods.gicp` (no downsampling: the 7000-point clouds as
they are), covariances from ``num_neighbors`` = 20 nearest neighbours, maximum
correspondence distance 1.5 m, up to 2000 iterations. small_gicp takes (target, source):
here target = ref and source = src, so its ``T_target_source`` is our ``T_ref_src``. Its
convergence test is on the size of the last update, not Open3D's relative fitness/RMSE
change. On these noisy clouds (0.5 m jitter) the Gauss-Newton updates keep oscillating at the
~1 cm level as correspondences flicker across the 1.5 m cut-off (measured on the tiny
config's pairs: the result after 20 iterations is within 1 cm of the result after 1600), so
small_gicp's own defaults (0.1 deg, 1 mm) never fire and every pair would run 2000
iterations; the defaults here stop at updates below 1e-3 rad and 1 cm instead.
"""

from __future__ import annotations

import numpy as np

from .base import MethodResult

DEFAULTS = {
    "max_correspondence_distance_m": 1.5,
    "max_iterations": 2000,
    "num_neighbors": 20,
    "rotation_epsilon_rad": 1e-3,
    "translation_epsilon_m": 1e-2,
}


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """small_gicp GICP from identity."""
    import small_gicp

    ref = small_gicp.PointCloud(np.ascontiguousarray(points_ref, dtype=np.float64))
    src = small_gicp.PointCloud(np.ascontiguousarray(points_src, dtype=np.float64))
    k = int(params["num_neighbors"])
    small_gicp.estimate_covariances(ref, num_neighbors=k, num_threads=threads)
    small_gicp.estimate_covariances(src, num_neighbors=k, num_threads=threads)
    tree = small_gicp.KdTree(ref, num_threads=threads)
    res = small_gicp.align(
        ref,
        src,
        tree,
        init_T_target_source=np.eye(4),
        registration_type="GICP",
        max_correspondence_distance=params["max_correspondence_distance_m"],
        num_threads=threads,
        max_iterations=int(params["max_iterations"]),
        rotation_epsilon=params["rotation_epsilon_rad"],
        translation_epsilon=params["translation_epsilon_m"],
    )
    n_in = int(res.num_inliers)
    status = "ok" if res.converged else "no_convergence"
    if n_in == 0:
        status = "no_correspondences"
    return MethodResult(
        T_ref_src_pred=np.asarray(res.T_target_source),
        status=status,
        iterations=int(res.iterations),
        fitness=n_in / max(len(points_src), 1),
        diagnostics={"n_inliers": n_in, "error": float(res.error)},
    )
