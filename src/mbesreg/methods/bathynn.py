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
length 0.9 and distance 1.5 m, no mutual filter. Open3D's RNG is seeded from
``context.seed``; the network's point order and FPS start points from
``context.descriptor_seed`` (source; the reference that + 1; ``context.seed`` when None).
With ``ransac_method: 4dof`` the estimation is the yaw + translation RANSAC of
:mod:`mbesreg.methods.fpfh_4dof` on the keypoint descriptors.

Status ``"no_keypoints"`` (identity returned; the fork's ``success=False``) when no keypoint
of one of the clouds clears the threshold; ``"no_correspondences"`` when RANSAC returned
none; else ``"ok"``. ``features_src``/``features_ref`` are the (N, 32) descriptors of all
input points, from which the runner derives the mutual-NN correspondences for IR/FMR.
``threads`` sets ``torch.set_num_threads`` for the call (restored afterwards).

:func:`describe` is the network part (per cloud: the descriptors of every input point, the
keypoint candidates and their scores, the number of points the network saw): it depends
on ``max_points`` and the descriptor seed only, so the workflow computes it once per pair
for every method of one model (:mod:`mbesreg.descriptors`) and ``register`` reads it from
``context.stored["descriptors"]``; the keypoint threshold applies in ``register``.
"""

from __future__ import annotations

import numpy as np

from mbesreg.methods._feature_ransac import (
    RANSAC_DEFAULTS,
    check_ransac_method,
    descriptor_seed,
    pair_descriptors,
    register_on_features,
)
from mbesreg.methods._torch import torch_threads
from mbesreg.methods.base import MethodContext, MethodResult, with_defaults

__all__ = [
    "DEFAULTS",
    "DEFAULT_PARAMS",
    "DESCRIPTOR_ARRAYS",
    "DESCRIPTOR_PARAMS",
    "describe",
    "features",
    "load_model",
    "register",
]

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

#: The arrays of :func:`describe` (name -> dtype), per cloud (``_src``, ``_ref``): the
#: (N, 32) descriptors of every input point, the keypoint candidates (indices into the
#: input points, nearest the centre first) and their detector scores, and (a 0-d array)
#: the number of points the network saw.
DESCRIPTOR_ARRAYS = {
    f"{name}_{cloud}": dtype
    for cloud in ("src", "ref")
    for name, dtype in (
        ("features", "float32"),
        ("candidates", "int64"),
        ("candidate_scores", "float32"),
        ("n_network_points", "int64"),
    )
}
#: The parameters :func:`describe` depends on.
DESCRIPTOR_PARAMS = ("max_points",)


def _model(context: MethodContext | None):
    from mbesreg.learned.bathynn import BathyNN

    model = context.model if context is not None else None
    if not isinstance(model, BathyNN):
        raise TypeError(
            "bathynn needs context.model = a BathyNN model from mbesreg.methods.bathynn.load_model"
        )
    return model


def describe(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> dict[str, np.ndarray]:
    """The network's outputs for the pair (:data:`DESCRIPTOR_ARRAYS`), from
    :func:`mbesreg.learned.bathynn.infer.extract` of each cloud."""
    from mbesreg.learned.bathynn.infer import extract

    p = with_defaults("bathynn", DEFAULT_PARAMS, params)
    model = _model(context)
    seed = descriptor_seed(context)
    kw = {"keypoint_threshold": None, "max_points": p["max_points"]}
    out = {}
    with torch_threads(threads):
        for cloud, points, s in (("src", points_src, seed), ("ref", points_ref, seed + 1)):
            f = extract(model, np.asarray(points, dtype=np.float64), seed=s, **kw)
            out[f"features_{cloud}"] = f.features
            out[f"candidates_{cloud}"] = f.candidates
            out[f"candidate_scores_{cloud}"] = f.candidate_scores
            out[f"n_network_points_{cloud}"] = np.asarray(f.n_network_points, dtype=np.int64)
    return out


def register(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> MethodResult:
    """Register ``points_src`` onto ``points_ref`` ((N, 3) metres, pair frame) with BathyNN."""
    p = with_defaults("bathynn", DEFAULT_PARAMS, params)
    check_ransac_method("bathynn", p)
    model = _model(context)
    seed = int(context.seed) if context is not None else 0
    points_src = np.asarray(points_src, dtype=np.float64)
    points_ref = np.asarray(points_ref, dtype=np.float64)
    d, seconds = pair_descriptors(describe, points_src, points_ref, p, threads=threads,
                                  context=context)  # fmt: skip
    cand_src, cand_ref = d["candidates_src"], d["candidates_ref"]
    scores_src, scores_ref = d["candidate_scores_src"], d["candidate_scores_ref"]
    thr = p["keypoint_threshold"]
    if thr is None:  # upstream MatcherTest without keypoint_thresh
        q = float(p["keypoint_quantile"])
        thr = min(np.quantile(scores_src, q), np.quantile(scores_ref, q))
    k_src = cand_src[scores_src > thr]
    k_ref = cand_ref[scores_ref > thr]
    diag = {
        "keypoint_threshold": float(thr),
        "n_keypoints_src": len(k_src),
        "n_keypoints_ref": len(k_ref),
        "n_candidates": len(cand_src),
        "n_network_points_src": int(d["n_network_points_src"]),
        "n_network_points_ref": int(d["n_network_points_ref"]),
        "model_profile": getattr(model, "profile", "custom"),
        "seconds_features": round(seconds, 4),
    }
    feats = {"features_src": d["features_src"], "features_ref": d["features_ref"]}
    if len(k_src) == 0 or len(k_ref) == 0:
        return MethodResult(np.eye(4), status="no_keypoints", diagnostics=diag, **feats)
    res = register_on_features(
        points_src[k_src],
        points_ref[k_ref],
        feats["features_src"][k_src],
        feats["features_ref"][k_ref],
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
