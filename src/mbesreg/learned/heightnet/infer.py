"""HeightNet inference: a cloud's height map and the descriptors of its occupied cells."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .network import HeightNet
from .raster import HeightMap, rasterize

__all__ = ["CellDescriptors", "cell_features", "describe", "point_features"]


@dataclass
class CellDescriptors:
    """A cloud's :class:`~.raster.HeightMap` and the (K, D) float32 unit-norm descriptors
    of its K occupied cells (rows in the map's ``cell_flat`` order)."""

    hmap: HeightMap
    features: np.ndarray


def cell_features(model: HeightNet, hmap: HeightMap) -> torch.Tensor:
    """(K, D) descriptors of ``hmap``'s occupied cells (differentiable; on the model's
    device)."""
    dev = next(model.parameters()).device
    x = torch.from_numpy(hmap.image[None]).to(dev)
    out = model(x)[0]  # (D, H, W)
    flat = torch.from_numpy(hmap.cell_flat).to(dev)
    return out.flatten(1)[:, flat].T


@torch.no_grad()
def describe(model: HeightNet, points: np.ndarray) -> CellDescriptors:
    """Rasterise an (N, 3) cloud (metres) as ``model`` was trained and describe its cells."""
    hmap = rasterize(np.asarray(points, dtype=np.float64), **model.raster_params)
    was_training = model.training
    model.eval()
    try:
        f = cell_features(model, hmap).float().cpu().numpy()
    finally:
        model.train(was_training)
    return CellDescriptors(hmap, np.ascontiguousarray(f, dtype=np.float32))


def point_features(model: HeightNet, points: np.ndarray) -> np.ndarray:
    """(N, D) per-point descriptors: every point gets its cell's descriptor."""
    d = describe(model, points)
    return d.features[d.hmap.point_cell]
