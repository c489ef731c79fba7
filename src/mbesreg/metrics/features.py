"""Feature-matching metrics: inlier ratio (IR) and feature match recall (FMR), reference notes 4.5.

A feature-based method's correspondences are the mutual nearest neighbours of its descriptors
(:func:`mutual_nearest_neighbours`; method adapters call it). They are scored against the
ground truth only: ``distance = ||T_gt p_src - p_ref||`` (3-D, metres). The transform a method
predicts plays no part.

* IR at a distance threshold d: fraction of correspondences with ``distance < d`` (strict).
* FMR at (d, tau): ``IR(d) > tau`` (strict, as in the code; the paper writes >=).
* The paper's numbers: ``ir = IR(2 m)`` (2 voxel sizes) and ``fmr = IR(2 m) > 0.05``.
* Sweeps, as the authors log them: IR and FMR (tau = 5 %) at ``IR_DISTANCES_M`` (0 .. 10 m by
  0.5 m) and FMR at 2 m for ``FMR_RATIOS`` (0 .. 0.20 by 0.01).
* No correspondences: IR 0 and no match (``fmr`` False) at every threshold.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mbesreg.geometry import apply_transform

__all__ = [
    "FMR_DISTANCE_M",
    "FMR_RATIO",
    "FMR_RATIOS",
    "IR_DISTANCES_M",
    "correspondence_distances",
    "feature_match_metrics",
    "feature_sweep_columns",
    "fmr_distance_column",
    "fmr_ratio_column",
    "ir_distance_column",
    "mutual_nearest_neighbours",
    "nearest_rows",
]

#: Inlier distance threshold of the paper's IR and FMR (metres).
FMR_DISTANCE_M = 2.0
#: Inlier-ratio threshold of the paper's FMR.
FMR_RATIO = 0.05
#: Distance thresholds of the IR / FMR sweep: 0, 0.5, ..., 10.0 m (21 values, exact in binary).
IR_DISTANCES_M: tuple[float, ...] = tuple(0.5 * k for k in range(21))
#: Inlier-ratio thresholds of the FMR sweep at 2 m: 0, 0.01, ..., 0.20 (21 values).
FMR_RATIOS: tuple[float, ...] = tuple(k / 100 for k in range(21))


def ir_distance_column(d: float) -> str:
    """Column name of the IR at distance ``d`` metres, e.g. ``ir_d0.5``."""
    return f"ir_d{d:.1f}"


def fmr_distance_column(d: float) -> str:
    """Column name of the FMR (ratio 5 %) at distance ``d`` metres, e.g. ``fmr_d2.0``."""
    return f"fmr_d{d:.1f}"


def fmr_ratio_column(tau: float) -> str:
    """Column name of the FMR at 2 m for ratio threshold ``tau``, e.g. ``fmr_tau0.05``."""
    return f"fmr_tau{tau:.2f}"


def feature_sweep_columns() -> list[str]:
    """All sweep column names, in table order: IR by distance, FMR by distance, FMR by ratio."""
    return (
        [ir_distance_column(d) for d in IR_DISTANCES_M]
        + [fmr_distance_column(d) for d in IR_DISTANCES_M]
        + [fmr_ratio_column(t) for t in FMR_RATIOS]
    )


def nearest_rows(
    queries: np.ndarray,
    data: np.ndarray,
    k: int = 1,
    chunk: int = 256,
    max_candidates: int = 1 << 18,
) -> np.ndarray:
    """``(N, min(k, M))`` indices of each query row's ``k`` nearest data rows (L2), nearest
    first, exact, by blocks of BLAS products; ties between equidistant rows go to the lowest
    index.

    The squared distances (up to the per-query constant ``|q|^2``, which the ranking
    ignores) are first computed in float32; every data row within twice float32's error
    bound of a query's k-th smallest float32 value is a candidate, so the k nearest in
    float64 are among them, and the candidates are ranked by their float64 sums of squared
    differences, about ``max_candidates`` at a time (near-identical descriptors make every
    row a candidate). With one candidate (k = 1) it is taken as it is. 7000 x 7000 32-D
    descriptors take ~0.15 s on one core; a k-d tree needs ~2 s in that dimension.
    """
    queries = np.asarray(queries, dtype=np.float64)
    data = np.asarray(data, dtype=np.float64)
    k = int(min(k, len(data)))
    out = np.empty((len(queries), max(k, 0)), dtype=np.int64)
    if k < 1 or len(queries) == 0:
        return out
    d_dim = queries.shape[1]
    n_data = (data * data).sum(axis=1)
    n_data32 = n_data.astype(np.float32)
    minus_2_data_t32 = (-2.0 * data.T).astype(np.float32)
    q_norm = np.sqrt((queries * queries).sum(axis=1))
    b_max = float(np.sqrt(n_data.max()))
    # |float32 - exact| <= (D + 2) u (|b|^2 + 2 |q| |b|), u = 2^-24; x 8 for safety
    tol = (8.0 * (d_dim + 2) * 2.0**-24) * (b_max * b_max + 2.0 * q_norm * b_max)
    for a in range(0, len(queries), chunk):
        q = queries[a : a + chunk]
        d = q.astype(np.float32) @ minus_2_data_t32
        d += n_data32
        if k == 1:
            best = np.argmin(d, axis=1)
            kth = d[np.arange(len(q)), best]
        else:
            kth = np.partition(d, k - 1, axis=1)[:, k - 1]
        near = d <= (kth + tol[a : a + chunk])[:, None]
        count = near.sum(axis=1)
        if k == 1:
            out[a : a + chunk, 0] = best
            rows = np.flatnonzero(count > 1)  # the others have their one candidate
        else:
            rows = np.arange(len(q))
        # rank the candidates in groups of rows holding about max_candidates of them
        group = (np.cumsum(count[rows]) - 1) // max_candidates
        for g in np.unique(group):
            sub = rows[group == g]
            r, c = np.nonzero(near[sub])
            diff = q[sub[r]]
            diff -= data[c]
            diff *= diff
            exact = diff.sum(axis=1)
            order = np.lexsort((c, exact, r))  # by row, then distance, then index
            start = np.concatenate([[0], np.cumsum(count[sub])[:-1]])
            out[a + sub] = c[order][start[:, None] + np.arange(k)]
    return out


def _distinct_rows(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, first)``: the distinct rows of ``f`` in order of first occurrence and the
    index of each one's first occurrence."""
    _, first = np.unique(f, axis=0, return_index=True)
    first = np.sort(first)
    return f[first], first


