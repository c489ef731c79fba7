"""Generalized ICP through small_gicp, run in chunks and stopped when converged or stalled.

:func:`align` registers ``points_src`` onto ``points_ref`` ((N, 3) metres) from a start
pose: covariances from ``num_neighbors`` nearest neighbours, correspondences within
``max_correspondence_distance_m``, up to ``max_iterations`` iterations (:data:`DEFAULTS`:
the paper's GICP). small_gicp takes (target, source): here target = ref and source = src, so
its ``T_target_source`` is our ``T_ref_src``.

Stopping. small_gicp stops when one update is smaller than its epsilons. On noisy
bathymetric clouds (0.5 m jitter) the Gauss-Newton updates keep oscillating at the ~1 cm
level as correspondences flicker across the 1.5 m cut-off, so a tight update test never
fires and a loose one (1 cm) also stops slow slides early (measured on the default test
pairs: one pair recalled by Open3D's GICP stopped 30 m short). :func:`align` therefore runs
small_gicp in chunks of ``stall_iterations`` iterations, each starting where the last ended,
and stops when a whole chunk moved the estimate by less than ``stall_translation_m`` and
``stall_rotation_deg``, or the last ``stall_window_chunks`` chunks together by less than
``stall_window_translation_m`` and ``stall_window_rotation_deg`` (stalled:
:class:`~mbesreg.geometry.StallTest`), when small_gicp's own test fires, or at
``max_iterations``. The window test ends the runs that jitter about one pose by a few
centimetres per chunk for all 2000 iterations (on paper-scale pairs: one pair in ten,
half of the total time; their pose after 100-200 iterations was within 1-4 cm of the
2000-iteration pose on the recalled ones). Open3D's test (relative change of fitness and
RMSE, 1e-6) rarely fires here either, so Open3D's GICP usually runs all 2000 iterations.

The registration adapter is :mod:`mbesreg.methods.gicp_small`; HeightNet's fine stage and
navigation prior (:mod:`mbesreg.learned.heightnet.pose`) call :func:`align` too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import StallTest

__all__ = ["DEFAULTS", "GicpResult", "align"]

#: Parameters of :func:`align` and their defaults.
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


@dataclass(frozen=True)
class GicpResult:
    """What :func:`align` found.

    Attributes:
        T_ref_src: 4x4 float64, the final estimate.
        status: ``"ok"`` (converged or stalled), ``"no_convergence"`` (``max_iterations``
            reached) or ``"no_correspondences"`` (no source point within the distance).
        iterations: small_gicp iterations run (at least one per chunk).
        n_inliers: correspondences of the last chunk's final iteration.
        error: small_gicp's final error (``None`` when nothing ran).
    """

    T_ref_src: np.ndarray
    status: str
    iterations: int
    n_inliers: int
    error: float | None


def align(points_src, points_ref, params: dict, *, threads: int = 1) -> GicpResult:
    """small_gicp GICP from the identity, stopped when converged or stalled (module
    docstring); ``params`` holds every key of :data:`DEFAULTS`."""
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
    return GicpResult(
        T_ref_src=T,
        status=status,
        iterations=total,
        n_inliers=int(res.num_inliers) if res is not None else 0,
        error=float(res.error) if res is not None else None,
    )
