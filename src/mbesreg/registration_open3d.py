"""Open3D's RANSAC and ICP registration: :func:`ransac_open3d`, the one RANSAC wrapper
every method calls, and :func:`icp_point_to_point`.

All transforms are ``T_ref_src`` (4x4 float64, maps source points into the reference);
Open3D's (source, target) arguments are (src, ref). Points are (N, 3) metres, descriptors
(N, D) rows.

Seeding: Open3D's RANSAC draws from Open3D's process-wide generator. :func:`ransac_open3d`
takes the caller's ``seed`` and seeds that generator with it right before the call, by the
one rule of :func:`seed_open3d` (``seed mod 2**31``: Open3D takes a non-negative 32-bit
signed seed). The methods pass the seed of their pair (``context.seed``). Open3D's RANSAC
is multithreaded (OpenMP) and its threads share that generator, so a run is guaranteed to
repeat exactly only on one thread (``OMP_NUM_THREADS=1``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

__all__ = ["RansacResult", "icp_point_to_point", "ransac_open3d", "seed_open3d"]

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
    """Seed Open3D's global generator with ``int(seed) mod 2**31`` (for every integer the
    same as ``seed & 0x7FFFFFFF``: a 32-bit pair seed above 2**31 - 1 loses its top bit)."""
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


def ransac_open3d(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    *,
    seed: int,
    distance_m: float,
    ransac_n: int,
    iterations: int,
    confidence: float = 1.0,
    checker_edge_length: float | None = None,
    checker_distance_m: float | None = None,
    features: tuple[np.ndarray, np.ndarray] | None = None,
    mutual_filter: bool = False,
    correspondences: np.ndarray | None = None,
) -> RansacResult:
    """Open3D's RANSAC registration (point-to-point estimation), seeded by ``seed``
    (:func:`seed_open3d`), on one of two inputs:

    * ``features=(feats_src, feats_ref)``, (N, D) / (M, D) descriptors of the points:
      ``registration_ransac_based_on_feature_matching`` (Open3D matches them, each source
      point with its nearest reference descriptor, or mutual nearest neighbours with
      ``mutual_filter``);
    * ``correspondences``, (K, 2) index pairs (src row, ref row):
      ``registration_ransac_based_on_correspondence``.

    ``ransac_n`` points per hypothesis, inlier distance ``distance_m`` (m), ``iterations``
    hypotheses at most; ``confidence`` 1.0 means no early stop (exactly ``iterations``
    drawn). The edge-length and distance checkers are used where set (not None).
    """
    if (features is None) == (correspondences is None):
        raise ValueError("ransac_open3d takes either features or correspondences")
    src, ref = _cloud(points_src), _cloud(points_ref)
    if features is not None:
        call = _reg.registration_ransac_based_on_feature_matching
        inputs = (src, ref, _feature(features[0]), _feature(features[1]), bool(mutual_filter))
    else:
        call = _reg.registration_ransac_based_on_correspondence
        corr = np.ascontiguousarray(correspondences, dtype=np.int32)
        inputs = (src, ref, o3d.utility.Vector2iVector(corr))
    checkers = _checkers(checker_edge_length, checker_distance_m)
    seed_open3d(seed)
    res = call(
        *inputs,
        float(distance_m),
        _reg.TransformationEstimationPointToPoint(False),
        int(ransac_n),
        checkers,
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
    """Open3D point-to-point ICP from ``T_ref_src_init`` (Open3D's default 30 iterations;
    no random draws)."""
    res = _reg.registration_icp(
        _cloud(points_src),
        _cloud(points_ref),
        float(distance_m),
        np.asarray(T_ref_src_init, dtype=np.float64),
        _reg.TransformationEstimationPointToPoint(False),
        _reg.ICPConvergenceCriteria(max_iteration=int(max_iteration)),
    )
    return _result(res)
