"""FCGF (Choy et al., ICCV 2019): the ``ResUNetBN2C`` sparse residual U-Net, in plain torch.

Architecture (module names equal MinkowskiEngine's, so published state dicts map 1:1, see
:mod:`mbesreg.learned.convert`); channels ``C = (c1, c2, c3, c4)``, decoder
``TR = (t1, t2, t3, t4)``, all convolutions bias-free except ``final``, BN momentum 0.05:

====================  ===================================  ===============
layer                 operation                            tensor stride
====================  ===================================  ===============
conv1, norm1, block1  K^3 conv 1 -> c1 (K = 5), BN, block  1
conv2, norm2, block2  3^3 stride-2 conv c1 -> c2           2
conv3, norm3, block3  3^3 stride-2 conv c2 -> c3           4
conv4, norm4, block4  3^3 stride-2 conv c3 -> c4           8
conv4_tr ...          3^3 stride-2 transposed c4 -> t4     4, cat skip (t4 + c3)
conv3_tr ...          transposed (t4 + c3) -> t3           2, cat skip (t3 + c2)
conv2_tr ...          transposed (t3 + c2) -> t2           1, cat skip (t2 + c1)
conv1_tr              1x1 conv (t2 + c1) -> t1, ReLU       1
final                 1x1 conv t1 -> 32 with bias          1
====================  ===================================  ===============

Each level is conv, BN, a ``BasicBlock`` (3^3 conv, BN, ReLU, 3^3 conv, BN, + residual,
ReLU) and a ReLU; skips are concatenated decoder-first (``cat(decoder, encoder)``) as in the
authors' code. The output is L2-normalised (``normalize_feature``). The ``full`` profile is
the authors' (C = 32-64-128-256, TR = 64-64-64-128): **8,753,408 parameters**. The ``cpu``
profile is half the width (C = 16-32-64-128, TR = 32-32-32-64, 2,190,992 parameters; the
model zoo's, trained at 2 m voxels), the ``tiny`` profile a quarter (C = 8-16-32-64,
TR = 16-16-16-32) for tests and CI.

The same :class:`ResUNet` in 6-D is DGR's inlier classifier (:mod:`mbesreg.learned.dgr`).

Input: voxels ``floor(xyz / voxel_size)`` at 1 m, one constant feature 1 per voxel.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from .._arch import count_parameters, profile_arch_from
from ..data import Voxels, voxelize
from ..sparse import (
    HYPERCUBE,
    SparseBatchNorm,
    SparseConv,
    SparseTensor,
    cat,
    relu,
)

__all__ = [
    "FCGF_PROFILES",
    "BasicBlock",
    "ResUNet",
    "batched_input",
    "build_fcgf",
    "count_parameters",
    "extract_features",
    "model_device",
    "model_from_arch",
    "profile_arch",
]

#: Architecture of each FCGF profile (keyword arguments of :class:`ResUNet`).
FCGF_PROFILES: dict[str, dict] = {
    "full": {
        "in_channels": 1,
        "out_channels": 32,
        "channels": (32, 64, 128, 256),
        "tr_channels": (64, 64, 64, 128),
        "conv1_kernel_size": 5,
        "bn_momentum": 0.05,
        "normalize_feature": True,
        "dimension": 3,
        "region": HYPERCUBE,
    },
    "tiny": {
        "in_channels": 1,
        "out_channels": 32,
        "channels": (8, 16, 32, 64),
        "tr_channels": (16, 16, 16, 32),
        "conv1_kernel_size": 5,
        "bn_momentum": 0.05,
        "normalize_feature": True,
        "dimension": 3,
        "region": HYPERCUBE,
    },
}
# half the width: the model zoo's CPU profile
FCGF_PROFILES["cpu"] = {
    **FCGF_PROFILES["tiny"],
    "channels": (16, 32, 64, 128),
    "tr_channels": (32, 32, 32, 64),
}


class BasicBlock(nn.Module):
    """Residual block: conv, BN, ReLU, conv, BN, + input, ReLU (no down-sampling)."""

    def __init__(self, channels: int, *, bn_momentum: float, dimension: int, region: str):
        super().__init__()
        kw = {"dimension": dimension, "region": region}
        self.conv1 = SparseConv(channels, channels, 3, **kw)
        self.norm1 = SparseBatchNorm(channels, momentum=bn_momentum)
        self.conv2 = SparseConv(channels, channels, 3, **kw)
        self.norm2 = SparseBatchNorm(channels, momentum=bn_momentum)

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return relu(out.replace(out.feats + x.feats))


class ResUNet(nn.Module):
    """The ``ResUNetBN2C`` U-Net in ``dimension`` D (see the module docstring).

    ``arch`` (a dict of the constructor arguments) is kept on the module so that a
    checkpoint can rebuild it.
    """

    def __init__(
        self,
        *,
        in_channels: int = 1,
        out_channels: int = 32,
        channels: Sequence[int] = (32, 64, 128, 256),
        tr_channels: Sequence[int] = (64, 64, 64, 128),
        conv1_kernel_size: int = 5,
        bn_momentum: float = 0.05,
        normalize_feature: bool = True,
        dimension: int = 3,
        region: str = HYPERCUBE,
    ):
        super().__init__()
        c1, c2, c3, c4 = (int(c) for c in channels)
        t1, t2, t3, t4 = (int(c) for c in tr_channels)
        self.arch = {
            "in_channels": int(in_channels),
            "out_channels": int(out_channels),
            "channels": [c1, c2, c3, c4],
            "tr_channels": [t1, t2, t3, t4],
            "conv1_kernel_size": int(conv1_kernel_size),
            "bn_momentum": float(bn_momentum),
            "normalize_feature": bool(normalize_feature),
            "dimension": int(dimension),
            "region": region,
        }
        self.normalize_feature = bool(normalize_feature)
        kw = {"dimension": dimension, "region": region}
        bn = {"momentum": bn_momentum}
        blk = {"bn_momentum": bn_momentum, **kw}
        self.conv1 = SparseConv(in_channels, c1, conv1_kernel_size, **kw)
        self.norm1 = SparseBatchNorm(c1, **bn)
        self.block1 = BasicBlock(c1, **blk)
        self.conv2 = SparseConv(c1, c2, 3, 2, **kw)
        self.norm2 = SparseBatchNorm(c2, **bn)
        self.block2 = BasicBlock(c2, **blk)
        self.conv3 = SparseConv(c2, c3, 3, 2, **kw)
        self.norm3 = SparseBatchNorm(c3, **bn)
        self.block3 = BasicBlock(c3, **blk)
        self.conv4 = SparseConv(c3, c4, 3, 2, **kw)
        self.norm4 = SparseBatchNorm(c4, **bn)
        self.block4 = BasicBlock(c4, **blk)
        self.conv4_tr = SparseConv(c4, t4, 3, 2, transpose=True, **kw)
        self.norm4_tr = SparseBatchNorm(t4, **bn)
        self.block4_tr = BasicBlock(t4, **blk)
        self.conv3_tr = SparseConv(c3 + t4, t3, 3, 2, transpose=True, **kw)
        self.norm3_tr = SparseBatchNorm(t3, **bn)
        self.block3_tr = BasicBlock(t3, **blk)
        self.conv2_tr = SparseConv(c2 + t3, t2, 3, 2, transpose=True, **kw)
        self.norm2_tr = SparseBatchNorm(t2, **bn)
        self.block2_tr = BasicBlock(t2, **blk)
        self.conv1_tr = SparseConv(c1 + t2, t1, 1, **kw)
        self.final = SparseConv(t1, out_channels, 1, bias=True, **kw)

    def forward(self, x: SparseTensor) -> SparseTensor:
        out_s1 = self.block1(self.norm1(self.conv1(x)))
        out = relu(out_s1)
        out_s2 = self.block2(self.norm2(self.conv2(out)))
        out = relu(out_s2)
        out_s4 = self.block3(self.norm3(self.conv3(out)))
        out = relu(out_s4)
        out_s8 = self.block4(self.norm4(self.conv4(out)))
        out = relu(out_s8)

        out = relu(self.block4_tr(self.norm4_tr(self.conv4_tr(out))))
        out = cat(out, out_s4)
        out = relu(self.block3_tr(self.norm3_tr(self.conv3_tr(out))))
        out = cat(out, out_s2)
        out = relu(self.block2_tr(self.norm2_tr(self.conv2_tr(out))))
        out = cat(out, out_s1)
        out = relu(self.conv1_tr(out))
        out = self.final(out)
        if self.normalize_feature:
            f = out.feats
            out = out.replace(f / (torch.linalg.vector_norm(f, dim=1, keepdim=True) + 1e-8))
        return out


def model_from_arch(arch: dict, profile: str = "custom") -> ResUNet:
    """Rebuild a :class:`ResUNet` from its ``arch`` dict (``method`` "fcgf", ``profile``)."""
    model = ResUNet(**arch)
    model.method = "fcgf"
    model.profile = profile
    return model


def profile_arch(profile: str) -> dict:
    """The ``arch`` dict of an FCGF network of ``profile`` (without building it)."""
    return profile_arch_from(FCGF_PROFILES, profile, "FCGF")


def build_fcgf(profile: str = "tiny", **overrides) -> ResUNet:
    """A freshly initialised FCGF network of the given profile (``"full"`` or ``"tiny"``).

    ``overrides`` replace entries of :data:`FCGF_PROFILES` (e.g. ``bn_momentum``).
    The module gets the attributes ``method = "fcgf"`` and ``profile``.
    """
    model = ResUNet(**profile_arch_from(FCGF_PROFILES, profile, "FCGF", overrides))
    model.method = "fcgf"
    model.profile = profile
    return model


def model_device(model: nn.Module) -> torch.device:
    """The device of a model's parameters."""
    return next(model.parameters()).device


