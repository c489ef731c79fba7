"""FPFH features + Open3D RANSAC on feature matching, the authors' settings.

Normals: hybrid search radius 3 m / 30 neighbours (unoriented). FPFH: radius 7 m / 100
neighbours (33-D). RANSAC: no mutual filter, ``ransac_n`` 3, 50,000 iterations with
confidence 1.0 (no early stop: the authors' ``RANSACConvergenceCriteria(N, 500)`` clipped
the confidence to 1), inlier distance 1.5 m, checkers edge length 0.9 and distance 1.5 m.
The correspondences recorded for IR/FMR are the mutual nearest neighbours in FPFH space.
Open3D's RANSAC is seeded from the pair's seed (:mod:`mbesreg.registration_open3d`), but it
is multithreaded: results may still differ between runs.
"""

from __future__ import annotations

import numpy as np

from ._open3d import estimate_normals, point_cloud
from .base import MethodResult

DEFAULTS = {
    "normal_radius_m": 3.0,
    "normal_max_nn": 30,
    "feature_radius_m": 7.0,
    "feature_max_nn": 100,
    "ransac_n": 3,
    "ransac_iterations": 50000,
    "ransac_confidence": 1.0,
    "max_correspondence_distance_m": 1.5,
    "mutual_filter": False,
    "edge_length_checker": 0.9,
    "distance_checker_m": 1.5,
}


def compute_features(points: np.ndarray, params: dict):
    """(Open3D cloud with normals, (N, 33) FPFH features) of a cloud."""
    import open3d as o3d

    pcd = point_cloud(points)
    estimate_normals(pcd, params["normal_radius_m"], params["normal_max_nn"])
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        pcd,
        o3d.geometry.KDTreeSearchParamHybrid(
            radius=params["feature_radius_m"], max_nn=params["feature_max_nn"]
        ),
    )
    return pcd, feat


def features(points: np.ndarray, params: dict, context=None) -> np.ndarray:
    """The (N, 33) FPFH descriptors of a cloud (for figures and feature metrics)."""
    return np.asarray(compute_features(points, params)[1].data).T.copy()


def ransac_feature_matching(src, ref, f_src, f_ref, params, seed: int):
    """Open3D RANSAC on feature matching with the adapter's parameters, on Open3D clouds
    and features (:func:`compute_features`), seeded by ``seed``
    (:func:`mbesreg.registration_open3d.ransac_open3d`)."""
    from ..registration_open3d import ransac_open3d

    return ransac_open3d(
        np.asarray(src.points),
        np.asarray(ref.points),
        features=(np.asarray(f_src.data).T, np.asarray(f_ref.data).T),
        seed=seed,
        distance_m=params["max_correspondence_distance_m"],
        ransac_n=params["ransac_n"],
        iterations=params["ransac_iterations"],
        confidence=params["ransac_confidence"],
        checker_edge_length=params["edge_length_checker"],
        checker_distance_m=params["distance_checker_m"],
        mutual_filter=params["mutual_filter"],
    )


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """FPFH + RANSAC from scratch (no initial guess).

    Returns the descriptors; the runner derives the mutual-nearest-neighbour
    correspondences for IR/FMR from them outside the timed call.
    """
    src, f_src = compute_features(points_src, params)
    ref, f_ref = compute_features(points_ref, params)
    res = ransac_feature_matching(src, ref, f_src, f_ref, params, context.seed if context else 0)
    return MethodResult(
        T_ref_src_pred=res.T_ref_src,
        status="ok" if len(res.correspondences) else "no_correspondences",
        iterations=int(params["ransac_iterations"]),
        fitness=res.fitness,
        inlier_rmse=res.inlier_rmse,
        features_src=np.asarray(f_src.data).T,
        features_ref=np.asarray(f_ref.data).T,
        diagnostics={"n_inliers": len(res.correspondences)},
    )
