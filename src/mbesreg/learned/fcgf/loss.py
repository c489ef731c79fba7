"""FCGF's hardest-contrastive loss (Choy et al. 2019), per batch.

The MBES margins are 0.4 on the *squared* positive distance and 3.0 on the negative one
(the fork's); the ``cpu`` recipe uses FCGF's own 0.1 / 1.4.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..losses import pairwise_l2, random_subset

__all__ = ["hardest_contrastive_loss"]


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
    sel0 = random_subset(n0, num_hn_samples, generator)
    sel1 = random_subset(n1, num_hn_samples, generator)
    sample = pos[random_subset(pos.shape[0], num_pos, generator)]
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
