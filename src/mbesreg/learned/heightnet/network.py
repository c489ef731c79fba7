"""HeightNet: a small 2-D U-Net giving dense descriptors of a bathymetric height map.

Input: the ``(2, H, W)`` height map of :mod:`.raster` (plane-removed relief, occupancy).
Encoder: ``levels`` stages; stage 0 works at the map's resolution with ``width`` channels,
stage ``l`` halves the resolution (2x2 max-pool) and has ``width * 2**l`` channels; each
stage is two 3x3 convolutions with LeakyReLU (slope 0.1). Decoder: per level, nearest
upsampling x2, concatenation with the encoder's skip of that level, two 3x3 convolutions.
Head: a 1x1 convolution to ``out_dim`` channels, L2-normalised per cell. No normalisation
layers: statistics over a map would mix the empty cells around a cloud, which differ
between two crops of the same seafloor. Padding of the convolutions is zeros (= empty, as
the occupancy channel says).

The raster parameters (``cell_m``, ``height_scale_m``, ``height_clip``) are part of the
architecture (``arch``) so that a checkpoint rasterises as it was trained.

Profiles: ``tiny`` (width 8, 3 levels: CI), ``cpu`` (width 16, 4 levels: trains in minutes
on one CPU thread), ``full`` (width 32, 4 levels: a GPU).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "HEIGHTNET_PROFILES",
    "HeightNet",
    "build_heightnet",
    "count_parameters",
    "model_from_arch",
    "profile_arch",
]

_RASTER = {"cell_m": 2.0, "height_scale_m": 2.0, "height_clip": 6.0}

#: Architecture of each profile (what a checkpoint records as ``arch``).
HEIGHTNET_PROFILES: dict[str, dict] = {
    "tiny": {"in_channels": 2, "width": 8, "levels": 3, "out_dim": 32, **_RASTER},
    "cpu": {"in_channels": 2, "width": 16, "levels": 4, "out_dim": 32, **_RASTER},
    "full": {"in_channels": 2, "width": 32, "levels": 4, "out_dim": 32, **_RASTER},
}


def profile_arch(profile: str) -> dict:
    """The architecture dict of ``profile`` (a copy); unknown profiles raise ValueError."""
    if profile not in HEIGHTNET_PROFILES:
        raise ValueError(f"unknown heightnet profile {profile!r}; use one of "
                         f"{sorted(HEIGHTNET_PROFILES)}")  # fmt: skip
    return copy.deepcopy(HEIGHTNET_PROFILES[profile])


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.LeakyReLU(0.1),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.LeakyReLU(0.1),
    )


class HeightNet(nn.Module):
    """The U-Net of the module docstring; ``forward`` maps (B, C, H, W) maps with H and W
    multiples of :attr:`multiple` to (B, out_dim, H, W) unit-norm descriptors."""

    method = "heightnet"

    def __init__(self, arch: dict, profile: str = "custom"):
        super().__init__()
        self.arch = copy.deepcopy(dict(arch))
        self.profile = profile
        w, L = int(arch["width"]), int(arch["levels"])
        if L < 1 or w < 1:
            raise ValueError("heightnet needs width >= 1 and levels >= 1")
        chans = [w * 2**level for level in range(L)]
        c_in = [int(arch["in_channels"]), *chans[:-1]]
        self.enc = nn.ModuleList([_block(c_in[i], chans[i]) for i in range(L)])
        self.dec = nn.ModuleList([_block(chans[i + 1] + chans[i], chans[i]) for i in range(L - 1)])
        self.head = nn.Conv2d(chans[0], int(arch["out_dim"]), 1)

    @property
    def multiple(self) -> int:
        """Map sides must be multiples of this (the total down-sampling)."""
        return 2 ** (int(self.arch["levels"]) - 1)

    @property
    def raster_params(self) -> dict:
        """Keyword arguments of :func:`.raster.rasterize` this model was trained with."""
        a = self.arch
        return {
            "cell_m": float(a["cell_m"]),
            "height_scale_m": float(a["height_scale_m"]),
            "height_clip": float(a["height_clip"]),
            "multiple": self.multiple,
        }

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, block in enumerate(self.enc):
            if i > 0:
                x = F.max_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        for i in range(len(self.dec) - 1, -1, -1):
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            x = self.dec[i](torch.cat([x, skips[i]], dim=1))
        return F.normalize(self.head(x), dim=1)


def build_heightnet(profile: str = "cpu", **overrides) -> HeightNet:
    """A freshly initialised :class:`HeightNet` of ``profile`` (``overrides`` change arch
    keys; the result's profile is then ``"custom"``)."""
    arch = profile_arch(profile)
    unknown = sorted(set(overrides) - set(arch))
    if unknown:
        raise ValueError(f"unknown heightnet architecture keys: {unknown}")
    arch.update(overrides)
    return HeightNet(arch, profile=profile if not overrides else "custom")


def model_from_arch(arch: dict, profile: str = "custom") -> HeightNet:
    """Rebuild a :class:`HeightNet` from a checkpoint's ``arch`` (for the checkpoint loader)."""
    return HeightNet(arch, profile=profile)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
