"""HeightNet's training loss: a symmetric InfoNCE over ground-truth cell correspondences.

Positives. Every occupied source cell's keypoint (cell centre x, y, mean z; see
:mod:`.raster`) is mapped into the reference frame by the ground truth ``T_ref_src``; if it
lands in an occupied reference cell, (source cell, that reference cell) is a positive.
``n_positives`` of them are drawn per pair (all if fewer).

Loss. For each drawn positive (i, j), with unit descriptors ``f_i`` (source) and ``g_j``
(reference) and temperature ``tau``: source-to-reference term
``-log softmax_k(f_i . g_k / tau)[j]`` over **all** occupied reference cells k, and the
reference-to-source term ``-log softmax_k(g_j . f_k / tau)[i]`` over all occupied source
cells. Candidates other than the positive that lie within ``safe_radius_m`` of it
horizontally (in the reference frame; neighbouring cells see nearly the same relief) are
left out of the softmax, so near-duplicates are not pushed apart. The pair's loss is the
mean of the two terms over the drawn positives.
"""

from __future__ import annotations

import numpy as np
import torch

from .infer import cell_features
from .network import HeightNet
from .raster import HeightMap, rasterize

__all__ = ["LOSS_DEFAULTS", "cell_correspondences", "info_nce", "pair_loss"]

#: Loss parameters (part of every training profile).
LOSS_DEFAULTS: dict = {
    "n_positives": 256,
    "temperature": 0.1,
    "safe_radius_m": 3.0,
}


def _apply(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    return xyz @ T[:3, :3].T + T[:3, 3]


def cell_correspondences(
    hmap_src: HeightMap, hmap_ref: HeightMap, T_ref_src: np.ndarray
) -> np.ndarray:
    """(P, 2) int64 ``(source cell row, reference cell row)``: each occupied source cell
    whose keypoint the ground truth maps into an occupied reference cell."""
    xyz = _apply(T_ref_src, hmap_src.cell_xyz_m)
    j = hmap_ref.cell_of_xy(xyz[:, :2])
    i = np.nonzero(j >= 0)[0]
    return np.stack([i, j[i]], axis=1).astype(np.int64)


def info_nce(
    anchors: torch.Tensor,
    candidates: torch.Tensor,
    positive: torch.Tensor,
    exclude: torch.Tensor | None,
    temperature: float,
) -> torch.Tensor:
    """Mean over anchors of ``-log softmax(anchors @ candidates.T / temperature)[positive]``.

    Args:
        anchors: (P, D) descriptors; candidates: (M, D) descriptors.
        positive: (P,) int64 index of each anchor's positive among the candidates.
        exclude: (P, M) bool, candidates left out of each anchor's softmax (the positive
            itself is never left out), or None.
        temperature: softmax temperature.
    """
    logits = anchors @ candidates.T / float(temperature)
    if exclude is not None:
        ex = exclude.clone()
        ex[torch.arange(len(positive)), positive] = False
        logits = logits.masked_fill(ex, float("-inf"))
    return torch.nn.functional.cross_entropy(logits, positive)


def pair_loss(
    model: HeightNet,
    points_src: np.ndarray,
    points_ref: np.ndarray,
    T_ref_src: np.ndarray,
    params: dict,
    rng: np.random.Generator,
) -> tuple[torch.Tensor | None, dict]:
    """The loss of one pair (module docstring) and ``{"n_positives": P}``; ``(None, ...)``
    when the pair has fewer than 2 positives."""
    rp = model.raster_params
    hs = rasterize(points_src, **rp)
    hr = rasterize(points_ref, **rp)
    corr = cell_correspondences(hs, hr, T_ref_src)
    if len(corr) < 2:
        return None, {"n_positives": len(corr)}
    n = int(params["n_positives"])
    if len(corr) > n:
        corr = corr[np.sort(rng.choice(len(corr), n, replace=False))]
    fs = cell_features(model, hs)
    fr = cell_features(model, hr)
    dev = fs.device
    i = torch.from_numpy(corr[:, 0]).to(dev)
    j = torch.from_numpy(corr[:, 1]).to(dev)
    r2 = float(params["safe_radius_m"]) ** 2
    ref_xy = hr.cell_xyz_m[:, :2]
    src_xy_in_ref = _apply(T_ref_src, hs.cell_xyz_m)[:, :2]
    pos_xy = ref_xy[corr[:, 1]]
    ex_ref = ((pos_xy[:, None, :] - ref_xy[None]) ** 2).sum(-1) < r2
    ex_src = ((pos_xy[:, None, :] - src_xy_in_ref[None]) ** 2).sum(-1) < r2
    tau = float(params["temperature"])
    loss_sr = info_nce(fs[i], fr, j, torch.from_numpy(ex_ref).to(dev), tau)
    loss_rs = info_nce(fr[j], fs, i, torch.from_numpy(ex_src).to(dev), tau)
    return 0.5 * (loss_sr + loss_rs), {"n_positives": len(corr)}
