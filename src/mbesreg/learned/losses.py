"""Losses of FCGF and DGR, and the differentiable weighted Procrustes solver.

* :func:`hardest_contrastive_loss`: FCGF's hardest-contrastive loss (Choy et al. 2019) with
  the MBES margins (positive 0.4 on the *squared* distance, negative 3.0), per batch.
* :func:`inlier_bce_loss`: DGR's direct, unbalanced BCE on the inlier logits.
* :func:`weighted_procrustes` and :func:`procrustes_loss`: DGR's closed-form weighted
  rigid fit (differentiable through the SVD) and its rotation + translation error loss.

Frames: a rotation ``R`` and translation ``t`` (metres) map source points onto the
reference, ``y = R x + t``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "hardest_contrastive_loss",
    "inlier_bce_loss",
    "pairwise_l2",
    "procrustes_loss",
    "rotation_error_rad",
    "translation_error_m",
    "weighted_procrustes",
]


def pairwise_l2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, M) Euclidean distances between rows, ``sqrt(max(d^2, 1e-7))`` (FCGF's pdist)."""
    d2 = (a * a).sum(dim=1, keepdim=True) + (b * b).sum(dim=1).unsqueeze(0) - 2.0 * (a @ b.T)
    return torch.sqrt(torch.clamp(d2, min=1e-7))


def _choice(n: int, k: int, generator: torch.Generator | None) -> torch.Tensor:
    """``k`` distinct indices out of ``n`` (all of them, in order, when ``k >= n``)."""
    if k >= n:
        return torch.arange(n)
    return torch.randperm(n, generator=generator)[:k]


