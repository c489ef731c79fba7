"""Generalized ICP through small_gicp, with the parameters of the paper's GICP.

Same inputs as :mod:`mbesreg.methods.gicp` (no downsampling: the 7000-point clouds as
they are), covariances from ``num_neighbors`` = 20 nearest neighbours, maximum
correspondence distance 1.5 m, up to 2000 iterations. small_gicp takes (target, source):
here target = ref and source = src, so its ``T_target_source`` is our ``T_ref_src``.

Stopping. small_gicp stops when one update is smaller than its epsilons. On these noisy
clouds (0.5 m jitter) the Gauss-Newton updates keep oscillating at the ~1 cm level as
correspondences flicker across the 1.5 m cut-off, so a tight update test never fires and a
loose one (1 cm) also stops slow slides early (measured on the default test pairs: one
pair recalled by Open3D's GICP stopped 30 m short). The adapter therefore runs small_gicp
in chunks of ``stall_iterations`` iterations, each starting where the last ended, and stops
when a whole chunk moved the estimate by less than ``stall_translation_m`` and
``stall_rotation_deg``, or the last ``stall_window_chunks`` chunks together by less than
``stall_window_translation_m`` and ``stall_window_rotation_deg`` (stalled:
:class:`~mbesreg.geometry.StallTest`), when small_gicp's own test fires, or at
``max_iterations``. The window test ends the runs that jitter about one pose by a few
centimetres per chunk for all 2000 iterations (on paper-scale pairs: one pair in ten,
half of the total time; their pose after 100-200 iterations was within 1-4 cm of the
2000-iteration pose on the recalled ones). Open3D's test (relative change of fitness and
RMSE, 1e-6) rarely fires here either, so Open3D's GICP usually runs all 2000 iterations.
"""

from __future__ import annotations

import numpy as np

from ..geometry import StallTest
from .base import MethodResult

DEFAULTS = {
    "max_correspondence_distance_m": 1.5,
    "max_iterations": 2000,
    "num_neighbors": 20,
    "rotation_epsilon_rad": 1e-4,
    "translation_epsilon_m": 1e-4,
    "stall_iterations": 25,
    "stall_translation_m": 0.01,
    "stall_rotation_deg": 0.02,
    "stall_window_chunks": 4,
    "stall_window_translation_m": 0.05,
    "stall_window_rotation_deg": 0.05,
}


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """small_gicp GICP from identity, stopped when converged or stalled (module docstring)."""
    import small_gicp

    ref = small_gicp.PointCloud(np.ascontiguousarray(points_ref, dtype=np.float64))
    src = small_gicp.PointCloud(np.ascontiguousarray(points_src, dtype=np.float64))
    k = int(params["num_neighbors"])
    small_gicp.estimate_covariances(ref, num_neighbors=k, num_threads=threads)
    small_gicp.estimate_covariances(src, num_neighbors=k, num_threads=threads)
    tree = small_gicp.KdTree(ref, num_threads=threads)
    T = np.eye(4)
    stalled = StallTest.from_params(params, T)
    total = 0
    max_it = int(params["max_iterations"])
    status = "no_convergence"
    res = None
    while total < max_it:
        res = small_gicp.align(
            ref,
            src,
            tree,
            init_T_target_source=T,
            registration_type="GICP",
            max_correspondence_distance=params["max_correspondence_distance_m"],
            num_threads=threads,
            max_iterations=min(int(params["stall_iterations"]), max_it - total),
            rotation_epsilon=params["rotation_epsilon_rad"],
            translation_epsilon=params["translation_epsilon_m"],
        )
        T = np.asarray(res.T_target_source)
        total += max(int(res.iterations), 1)
        if res.num_inliers == 0:
            status = "no_correspondences"
            break
        if res.converged:
            status = "ok"
            break
        if stalled(T):
            status = "ok"  # stalled: updates jitter about one pose
            break
    n_in = int(res.num_inliers) if res is not None else 0
    return MethodResult(
        T_ref_src_pred=T,
        status=status,
        iterations=total,
        fitness=n_in / max(len(points_src), 1),
        diagnostics={"n_inliers": n_in, "error": float(res.error) if res is not None else None},
    )
