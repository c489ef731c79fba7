"""Predator's losses (the fork's ``MetricLoss``), device-agnostic.

* :func:`circle_loss`: on at most ``max_points`` (256) ground-truth correspondences drawn at
  random; pairs closer than ``pos_radius_m`` (+ 1 mm, as the fork) in space are positives,
  pairs farther than ``safe_radius_m`` negatives; optimal distances 0.1 / 1.4, margins
  ``pos_margin`` / ``neg_margin``, scale ``log_scale`` (the fork's ``MetricLoss`` never
  receives the configured 24, so its effective scale is the default **16**), rows and
  columns averaged over the anchors with both positives and negatives;
* :func:`weighted_bce`: BCE with the positive class weighted by the negatives' share and
  vice versa;
* :func:`predator_loss`: overlap BCE (labels: the points in the ground-truth
  correspondences), matchability BCE (in the overlap, the feature nearest neighbour among
  the other cloud's overlap points lies within ``matchability_radius_m``) and the circle
  loss; returns every term and the feature-match ``recall`` (the trainer's saliency
  switch).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["circle_loss", "feature_match_recall", "predator_loss", "weighted_bce"]


def circle_loss(
    coords_dist: torch.Tensor,
    feats_dist: torch.Tensor,
    *,
    pos_radius_m: float,
    safe_radius_m: float,
    pos_margin: float = 0.1,
    neg_margin: float = 1.4,
    pos_optimal: float = 0.1,
    neg_optimal: float = 1.4,
    log_scale: float = 16.0,
) -> torch.Tensor:
    """Circle loss of (n, m) spatial and descriptor distance matrices (NaN without anchors)."""
    pos = coords_dist < pos_radius_m
    neg = coords_dist > safe_radius_m
    rows = (pos.any(dim=1) & neg.any(dim=1)).detach()
    cols = (pos.any(dim=0) & neg.any(dim=0)).detach()
    big = 1e5
    w_pos = torch.clamp(feats_dist - big * (~pos).float() - pos_optimal, min=0).detach()
    w_neg = torch.clamp(neg_optimal - (feats_dist + big * (~neg).float()), min=0).detach()
    lp = log_scale * (feats_dist - pos_margin) * w_pos
    ln = log_scale * (neg_margin - feats_dist) * w_neg
    loss_row = F.softplus(torch.logsumexp(lp, dim=1) + torch.logsumexp(ln, dim=1)) / log_scale
    loss_col = F.softplus(torch.logsumexp(lp, dim=0) + torch.logsumexp(ln, dim=0)) / log_scale
    return (loss_row[rows].mean() + loss_col[cols].mean()) / 2


def feature_match_recall(coords_dist, feats_dist, pos_radius_m: float) -> torch.Tensor:
    """Share of the anchors with a spatial positive whose descriptor NN is a positive."""
    has_pos = (coords_dist < pos_radius_m).any(dim=1)
    nn_idx = feats_dist.argmin(dim=1, keepdim=True)
    sel = torch.gather(coords_dist, 1, nn_idx).squeeze(1)[has_pos]
    return (sel < pos_radius_m).float().sum() / (has_pos.float().sum() + 1e-12)


def weighted_bce(prediction: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean BCE, each class weighted by the other class's share of the labels."""
    loss = F.binary_cross_entropy(prediction, labels, reduction="none")
    w_neg = labels.sum() / max(1, labels.numel())
    weights = torch.where(labels >= 0.5, 1.0 - w_neg, w_neg)
    return torch.mean(weights * loss)


def _sqrt_clamped(d2: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(torch.clamp(d2, min=1e-12))


def predator_loss(
    points_src: torch.Tensor,
    points_ref: torch.Tensor,
    feats_src: torch.Tensor,
    feats_ref: torch.Tensor,
    overlap: torch.Tensor,
    saliency: torch.Tensor,
    correspondences: torch.Tensor,
    T_ref_src: torch.Tensor,
    *,
    pos_radius_m: float = 1.5,
    safe_radius_m: float = 4.5,
    matchability_radius_m: float = 2.0,
    max_points: int = 256,
    pos_margin: float = 0.1,
    neg_margin: float = 1.4,
    log_scale: float = 16.0,
    rng: np.random.Generator | None = None,
) -> dict:
    """Loss terms of one pair: ``circle_loss``, ``overlap_loss``, ``saliency_loss``,
    ``recall`` (tensors; circle/recall NaN without correspondences).

    ``points_*`` (N, 3) layer-0 points, ``feats_*`` their unit descriptors, ``overlap`` and
    ``saliency`` (N_src + N_ref,) sigmoids (source first), ``correspondences`` (K, 2) int64
    ground-truth (src, ref) rows within the dataset's overlap radius, ``T_ref_src`` 4x4.
    ``rng`` draws the ``max_points`` correspondences (numpy default generator if None).
    """
    dev = feats_src.device
    T = T_ref_src.to(dev, torch.float32)
    src = points_src.to(dev, torch.float32) @ T[:3, :3].T + T[:3, 3]
    ref = points_ref.to(dev, torch.float32)
    n_src = len(src)
    corr = correspondences.to(dev)
    out = {}
    # overlap labels: the points that take part in a ground-truth correspondence
    labels = torch.zeros(n_src + len(ref), device=dev)
    src_idx = torch.unique(corr[:, 0]) if len(corr) else corr[:0, 0]
    ref_idx = torch.unique(corr[:, 1]) if len(corr) else corr[:0, 1]
    labels[src_idx] = 1.0
    labels[n_src + ref_idx] = 1.0
    out["overlap_loss"] = weighted_bce(overlap, labels)
    # matchability: overlap points whose descriptor NN (in the other overlap) is near
    if len(corr):
        scores = feats_src[src_idx] @ feats_ref[ref_idx].T
        d1 = torch.linalg.vector_norm(src[src_idx] - ref[ref_idx][scores.argmax(1)], dim=1)
        d2 = torch.linalg.vector_norm(ref[ref_idx] - src[src_idx][scores.argmax(0)], dim=1)
        m_labels = torch.cat([d1 < matchability_radius_m, d2 < matchability_radius_m]).float()
        sal = torch.cat([saliency[src_idx], saliency[n_src + ref_idx]])
        out["saliency_loss"] = weighted_bce(sal, m_labels.detach())
    else:
        out["saliency_loss"] = saliency.sum() * 0.0
    # circle loss on at most max_points correspondences
    if len(corr) > max_points:
        rng = rng if rng is not None else np.random.default_rng()
        choice = torch.from_numpy(rng.permutation(len(corr))[:max_points]).to(dev)
        corr = corr[choice]
    if len(corr) == 0:
        nan = feats_src.sum() * float("nan")
        out["circle_loss"] = nan
        out["recall"] = nan.detach()
        return out
    ps, pr = src[corr[:, 0]], ref[corr[:, 1]]
    fs, fr = feats_src[corr[:, 0]], feats_ref[corr[:, 1]]
    coords_dist = _sqrt_clamped(torch.cdist(ps, pr).square())
    feats_dist = _sqrt_clamped(2.0 - 2.0 * fs @ fr.T)
    pos_r = pos_radius_m + 0.001
    out["recall"] = feature_match_recall(coords_dist, feats_dist, pos_r).detach()
    out["circle_loss"] = circle_loss(
        coords_dist,
        feats_dist,
        pos_radius_m=pos_r,
        safe_radius_m=safe_radius_m,
        pos_margin=pos_margin,
        neg_margin=neg_margin,
        log_scale=log_scale,
    )
    return out
