"""DGR's losses: the inlier BCE and the Procrustes (registration) loss.

Frames: a rotation ``R`` and translation ``t`` (metres) map source points onto the
reference, ``y = R x + t``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..losses import rotation_error_rad, translation_error_m

__all__ = ["inlier_bce_loss", "procrustes_loss"]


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
