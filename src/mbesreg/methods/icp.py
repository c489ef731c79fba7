"""ICP point-to-point and point-to-plane through Open3D (not in the paper; the authors' code).

Parameters (defaults as the authors ran them): ``estimation`` ``point_to_point`` or
``point_to_plane``; ``max_correspondence_distance_m`` 1.5; ``max_iterations`` 2000;
``relative_fitness`` / ``relative_rmse`` 1e-6 (Open3D's defaults); point-to-plane normals
from ``normal_radius_m`` 3 m / ``normal_max_nn`` 30 neighbours on both clouds.

``stall_iterations`` > 0 (off by default: not the authors' way) runs the iterations in
chunks and stops when a chunk moved the estimate by less than ``stall_translation_m`` and
``stall_rotation_deg`` (:func:`mbesreg.methods._open3d.run_in_chunks`): Open3D's own test
(absolute change of fitness and RMSE below 1e-6) rarely fires on noisy bathymetry, so the
authors' runs usually take all 2000 iterations. ``iterations`` is then the number run.
"""

from __future__ import annotations

from ._open3d import (
    STALL_DEFAULTS,
    estimate_normals,
    icp_method_result,
    point_cloud,
    run_in_chunks,
)
from .base import MethodResult

DEFAULTS = {
    "estimation": "point_to_point",
    "max_correspondence_distance_m": 1.5,
    "max_iterations": 2000,
    "relative_fitness": 1e-6,
    "relative_rmse": 1e-6,
    "normal_radius_m": 3.0,
    "normal_max_nn": 30,
    **STALL_DEFAULTS,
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

    def step(T_init, n):
        crit = reg.ICPConvergenceCriteria(
            relative_fitness=params["relative_fitness"],
            relative_rmse=params["relative_rmse"],
            max_iteration=int(n),
        )
        return reg.registration_icp(
            src, ref, params["max_correspondence_distance_m"], T_init, est, crit
        )

    return icp_method_result(*run_in_chunks(step, params))