def hardest_contrastive_loss(
    feats_src: torch.Tensor,
    feats_ref: torch.Tensor,
    positive_pairs: torch.Tensor,
    *,
    pos_margin: float = 0.4,
    neg_margin: float = 3.0,
    neg_weight: float = 1.0,
    num_pos: int = 1024,
    num_hn_samples: int = 256,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """FCGF's hardest-contrastive loss over a batch; returns ``(loss, pos_loss, neg_loss)``.

    Args:
        feats_src, feats_ref: (N0, C) and (N1, C) features of all source / reference voxels
            of the batch (items stacked).
        positive_pairs: (P, 2) int64 rows ``(i_src, j_ref)`` of ground-truth matches, in the
            stacked indexing.
        pos_margin: ``m_p``; positive term ``relu(||f_i - f_j||^2 - m_p)`` (squared distance).
        neg_margin: ``m_n``; negative term ``relu(m_n - min_k ||f - f_k||)^2`` over the hardest
            of ``num_hn_samples`` random candidates of the other cloud, symmetric, with
            candidates that are themselves positives masked out.
        num_pos: at most this many positive pairs are sampled.
        generator: RNG for the sampling (CPU generator; indices are moved to the device).

    ``loss = pos_loss + neg_weight * neg_loss``.
    """
    dev = feats_src.device
    n0, n1 = feats_src.shape[0], feats_ref.shape[0]
    pos = positive_pairs.to(torch.int64).cpu()
    if pos.shape[0] == 0:
        zero = feats_src.sum() * 0.0
        return zero, zero, zero
    sel0 = _choice(n0, num_hn_samples, generator)
    sel1 = _choice(n1, num_hn_samples, generator)
    sample = pos[_choice(pos.shape[0], num_pos, generator)]
    i0, i1 = sample[:, 0], sample[:, 1]
    f0 = feats_src[i0.to(dev)]
    f1 = feats_ref[i1.to(dev)]
    d01 = pairwise_l2(f0, feats_ref[sel1.to(dev)])
    d10 = pairwise_l2(f1, feats_src[sel0.to(dev)])
    d01_min, d01_arg = d01.min(dim=1)
    d10_min, d10_arg = d10.min(dim=1)
    base = max(n0, n1)
    pos_keys = pos[:, 0] * base + pos[:, 1]
    neg_keys0 = i0 * base + sel1[d01_arg.cpu()]
    neg_keys1 = sel0[d10_arg.cpu()] * base + i1
    mask0 = (~torch.isin(neg_keys0, pos_keys)).to(dev)
    mask1 = (~torch.isin(neg_keys1, pos_keys)).to(dev)
    pos_loss = F.relu((f0 - f1).pow(2).sum(dim=1) - pos_margin).mean()
    neg0 = F.relu(neg_margin - d01_min[mask0]).pow(2)
    neg1 = F.relu(neg_margin - d10_min[mask1]).pow(2)
    neg_parts = [t.mean() for t in (neg0, neg1) if t.numel()]
    neg_loss = sum(neg_parts) / len(neg_parts) if neg_parts else pos_loss * 0.0
    return pos_loss + neg_weight * neg_loss, pos_loss, neg_loss


def inlier_bce_loss(
    logits: torch.Tensor, labels: torch.Tensor, *, balanced: bool = False
) -> torch.Tensor:
    """Binary cross-entropy on inlier logits.

    ``balanced=False``: the mean over all correspondences (DGR's unbalanced
    ``inlier_direct_loss``, the fork's setting). ``balanced=True``: the mean of the inliers'
    mean and the outliers' mean (each class weighs half however rare it is; a class that is
    absent contributes nothing).
    """
    x = logits.reshape(-1)
    y = labels.reshape(-1).to(logits.dtype)
    if not balanced:
        return F.binary_cross_entropy_with_logits(x, y)
    per = F.binary_cross_entropy_with_logits(x, y, reduction="none")
    pos = y > 0.5
    parts = [per[m].mean() for m in (pos, ~pos) if bool(m.any())]
    return sum(parts) / len(parts)


def weighted_procrustes(
    points_src: torch.Tensor,
    points_ref: torch.Tensor,
    weights: torch.Tensor,
    eps: float = 1.1920929e-07,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Closed-form weighted rigid fit ``argmin sum w ||R x + t - y||^2`` (Umeyama, no scale).

    Args:
        points_src, points_ref: (N, 3) corresponding points (metres), source / reference.
        weights: (N,) non-negative weights (gradients flow through them).
        eps: added to the weight sum (float32 machine epsilon, as DGR).

    Returns ``(R, t, weight_sum)``: (3, 3) and (3,) in the dtype of the points, and the
    sum of |weights|. The cross-covariance and SVD are computed in float64 (as DGR).
    """
    w = weights.reshape(-1, 1)
    w_sum = w.abs().sum()
    w_norm = (w / (w_sum + eps)).double()
    x = points_src.double()
    y = points_ref.double()
    mu_x = (w_norm * x).sum(dim=0, keepdim=True)
    mu_y = (w_norm * y).sum(dim=0, keepdim=True)
    s_xy = (y - mu_y).T @ (w_norm * (x - mu_x))
    U, _, Vh = torch.linalg.svd(s_xy)
    d = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vh))
    fix = torch.ones(3, dtype=s_xy.dtype, device=s_xy.device)
    fix = torch.cat([fix[:2], torch.where(d < 0, -fix[2:], fix[2:])])
    R = U @ torch.diag(fix) @ Vh
    t = mu_y.reshape(3) - R @ mu_x.reshape(3)
    return R.to(points_src.dtype), t.to(points_src.dtype), w_sum


def rotation_error_rad(R_pred: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """(B,) geodesic angle between (B, 3, 3) rotations, radians (cosine clipped to
    +-0.999999 as DGR, which keeps the gradient finite)."""
    tr = torch.einsum("bij,bij->b", R_pred, R_gt)
    return torch.acos(torch.clamp((tr - 1.0) / 2.0, -0.999999, 0.999999))


def translation_error_m(t_pred: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    """(B,) Euclidean distance between (B, 3) translations, metres."""
    return torch.linalg.vector_norm(t_pred - t_gt, dim=1)


def procrustes_loss(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    weight_sums: torch.Tensor,
    *,
    trans_weight: float = 1.0,
    min_weight_sum: float = 10.0,
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """DGR's registration loss: mean of ``angle (rad) + trans_weight * ||dt|| (m)``.

    Only batch items whose weight sum exceeds ``min_weight_sum`` count. Returns
    ``(loss or None when no item qualifies, valid mask)``.
    """
    valid = weight_sums.detach().reshape(-1) > min_weight_sum
    if not bool(valid.any()):
        return None, valid
    err = rotation_error_rad(R_pred, R_gt) + trans_weight * translation_error_m(t_pred, t_gt)
    return err[valid.to(err.device)].mean(), valid
