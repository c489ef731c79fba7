"""Open3D RANSAC / ICP wrappers and feature nearest neighbours for the learned methods.

All transforms are ``T_ref_src`` (4x4 float64, maps source points into the reference);
Open3D's (source, target) arguments are (src, ref). Points are (N, 3) metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import torch

from mbesreg.metrics import mutual_nearest_neighbours as _metrics_mutual_nn

__all__ = [
    "RansacResult",
    "feature_nearest_neighbours",
    "icp_point_to_point",
    "mutual_nearest_neighbours",
    "mutual_nn_torch",
    "ransac_on_correspondences",
    "ransac_on_feature_matching",
    "seed_open3d",
]

_reg = o3d.pipelines.registration


@dataclass
class RansacResult:
    """Outcome of an Open3D RANSAC/ICP call.

    Attributes:
        T_ref_src: 4x4 float64.
        correspondences: (K, 2) int64 inlier correspondence set (src row, ref row).
        fitness, inlier_rmse: as Open3D reports them (inlier rmse in metres).
    """

    T_ref_src: np.ndarray
    correspondences: np.ndarray
    fitness: float
    inlier_rmse: float


def seed_open3d(seed: int) -> None:
    """Seed Open3D's global RNG (RANSAC sampling)."""
    o3d.utility.random.seed(int(seed) % (2**31))


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    return pc


def _feature(feats: np.ndarray) -> o3d.pipelines.registration.Feature:
    f = _reg.Feature()
    f.data = np.ascontiguousarray(np.asarray(feats, dtype=np.float64).T)
    return f


def _result(res) -> RansacResult:
    corr = np.asarray(res.correspondence_set, dtype=np.int64).reshape(-1, 2)
    return RansacResult(
        np.asarray(res.transformation, dtype=np.float64).copy(),
        corr,
        float(res.fitness),
        float(res.inlier_rmse),
    )


def _checkers(edge_length: float | None, distance_m: float | None) -> list:
    checkers = []
    if edge_length is not None:
        checkers.append(_reg.CorrespondenceCheckerBasedOnEdgeLength(float(edge_length)))
    if distance_m is not None:
        checkers.append(_reg.CorrespondenceCheckerBasedOnDistance(float(distance_m)))
    return checkers


def ransac_on_feature_matching(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    feats_src: np.ndarray,
    feats_ref: np.ndarray,
    *,
    distance_m: float = 1.5,
    ransac_n: int = 4,
    iterations: int = 50_000,
    confidence: float = 1.0,
    checker_edge_length: float | None = 0.9,
    checker_distance_m: float | None = 1.5,
    mutual_filter: bool = False,
) -> RansacResult:
    """Open3D ``registration_ransac_based_on_feature_matching`` (point-to-point estimation).

    Confidence 1.0 means no early stop: exactly ``iterations`` hypotheses are drawn.
    """
    res = _reg.registration_ransac_based_on_feature_matching(
        _cloud(points_src),
        _cloud(points_ref),
        _feature(feats_src),
        _feature(feats_ref),
        bool(mutual_filter),
        float(distance_m),
        _reg.TransformationEstimationPointToPoint(False),
        int(ransac_n),
        _checkers(checker_edge_length, checker_distance_m),
        _reg.RANSACConvergenceCriteria(int(iterations), float(confidence)),
    )
    return _result(res)


def ransac_on_correspondences(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    correspondences: np.ndarray,
    *,
    distance_m: float = 2.0,
    ransac_n: int = 4,
    iterations: int = 80_000,
    confidence: float = 1.0,
    checker_edge_length: float | None = None,
    checker_distance_m: float | None = None,
) -> RansacResult:
    """Open3D ``registration_ransac_based_on_correspondence`` on given (K, 2) index pairs."""
    corr = o3d.utility.Vector2iVector(np.ascontiguousarray(correspondences, dtype=np.int32))
    res = _reg.registration_ransac_based_on_correspondence(
        _cloud(points_src),
        _cloud(points_ref),
        corr,
        float(distance_m),
        _reg.TransformationEstimationPointToPoint(False),
        int(ransac_n),
        _checkers(checker_edge_length, checker_distance_m),
        _reg.RANSACConvergenceCriteria(int(iterations), float(confidence)),
    )
    return _result(res)


def icp_point_to_point(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    T_ref_src_init: np.ndarray,
    *,
    distance_m: float = 2.0,
    max_iteration: int = 30,
) -> RansacResult:
    """Open3D point-to-point ICP from ``T_ref_src_init`` (Open3D's default 30 iterations)."""
    res = _reg.registration_icp(
        _cloud(points_src),
        _cloud(points_ref),
        float(distance_m),
        np.asarray(T_ref_src_init, dtype=np.float64),
        _reg.TransformationEstimationPointToPoint(False),
        _reg.ICPConvergenceCriteria(max_iteration=int(max_iteration)),
    )
    return _result(res)


def feature_nearest_neighbours(
    feats_query: torch.Tensor, feats_base: torch.Tensor, chunk: int = 2048
) -> torch.Tensor:
    """Index of the nearest ``feats_base`` row (L2) of every ``feats_query`` row, (N,) int64.

    Exact, chunked ``cdist`` on the features' device (ties go to the lowest index).
    """
    out = []
    for start in range(0, feats_query.shape[0], chunk):
        d = torch.cdist(feats_query[start : start + chunk], feats_base)
        out.append(d.argmin(dim=1))
    if not out:
        return torch.zeros(0, dtype=torch.int64, device=feats_query.device)
    return torch.cat(out)


def mutual_nn_torch(
    features_src: np.ndarray, features_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours by exact chunked ``cdist`` (about 3x faster than the k-d
    tree of :func:`mutual_nearest_neighbours` on 7000 x 32-D features; used for the
    validation during training). Same pairs as the metric's definition except where
    descriptors tie (e.g. two points of one voxel sharing its feature), which the two
    searches break differently. Returns ``(idx_src, idx_ref)`` int64, ordered by source.
    """
    fs = torch.from_numpy(np.ascontiguousarray(features_src, dtype=np.float32))
    fr = torch.from_numpy(np.ascontiguousarray(features_ref, dtype=np.float32))
    if len(fs) == 0 or len(fr) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    nn_sr = feature_nearest_neighbours(fs, fr).numpy()
    nn_rs = feature_nearest_neighbours(fr, fs).numpy()
    idx_src = np.nonzero(nn_rs[nn_sr] == np.arange(len(fs)))[0]
    return idx_src.astype(np.int64), nn_sr[idx_src].astype(np.int64)


def mutual_nearest_neighbours(
    features_src: np.ndarray, features_ref: np.ndarray, *, workers: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The benchmark's feature correspondences: :func:`mbesreg.metrics.mutual_nearest_neighbours`
    (k-d tree, L2, ``workers`` threads), as ``(idx_src, idx_ref)`` int64 arrays."""
    i, j = _metrics_mutual_nn(features_src, features_ref, workers=workers)
    return np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
