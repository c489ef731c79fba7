"""The registration step the learned feature adapters share (fcgf, predator, bathynn).

:func:`pair_descriptors`: a pair's descriptors for ``register``, the stored ones
(``context.stored["descriptors"]``, see :mod:`mbesreg.descriptors`) or the adapter's
``describe`` now, with the seconds they took. :func:`register_on_features`:
On given keypoints and their descriptors: Open3D's
``registration_ransac_based_on_feature_matching`` (the paper's: ``ransac_n`` points per
hypothesis, ``ransac_iterations`` with ``ransac_confidence`` 1.0 = no early stop, inlier
distance ``ransac_distance_m``, edge-length and distance checkers, optional mutual filter),
seeded by ``seed`` (:func:`mbesreg.registration_open3d.ransac_open3d`); or,
with ``ransac_method: 4dof``, the yaw + translation RANSAC of :mod:`mbesreg.methods.fpfh_4dof`
on the same descriptors (inlier distance ``ransac_distance_m``, its other settings
fpfh_4dof's defaults).
"""

from __future__ import annotations

import time

import numpy as np

from mbesreg.methods.base import MethodResult

__all__ = [
    "RANSAC_DEFAULTS",
    "RANSAC_METHODS",
    "check_ransac_method",
    "descriptor_seed",
    "pair_descriptors",
    "register_on_features",
]

RANSAC_METHODS = ("open3d", "4dof")

#: The RANSAC parameters of the learned feature adapters and their defaults (the paper's;
#: each adapter adds its ``ransac_n``): 50k iterations with confidence 1 (no early stop),
#: inlier distance 1.5 m, Open3D's edge-length (0.9) and distance (1.5 m) checkers, no
#: mutual filter; ``ransac_method`` ``open3d`` or ``4dof``.
RANSAC_DEFAULTS: dict = {
    "ransac_iterations": 50_000,
    "ransac_confidence": 1.0,
    "ransac_distance_m": 1.5,
    "checker_edge_length": 0.9,
    "checker_distance_m": 1.5,
    "mutual_filter": False,
    "ransac_method": "open3d",
}


def check_ransac_method(method: str, p: dict) -> None:
    """``ValueError`` naming ``method`` unless ``p["ransac_method"]`` is a known one."""
    if p["ransac_method"] not in RANSAC_METHODS:
        raise ValueError(
            f"unknown {method} ransac_method {p['ransac_method']!r} ({', '.join(RANSAC_METHODS)})"
        )


def descriptor_seed(context) -> int:
    """The seed of ``describe``: ``context.descriptor_seed``, else ``context.seed`` (0
    without a context)."""
    if context is None:
        return 0
    return int(context.seed if context.descriptor_seed is None else context.descriptor_seed)


def pair_descriptors(describe, points_src, points_ref, p: dict, *, threads: int, context):
    """``(arrays, seconds)``: ``context.stored["descriptors"]`` and their recorded seconds
    when the workflow stored them, else ``describe(points_src, points_ref, p, ...)`` timed
    now (wall seconds)."""
    stored = (context.stored or {}).get("descriptors") if context is not None else None
    if stored is not None:
        return stored["arrays"], float(stored["seconds"])
    t0 = time.perf_counter()
    arrays = describe(points_src, points_ref, p, threads=threads, context=context)
    return arrays, time.perf_counter() - t0


def register_on_features(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    feats_src: np.ndarray,
    feats_ref: np.ndarray,
    p: dict,
    *,
    threads: int,
    seed: int,
) -> MethodResult:
    """``T_ref_src`` from keypoints ``points_*`` ((K, 3) m) and their descriptors
    (``ransac_method: 4dof``: :func:`mbesreg.methods.fpfh_4dof.register_features`, its
    nearest descriptors found by brute force).

    Status ``"ok"``, or ``"no_correspondences"`` when Open3D's RANSAC returned none (it then
    returns identity). Diagnostics: ``ransac_method``, ``seconds_ransac`` and, for Open3D,
    ``n_ransac_correspondences``. The result carries no correspondences: the caller adds
    its per-point descriptors (``features_src`` / ``features_ref``) for IR/FMR.
    """
    t0 = time.perf_counter()
    if p["ransac_method"] == "4dof":
        from mbesreg.methods import fpfh_4dof

        params = dict(fpfh_4dof.DEFAULTS, inlier_distance_m=p["ransac_distance_m"])
        res = fpfh_4dof.register_features(
            points_src, points_ref, feats_src, feats_ref, params, threads=threads, seed=seed,
            search="brute",
        )  # fmt: skip
        res.corr_src = res.corr_ref = None
        res.diagnostics.update(
            {"ransac_method": "4dof", "seconds_ransac": round(time.perf_counter() - t0, 4)}
        )
        return res
    if p["ransac_method"] != "open3d":
        raise ValueError(f"unknown ransac_method {p['ransac_method']!r}")
    from mbesreg.registration_open3d import ransac_open3d

    res = ransac_open3d(
        points_src,
        points_ref,
        features=(feats_src, feats_ref),
        seed=seed,
        distance_m=p["ransac_distance_m"],
        ransac_n=p["ransac_n"],
        iterations=p["ransac_iterations"],
        confidence=p["ransac_confidence"],
        checker_edge_length=p["checker_edge_length"],
        checker_distance_m=p["checker_distance_m"],
        mutual_filter=p["mutual_filter"],
    )
    n_corr = len(res.correspondences)
    return MethodResult(
        T_ref_src_pred=res.T_ref_src,
        status="ok" if n_corr > 0 else "no_correspondences",
        iterations=int(p["ransac_iterations"]) if p["ransac_confidence"] >= 1.0 else None,
        fitness=res.fitness,
        inlier_rmse=res.inlier_rmse,
        diagnostics={
            "ransac_method": "open3d",
            "n_ransac_correspondences": n_corr,
            "seconds_ransac": round(time.perf_counter() - t0, 4),
        },
    )