def mutual_nearest_neighbours(
    features_src: np.ndarray,
    features_ref: np.ndarray,
    *,
    workers: int = 1,
    chunk: int = 256,
    dedupe: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours in feature space (L2), the methods' correspondences.

    For each reference descriptor i, j is its nearest source descriptor; the pair is kept if i
    is in turn j's nearest reference descriptor (the authors' rule; no ratio test, no
    threshold). Exact brute force by blocks of matrix products, float32 first with a float64
    decision where float32 cannot separate candidates (7000 x 7000 32-D descriptors take
    ~0.15 s on one core; a k-d tree needs ~2 s in that dimension); ties between
    equidistant descriptors go to the lowest index. Low-dimensional inputs (D <= 4) use a
    k-d tree instead.

    Repeated descriptors (a voxel method gives every point of a voxel its voxel's
    descriptor: ~7000 points share ~1700 descriptors at 2 m) are matched once: among equal
    descriptors only the lowest-index point can be a nearest neighbour under that tie rule,
    so the mutual matches of the distinct descriptors, mapped to their first points, are
    the matches of the full arrays (about 15x less work for FCGF at 2 m).

    Args:
        features_src: (N, D) source descriptors (row k describes source point k).
        features_ref: (M, D) reference descriptors.
        workers: threads of the k-d tree path (scipy's ``workers``); the matrix products use
            the BLAS threads.
        chunk: rows per block of the brute-force path (memory: chunk x N float32; small
            blocks stay in cache and avoid the page faults of a large first block).
        dedupe: match repeated descriptors once (same result; ``False`` matches every row).

    Returns:
        ``(idx_src, idx_ref)``: int32 index arrays into the two clouds, ordered by ``idx_ref``.
    """
    f_src = np.asarray(features_src, dtype=np.float64)
    f_ref = np.asarray(features_ref, dtype=np.float64)
    if f_src.ndim != 2 or f_ref.ndim != 2 or f_src.shape[1] != f_ref.shape[1]:
        raise ValueError(f"features must be (N, D) and (M, D), got {f_src.shape}, {f_ref.shape}")
    if len(f_src) == 0 or len(f_ref) == 0:
        empty = np.empty(0, dtype=np.int32)
        return empty, empty
    if not (np.isfinite(f_src).all() and np.isfinite(f_ref).all()):
        raise ValueError("features hold non-finite values")
    if dedupe:
        u_src, first_src = _distinct_rows(f_src)
        u_ref, first_ref = _distinct_rows(f_ref)
        if len(u_src) < len(f_src) or len(u_ref) < len(f_ref):
            cs, cr = mutual_nearest_neighbours(
                u_src, u_ref, workers=workers, chunk=chunk, dedupe=False
            )
            # first occurrences are increasing in class order: still ordered by idx_ref
            return first_src[cs].astype(np.int32), first_ref[cr].astype(np.int32)
    if f_src.shape[1] <= 4:
        _, j_of_i = cKDTree(f_src).query(f_ref, k=1, workers=workers)
        _, i_of_j = cKDTree(f_ref).query(f_src, k=1, workers=workers)
    else:
        j_of_i = nearest_rows(f_ref, f_src, 1, chunk)[:, 0]
        i_of_j = nearest_rows(f_src, f_ref, 1, chunk)[:, 0]
    idx_ref = np.flatnonzero(i_of_j[j_of_i] == np.arange(len(f_ref)))
    return j_of_i[idx_ref].astype(np.int32), idx_ref.astype(np.int32)


def correspondence_distances(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    corr_src: np.ndarray,
    corr_ref: np.ndarray,
    T_ref_src_gt: np.ndarray,
) -> np.ndarray:
    """3-D distances ``||T_gt p_src[corr_src] - p_ref[corr_ref]||`` in metres."""
    cs = np.asarray(corr_src, dtype=np.int64).reshape(-1)
    cr = np.asarray(corr_ref, dtype=np.int64).reshape(-1)
    if cs.shape != cr.shape:
        raise ValueError(f"corr_src and corr_ref differ in length: {cs.shape} vs {cr.shape}")
    src = np.asarray(points_src)
    ref = np.asarray(points_ref, dtype=np.float64)
    if len(cs) and (cs.min() < 0 or cs.max() >= len(src) or cr.min() < 0 or cr.max() >= len(ref)):
        raise IndexError("a correspondence index is out of range")
    d = apply_transform(T_ref_src_gt, src[cs]) - ref[cr]
    return np.linalg.norm(d, axis=1)


def feature_match_metrics(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    corr_src: np.ndarray,
    corr_ref: np.ndarray,
    T_ref_src_gt: np.ndarray,
    *,
    distance_scale: float = 1.0,
) -> dict:
    """IR, FMR and their sweeps for one pair's feature correspondences.

    Args:
        points_src, points_ref: (N, 3) and (M, 3) clouds in the pair frame (metres).
        corr_src, corr_ref: equal-length integer index arrays, correspondence k pairs
            ``points_src[corr_src[k]]`` with ``points_ref[corr_ref[k]]``.
        T_ref_src_gt: the ground truth.
        distance_scale: multiplies every distance threshold (2 m, the sweep's 0..10 m), for
            surveys at another scale than DotsonEast's (e.g. 0.1 for a 10 m deep survey
            voxelised at 0.1 m). Column names keep the nominal (unscaled) distances.

    Returns:
        dict with ``n_corr`` (int), ``ir`` (fraction with distance < 2 m), ``fmr`` (bool,
        ``ir > 0.05``), and the sweep entries ``ir_d{d:.1f}`` (float), ``fmr_d{d:.1f}`` (bool,
        ratio 5 %) for d in ``IR_DISTANCES_M`` and ``fmr_tau{tau:.2f}`` (bool, at 2 m) for tau
        in ``FMR_RATIOS``. No correspondences give IR 0 and False everywhere.
    """
    dist = correspondence_distances(points_src, points_ref, corr_src, corr_ref, T_ref_src_gt)
    n = len(dist)
    d_thr = np.asarray(IR_DISTANCES_M) * distance_scale
    if n:
        # count / n, as numpy's mean of a boolean array gives.
        ir_at = (dist[None, :] < d_thr[:, None]).sum(axis=1) / n
    else:
        ir_at = np.zeros(len(d_thr))
    ir = float(np.count_nonzero(dist < FMR_DISTANCE_M * distance_scale) / n) if n else 0.0
    out: dict = {"n_corr": n, "ir": ir, "fmr": bool(ir > FMR_RATIO)}
    for d, v in zip(IR_DISTANCES_M, ir_at, strict=True):
        out[ir_distance_column(d)] = float(v)
    for d, v in zip(IR_DISTANCES_M, ir_at, strict=True):
        out[fmr_distance_column(d)] = bool(v > FMR_RATIO)
    for tau in FMR_RATIOS:
        out[fmr_ratio_column(tau)] = bool(ir > tau)
    return out
