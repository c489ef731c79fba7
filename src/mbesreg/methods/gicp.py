"""Generalized ICP through Open3D, exactly as the authors ran it (the paper's GICP).

``registration_generalized_icp(src, ref, 1.5 m, I, ForGeneralizedICP(epsilon=1e-3),
ICPConvergenceCriteria(max_iteration=2000))`` with no normals or covariances supplied, so
Open3D estimates them from 20 nearest neighbours.

``stall_iterations`` > 0 (off by default: not the authors' way) runs the iterations in
chunks and stops when a chunk moved the estimate by less than ``stall_translation_m`` and
``stall_rotation_deg`` (:func:`mbesreg.methods._open3d.run_in_chunks`, the test of
``gicp_small``). Open3D's own test (absolute change of fitness and RMSE below 1e-6) rarely
fires on noisy bathymetry, so the authors' run usually takes all 2000 iterations. For the
chunks the normals Open3D would estimate on every call (20 nearest neighbours, from which it
builds the covariances) are estimated once, the same way, so a chunked run that never
stalls equals the single call (tested). ``iterations`` is then the number run.
"""

from __future__ import annotations

from ._open3d import STALL_DEFAULTS, icp_method_result, point_cloud, run_in_chunks
from .base import MethodResult

DEFAULTS = {
    "max_correspondence_distance_m": 1.5,
    "max_iterations": 2000,
    "epsilon": 1e-3,
    "relative_fitness": 1e-6,
    "relative_rmse": 1e-6,
    **STALL_DEFAULTS,
}


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """Open3D GICP from identity."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    src, ref = point_cloud(points_src), point_cloud(points_ref)
    if int(params["stall_iterations"]) > 0:
        # what Open3D does on each call when a cloud has neither normals nor covariances
        for pcd in (src, ref):
            pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    estimation = reg.TransformationEstimationForGeneralizedICP(epsilon=params["epsilon"])

    def step(T_init, n):
        return reg.registration_generalized_icp(
            src,
            ref,
            params["max_correspondence_distance_m"],
            T_init,
            estimation,
            reg.ICPConvergenceCriteria(
                relative_fitness=params["relative_fitness"],
                relative_rmse=params["relative_rmse"],
                max_iteration=int(n),
            ),
        )

    return icp_method_result(*run_in_chunks(step, params))
