"""ICP point-to-point and point-to-plane through Open3D (not in the paper; the authors' code).

Parameters (defaults as the authors ran them): ``estimation`` ``point_to_point`` or
``point_to_plane``; ``max_correspondence_distance_m`` 1.5; ``max_iterations`` 2000;
``relative_fitness`` / ``relative_rmse`` 1e-6 (Open3D's defaults); point-to-plane normals
from ``normal_radius_m`` 3 m / ``normal_max_nn`` 30 neighbours on both clouds.
"""

from __future__ import annotations

import numpy as np

from ._open3d import estimate_normals, point_cloud, status_of
from .base import MethodResult

DEFAULTS = {
    "estimation": "point_to_point",
    "max_correspondence_distance_m": 1.5,
    "max_iterations": 2000,
    "relative_fitness": 1e-6,
    "relative_rmse": 1e-6,
    "normal_radius_m": 3.0,
    "normal_max_nn": 30,
}


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """Open3D ICP from identity; Open3D's (source, target) order is (src, ref)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = point_cloud(points_src)
    ref = point_cloud(points_ref)
    if params["estimation"] == "point_to_point":
        est = reg.TransformationEstimationPointToPoint()
    elif params["estimation"] == "point_to_plane":
        estimate_normals(src, params["normal_radius_m"], params["normal_max_nn"])
        estimate_normals(ref, params["normal_radius_m"], params["normal_max_nn"])
        est = reg.TransformationEstimationPointToPlane()
    else:
        raise ValueError(f"unknown ICP estimation {params['estimation']!r}")
    crit = reg.ICPConvergenceCriteria(
        relative_fitness=params["relative_fitness"],
        relative_rmse=params["relative_rmse"],
        max_iteration=int(params["max_iterations"]),
    )
    res = reg.registration_icp(
        src, ref, params["max_correspondence_distance_m"], np.eye(4), est, crit
    )
    return MethodResult(
        T_ref_src_pred=np.asarray(res.transformation),
        status=status_of(res),
        fitness=float(res.fitness),
        inlier_rmse=float(res.inlier_rmse),
        diagnostics={"n_correspondences": len(res.correspondence_set)},
    )
