"""BathyNN + RANSAC adapter (Tan et al. 2023, as the authors' MBES fork ran it).

Per cloud (:func:`mbesreg.learned.bathynn.infer.extract`, ``context.model`` from
:func:`load_model`): the cloud centred on its mean, dense PointNet++ features and detector
scores; keypoints are the 5110 points nearest the centre in XY (``0.73 * size_submap``)
whose score exceeds ``keypoint_threshold`` (0.7, absolute, the MBES fork's; None: upstream's
default rule, the smaller of the two clouds' ``keypoint_quantile`` (0.7) quantiles of the
candidate scores, about the top 30 %: the loss normalises the scores, so a model trained
from scratch need not reach an absolute 0.7). Their 15 m patch descriptors go to Open3D's
``registration_ransac_based_on_feature_matching`` on the keypoints' pair-frame
positions (source = ``points_src``): ``ransac_n`` **3** (the fork's effective value: its
yaml's ``ransac_n: 4`` is never passed, 4 is selectable), 50,000 iterations with confidence
1.0 (no early stop; the fork's 500 is clamped to 1), inlier distance 1.5 m, checkers edge
length 0.9 and distance 1.5 m, no mutual filter. Open3D's RNG and the FPS start points are
seeded from ``context.seed``. With ``ransac_method: 4dof`` the estimation is the yaw +
translation RANSAC of :mod:`mbesreg.methods.fpfh_4dof` on the keypoint descriptors.

Status ``"no_keypoints"`` (identity returned; the fork's ``success=False``) when no keypoint
of one of the clouds clears the threshold; ``"no_correspondences"`` when RANSAC returned
none; else ``"ok"``. ``features_src``/``features_ref`` are the (N, 32) descriptors of all
input points, from which the runner derives the mutual-NN correspondences for IR/FMR.
``threads`` sets ``torch.set_num_threads`` for the call (restored afterwards).
"""

from __future__ import annotations

import time

import numpy as np

from mbesreg.methods._feature_ransac import (
    RANSAC_DEFAULTS,
    check_ransac_method,
    register_on_features,
)
from mbesreg.methods._torch import torch_threads
from mbesreg.methods.base import MethodContext, MethodResult, with_defaults

__all__ = ["DEFAULTS", "DEFAULT_PARAMS", "features", "load_model", "register"]

#: Registration parameters and their defaults (the fork's).
DEFAULT_PARAMS: dict = {
    # absolute score threshold (the MBES fork's kpthresh07); None: upstream's default, the
    # smaller of the two clouds' keypoint_quantile quantiles of the candidate scores
    "keypoint_threshold": 0.7,
    "keypoint_quantile": 0.7,
    # None: the model's size_submap (7000); larger clouds are subsampled (seeded)
    "max_points": None,
    "ransac_n": 3,
    # RANSAC_DEFAULTS: Open3D's RANSAC (the paper's), or ransac_method "4dof": fpfh_4dof's
    # yaw + translation RANSAC on the keypoint descriptors, inlier distance ransac_distance_m
    **RANSAC_DEFAULTS,
}

#: The adapter interface's name for the defaults.
DEFAULTS = DEFAULT_PARAMS


def _model(context: MethodContext | None):
    from mbesreg.learned.bathynn import BathyNN

    model = context.model if context is not None else None
    if not isinstance(model, BathyNN):
        raise TypeError(
            "bathynn needs context.model = a BathyNN model from mbesreg.methods.bathynn.load_model"
        )
    return model


def register(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> MethodResult:
    """Register ``points_src`` onto ``points_ref`` ((N, 3) metres, pair frame) with BathyNN."""
    from mbesreg.learned.bathynn.infer import extract

    p = with_defaults("bathynn", DEFAULT_PARAMS, params)
    check_ransac_method("bathynn", p)
    model = _model(context)
    seed = int(context.seed) if context is not None else 0
    points_src = np.asarray(points_src, dtype=np.float64)
    points_ref = np.asarray(points_ref, dtype=np.float64)
    kw = {"keypoint_threshold": None, "max_points": p["max_points"]}
    with torch_threads(threads):
        t0 = time.perf_counter()
        out_src = extract(model, points_src, seed=seed, **kw)
        out_ref = extract(model, points_ref, seed=seed + 1, **kw)
        t1 = time.perf_counter()
    thr = p["keypoint_threshold"]
    if thr is None:  # upstream MatcherTest without keypoint_thresh
        q = float(p["keypoint_quantile"])
        thr = min(
            np.quantile(out_src.candidate_scores, q), np.quantile(out_ref.candidate_scores, q)
        )
    k_src = out_src.candidates[out_src.candidate_scores > thr]
    k_ref = out_ref.candidates[out_ref.candidate_scores > thr]
    diag = {
        "keypoint_threshold": float(thr),
        "n_keypoints_src": len(k_src),
        "n_keypoints_ref": len(k_ref),
        "n_candidates": out_src.n_candidates,
        "n_network_points_src": out_src.n_network_points,
        "n_network_points_ref": out_ref.n_network_points,
        "model_profile": getattr(model, "profile", "custom"),
        "seconds_features": round(t1 - t0, 4),
    }
    feats = {"features_src": out_src.features, "features_ref": out_ref.features}
    if len(k_src) == 0 or len(k_ref) == 0:
        return MethodResult(np.eye(4), status="no_keypoints", diagnostics=diag, **feats)
    res = register_on_features(
        points_src[k_src],
        points_ref[k_ref],
        out_src.features[k_src],
        out_ref.features[k_ref],
        p,
        threads=threads,
        seed=seed,
    )
    res.features_src, res.features_ref = feats["features_src"], feats["features_ref"]
    res.diagnostics.update(diag)
    return res


def load_model(path, params: dict | None = None, device: str = "auto"):
    """The trained model for :func:`register`: our checkpoint
    (:func:`mbesreg.learned.weights.load_model`) or the upstream ``.pt`` format
    (:func:`mbesreg.learned.bathynn.convert.load_upstream_checkpoint`)."""
    from mbesreg.learned.bathynn.convert import load_any

    return load_any(path, device)


def features(points: np.ndarray, params: dict | None, context: MethodContext | None = None):
    """(N, 32) per-point BathyNN descriptors, for figures."""
    from mbesreg.learned.bathynn.infer import extract

    p = {**DEFAULTS, **(params or {})}
    seed = int(context.seed) if context is not None else 0
    out = extract(_model(context), points, seed=seed, max_points=p["max_points"])
    return out.features
