"""Feature nearest neighbours for the learned methods (Open3D's RANSAC and ICP:
:mod:`mbesreg.registration_open3d`)."""

from __future__ import annotations

import numpy as np
import torch

from mbesreg.metrics import mutual_nearest_neighbours as _metrics_mutual_nn

__all__ = ["feature_nearest_neighbours", "mutual_nearest_neighbours", "mutual_nn_torch"]


def feature_nearest_neighbours(
    feats_query: torch.Tensor, feats_base: torch.Tensor, chunk: int = 2048
) -> torch.Tensor:
    """Index of the nearest ``feats_base`` row (L2) of every ``feats_query`` row, (N,) int64.

    Exact, chunked ``cdist`` on the features' device (ties go to the lowest index).
    """
    out = []
    for start in range(0, feats_query.shape[0], chunk):
        d = torch.cdist(feats_query[start : start + chunk], feats_base)
        out.append(d.argmin(dim=1))
    if not out:
        return torch.zeros(0, dtype=torch.int64, device=feats_query.device)
    return torch.cat(out)


def mutual_nn_torch(
    features_src: np.ndarray, features_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours by exact chunked ``cdist`` (about 3x faster than the k-d
    tree of :func:`mutual_nearest_neighbours` on 7000 x 32-D features; used for the
    validation during training). Same pairs as the metric's definition except where
    descriptors tie (e.g. two points of one voxel sharing its feature), which the two
    searches break differently. Returns ``(idx_src, idx_ref)`` int64, ordered by source.
    """
    fs = torch.from_numpy(np.ascontiguousarray(features_src, dtype=np.float32))
    fr = torch.from_numpy(np.ascontiguousarray(features_ref, dtype=np.float32))
    if len(fs) == 0 or len(fr) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    nn_sr = feature_nearest_neighbours(fs, fr).numpy()
    nn_rs = feature_nearest_neighbours(fr, fs).numpy()
    idx_src = np.nonzero(nn_rs[nn_sr] == np.arange(len(fs)))[0]
    return idx_src.astype(np.int64), nn_sr[idx_src].astype(np.int64)


def mutual_nearest_neighbours(
    features_src: np.ndarray, features_ref: np.ndarray, *, workers: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The benchmark's feature correspondences: :func:`mbesreg.metrics.mutual_nearest_neighbours`
    (k-d tree, L2, ``workers`` threads), as ``(idx_src, idx_ref)`` int64 arrays."""
    i, j = _metrics_mutual_nn(features_src, features_ref, workers=workers)
    return np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
