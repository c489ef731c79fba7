"""A coarse yaw and translation grid search, refined by mbesreg's ``gicp_small``.

An example of an external mbesreg adapter (adapter API version 1, ``mbesreg.methods.base``).
"""

import numpy as np
from scipy.spatial import cKDTree

from mbesreg.methods import get_adapter, resolve_params

MBESREG_API = 1
DEFAULTS = {
    "yaw_step_deg": 2.5,
    "yaw_max_deg": 10.0,
    "step_m": 4.0,
    "range_m": 48.0,
    "inlier_m": 2.0,
    "n_probe": 400,
    "gicp_iterations": 200,
}


def _yaw(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def register(points_src, points_ref, params, *, threads=1, context=None):
    """The grid cell (yaw, x, y) whose probe points best follow the reference's heights (most
    XY neighbours within ``inlier_m`` whose height residual is within ``inlier_m`` / 4 of
    the median residual), then small_gicp from there."""
    tree = cKDTree(points_ref[:, :2])
    probe = points_src[np.random.default_rng(0).permutation(len(points_src))[: params["n_probe"]]]
    s = np.arange(-params["range_m"], params["range_m"] + 1e-9, params["step_m"])
    shifts = np.stack(np.meshgrid(s, s, indexing="ij"), axis=-1).reshape(-1, 1, 2)
    best = (-1, None)
    for yaw in np.arange(
        -params["yaw_max_deg"], params["yaw_max_deg"] + 1e-9, params["yaw_step_deg"]
    ):
        moved = probe @ _yaw(yaw).T
        d, j = tree.query(moved[:, :2] + shifts, distance_upper_bound=params["inlier_m"])
        dz = np.where(
            np.isfinite(d), points_ref[np.minimum(j, len(points_ref) - 1), 2] - moved[:, 2], np.nan
        )
        med = np.nanmedian(np.where(np.isfinite(d).any(axis=1, keepdims=True), dz, 0.0), axis=1)
        hits = (np.abs(dz - med[:, None]) < params["inlier_m"] / 4).sum(axis=1)
        if hits.max() > best[0]:
            k = hits.argmax()
            best = (int(hits[k]), (yaw, [*shifts[k, 0], med[k]]))
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = _yaw(best[1][0]), best[1][1]
    refine = resolve_params("gicp_small", {"max_iterations": params["gicp_iterations"]})
    moved = points_src @ T0[:3, :3].T + T0[:3, 3]
    res = get_adapter("gicp_small").register(moved, points_ref, refine, threads=threads)
    res.T_ref_src_pred = res.T_ref_src_pred @ T0
    res.diagnostics["grid_inliers"] = best[0]
    return res
