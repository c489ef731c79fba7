"""Shared Open3D plumbing for the classical adapters."""

from __future__ import annotations

import numpy as np


def point_cloud(points: np.ndarray):
    """An Open3D point cloud from (N, 3) points (float64 copy)."""
    import open3d as o3d

    return o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    )


def estimate_normals(pcd, radius_m: float, max_nn: int) -> None:
    """Unoriented normals by a hybrid radius / k-NN search, as the authors did."""
    import open3d as o3d

    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))


def status_of(result, max_iterations: int | None = None) -> str:
    """``ok`` when the result has correspondences, else ``no_correspondences``."""
    if len(result.correspondence_set) == 0:
        return "no_correspondences"
    return "ok"


#: Parameters of the optional stall stop of the Open3D ICP/GICP adapters (0 = off).
STALL_DEFAULTS = {
    "stall_iterations": 0,
    "stall_translation_m": 0.01,
    "stall_rotation_deg": 0.02,
    "stall_window_chunks": 0,
    "stall_window_translation_m": 0.05,
    "stall_window_rotation_deg": 0.05,
}


def run_in_chunks(step, params: dict):
    """Run an Open3D ICP variant, optionally in chunks with a stall stop.

    ``step(T_init, n)`` runs ``n`` iterations of the registration from ``T_init`` and
    returns Open3D's result. With ``params["stall_iterations"]`` 0 (the authors' way) it is
    one call of ``max_iterations``. Otherwise the iterations run in chunks of
    ``stall_iterations``, each from where the last ended, and stop when a chunk moved the
    estimate by less than ``stall_translation_m`` and ``stall_rotation_deg``, or (with
    ``stall_window_chunks`` > 0; off by default, on in ``gicp_small``) the last
    ``stall_window_chunks`` chunks together by less than ``stall_window_translation_m`` and
    ``stall_window_rotation_deg`` (:class:`~mbesreg.geometry.StallTest`, the test of
    ``gicp_small``), or at ``max_iterations``. Open3D keeps no state between
    iterations but the transform (covariances and normals are fixed by the caller), so a
    chunked run that never stalls equals the single call (tested).

    Returns ``(result, iterations, stalled)``; ``iterations`` is ``None`` for a single call
    (Open3D does not report how many it ran).
    """
    from ..geometry import StallTest

    max_it = int(params["max_iterations"])
    chunk = int(params["stall_iterations"])
    if chunk <= 0:
        return step(np.eye(4), max_it), None, False
    T = np.eye(4)
    stalled = StallTest.from_params(params, T)
    done = 0
    res = None
    while done < max_it:
        n = min(chunk, max_it - done)
        res = step(T, n)
        done += n
        T = np.asarray(res.transformation)
        if len(res.correspondence_set) == 0:
            break
        if stalled(T):
            return res, done, True
    return res, done, False


def icp_method_result(res, iterations: int | None, stalled: bool):
    """The :class:`~mbesreg.methods.base.MethodResult` of an Open3D ICP/GICP result, with
    :func:`run_in_chunks`' ``iterations`` (``None`` for a single call) and ``stalled``
    (in the diagnostics of a chunked run)."""
    from .base import MethodResult

    diagnostics = {"n_correspondences": len(res.correspondence_set)}
    if iterations is not None:
        diagnostics["stalled"] = stalled
    return MethodResult(
        T_ref_src_pred=np.asarray(res.transformation),
        status=status_of(res),
        iterations=iterations,
        fitness=float(res.fitness),
        inlier_rmse=float(res.inlier_rmse),
        diagnostics=diagnostics,
    )
