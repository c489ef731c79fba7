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
"""

from __future__ import annotations

import math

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
    M = query.shape[1]
    K = min(int(max_neighbours), N)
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
    M = query.shape[1]
    k = min(int(k), N)
    idx_out = torch.empty((B, M, k), dtype=torch.long, device=points.device)
    d2_out = torch.empty((B, M, k), dtype=points.dtype, device=points.device)
    step = _chunk(B, N)
    for s in range(0, M, step):
        d2 = squared_distances(query[:, s : s + step], points)
        vals, idx = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
        idx_out[:, s : s + step] = idx
        d2_out[:, s : s + step] = vals
    return idx_out, d2_out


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
