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
