"""DGR adapter (Choy, Dong, Koltun 2020, the MBES fork's inference).

``context.model`` is a loaded :class:`mbesreg.learned.dgr.DGRModel` (frozen FCGF + 6-D
inlier network, see :func:`mbesreg.learned.load_model`). The pipeline and its parameters
are documented in :mod:`mbesreg.learned.dgr`; :data:`DEFAULT_PARAMS` holds the fork's
values: weights clipped below 0.005, weighted Procrustes + robust refinement when the
weight sum is at least 500, else the safeguard RANSAC on the putative correspondences (4
points, 2 m; iterations capped at 80,000, the fork effectively asks for 4 M; Open3D's
edge-length/distance checkers on by default for the ``tiny`` profile only;
``safeguard_method: 4dof`` uses fpfh_4dof's yaw + translation RANSAC instead), then
point-to-point ICP at 2 m.

Status ``"ok"`` when weighted Procrustes ran, ``"safeguard"`` when the safeguard did (the
fork's ``success = False``; a transform is still returned). Correspondences for IR/FMR are
the mutual nearest neighbours of the FCGF features, each input point carrying its voxel's
feature. The safeguard RANSAC is seeded from ``context.seed``; ``threads`` sets
``torch.set_num_threads`` for the call. Measured on the shared 2-core build machine:
more than one torch thread pays off only when the cores are otherwise idle; with another
process on the second core the many small sparse-convolution ops of a forward pass ran
10-100x slower at 2 threads (OpenMP barriers), so the benchmark's default of 1 is safe.
"""

from __future__ import annotations

import time

import numpy as np

from mbesreg.learned.dgr import DGR_REGISTRATION_DEFAULTS
from mbesreg.methods._torch import torch_threads
from mbesreg.methods.base import MethodContext, MethodResult, with_defaults

__all__ = ["DEFAULTS", "DEFAULT_PARAMS", "features", "load_model", "register"]

#: Registration parameters and their defaults (see mbesreg.learned.dgr).
DEFAULT_PARAMS: dict = dict(DGR_REGISTRATION_DEFAULTS)
#: The adapter interface's name for the defaults (:func:`mbesreg.methods.resolve_params`).
DEFAULTS = DEFAULT_PARAMS


def register(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> MethodResult:
    """Register ``points_src`` onto ``points_ref`` ((N, 3) metres, pair frame) with DGR."""
    from mbesreg.learned.checkpoint import model_voxel_size
    from mbesreg.learned.dgr import DGRModel, putative_correspondences, register_dgr

    p = with_defaults("dgr", DEFAULT_PARAMS, params)
    model = context.model if context is not None else None
    if not isinstance(model, DGRModel):
        raise TypeError("dgr needs context.model = a loaded DGR model (mbesreg.learned.load_model)")
    with torch_threads(threads):
        t0 = time.perf_counter()
        voxel = model_voxel_size(model, p["voxel_size_m"], method="dgr")
        put = putative_correspondences(model.fcgf, points_src, points_ref, voxel)
        t1 = time.perf_counter()
        out = register_dgr(model, points_src, points_ref, p, putative=put, seed=context.seed)
        t2 = time.perf_counter()
        f_src = put.feats_src.float().cpu().numpy()[put.vox_src.inverse]
        f_ref = put.feats_ref.float().cpu().numpy()[put.vox_ref.inverse]
    if out["status"] == "ok":
        iterations = out.get("refine", {}).get("iterations")
    else:
        iterations = out["safeguard_iterations"]
    diagnostics = {
        "wsum": out["wsum"],
        "wsum_threshold": float(p["wsum_threshold"]),
        "n_putative": out["n_correspondences"],
        "model_profile": getattr(model, "profile", "custom"),
        "seconds_features": round(t1 - t0, 4),
        "seconds_registration": round(t2 - t1, 4),
    }
    if "refine" in out:
        diagnostics["refine"] = out["refine"]
    if "safeguard_checkers" in out:
        diagnostics["safeguard_checkers"] = out["safeguard_checkers"]
    if "safeguard_method" in out:
        diagnostics["safeguard_method"] = out["safeguard_method"]
    return MethodResult(
        T_ref_src_pred=out["T_ref_src"],
        status=out["status"],
        iterations=iterations,
        fitness=out.get("icp_fitness"),
        inlier_rmse=out.get("icp_inlier_rmse"),
        # per-point features: the runner derives the mutual-NN correspondences (IR/FMR)
        # from them outside the timed registration call
        features_src=f_src,
        features_ref=f_ref,
        diagnostics=diagnostics,
    )


def load_model(path, params: dict | None = None, device: str = "auto"):
    """The trained DGR model (frozen FCGF inside) for :func:`register`."""
    from mbesreg.learned.weights import load_model as _load

    return _load(path, device)


def features(points: np.ndarray, params: dict | None, context: MethodContext | None = None):
    """(N, 32) per-point descriptors of DGR's frozen FCGF, for figures."""
    from mbesreg.methods.fcgf import features as fcgf_features

    p = {**DEFAULTS, **(params or {})}
    return fcgf_features(points, {"voxel_size_m": p["voxel_size_m"]}, context)
