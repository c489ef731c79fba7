"""Point operations of KPConv networks (Predator's collate), in numpy + scipy.

* :func:`grid_subsample`: one point per occupied cell of a cubic grid of side ``dl``, the
  barycentre of the cell's points (KPConv's ``grid_subsampling``, barycentre method; cells
  are ``floor(p / dl)``, output rows ordered by cell index);
* :func:`radius_neighbors`: for every query, the indices of the support points closer than
  ``radius``, nearest first, in a padded (Nq, H) int64 matrix whose missing entries hold the
  *shadow* index ``len(supports)`` (KPConv's ``batch_query``); at most ``max_neighbors``
  columns (the nearest ones are kept), ``H`` = the largest count found;
* :func:`collate`: the per-layer inputs of a KPFCNN for a stack of clouds (here: source
  then reference): points, neighbours, pools and upsamples of every layer, with
  neighbourhoods restricted to each cloud and indices into the stacked arrays;
* :func:`calibrate_neighbors`: the neighbour caps (Predator's ``calibrate_neighbors``: the
  count below which ``keep_ratio`` of the neighbourhoods fall, per layer).

The KPConv C++ wrappers are not needed: scipy's ``cKDTree.query(k, distance_upper_bound)``
returns exactly the capped, distance-sorted, shadow-padded matrix. (open3d-cpu 0.20's
``open3d.ml.torch`` ops load against torch 2.13 here, but a k-d tree keeps the collate free
of a second binary dependency and runs on any torch build.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree

__all__ = [
    "Batch",
    "calibrate_neighbors",
    "collate",
    "grid_subsample",
    "radius_neighbors",
]


def grid_subsample(points: np.ndarray, dl: float) -> np.ndarray:
    """Barycentres of the points in each occupied cell ``floor(p / dl)``, (M, 3) float64.

    Rows are ordered by cell index (lexicographic x, y, z), so the result is deterministic.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 3))
    cells = np.floor(p / float(dl)).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, p)
    return sums / counts[:, None]


