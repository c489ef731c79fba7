"""Generalized ICP through small_gicp, with the parameters of the paper's GICP.

Same inputs as :mod:`mbesreg.methods.gicp` (no downsampling: the 7000-point clouds as
they are), covariances from ``num_neighbors`` = 20 nearest neighbours, maximum
correspondence distance 1.5 m, up to 2000 iterations, stopped when converged or stalled:
:func:`mbesreg.registration_gicp.align` (its module docstring says why small_gicp runs in
chunks with a stall test here).
"""

from __future__ import annotations

from ..registration_gicp import DEFAULTS, align
from .base import MethodResult

__all__ = ["DEFAULTS", "register"]


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """small_gicp GICP from identity, stopped when converged or stalled (module docstring)."""
    res = align(points_src, points_ref, params, threads=threads)
    return MethodResult(
        T_ref_src_pred=res.T_ref_src,
        status=res.status,
        iterations=res.iterations,
        fitness=res.n_inliers / max(len(points_src), 1),
        diagnostics={"n_inliers": res.n_inliers, "error": res.error},
    )
