"""Point-cloud operators of BathyNN in plain torch (CPU and CUDA, no compiled extensions).

BathyNN works on clouds of one fixed size (``SIZE_SUBMAP`` points each), so every operator
takes **dense batched** tensors: points ``(B, N, 3)``, features ``(B, N, C)``, queries
``(B, M, 3)``; the cloud of batch item ``b`` only ever sees the points of item ``b``. They
replace ``torch_cluster.fps``, ``torch_cluster.radius``, ``torch_cluster.knn``,
``torch_geometric.nn.knn_interpolate`` and ``global_max_pool`` as the authors' fork used them:

* :func:`farthest_point_sampling`: torch-cluster's algorithm. Start at index 0
  (``random_start=False``) or at a uniformly drawn index per item (``random_start=True``,
  torch-cluster's default, drawn from ``generator``); then repeatedly take the point whose
  squared distance to the chosen set is largest (ties: the lowest index, ``argmax``). One
  Python iteration per *sample*, vectorised over the batch and the points.
  :func:`fps_count` is torch-cluster's number of samples, ``ceil(N * ratio)`` in float32.
* :func:`radius_neighbours`: the points within ``r`` (``d^2 <= r^2``) of each query, at most
  ``max_neighbours`` of them. **Which are kept when more lie within r:** with
  ``order="index"`` (default) the ones of lowest point index, which is what torch-cluster's
  CUDA kernel returns (it scans the points in index order and stops at the cap; the fork
  trained and tested on a GPU, and the MBES clouds are shuffled, so this is a random subset
  of the ball); with ``order="nearest"`` the nearest ones (ties: lowest index). The CPU
  kernel of torch-cluster keeps the first found by its k-d tree, an implementation-defined
  order that is not reproduced.
* :func:`knn`: the ``k`` nearest points of each query (ascending distance; exact).
* :func:`knn_interpolate`: PyG's feature propagation, the inverse-squared-distance weighted
  mean of the ``k`` nearest source features, weights ``1 / max(d^2, 1e-16)``.
* :func:`global_max_pool`: the per-item maximum over the points.

Distances are computed as explicit coordinate differences (no ``|a|^2 + |b|^2 - 2ab``
expansion), in chunks of queries so that memory stays bounded. The radius search looks only
at the points within ``r`` of each query along the coordinate axis of largest extent
(points sorted by it once, windows found by ``searchsorted``; for a swath the across-track
axis), a superset of the ball, so the result is the brute-force one.

On CPU tensors (no gradient flows through any of these) the three searches run in numpy
instead, with the same float32 arithmetic and so the same results, bit for bit (the tests
compare both): farthest-point sampling on coordinate-major arrays (a third of the per-sample
calls); the radius search (``order="index"``) over bins of width ``(r + pad) / 2`` along
the axis of largest extent, queries grouped by bin, each group's candidates (its bin and
two on either side) in index order, so that the kept neighbours are the first
``max_neighbours`` inside the ball (a running count) instead of a ``topk``; the k-nearest
search from a scipy ``cKDTree`` (``k + 8`` candidates in float64, re-ranked in float32;
a query whose ranking the candidates cannot settle, a tie or a float32 distance too
close to the candidates' farthest, is searched by brute force as on other devices).
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = [
    "farthest_point_sampling",
    "fps_count",
    "gather_points",
    "global_max_pool",
    "knn",
    "knn_interpolate",
    "radius_neighbours",
    "squared_distances",
]

#: Elements of one (B, m, N) distance block (chunking of the queries).
_CHUNK_ELEMENTS = 1 << 22


def fps_count(n_points: int, ratio: float) -> int:
    """Number of samples torch-cluster's ``fps`` draws: ``ceil(n * ratio)`` in float32."""
    t = torch.tensor(float(n_points), dtype=torch.float32) * torch.tensor(
        float(ratio), dtype=torch.float32
    )
    return int(torch.ceil(t).item())


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of ``x`` (B, N, C) at ``idx`` (B, ...) int64: (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


@torch.no_grad()
def squared_distances(query: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(B, M, N) squared Euclidean distances between ``query`` (B, M, D) and ``points``
    (B, N, D), summed coordinate by coordinate (no gradient)."""
    d2 = (query[..., 0:1] - points[..., 0].unsqueeze(1)).square_()
    for i in range(1, query.shape[-1]):
        d2.add_((query[..., i : i + 1] - points[..., i].unsqueeze(1)).square_())
    return d2


def _chunk(B: int, N: int) -> int:
    return max(1, _CHUNK_ELEMENTS // max(1, B * N))


@torch.no_grad()
def farthest_point_sampling(
    pos: torch.Tensor,
    n_samples: int,
    *,
    random_start: bool = False,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Farthest-point sampling of ``n_samples`` indices per item of ``pos`` (B, N, D).

    Returns (B, n_samples) int64 indices in selection order (the start point first).
    ``random_start`` draws the start index of each item uniformly from ``generator`` (a CPU
    ``torch.Generator``; the default generator when None), else it starts at index 0.
    """
    if pos.dim() != 3:
        raise ValueError(f"pos must be (B, N, D), got {tuple(pos.shape)}")
    B, N, _ = pos.shape
    n_samples = int(n_samples)
    if n_samples < 1 or n_samples > N:
        raise ValueError(f"farthest-point sampling of {n_samples} from {N} points")
    if random_start:
        start = torch.randint(0, N, (B,), generator=generator).to(pos.device)
    else:
        start = torch.zeros(B, dtype=torch.long, device=pos.device)
    if pos.device.type == "cpu":
        p = pos.detach().numpy()
        return torch.from_numpy(
            np.stack([_fps_numpy(p[b], n_samples, int(start[b])) for b in range(B)])
        )
    return _fps_torch(pos, n_samples, start)


@torch.no_grad()
def _fps_torch(pos: torch.Tensor, n_samples: int, start: torch.Tensor) -> torch.Tensor:
    """:func:`farthest_point_sampling` from the start indices ``start`` (B,), in torch."""
    B = pos.shape[0]
    out = torch.empty((B, n_samples), dtype=torch.long, device=pos.device)
    out[:, 0] = start
    rows = torch.arange(B, device=pos.device)
    last = pos[rows, start]
    dist = (pos - last.unsqueeze(1)).square().sum(-1)
    for i in range(1, n_samples):
        nxt = dist.argmax(dim=1)
        out[:, i] = nxt
        d_new = (pos - pos[rows, nxt].unsqueeze(1)).square().sum(-1)
        dist = torch.minimum(dist, d_new)
    return out


def _fps_numpy(p: np.ndarray, n_samples: int, start: int) -> np.ndarray:
    """:func:`farthest_point_sampling` of one (N, D) cloud from ``start``, in numpy: the
    torch loop's float32 operations ((dx^2 + dy^2) + dz^2, minimum, first argmax)."""
    pt = np.ascontiguousarray(p.T)  # (D, N)
    out = np.empty(n_samples, dtype=np.int64)
    out[0] = start
    d = pt - pt[:, start : start + 1]
    np.multiply(d, d, out=d)
    dist = d[0].copy()
    for i in range(1, len(pt)):
        dist += d[i]
    new = np.empty_like(dist)
    for j in range(1, n_samples):
        nxt = int(dist.argmax())
        out[j] = nxt
        np.subtract(pt, pt[:, nxt : nxt + 1], out=d)
        np.multiply(d, d, out=d)
        np.add(d[0], d[1], out=new)
        for i in range(2, len(pt)):
            new += d[i]
        np.minimum(dist, new, out=dist)
    return out


def _radius_index_numpy(points: np.ndarray, query: np.ndarray, r: float, K: int):
    """:func:`radius_neighbours` with ``order="index"`` of one cloud, in numpy: ``(idx,
    valid)`` (M, K). Bins of width ``(r + pad) / 2`` along the axis of largest extent; each
    group of queries of one bin tests the points of its bin and the two on either side (a
    superset of the ball), taken in index order."""
    N, D = points.shape
    M = len(query)
    idx = np.zeros((M, K), dtype=np.int64)
    valid = np.zeros((M, K), dtype=bool)
    if N == 0 or M == 0 or K == 0:
        return idx, valid
    axis = int((points.max(axis=0) - points.min(axis=0)).argmax())
    width = (float(r) * (1.0 + 1e-5) + 1e-6) / 2.0
    x0 = float(points[:, axis].min())
    p_bin = np.floor((points[:, axis].astype(np.float64) - x0) / width).astype(np.int64)
    q_bin = np.floor((query[:, axis].astype(np.float64) - x0) / width).astype(np.int64)
    n_bins = int(p_bin.max()) + 1
    by_bin = np.argsort(p_bin, kind="stable")
    starts = np.searchsorted(p_bin[by_bin], np.arange(n_bins + 1))
    cols = [np.ascontiguousarray(points[:, i]) for i in range(D)]
    r2 = float(r) * float(r)
    q_order = np.argsort(q_bin, kind="stable")
    bins, first = np.unique(q_bin[q_order], return_index=True)
    ends = np.append(first[1:], M)
    for b, a, e in zip(bins.tolist(), first.tolist(), ends.tolist(), strict=True):
        lo, hi = max(b - 2, 0), min(b + 2, n_bins - 1)
        if lo > hi:
            continue
        cand = np.sort(by_bin[starts[lo] : starts[hi + 1]])
        q = query[q_order[a:e]]
        d2 = q[:, 0:1] - cols[0][cand]
        np.multiply(d2, d2, out=d2)
        for i in range(1, D):
            t = q[:, i : i + 1] - cols[i][cand]
            np.multiply(t, t, out=t)
            d2 += t
        inside = d2 <= r2
        rank = np.cumsum(inside, axis=1)
        rows, cs = np.nonzero(inside & (rank <= K))
        out_rows, slots = q_order[a:e][rows], rank[rows, cs] - 1
        idx[out_rows, slots] = cand[cs]
        valid[out_rows, slots] = True
    return idx, valid


@torch.no_grad()
def radius_neighbours(
    points: torch.Tensor,
    query: torch.Tensor,
    r: float,
    max_neighbours: int,
    *,
    order: str = "index",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Neighbours within ``r`` of each query, at most ``max_neighbours`` (see module doc).

    ``points`` (B, N, D), ``query`` (B, M, D). Returns ``(idx, valid)``, both
    (B, M, K) with ``K = min(max_neighbours, N)``: ``idx`` int64 point indices (0 where not
    valid), ``valid`` bool. With ``order="index"`` the kept neighbours are listed by point
    index, with ``order="nearest"`` by distance.
    """
    if order not in ("index", "nearest"):
        raise ValueError(f"unknown neighbour order {order!r} (index, nearest)")
    B, N, _ = points.shape
    K = min(int(max_neighbours), N)
    if order == "index" and points.device.type == "cpu":
        p, q = points.detach().numpy(), query.detach().numpy()
        out = [_radius_index_numpy(p[b], q[b], r, K) for b in range(B)]
        return (torch.from_numpy(np.stack([o[0] for o in out])),
                torch.from_numpy(np.stack([o[1] for o in out])))  # fmt: skip
    return _radius_torch(points, query, r, K, order)


@torch.no_grad()
def _radius_torch(points, query, r, K, order):
    """:func:`radius_neighbours` in torch (any device), ``K`` columns."""
    B, N, _ = points.shape
    M = query.shape[1]
    r2 = float(r) * float(r)
    idx_out = torch.zeros((B, M, K), dtype=torch.long, device=points.device)
    valid_out = torch.zeros((B, M, K), dtype=torch.bool, device=points.device)
    # candidates: the points within r along the axis of largest extent (sorted by it once),
    # a superset of the ball; a swath's long (across-track) axis gives the narrowest windows
    if N and M:
        extent = points.amax(dim=1) - points.amin(dim=1)  # (B, D)
        axis = int(extent.amax(dim=0).argmax().item())
    else:
        axis = 0
    xs, by_x = torch.sort(points[..., axis].contiguous(), dim=1)
    sorted_pts = gather_points(points, by_x)
    pad = float(r) * (1.0 + 1e-5) + 1e-6
    step = _chunk(B, N)
    for s in range(0, M, step):
        q = query[:, s : s + step]
        m = q.shape[1]
        lo = torch.searchsorted(xs, (q[..., axis] - pad).contiguous())
        hi = torch.searchsorted(xs, (q[..., axis] + pad).contiguous(), right=True)
        W = int((hi - lo).max().item()) if m else 0
        if W == 0:
            continue
        slot = lo.unsqueeze(-1) + torch.arange(W, device=points.device)
        in_window = slot < hi.unsqueeze(-1)
        slot = slot.clamp(max=N - 1)
        cand = gather_points(sorted_pts, slot)  # (B, m, W, D)
        d2 = (q[..., 0:1] - cand[..., 0]).square_()
        for i in range(1, q.shape[-1]):
            d2.add_((q[..., i : i + 1] - cand[..., i]).square_())
        inside = in_window & (d2 <= r2)
        orig = torch.gather(by_x, 1, slot.reshape(B, -1)).reshape(B, m, W)
        k = min(K, W)
        if order == "index":
            key = torch.where(inside, orig, N)
            vals, _ = torch.topk(key, k, dim=-1, largest=False, sorted=True)
            valid = vals < N
            idx = torch.where(valid, vals, 0)
        else:
            key = torch.where(inside, d2, torch.full_like(d2, math.inf))
            vals, pos = torch.topk(key, k, dim=-1, largest=False, sorted=True)
            valid = torch.isfinite(vals)
            idx = torch.where(valid, torch.gather(orig, -1, pos), 0)
        idx_out[:, s : s + step, :k] = idx
        valid_out[:, s : s + step, :k] = valid
    return idx_out, valid_out


@torch.no_grad()
def knn(points: torch.Tensor, query: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest ``points`` (B, N, D) of each ``query`` (B, M, D).

    Returns ``(idx, d2)``, (B, M, min(k, N)) int64 indices and squared distances, nearest
    first.
    """
    B, N, _ = points.shape
    k = min(int(k), N)
    if points.device.type == "cpu" and k > 0 and N > _KNN_CANDIDATES:
        p, q = points.detach().numpy(), query.detach().numpy()
        out = [_knn_numpy(p[b], q[b], k) for b in range(B)]
        idx_out = torch.from_numpy(np.stack([o[0] for o in out]))
        d2_out = torch.from_numpy(np.stack([o[1] for o in out]))
        for b, (_, _, redo) in enumerate(out):  # rows the candidates cannot settle
            if redo.any():
                rows = torch.from_numpy(np.flatnonzero(redo))
                i, d = _knn_torch(points[b : b + 1], query[b : b + 1, rows], k)
                idx_out[b, rows], d2_out[b, rows] = i[0], d[0]
        return idx_out, d2_out
    return _knn_torch(points, query, k)


#: Extra k-d tree candidates of the CPU k-nearest search.
_KNN_CANDIDATES = 8


def _knn_torch(points, query, k):
    B, N, _ = points.shape
    M = query.shape[1]
    idx_out = torch.empty((B, M, k), dtype=torch.long, device=points.device)
    d2_out = torch.empty((B, M, k), dtype=points.dtype, device=points.device)
    step = _chunk(B, N)
    for s in range(0, M, step):
        d2 = squared_distances(query[:, s : s + step], points)
        vals, idx = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
        idx_out[:, s : s + step] = idx
        d2_out[:, s : s + step] = vals
    return idx_out, d2_out


def _knn_numpy(points: np.ndarray, query: np.ndarray, k: int):
    """``(idx, d2, redo)`` of :func:`knn` for one cloud from a k-d tree's ``k + 8`` nearest
    candidates (float64), ranked by their float32 squared distances as ``squared_distances``
    computes them. ``redo`` marks the rows to search by brute force: a tie among the first
    ``k + 1`` ranked candidates (``topk``'s order of ties is its own), or a ``k``-th
    distance within 1e-5 (relative) of the farthest candidate's (a point outside the
    candidates could then rank among the first ``k``; float32 distances are within 1e-6 of
    the exact ones)."""
    from scipy.spatial import cKDTree

    N, D = points.shape
    kk = min(N, k + _KNN_CANDIDATES)
    _, cand = cKDTree(points).query(query, k=kk)
    cand = np.asarray(cand, dtype=np.int64).reshape(len(query), kk)
    d2 = query[:, 0:1] - points[cand, 0]
    np.multiply(d2, d2, out=d2)
    for i in range(1, D):
        t = query[:, i : i + 1] - points[cand, i]
        np.multiply(t, t, out=t)
        d2 += t
    order = np.argsort(d2, axis=1, kind="stable")
    sd = np.take_along_axis(d2, order, axis=1)
    redo = (np.diff(sd[:, : k + 1], axis=1) == 0).any(axis=1)
    if kk < N:
        redo |= sd[:, k - 1] >= sd[:, -1] * (1.0 - 1e-5)
    idx = np.take_along_axis(cand, order[:, :k], axis=1)
    return idx, np.ascontiguousarray(sd[:, :k]), redo


def knn_interpolate(
    x: torch.Tensor, pos_x: torch.Tensor, pos_y: torch.Tensor, k: int = 3
) -> torch.Tensor:
    """Features ``x`` (B, N, C) at ``pos_x`` (B, N, D) interpolated onto ``pos_y`` (B, M, D).

    Weighted mean of the ``k`` nearest, weights ``1 / max(d^2, 1e-16)`` (PyG's
    ``knn_interpolate``; the weights carry no gradient). Returns (B, M, C).
    """
    idx, d2 = knn(pos_x, pos_y, k)
    w = 1.0 / torch.clamp(d2, min=1e-16)
    feats = gather_points(x, idx)
    return (feats * w.unsqueeze(-1)).sum(2) / w.sum(2, keepdim=True)


def global_max_pool(x: torch.Tensor) -> torch.Tensor:
    """Per-item maximum of ``x`` (B, N, C) over its N points: (B, C)."""
    return x.max(dim=1).values