def batched_input(
    coords_list: Sequence[np.ndarray | torch.Tensor],
    device: torch.device | str,
    in_channels: int = 1,
) -> SparseTensor:
    """A stride-1 input tensor from per-item (M_i, D) voxel coordinates, features = 1.

    Item ``b`` gets batch index ``b``; its rows keep their order, items are stacked in order.
    """
    rows = []
    for b, c in enumerate(coords_list):
        c = torch.as_tensor(np.asarray(c), dtype=torch.int64)
        rows.append(torch.cat([torch.full((c.shape[0], 1), b, dtype=torch.int64), c], dim=1))
    coords = torch.cat(rows, dim=0).to(device)
    feats = torch.ones((coords.shape[0], in_channels), dtype=torch.float32, device=device)
    return SparseTensor.from_coords(coords, feats)


@torch.no_grad()
def extract_features(
    model: ResUNet, points: np.ndarray, voxel_size: float = 1.0
) -> tuple[Voxels, torch.Tensor]:
    """FCGF features of one cloud: ``(voxels, features)``.

    ``points`` is (N, 3) metres. Returns the :class:`~mbesreg.learned.data.Voxels` of the
    cloud and the (M, C) float32 per-voxel features on the model's device (row m belongs
    to ``voxels.coords[m]``; ``features[voxels.inverse]`` gives one row per input point).
    The model is evaluated in eval mode (BN running statistics); its mode is restored.
    """
    vox = voxelize(points, voxel_size)
    was_training = model.training
    model.eval()
    try:
        x = batched_input([vox.coords], model_device(model), model.arch["in_channels"])
        feats = model(x).feats
    finally:
        model.train(was_training)
    return vox, feats
