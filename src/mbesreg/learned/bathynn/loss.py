"""BathyNN's weighted triplet loss (the fork's ``Matcher.forward`` + ``mbes_train.py``).

For a batch of pairs (src, ref) of equal-size clouds:

1. Dense features of both clouds (each centred on its own mean), detector scores of the
   source, and ``num_keypoints`` source keypoints (FPS over the candidates nearest the
   source centre in XY).
2. **Anchors**: keypoints inside the XY overlap region, i.e. closer than
   ``overlap_radius_m`` (85 m = submap radius 100 m - patch radius 15 m) to both cloud
   centres (the clouds' mean XY), whose nearest reference point (3-D) lies within
   ``pos_radius_m`` (1 m). That nearest point is the **positive**.
3. **Negatives**: ``n_negatives`` (5) per anchor, drawn uniformly with replacement from the
   ``int(N * negative_far_fraction)`` (85 %) reference points farthest from the anchor (ties at
   the cut-off distance count as far).
4. Loss ``sum_i w_i relu(d(a_i, p_i) - d(a_i, n_i) + margin)``, margin 1.0, over all triplets
   of the batch; ``d`` is ``F.pairwise_distance`` (eps 1e-6); ``w_i`` the anchor's detector
   score normalised by the sum over the batch's triplets (the gradient reaches the detector
   through it). Descriptors: the 15 m patch descriptor at the anchor (source cloud) and at the
   positive / negative points (reference cloud).

``gt_aligned_positives`` (default True) maps the source points by the ground truth before
steps 2-3. The fork did not (it compares the absolute coordinates of the two clouds, right for
its original pre-aligned data, but on the MBES pairs the source carries the random transform
of up to 10 deg and 40 m); False reproduces that. The fork runs the descriptor once per
triplet (each anchor and positive five times); here each is computed once and repeated,
which leaves the BN batch statistics unchanged (up to the unbiased running variance).
Returns None where a batch has no anchor (the fork skips it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .ops import gather_points, squared_distances

__all__ = ["LOSS_DEFAULTS", "sample_triplets", "training_loss", "weighted_triplet_loss"]

#: The loss parameters and their defaults (the fork's values).
LOSS_DEFAULTS: dict = {
    "margin": 1.0,
    "pos_radius_m": 1.0,
    "overlap_radius_m": 85.0,
    "n_negatives": 5,
    "negative_far_fraction": 0.85,
    "gt_aligned_positives": True,
}


def _transform(points: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    return points @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]


@torch.no_grad()
def sample_triplets(
    src: torch.Tensor,
    ref: torch.Tensor,
    T_ref_src: torch.Tensor,
    key_idx: torch.Tensor,
    params: dict | None = None,
    generator: torch.Generator | None = None,
) -> dict | None:
    """Anchors, positives and negatives (indices) for source keypoints ``key_idx`` (B, K).

    ``src``, ``ref`` (B, N, 3) pair-frame points; ``T_ref_src`` (B, 4, 4). Returns None when
    no keypoint qualifies, else a dict of int64 tensors: ``batch`` (A,), ``key`` (A,) (the
    keypoint's column in ``key_idx``), ``anchor`` (A,) source point indices, ``positive``
    (A,) and ``negative`` (A, n_negatives) reference point indices.
    """
    p = {**LOSS_DEFAULTS, **(params or {})}
    N = ref.shape[1]
    src_al = _transform(src, T_ref_src) if p["gt_aligned_positives"] else src
    key_xyz = gather_points(src_al, key_idx)  # (B, K, 3)
    c_src = src_al[..., :2].mean(dim=1, keepdim=True)
    c_ref = ref[..., :2].mean(dim=1, keepdim=True)
    r_ov = float(p["overlap_radius_m"])
    overlap = ((key_xyz[..., :2] - c_src).norm(dim=-1) < r_ov) & (
        (key_xyz[..., :2] - c_ref).norm(dim=-1) < r_ov
    )
    d2 = squared_distances(key_xyz, ref)  # (B, K, N)
    nn_d2, nn_idx = d2.min(dim=-1)
    good = overlap & (nn_d2 < float(p["pos_radius_m"]) ** 2)
    b_idx, k_idx = torch.nonzero(good, as_tuple=True)
    if b_idx.numel() == 0:
        return None
    n_far = max(1, min(N, int(N * float(p["negative_far_fraction"]))))
    rows = d2[b_idx, k_idx]  # (A, N)
    cut = torch.kthvalue(rows, N - n_far + 1, dim=-1, keepdim=True).values
    far = rows >= cut
    counts = far.sum(dim=-1, keepdim=True)
    n_neg = int(p["n_negatives"])
    u = torch.rand((rows.shape[0], n_neg), generator=generator, dtype=torch.float64).to(rows.device)
    rank = torch.clamp((u * counts).long(), max=counts - 1) + 1  # 1..count
    negative = torch.searchsorted(torch.cumsum(far.long(), dim=-1), rank)
    return {
        "batch": b_idx,
        "key": k_idx,
        "anchor": key_idx[b_idx, k_idx],
        "positive": nn_idx[b_idx, k_idx],
        "negative": negative,
    }


def weighted_triplet_loss(
    d_anchor: torch.Tensor,
    d_positive: torch.Tensor,
    d_negative: torch.Tensor,
    weights: torch.Tensor,
    margin: float = 1.0,
) -> torch.Tensor:
    """``sum(w * relu(|a - p| - |a - n| + margin))`` with ``w`` normalised to sum 1."""
    w = weights / weights.sum()
    pos = F.pairwise_distance(d_anchor, d_positive)
    neg = F.pairwise_distance(d_anchor, d_negative)
    return (F.relu(pos - neg + margin) * w).sum()


def _padded(batch: torch.Tensor, B: int):
    """Slots of items grouped by batch: (B, M) gather index into the flat list and mask."""
    counts = (batch.unsqueeze(0) == torch.arange(B, device=batch.device).unsqueeze(1)).sum(1)
    M = int(counts.max().item())
    order = torch.argsort(batch, stable=True)
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.arange(batch.numel(), device=batch.device) - starts[batch[order]]
    flat = torch.zeros((B, M), dtype=torch.long, device=batch.device)
    mask = torch.zeros((B, M), dtype=torch.bool, device=batch.device)
    flat[batch[order], slot] = order
    mask[batch[order], slot] = True
    return flat, mask, batch[order], slot, order


def _describe_at(model, dense, pos, batch, point_idx):
    """Descriptors (len(batch), D) at cloud points ``point_idx`` of items ``batch``."""
    B = pos.shape[0]
    flat, mask, b_sorted, slot, order = _padded(batch, B)
    q = gather_points(pos, point_idx[flat])  # (B, M, 3)
    desc = model.describe(dense, pos, q, query_mask=mask)
    out = desc.new_empty((batch.numel(), desc.shape[-1]))
    out[order] = desc[b_sorted, slot]
    return out


def training_loss(
    model,
    src: torch.Tensor,
    ref: torch.Tensor,
    T_ref_src: torch.Tensor,
    params: dict | None = None,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor | None, dict]:
    """The loss of one batch: ``(loss or None, stats)`` (see the module docstring).

    ``src``, ``ref`` (B, N, 3) pair-frame points on the model's device, ``T_ref_src``
    (B, 4, 4). ``stats``: ``n_triplets``, ``n_anchors``.
    """
    p = {**LOSS_DEFAULTS, **(params or {})}
    pos_s = src - src.mean(dim=1, keepdim=True)
    pos_r = ref - ref.mean(dim=1, keepdim=True)
    dense_s = model.dense_features(pos_s, generator)
    dense_r = model.dense_features(pos_r, generator)
    scores = model.scores(dense_s)
    key_idx = model.training_keypoints(pos_s, generator)
    trip = sample_triplets(src, ref, T_ref_src, key_idx, p, generator)
    if trip is None:
        return None, {"n_triplets": 0, "n_anchors": 0}
    n_neg = trip["negative"].shape[1]
    b = trip["batch"]
    w = scores[b, trip["anchor"]]
    d_a = _describe_at(model, dense_s, pos_s, b, trip["anchor"])
    d_p = _describe_at(model, dense_r, pos_r, b, trip["positive"])
    d_n = _describe_at(
        model, dense_r, pos_r, b.repeat_interleave(n_neg), trip["negative"].reshape(-1)
    )
    loss = weighted_triplet_loss(
        d_a.repeat_interleave(n_neg, dim=0),
        d_p.repeat_interleave(n_neg, dim=0),
        d_n,
        w.repeat_interleave(n_neg),
        float(p["margin"]),
    )
    return loss, {"n_triplets": int(d_n.shape[0]), "n_anchors": int(b.numel())}
