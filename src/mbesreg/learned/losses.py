"""Building blocks the learned methods' losses share.

* :func:`pairwise_l2`: FCGF's pairwise descriptor distance;
* :func:`random_subset`: ``k`` distinct indices drawn from a torch generator;
* :func:`weighted_procrustes`: the closed-form weighted rigid fit (differentiable through
  the SVD);
* :func:`rotation_error_rad`, :func:`translation_error_m`: pose errors.

Each method's own loss lives in its package (``fcgf.loss``, ``dgr.loss``, ...).

Frames: a rotation ``R`` and translation ``t`` (metres) map source points onto the
reference, ``y = R x + t``.
"""

from __future__ import annotations

import torch

__all__ = [
    "pairwise_l2",
    "random_subset",
    "rotation_error_rad",
    "translation_error_m",
    "weighted_procrustes",
]


def pairwise_l2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, M) Euclidean distances between rows, ``sqrt(max(d^2, 1e-7))`` (FCGF's pdist)."""
    d2 = (a * a).sum(dim=1, keepdim=True) + (b * b).sum(dim=1).unsqueeze(0) - 2.0 * (a @ b.T)
    return torch.sqrt(torch.clamp(d2, min=1e-7))


def random_subset(n: int, k: int, generator: torch.Generator | None) -> torch.Tensor:
    """``k`` distinct indices out of ``n`` (all of them, in order, when ``k >= n``)."""
    if k >= n:
        return torch.arange(n)
    return torch.randperm(n, generator=generator)[:k]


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
