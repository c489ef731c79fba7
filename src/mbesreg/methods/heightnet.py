"""HeightNet adapter: height-map descriptors, 4-DoF RANSAC, GICP refinement.

Per cloud (``context.model`` from :func:`load_model`): a plane-removed height map on the
model's grid (2 m cells for the shipped profiles) and a unit descriptor per occupied cell
(:mod:`mbesreg.learned.heightnet`). The cells are matched (mutual nearest neighbours), a
4-DoF (yaw + translation) RANSAC on the matched cells' keypoints (cell centre x, y, mean z)
gives up to ``n_hypotheses`` hypotheses (each rerun on the matches the earlier ones left;
the first scoring ``confident_score`` ends the search), the one whose moved source cells
agree best in height with the reference map is the coarse ``T_ref_src``, and ``fine:
gicp_small`` refines it (``T = T_fine @ T_coarse``; ``fine: none`` returns the coarse one).
With ``prior: gicp_small`` (the default) GICP also runs from the identity, the navigation
prior, and its estimate is kept instead where its heights agree better; it runs only where
the descriptors' estimate scores below ``confident_score``. See
:mod:`mbesreg.learned.heightnet.pose` for every parameter.

Result: ``status`` ``"ok"``; ``"no_consensus"`` (identity) when no RANSAC hypothesis has
``min_inliers`` inliers and no prior is used, ``"no_correspondences"`` without matches. The
diagnostics keep the coarse estimate (``T_ref_src_coarse``, row-major 16 values,
``yaw_coarse_deg``), the match and inlier counts, the fine stage's status and step, the
prior's score and status and which estimate was ``chosen``, and the stage times.
``corr_src`` / ``corr_ref`` (for IR / FMR) are the mutual-NN cell matches, each cell
represented by its input point nearest the mean xy of the cell's points.
``threads`` sets ``torch.set_num_threads`` for the call (restored afterwards) and the
GICP's threads.
"""

from __future__ import annotations

import numpy as np

from mbesreg.learned.heightnet.params import POSE_DEFAULTS
from mbesreg.methods._torch import torch_threads
from mbesreg.methods.base import MethodContext, MethodResult, with_defaults

__all__ = ["DEFAULTS", "FEATURE_BASED", "LEARNED", "features", "load_model", "register"]

LEARNED = True
FEATURE_BASED = True


#: Registration parameters and their defaults (:mod:`mbesreg.learned.heightnet.params`).
DEFAULTS: dict = dict(POSE_DEFAULTS)


def _model(context: MethodContext | None):
    from mbesreg.learned.heightnet import HeightNet

    model = context.model if context is not None else None
    if not isinstance(model, HeightNet):
        raise TypeError(
            "heightnet needs context.model = a HeightNet model from "
            "mbesreg.methods.heightnet.load_model"
        )
    return model


def check_params(params: dict) -> None:
    """Raise ``ValueError`` for an unknown ``matching``, ``fine`` or ``prior`` value."""
    if params.get("matching", "mutual") not in ("mutual", "knn", "both"):
        raise ValueError(f"matching must be mutual, knn or both, got {params['matching']!r}")
    if params.get("fine", "gicp_small") not in ("gicp_small", "none"):
        raise ValueError(f"fine must be gicp_small or none, got {params['fine']!r}")
    if params.get("prior", "gicp_small") not in ("gicp_small", "none"):
        raise ValueError(f"prior must be gicp_small or none, got {params['prior']!r}")


def register(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None,
    *,
    threads: int = 1,
    context: MethodContext | None = None,
) -> MethodResult:
    """Register ``points_src`` onto ``points_ref`` ((N, 3) metres, pair frame) with HeightNet."""
    from mbesreg.learned.heightnet.pose import match_cells, register_pair

    p = with_defaults("heightnet", DEFAULTS, params)
    check_params(p)
    model = _model(context)
    seed = int(context.seed) if context is not None else 0
    with torch_threads(threads):
        out = register_pair(
            model,
            np.asarray(points_src, dtype=np.float64),
            np.asarray(points_ref, dtype=np.float64),
            p,
            seed=seed,
            threads=threads,
        )
        ds, dr = out["d_src"], out["d_ref"]
        if p["matching"] in ("mutual", "both"):
            mi, mj = out["matches"]  # the mutual matches come first
        else:
            mi, mj = match_cells(ds.features, dr.features, "mutual")
    diag = out["diagnostics"]
    return MethodResult(
        T_ref_src_pred=out["T_ref_src"],
        status=out["status"],
        iterations=diag.get("ransac_iterations"),
        fitness=diag["n_inliers_coarse"] / max(diag["n_matches"], 1),
        corr_src=ds.hmap.cell_point[mi],
        corr_ref=dr.hmap.cell_point[mj],
        diagnostics=diag,
    )


def load_model(path, params: dict | None = None, device: str = "auto"):
    """The trained model for :func:`register` (:func:`mbesreg.learned.weights.load_model`)."""
    from mbesreg.learned.weights import load_model as _load

    return _load(path, device)


def features(points: np.ndarray, params: dict | None, context: MethodContext | None = None):
    """(N, 32) per-point HeightNet descriptors (each point gets its cell's), for figures."""
    from mbesreg.learned.heightnet.infer import point_features

    return point_features(_model(context), np.asarray(points, dtype=np.float64))
