"""FCGF + RANSAC adapter (Choy et al. 2019, as the paper ran it on MBES pairs).

Features of both clouds from a trained FCGF (``context.model``, see
:func:`mbesreg.learned.load_model`), computed per 1 m voxel; then Open3D's
``registration_ransac_based_on_feature_matching`` on the voxels' representative points
(source = ``points_src``, target = ``points_ref``): ``ransac_n = 4``, 50,000 iterations
with confidence 1.0 (no early stop), inlier distance 1.5 m, checkers edge length 0.9 and
distance 1.5 m, no mutual filter. Open3D's RNG is seeded from ``context.seed``. With
``ransac_method: 4dof`` the estimation is instead the yaw + translation RANSAC of
:mod:`mbesreg.methods.fpfh_4dof` on the same features (roll and pitch come from the INS).

Correspondences for IR/FMR: each input point gets its voxel's feature, and
``corr_src``/``corr_ref`` are the mutual nearest neighbours of those per-point features
(indices into the input clouds). Status ``"ok"`` when RANSAC returned correspondences, else
``"no_correspondences"`` (Open3D then returns identity; the runner's success rule applies).

``threads`` sets ``torch.set_num_threads`` for the call (restored afterwards); Open3D's
RANSAC uses its OpenMP threads (``OMP_NUM_THREADS`` at start-up). Measured on the shared
2-core build machine: more than one torch thread pays off only when the cores are otherwise
idle; with another process on the second core the many small sparse-convolution ops of a
forward pass ran 10-100x slower at 2 threads (OpenMP barriers), so the default of 1 is safe.

:func:`describe` is the network part (per cloud: the voxels' representative input rows,
every input point's voxel, the voxels' features; it depends on ``voxel_size_m`` only): the
workflow computes it once per pair for every method of one model
(:mod:`mbesreg.descriptors`) and ``register`` reads it from ``context.stored["descriptors"]``.
"""

from __future__ import annotations

import numpy as np

from mbesreg.methods._feature_ransac import (
    RANSAC_DEFAULTS,
    check_ransac_method,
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

#: Registration parameters and their defaults (the paper's).
DEFAULT_PARAMS: dict = {
    # None: the voxel size the model was trained at (1 m when its weights do not say)
    "voxel_size_m": None,
    "ransac_n": 4,
    # RANSAC_DEFAULTS: Open3D's RANSAC (the paper's), or ransac_method "4dof": fpfh_4dof's
    # yaw + translation RANSAC on the FCGF features, inlier distance ransac_distance_m
    **RANSAC_DEFAULTS,
}


#: The adapter interface's name for the defaults (:func:`mbesreg.methods.resolve_params`).
DEFAULTS = DEFAULT_PARAMS

#: The arrays of :func:`describe` (name -> dtype), per cloud (``_src``, ``_ref``): the
#: input row of each voxel's representative point, the voxel of every input point, the
#: (M, 32) voxel features (:class:`mbesreg.learned.data.Voxels`).
DESCRIPTOR_ARRAYS = {
    f"{name}_{cloud}": dtype
    for cloud in ("src", "ref")
    for name, dtype in (("index", "int64"), ("inverse", "int64"), ("features", "float32"))
}
#: The parameters :func:`describe` depends on.
DESCRIPTOR_PARAMS = ("voxel_size_m",)


def _fcgf_model(context: MethodContext | None):
    from mbesreg.learned.dgr import DGRModel
    from mbesreg.learned.fcgf import ResUNet

    model = context.model if context is not None else None
    if isinstance(model, DGRModel):
        return model.fcgf
    if not isinstance(model, ResUNet):
        raise TypeError("fcgf needs context.model = an FCGF model from mbesreg.learned.load_model")
    return model


def _voxel_owner(context: MethodContext | None, model):
    """The loaded model that records the training voxel size (a DGR model for its FCGF)."""
    loaded = context.model if context is not None else None
    return loaded if getattr(loaded, "voxel_size_m", None) is not None else model


def describe(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> dict[str, np.ndarray]:
    """The voxels and features of both clouds (:data:`DESCRIPTOR_ARRAYS`)."""
    from mbesreg.learned.checkpoint import model_voxel_size
    from mbesreg.learned.fcgf import extract_features

    p = with_defaults("fcgf", DEFAULT_PARAMS, params)
    model = _fcgf_model(context)
    voxel = model_voxel_size(_voxel_owner(context, model), p["voxel_size_m"], method="fcgf")
    out = {}
    with torch_threads(threads):
        for cloud, points in (("src", points_src), ("ref", points_ref)):
            vox, f = extract_features(model, points, voxel)
            out[f"index_{cloud}"] = np.asarray(vox.index, dtype=np.int64)
            out[f"inverse_{cloud}"] = np.asarray(vox.inverse, dtype=np.int64)
            out[f"features_{cloud}"] = f.float().cpu().numpy()
    return out


def register(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> MethodResult:
    """Register ``points_src`` onto ``points_ref`` ((N, 3) metres, pair frame) with FCGF."""
    from mbesreg.learned.checkpoint import model_voxel_size

    p = with_defaults("fcgf", DEFAULT_PARAMS, params)
    check_ransac_method("fcgf", p)
    model = _fcgf_model(context)
    model_voxel_size(_voxel_owner(context, model), p["voxel_size_m"], method="fcgf")
    seed = context.seed if context is not None else 0
    d, seconds = pair_descriptors(describe, points_src, points_ref, p, threads=threads,
                                  context=context)  # fmt: skip
    f_src, f_ref = d["features_src"], d["features_ref"]
    # the voxels' representative points (Voxels.points): the first input point of each
    pts_src = np.asarray(points_src, dtype=np.float64)[d["index_src"]]
    pts_ref = np.asarray(points_ref, dtype=np.float64)[d["index_ref"]]
    with torch_threads(threads):
        res = register_on_features(pts_src, pts_ref, f_src, f_ref, p, threads=threads, seed=seed)
    # per-point features: the runner derives the mutual-NN correspondences (IR/FMR) from
    # them outside the timed registration call
    res.features_src = f_src[d["inverse_src"]]
    res.features_ref = f_ref[d["inverse_ref"]]
    res.diagnostics.update(
        {
            "n_voxels_src": len(f_src),
            "n_voxels_ref": len(f_ref),
            "model_profile": getattr(model, "profile", "custom"),
            "seconds_features": round(seconds, 4),
        }
    )
    return res


def load_model(path, params: dict | None = None, device: str = "auto"):
    """The trained model for :func:`register` (the workflow's worker calls this once)."""
    from mbesreg.learned.weights import load_model as _load

    return _load(path, device)


def features(points: np.ndarray, params: dict | None, context: MethodContext | None = None):
    """(N, 32) per-point FCGF descriptors (each point carries its voxel's), for figures."""
    from mbesreg.learned.checkpoint import model_voxel_size
    from mbesreg.learned.fcgf import extract_features

    p = {**DEFAULTS, **(params or {})}
    model = _fcgf_model(context)
    voxel = model_voxel_size(_voxel_owner(context, model), p["voxel_size_m"], method="fcgf")
    vox, f = extract_features(model, points, voxel)
    return f.float().cpu().numpy()[vox.inverse]
