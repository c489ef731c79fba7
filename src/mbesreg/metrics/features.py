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
    "MUTUAL_NN_SEARCHES",
    "correspondence_distances",
    "feature_match_metrics",
    "feature_sweep_columns",
    "fmr_distance_column",
    "fmr_ratio_column",
    "ir_distance_column",
    "mutual_nearest_neighbours",
    "nearest_rows",
    "nearest_rows_torch",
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


def nearest_rows_torch(queries, data, chunk: int = 2048):
    """Index of the nearest ``data`` row (L2) of every ``queries`` row: torch tensors (on
    any device, of one dtype) in, an (N,) int64 tensor out.

    Chunked ``torch.cdist`` in the tensors' dtype (float32 for the learned methods'
    descriptors; ties go to the lowest index of the distances as cdist rounds them).
    """
    import torch

    out = []
    for start in range(0, queries.shape[0], chunk):
        d = torch.cdist(queries[start : start + chunk], data)
        out.append(d.argmin(dim=1))
    if not out:
        return torch.zeros(0, dtype=torch.int64, device=queries.device)
    return torch.cat(out)


def _distinct_rows(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, first)``: the distinct rows of ``f`` in order of first occurrence and the
    index of each one's first occurrence."""
    _, first = np.unique(f, axis=0, return_index=True)
    first = np.sort(first)
    return f[first], first


#: The searches of :func:`mutual_nearest_neighbours`.
MUTUAL_NN_SEARCHES = ("auto", "brute", "kdtree", "torch")


def _nearest_both_ways(f_src, f_ref, search: str, similarity: str, workers: int, chunk):
    """``(ref row of each source row, source row of each ref row)``, int arrays."""
    if search == "kdtree":
        _, nn_rs = cKDTree(f_src).query(f_ref, k=1, workers=workers)
        _, nn_sr = cKDTree(f_ref).query(f_src, k=1, workers=workers)
        return nn_sr, nn_rs
    if search == "brute":
        nn_rs = nearest_rows(f_ref, f_src, 1, chunk or 256)[:, 0]
        nn_sr = nearest_rows(f_src, f_ref, 1, chunk or 256)[:, 0]
        return nn_sr, nn_rs
    import torch

    if similarity == "dot":  # one product in the input dtype, its best along both axes
        s = (
            torch.from_numpy(np.ascontiguousarray(f_src))
            @ torch.from_numpy(np.ascontiguousarray(f_ref)).T
        )
        return s.argmax(dim=1).numpy(), s.argmax(dim=0).numpy()
    fs = torch.from_numpy(np.ascontiguousarray(f_src, dtype=np.float32))
    fr = torch.from_numpy(np.ascontiguousarray(f_ref, dtype=np.float32))
    return nearest_rows_torch(fs, fr, chunk or 2048).numpy(), (
        nearest_rows_torch(fr, fs, chunk or 2048).numpy()
    )


