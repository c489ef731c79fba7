"""Predator + RANSAC adapter (OverlapPredator as the authors' MBES fork ran it).

One forward pass of the trained network (``context.model``, see :func:`load_model`) on the
pair (source = ``points_src``, reference = ``points_ref``; the network's layer 0 is the
input points, the 1 m MBES voxels) gives every input point a 32-d descriptor, an overlap
and a saliency (matchability) score. A cloud of more than ``n_points`` (5000) points is
then sampled to 5000 points **without replacement with probability proportional to
overlap x saliency** (numpy's ``choice``, seeded by ``context.seed``; not top-k), and Open3D's
``registration_ransac_based_on_feature_matching`` runs on the samples: no mutual filter,
``ransac_n`` 4, 50,000 iterations (confidence 1.0, no early stop), inlier distance 1.5 m,
checkers edge length 0.9 and distance 1.5 m. Open3D's RNG is seeded from ``context.seed``.
``ransac_method: 4dof`` runs the yaw + translation RANSAC of :mod:`mbesreg.methods.fpfh_4dof`
on the same samples instead.

The fork called a pair successful unless an exception occurred (e.g. the sampling found
fewer than 5000 points of non-zero score); that flag is ``diagnostics["fork_success"]``:
on such an exception the transform is identity and the status ``"sampling_failed"``.
Otherwise the status is ``"ok"`` when RANSAC returned correspondences, else
``"no_correspondences"``. Bad input raises ``ValueError``: a cloud whose coarsest layer
(8 m grid) has fewer than ``dgcnn_k + 1`` = 11 points (the GNN's k-NN graph; the fork's
"too few points in the bottleneck"), a checkpoint that is not a Predator or does not fit
its architecture.

Correspondences for IR/FMR: the per-point descriptors of all input points
(``features_src``/``features_ref``, (N, 32)); the runner takes their mutual nearest
neighbours. (The fork scored the 5000 sampled points only.)

:func:`describe` is the network part (``features``, ``overlap``, ``saliency`` of the
stacked pair, source rows first; it depends on no seed and on no parameter but
``voxel_size_m``): the workflow computes it once per pair for every method of one model
and ``register`` reads it from ``context.stored["descriptors"]`` (:mod:`mbesreg.descriptors`).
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
    "DESCRIPTOR_ARRAYS",
    "DESCRIPTOR_PARAMS",
    "describe",
    "features",
    "load_model",
    "register",
]

#: Registration parameters and their defaults (the fork's).
DEFAULTS: dict = {
    # None: the voxel size (first_subsampling_dl) the model was trained at (1 m)
    "voxel_size_m": None,
    "n_points": 5000,
    "ransac_n": 4,
    # RANSAC_DEFAULTS: Open3D's RANSAC (the paper's), or ransac_method "4dof": fpfh_4dof's
    # yaw + translation RANSAC on the sampled points' descriptors, inlier distance ransac_distance_m
    **RANSAC_DEFAULTS,
}

#: The arrays of :func:`describe` (name -> dtype): per point of the stacked pair (source
#: rows first), the (N, 32) descriptors and the overlap and saliency scores.
DESCRIPTOR_ARRAYS = {"features": "float32", "overlap": "float32", "saliency": "float32"}
#: The parameters :func:`describe` depends on.
DESCRIPTOR_PARAMS = ("voxel_size_m",)


def _model(context: MethodContext | None):
    from mbesreg.learned.predator.network import Predator

    model = context.model if context is not None else None
    if not isinstance(model, Predator):
        raise TypeError("predator needs context.model = a Predator model from load_model")
    return model


def _check_points(name: str, points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"predator: {name} must be (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"predator: {name} contains NaN or inf")
    return p


def infer(model, points_src: np.ndarray, points_ref: np.ndarray):
    """Descriptors (N_src + N_ref, D), overlap and saliency scores of one pair (numpy).

    Raises ``ValueError`` when a cloud is too small for the network's coarsest layer.
    """
    batch = model.collate(points_src, points_ref)
    need = model.arch["dgcnn_k"] + 1
    for name, n in zip(("points_src", "points_ref"), batch["lengths"][-1], strict=True):
        if n < need:
            grid = model.arch["first_subsampling_dl"] * 8
            raise ValueError(
                f"predator: {name} has {len(points_src if name == 'points_src' else points_ref)}"
                f" points, {n} cells of {grid:g} m at the coarsest layer; the GNN needs at "
                f"least {need} (too few points)"
            )
    import torch

    device = next(model.parameters()).device
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            feats, overlap, saliency = model(batch.to(device))
    finally:
        model.train(was_training)
    return (
        feats.float().cpu().numpy(),
        overlap.float().cpu().numpy(),
        saliency.float().cpu().numpy(),
    )


def _sample(rng: np.random.Generator, scores: np.ndarray, n: int) -> np.ndarray:
    """``n`` rows drawn without replacement with p proportional to ``scores`` (all rows
    when there are no more than ``n``); numpy raises ValueError on degenerate scores."""
    if len(scores) <= n:
        return np.arange(len(scores))
    s = np.asarray(scores, dtype=np.float64)
    return rng.choice(len(s), size=int(n), replace=False, p=s / s.sum())


def _check_voxel(model, p: dict) -> None:
    from mbesreg.learned.checkpoint import model_voxel_size

    voxel = model_voxel_size(model, p["voxel_size_m"], method="predator")
    if abs(voxel - model.arch["first_subsampling_dl"]) > 1e-9:
        raise ValueError(
            f"predator: voxel_size_m {voxel} m, but the network's first_subsampling_dl is "
            f"{model.arch['first_subsampling_dl']} m (leave voxel_size_m unset)"
        )


def describe(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> dict[str, np.ndarray]:
    """The network's outputs for the pair (:data:`DESCRIPTOR_ARRAYS`, from :func:`infer`)."""
    p = with_defaults("predator", DEFAULTS, params)
    model = _model(context)
    _check_voxel(model, p)
    src = _check_points("points_src", points_src)
    ref = _check_points("points_ref", points_ref)
    with torch_threads(threads):
        feats, overlap, saliency = infer(model, src, ref)
    return {"features": feats, "overlap": overlap, "saliency": saliency}


