"""Generalized ICP through Open3D, exactly as the authors ran it (the paper's GICP).

``registration_generalized_icp(src, ref, 1.5 m, I, ForGeneralizedICP(epsilon=1e-3),
ICPConvergenceCriteria(max_iteration=2000))`` with no normals or covariances supplied, so
Open3D estimates them from 20 nearest neighbours.
"""

from __future__ import annotations

import numpy as np

from ._open3d import point_cloud, status_of
from .base import MethodResult

DEFAULTS = {
    "max_correspondence_distance_m": 1.5,
    "max_iterations": 2000,
    "epsilon": 1e-3,
    "relative_fitness": 1e-6,
    "relative_rmse": 1e-6,
}


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """Open3D GICP from identity."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    res = reg.registration_generalized_icp(
        point_cloud(points_src),
        point_cloud(points_ref),
        params["max_correspondence_distance_m"],
        np.eye(4),
        reg.TransformationEstimationForGeneralizedICP(epsilon=params["epsilon"]),
        reg.ICPConvergenceCriteria(
            relative_fitness=params["relative_fitness"],
            relative_rmse=params["relative_rmse"],
            max_iteration=int(params["max_iterations"]),
        ),
    )
    return MethodResult(
        T_ref_src_pred=np.asarray(res.transformation),
        status=status_of(res),
        fitness=float(res.fitness),
        inlier_rmse=float(res.inlier_rmse),
        diagnostics={"n_correspondences": len(res.correspondence_set)},
    )