def mutual_nearest_neighbours(
    features_src: np.ndarray,
    features_ref: np.ndarray,
    *,
    search: str = "auto",
    similarity: str = "l2",
    order: str = "ref",
    dedupe: bool = True,
    workers: int = 1,
    chunk: int | None = None,
    index_dtype=np.int32,
) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours in descriptor space: the methods' correspondences, and
    the one search every mutual match in the package goes through.

    For each reference descriptor i, j is its nearest source descriptor; the pair is kept if i
    is in turn j's nearest reference descriptor (the authors' rule; no ratio test, no
    threshold). Every pair is one source row matched with one reference row, each in at
    most one pair.

    Searches (``search``):

    * ``"brute"``: exact, by blocks of matrix products, float32 first with a float64
      decision where float32 cannot separate candidates (:func:`nearest_rows`; 7000 x 7000
      32-D descriptors take ~0.15 s on one core; a k-d tree needs ~2 s in that dimension);
      ties between equidistant descriptors go to the lowest index;
    * ``"kdtree"``: scipy's k-d tree in float64 (``workers`` threads), which breaks ties its
      own way;
    * ``"auto"`` (default): ``"kdtree"`` for D <= 4, else ``"brute"``;
    * ``"torch"``: float32 torch on the CPU (:func:`nearest_rows_torch`, chunked ``cdist``,
      ties to the lowest index as float32 rounds the distances; what the training's
      validation uses), or with ``similarity="dot"`` the largest inner product (one matrix
      product in the input dtype, unit descriptors' cosine similarity, HeightNet's). No
      finiteness check.

    Repeated descriptors (a voxel method gives every point of a voxel its voxel's
    descriptor: ~7000 points share ~1700 descriptors at 2 m) are matched once with
    ``dedupe`` (the default): among equal descriptors only the lowest-index point can be a
    nearest neighbour under the brute-force tie rule, so the mutual matches of the distinct
    descriptors, mapped to their first points, are the matches of the full arrays (about
    15x less work for FCGF at 2 m; the other searches' ties may fall otherwise).

    Args:
        features_src: (N, D) source descriptors (row k describes source point k).
        features_ref: (M, D) reference descriptors.
        search: ``"auto"``, ``"brute"``, ``"kdtree"`` or ``"torch"`` (above).
        similarity: ``"l2"`` (Euclidean distance) or ``"dot"`` (largest inner product;
            ``search="torch"`` only).
        order: ``"ref"`` (pairs by increasing reference index) or ``"src"`` (by source).
        dedupe: match repeated descriptors once (``False`` matches every row).
        workers: threads of the k-d tree (scipy's ``workers``); the matrix products use
            the BLAS / torch threads.
        chunk: rows per block (None: 256 for ``"brute"``, whose memory is chunk x N float32
            and whose small blocks stay in cache; 2048 for torch's ``cdist``).
        index_dtype: dtype of the returned indices.

    Returns:
        ``(idx_src, idx_ref)``: index arrays into the two clouds (``index_dtype``), ordered
        by ``order``.
    """
    if search not in MUTUAL_NN_SEARCHES:
        raise ValueError(f"search must be one of {MUTUAL_NN_SEARCHES}, got {search!r}")
    if similarity not in ("l2", "dot") or (similarity == "dot" and search != "torch"):
        raise ValueError(
            f"similarity must be 'l2', or 'dot' with search 'torch', got {similarity!r}"
        )
    if order not in ("ref", "src"):
        raise ValueError(f"order must be 'ref' or 'src', got {order!r}")
    f_src, f_ref = np.asarray(features_src), np.asarray(features_ref)
    if search != "torch":
        f_src, f_ref = f_src.astype(np.float64, copy=False), f_ref.astype(np.float64, copy=False)
    if f_src.ndim != 2 or f_ref.ndim != 2 or f_src.shape[1] != f_ref.shape[1]:
        raise ValueError(f"features must be (N, D) and (M, D), got {f_src.shape}, {f_ref.shape}")
    if len(f_src) == 0 or len(f_ref) == 0:
        empty = np.empty(0, dtype=index_dtype)
        return empty, empty
    if search != "torch" and not (np.isfinite(f_src).all() and np.isfinite(f_ref).all()):
        raise ValueError("features hold non-finite values")
    kw = {"search": search, "similarity": similarity, "order": order, "workers": workers,
          "chunk": chunk, "index_dtype": index_dtype}  # fmt: skip
    if dedupe:
        u_src, first_src = _distinct_rows(f_src)
        u_ref, first_ref = _distinct_rows(f_ref)
        if len(u_src) < len(f_src) or len(u_ref) < len(f_ref):
            cs, cr = mutual_nearest_neighbours(u_src, u_ref, dedupe=False, **kw)
            # first occurrences are increasing in class order: the order is kept
            return first_src[cs].astype(index_dtype), first_ref[cr].astype(index_dtype)
    if search == "auto":
        search = "kdtree" if f_src.shape[1] <= 4 else "brute"
    nn_sr, nn_rs = _nearest_both_ways(f_src, f_ref, search, similarity, workers, chunk)
    if order == "ref":
        idx_ref = np.flatnonzero(nn_sr[nn_rs] == np.arange(len(f_ref)))
        return nn_rs[idx_ref].astype(index_dtype), idx_ref.astype(index_dtype)
    idx_src = np.flatnonzero(nn_rs[nn_sr] == np.arange(len(f_src)))
    return idx_src.astype(index_dtype), nn_sr[idx_src].astype(index_dtype)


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
