"""Registrability: how well the shape of a pair's true overlap pins down yaw and translation.

Computed from the ground truth, before any method runs: the two cropped clouds at their
true relative position (the source not yet perturbed), in the pair frame.

Definition (:func:`registrability`), with cells of ``cell_m`` (2 m):

1. The *overlap* O: the cells holding points of both clouds; its area is
   ``registrability_area_m2``.
2. The height map: each cell of either cloud holds the median height of its points (a
   median, so the sonar's rare gross spikes do not count as relief). A least-squares plane
   over O is removed, and the map smoothed by a Gaussian of ``smoothing_m`` (2 m; a
   normalised convolution over the cells with heights): the derivative scale of the
   structure tensor, which keeps the sounding noise from passing for relief (on a flat
   simulated floor it would otherwise dominate).
3. At every cell of O whose four neighbours hold heights, the plane-removed gradient
   ``g = (g_x, g_y)`` (central differences) and the rotation term
   ``g_yaw = ((x - x_c) g_y - (y - y_c) g_x) / rho``: the height change of a unit yaw about
   the overlap's centre ``(x_c, y_c)``, scaled by ``rho``, the RMS distance of the cells
   from it, so that all three are slopes (m/m) for displacements in metres (a yaw of
   ``theta`` moves the overlap by about ``rho theta``).
4. ``M = mean(f f^T)`` over those cells, ``f = (g_x, g_y, g_yaw)``: the Gauss-Newton
   matrix of a height-matching registration in (x, y, rho yaw). Its smallest eigenvalue is
   the **registrability** (m^2/m^2): the squared relief slope in the least constrained
   direction of motion. ``registrability_xy`` is the smaller eigenvalue of the translation
   block (the plane-removed gradient structure tensor), ``registrability_yaw`` the yaw
   information left once translation is free (the Schur complement
   ``M_yaw,yaw - M_yaw,t M_tt^+ M_t,yaw``).

A tilted plane gives 0 (nothing left after plane removal), so does a surface that varies
along one direction only (straight bedform crests: a shift along them changes nothing);
a flat floor gives the sonar noise's level, a rough one large values. Pairs whose overlap
has fewer than ``min_cells`` gradient cells, or an RMS residual slope under 1e-6, get 0.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["REGISTRABILITY_COLUMNS", "registrability"]

#: The registrability columns of ``pairs.parquet``.
REGISTRABILITY_COLUMNS = (
    "registrability",
    "registrability_xy",
    "registrability_yaw",
    "registrability_area_m2",
)


#: Below this mean squared slope (RMS slope 1e-6) there is no relief, only rounding.
_NO_RELIEF = 1e-12


def _cell_medians(keys: np.ndarray, z: np.ndarray):
    """Unique cell keys and the median ``z`` of each (keys sorted)."""
    order = np.lexsort((z, keys))
    k, zs = keys[order], z[order]
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    counts = np.diff(np.r_[starts, k.size])
    lo = starts + (counts - 1) // 2
    hi = starts + counts // 2
    return k[starts], 0.5 * (zs[lo] + zs[hi])


def registrability(
    src_xyz: np.ndarray,
    ref_xyz: np.ndarray,
    *,
    cell_m: float = 2.0,
    smoothing_m: float = 2.0,
    min_cells: int = 10,
) -> dict[str, float]:
    """The registrability of a pair and its parts (see the module docstring).

    ``src_xyz`` and ``ref_xyz`` (N, 3) are the two clouds at their true relative position
    (one frame, metres). Returns a dict keyed by :data:`REGISTRABILITY_COLUMNS`.
    """
    src = np.asarray(src_xyz, dtype=np.float64)
    ref = np.asarray(ref_xyz, dtype=np.float64)
    zero = dict.fromkeys(REGISTRABILITY_COLUMNS, 0.0)
    if src.shape[0] == 0 or ref.shape[0] == 0:
        return zero
    both = np.concatenate([src, ref])
    lo = np.floor(both[:, :2].min(axis=0) / cell_m).astype(np.int64) - 1
    ij = np.floor(both[:, :2] / cell_m).astype(np.int64) - lo
    nx, ny = ij.max(axis=0) + 2
    keys = ij[:, 0] * ny + ij[:, 1]
    has_src = np.zeros(nx * ny, bool)
    has_src[keys[: src.shape[0]]] = True
    has_ref = np.zeros(nx * ny, bool)
    has_ref[keys[src.shape[0] :]] = True
    overlap = (has_src & has_ref).reshape(nx, ny)
    area = float(overlap.sum()) * cell_m**2
    if overlap.sum() < 3:
        return {**zero, "registrability_area_m2": area}
    cells, med = _cell_medians(keys, both[:, 2])
    H = np.full(nx * ny, np.nan)
    H[cells] = med
    H = H.reshape(nx, ny)
    # cell centres (m) and the plane over the overlap
    X, Y = np.meshgrid((np.arange(nx) + lo[0] + 0.5) * cell_m,
                       (np.arange(ny) + lo[1] + 0.5) * cell_m, indexing="ij")  # fmt: skip
    A = np.column_stack([X[overlap], Y[overlap], np.ones(int(overlap.sum()))])
    coef, *_ = np.linalg.lstsq(A - [X[overlap].mean(), Y[overlap].mean(), 0], H[overlap],
                               rcond=None)  # fmt: skip
    R = H - (coef[0] * (X - X[overlap].mean()) + coef[1] * (Y - Y[overlap].mean()) + coef[2])
    if smoothing_m > 0:  # normalised convolution: a Gaussian over the cells with heights
        have = np.isfinite(R)
        sig = smoothing_m / cell_m
        num = ndimage.gaussian_filter(np.where(have, R, 0.0), sig, mode="constant", truncate=3)
        den = ndimage.gaussian_filter(have.astype(float), sig, mode="constant", truncate=3)
        R = np.where(have, num / np.maximum(den, 1e-12), np.nan)
    gx = np.full_like(R, np.nan)
    gy = np.full_like(R, np.nan)
    gx[1:-1, :] = (R[2:, :] - R[:-2, :]) / (2.0 * cell_m)
    gy[:, 1:-1] = (R[:, 2:] - R[:, :-2]) / (2.0 * cell_m)
    use = overlap & np.isfinite(gx) & np.isfinite(gy)
    if use.sum() < min_cells:
        return {**zero, "registrability_area_m2": area}
    gx, gy = gx[use], gy[use]
    dx = X[use] - X[use].mean()
    dy = Y[use] - Y[use].mean()
    rho = float(np.sqrt(np.mean(dx**2 + dy**2)))
    g_yaw = (dx * gy - dy * gx) / rho
    F = np.column_stack([gx, gy, g_yaw])
    M = F.T @ F / F.shape[0]
    if np.trace(M) < _NO_RELIEF:
        return {**zero, "registrability_area_m2": area}
    Mtt, Mty, Myy = M[:2, :2], M[:2, 2], M[2, 2]
    yaw = float(Myy - Mty @ np.linalg.pinv(Mtt, rcond=1e-9, hermitian=True) @ Mty)
    return {
        "registrability": float(max(np.linalg.eigvalsh(M)[0], 0.0)),
        "registrability_xy": float(max(np.linalg.eigvalsh(Mtt)[0], 0.0)),
        "registrability_yaw": max(yaw, 0.0),
        "registrability_area_m2": area,
    }
