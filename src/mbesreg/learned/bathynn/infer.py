"""BathyNN inference on one cloud: keypoints above a score threshold, and descriptors.

As the fork's ``MatcherTest`` (one cloud of exactly ``SIZE_SUBMAP`` points there): the cloud
is centred on its mean; dense features and detector scores of all its points; keypoint
candidates are the ``num_candidates`` (5110) points nearest the centre in XY, and the
keypoints are the candidates scoring above ``keypoint_threshold`` (absolute, 0.7). The fork
runs FPS with ratio 1 over the candidates, which only reorders them, so it is skipped here.

The network sees the cloud in a seeded random order (the fork's clouds are shuffled, and
the neighbour caps keep the lowest indices), at most ``max_points`` (default: the model's
``size_submap``) of its points, drawn without replacement; a smaller cloud is used whole
(the fork's data pipeline would repeat points up to 7000); fewer points than the candidate
count raise ``ValueError``. Descriptors are computed for **every input point** (its 15 m
patch over the network cloud), so ``features`` has one row per input point; the keypoints'
descriptors are rows of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["CloudFeatures", "extract"]


@dataclass
class CloudFeatures:
    """BathyNN outputs of one cloud.

    Attributes:
        features: (N, 32) float32 descriptors of all input points.
        keypoints: (K,) int64 indices (into the input points) of the keypoints, candidates
            order (nearest to the centre first); all candidates without a threshold.
        keypoint_scores: (K,) float32 detector scores of the keypoints.
        candidates, candidate_scores: the same for all candidates.
        n_network_points: points the network saw.
        n_candidates: keypoint candidates.
    """

    features: np.ndarray
    keypoints: np.ndarray
    keypoint_scores: np.ndarray
    candidates: np.ndarray
    candidate_scores: np.ndarray
    n_network_points: int
    n_candidates: int


def _device(model) -> torch.device:
    return next(model.parameters()).device


@torch.no_grad()
def extract(
    model,
    points: np.ndarray,
    *,
    seed: int = 0,
    keypoint_threshold: float | None = 0.7,
    max_points: int | None = None,
    chunk: int = 2048,
) -> CloudFeatures:
    """Keypoints and per-point descriptors of ``points`` (N, 3) metres (see module doc).

    ``keypoint_threshold`` None keeps all candidates as keypoints."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"bathynn: points must be (N, 3), got {points.shape}")
    n = len(points)
    cap = int(max_points if max_points is not None else model.arch["size_submap"])
    if n < model.min_points:
        raise ValueError(
            f"bathynn: a cloud of {n} points is too small: the model samples "
            f"{model.num_candidates} keypoint candidates (size_submap "
            f"{model.arch['size_submap']}), so it needs at least {model.min_points} points"
        )
    # a random order, as the fork's shuffled clouds: the neighbour caps keep the lowest
    # indices, i.e. a random subset of each ball whatever the input order
    sel = np.random.default_rng(seed).permutation(n)[:cap]
    cloud = points[sel]
    centre = cloud.mean(axis=0)
    dev = _device(model)
    pos = torch.from_numpy((cloud - centre).astype(np.float32)).unsqueeze(0).to(dev)
    query = torch.from_numpy((points - centre).astype(np.float32)).unsqueeze(0).to(dev)
    gen = torch.Generator().manual_seed(int(seed) % (2**63))
    was_training = model.training
    model.eval()
    try:
        dense = model.dense_features(pos, gen)
        scores = model.scores(dense)[0]
        cand = model.candidates(pos)[0]
        feats = model.describe(dense, pos, query, chunk=chunk)[0]
    finally:
        model.train(was_training)
    cand_np = sel[cand.cpu().numpy()].astype(np.int64)
    cand_scores = scores[cand].float().cpu().numpy()
    keep = np.ones(len(cand_np), bool)
    if keypoint_threshold is not None:
        keep = cand_scores > float(keypoint_threshold)
    return CloudFeatures(
        features=feats.float().cpu().numpy(),
        keypoints=cand_np[keep],
        keypoint_scores=cand_scores[keep],
        candidates=cand_np,
        candidate_scores=cand_scores,
        n_network_points=len(sel),
        n_candidates=len(cand_np),
    )