def radius_neighbors(
    queries: np.ndarray,
    supports: np.ndarray,
    radius: float,
    max_neighbors: int | None = None,
) -> np.ndarray:
    """Padded neighbour matrix (Nq, H) int64: support rows with distance < ``radius``.

    Each row lists its neighbours nearest first, then the shadow index ``len(supports)``.
    ``H`` is the largest neighbour count, capped at ``max_neighbors`` (None or <= 0: no
    cap; the nearest neighbours are the ones kept). At least one column.
    """
    q = np.asarray(queries, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(supports, dtype=np.float64).reshape(-1, 3)
    n_s = len(s)
    if len(q) == 0 or n_s == 0:
        return np.full((len(q), 1), n_s, dtype=np.int64)
    tree = cKDTree(s)
    if max_neighbors is None or max_neighbors <= 0:
        k = int(tree.query_ball_point(q, r=float(radius), return_length=True).max())
    else:
        k = int(max_neighbors)
    k = max(1, min(k, n_s))
    _, idx = tree.query(q, k=k, distance_upper_bound=float(radius))
    idx = np.asarray(idx, dtype=np.int64).reshape(len(q), k)
    # cKDTree pads missing neighbours with n_s: KPConv's shadow index
    width = max(1, int((idx < n_s).sum(axis=1).max()))
    return np.ascontiguousarray(idx[:, :width])


def _stacked_neighbors(queries, supports, radius, max_neighbors):
    """Neighbours of stacked clouds (cloud b's queries in cloud b's supports only)."""
    total = sum(len(s) for s in supports)
    mats, offset = [], 0
    for q, s in zip(queries, supports, strict=True):
        m = radius_neighbors(q, s, radius, max_neighbors)
        mats.append(np.where(m < len(s), m + offset, total))
        offset += len(s)
    width = max(m.shape[1] for m in mats)
    out = np.full((sum(len(m) for m in mats), width), total, dtype=np.int64)
    row = 0
    for m in mats:
        out[row : row + len(m), : m.shape[1]] = m
        row += len(m)
    return out


class Batch(dict):
    """The network input of one stacked batch (a dict with attribute access).

    Keys: ``points`` (list over layers of (N_l, 3) float32 tensors), ``neighbors``,
    ``pools``, ``upsamples`` (lists of int64 index matrices), ``lengths`` (list over layers
    of per-cloud point counts, python ints), ``features`` ((N_0, 1) float32 ones).
    """

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError as e:
            raise AttributeError(name) from e

    def to(self, device) -> Batch:
        out = Batch(self)
        for key in ("points", "neighbors", "pools", "upsamples"):
            out[key] = [t.to(device) for t in self[key]]
        out["features"] = self["features"].to(device)
        return out


def collate(
    clouds: Sequence[np.ndarray],
    *,
    num_layers: int = 4,
    first_subsampling_dl: float = 1.0,
    conv_radius: float = 4.25,
    neighbor_limits: Sequence[int | None] | None = None,
    nearest_upsamples: bool = False,
) -> Batch:
    """Per-layer KPFCNN inputs for stacked clouds (Predator: ``[src, ref]``).

    Layer 0 holds the clouds as given (the MBES data are already 1 m voxels); layer
    ``l > 0`` is :func:`grid_subsample` of layer ``l - 1`` at ``2**l * first_subsampling_dl``.
    At layer ``l`` (radius ``r = conv_radius * 2**l * first_subsampling_dl``, cap
    ``neighbor_limits[l]``):

    * ``neighbors[l]``: layer-l points in layer-l points within ``r``;
    * ``pools[l]`` (l < last): layer-(l+1) points in layer-l points within ``r``;
    * ``upsamples[l]`` (l < last): layer-l points in layer-(l+1) points within ``2 r``.

    ``nearest_upsamples`` keeps one column of ``upsamples`` (the nearest point, column 0 of
    the full matrix: all the network reads, at a fraction of the search).
    The last layer gets (0, 1) pools / upsamples. Indices are into the stacked arrays of the
    layer (source rows first), shadow = the stacked length of the support layer.
    """
    layer_pts = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in clouds]
    limits = list(neighbor_limits) if neighbor_limits is not None else [None] * num_layers
    if len(limits) != num_layers:
        raise ValueError(f"neighbor_limits needs {num_layers} entries, got {len(limits)}")
    points, neighbors, pools, upsamples, lengths = [], [], [], [], []
    r = float(conv_radius) * float(first_subsampling_dl)
    empty = torch.zeros((0, 1), dtype=torch.int64)
    for layer in range(num_layers):
        cap = limits[layer]
        points.append(torch.from_numpy(np.concatenate(layer_pts)).float())
        lengths.append([len(p) for p in layer_pts])
        neighbors.append(torch.from_numpy(_stacked_neighbors(layer_pts, layer_pts, r, cap)))
        if layer < num_layers - 1:
            dl = 2.0 * r / float(conv_radius)
            next_pts = [grid_subsample(p, dl) for p in layer_pts]
            pools.append(torch.from_numpy(_stacked_neighbors(next_pts, layer_pts, r, cap)))
            up_cap = 1 if nearest_upsamples else cap
            upsamples.append(
                torch.from_numpy(_stacked_neighbors(layer_pts, next_pts, 2.0 * r, up_cap))
            )
            layer_pts = next_pts
        else:
            pools.append(empty)
            upsamples.append(empty)
        r *= 2.0
    return Batch(
        points=points,
        neighbors=neighbors,
        pools=pools,
        upsamples=upsamples,
        lengths=lengths,
        features=torch.ones((len(points[0]), 1), dtype=torch.float32),
    )


def calibrate_neighbors(
    cloud_pairs: Sequence[Sequence[np.ndarray]],
    *,
    num_layers: int = 4,
    first_subsampling_dl: float = 1.0,
    conv_radius: float = 4.25,
    keep_ratio: float = 0.8,
    samples_threshold: int = 2000,
    hist_n: int | None = None,
) -> list[int]:
    """Neighbour caps per layer: the smallest count ``c`` such that fewer than
    ``keep_ratio`` of the convolution neighbourhoods have fewer than ``c`` neighbours
    (Predator's rule; the histogram stops at ``hist_n``, by default Predator's
    ``ceil(4/3 pi 6^3)`` = 905). Pairs are read until every layer has more than
    ``samples_threshold`` neighbourhoods.
    """
    if hist_n is None:
        hist_n = int(np.ceil(4.0 / 3.0 * np.pi * 6.0**3))
    hists = np.zeros((num_layers, hist_n), dtype=np.int64)
    for clouds in cloud_pairs:
        b = collate(
            clouds,
            num_layers=num_layers,
            first_subsampling_dl=first_subsampling_dl,
            conv_radius=conv_radius,
            neighbor_limits=[hist_n] * num_layers,
        )
        for layer, m in enumerate(b["neighbors"]):
            counts = (m < m.shape[0]).sum(dim=1).numpy()
            hists[layer] += np.bincount(counts, minlength=hist_n)[:hist_n]
        if hists.sum(axis=1).min() > samples_threshold:
            break
    cumsum = np.cumsum(hists.T, axis=0)
    return [int(v) for v in np.sum(cumsum < keep_ratio * cumsum[hist_n - 1, :], axis=0)]