def register(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> MethodResult:
    """Register ``points_src`` onto ``points_ref`` ((N, 3) metres, pair frame) with Predator."""
    p = with_defaults("predator", DEFAULTS, params)
    check_ransac_method("predator", p)
    model = _model(context)
    _check_voxel(model, p)
    src = _check_points("points_src", points_src)
    ref = _check_points("points_ref", points_ref)
    seed = context.seed if context is not None else 0
    d, seconds = pair_descriptors(describe, src, ref, p, threads=threads, context=context)
    feats, overlap, saliency = d["features"], d["overlap"], d["saliency"]
    n = len(src)
    f_src, f_ref = feats[:n], feats[n:]
    scores = overlap * saliency
    diagnostics = {
        "model_profile": getattr(model, "profile", "custom"),
        "ransac_method": p["ransac_method"],
        "mean_overlap_src": round(float(overlap[:n].mean()), 6),
        "mean_overlap_ref": round(float(overlap[n:].mean()), 6),
        "mean_saliency_src": round(float(saliency[:n].mean()), 6),
        "mean_saliency_ref": round(float(saliency[n:].mean()), 6),
        "seconds_features": round(seconds, 4),
    }
    rng = np.random.default_rng(seed)
    try:
        i_src = _sample(rng, scores[:n], p["n_points"])
        i_ref = _sample(rng, scores[n:], p["n_points"])
    except ValueError as e:  # the fork's try/except: identity, success False
        diagnostics.update({"fork_success": False, "error": str(e)})
        return MethodResult(
            T_ref_src_pred=np.eye(4),
            status="sampling_failed",
            features_src=f_src,
            features_ref=f_ref,
            diagnostics=diagnostics,
        )
    diagnostics.update({"fork_success": True, "n_sampled_src": len(i_src)})
    diagnostics["n_sampled_ref"] = len(i_ref)
    res = register_on_features(
        src[i_src], ref[i_ref], f_src[i_src], f_ref[i_ref], p, threads=threads, seed=seed
    )
    res.features_src, res.features_ref = f_src, f_ref
    res.diagnostics.update(diagnostics)
    return res


def load_model(path, params: dict | None = None, device: str = "auto"):
    """A Predator for :func:`register` (:func:`mbesreg.learned.weights.load_model`: our
    checkpoint, or the fork's ``state_dict`` with its KPFCNN key names, converted with our
    neighbour caps). ``ValueError`` for weights that are not a Predator's."""
    from mbesreg.learned.weights import load_model as _load

    model = _load(path, device)
    if getattr(model, "method", None) != "predator":
        method = getattr(model, "method", type(model).__name__)
        raise ValueError(f"{path}: a {method!r} checkpoint, not a Predator one")
    return model


def features(points: np.ndarray, params: dict | None, context: MethodContext | None = None):
    """(N, 32) per-point Predator descriptors, for figures. Predator's descriptors depend
    on the other cloud (cross-attention): here the cloud is paired with itself."""
    model = _model(context)
    p = _check_points("points", points)
    f, _, _ = infer(model, p, p)
    return f[: len(p)]
