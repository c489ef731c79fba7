"""BathyNN (Tan et al. 2023): PointNet++ dense features, a keypoint detector and a patch
descriptor, in plain torch (the fork's ``Matcher``; PyG 2.0.3 semantics).

Layers (``MLP`` = PyG 2.0.x ``MLP``: Linear, then for every further layer BatchNorm1d,
ReLU, dropout, Linear; so the last Linear is plain, no BN or ReLU after it):

========================  =============================================================
backbone.sa1              FPS ratio 0.2, radius 10 m (<= 64 neighbours), PointNetConv
                          MLP [1 + 3, 32, 32] on cat(x_j, pos_j - pos_i), max
backbone.sa2              FPS ratio 0.25 of those, 25 m (<= 64), MLP [32 + 3, 32, 64]
backbone.sa3              global: MLP [64 + 3, 64, 64] on cat(x, pos), max over the cloud
backbone.fp3/fp2/fp1      kNN interpolation k = 1, 3, 3 then MLP [64 + 64, 64, 64],
                          [64 + 32, 32, 32], [32 + 1, 32, 32, 32] (skip features second)
backbone.head             MLP [32, 32, 32, 32], dropout 0.5, no BN: 32-d dense features
detector                  MLP [32, 16, 8], Linear(8, 1), Softplus: a score per point
descriptor                PointNetConv over 15 m (<= 128 neighbours), MLP [32 + 3, 32, 32],
                          L2-normalised: the 32-d descriptor at any query position
========================  =============================================================

**39,489 parameters** (the fork's). Input: per cloud the xyz centred on the cloud's mean
(``MultibeamNpyForBathyNN``) and one feature ``sin(pi / 50 * pos[:, periodic_axis])``. The
fork computes it from ``pos[:, -2:-1]`` of the 3-column centred positions, which is the
**y** column (index 1), not depth; ``periodic_axis`` 1 is that, 2 would be the depth the
paper describes. Keypoint candidates are the ``int(0.73 * size_submap)`` points nearest the
cloud centre in XY (5110 of 7000); training keeps ``num_keypoints`` (512) of them by FPS,
inference those with a score above a threshold. FPS starts at a random index
(torch-cluster's default, ``fps_random_start``), drawn from the generator passed in.
Neighbour caps keep the lowest point indices (torch-cluster's CUDA kernel, see
:mod:`.ops`).

Module names differ from the fork's (``dense_feat.sa1_module.conv.local_nn`` is
``backbone.sa1.mlp`` here); :mod:`.convert` maps the two.
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .._arch import count_parameters, profile_arch_from
from .ops import (
    farthest_point_sampling,
    fps_count,
    gather_points,
    global_max_pool,
    knn_interpolate,
    radius_neighbours,
)

__all__ = [
    "BATHYNN_PROFILES",
    "MLP",
    "BathyNN",
    "PointConv",
    "build_bathynn",
    "count_parameters",
    "model_from_arch",
    "profile_arch",
]

#: Architecture of each profile (keyword arguments of :class:`BathyNN`).
BATHYNN_PROFILES: dict[str, dict] = {
    "full": {
        "in_features": 1,
        "out_features": 32,
        "desc_features": 32,
        "sa1_ratio": 0.2,
        "sa1_radius_m": 10.0,
        "sa2_ratio": 0.25,
        "sa2_radius_m": 25.0,
        "sa_max_neighbours": 64,
        "desc_radius_m": 15.0,
        "desc_max_neighbours": 128,
        "head_dropout": 0.5,
        "depth_period": math.pi / 50.0,
        "periodic_axis": 1,
        "size_submap": 7000,
        "candidate_ratio": 0.73,
        "num_keypoints": 512,
        "fps_random_start": True,
        "neighbour_order": "index",
    },
}
# the network is small already: the cpu profile is the full one (the recipe differs);
# tiny trains on 2000-point clouds (1460 candidates), 128 keypoints per cloud
BATHYNN_PROFILES["cpu"] = copy.deepcopy(BATHYNN_PROFILES["full"])
BATHYNN_PROFILES["tiny"] = {**BATHYNN_PROFILES["full"], "size_submap": 2000, "num_keypoints": 128}


class MLP(nn.Module):
    """PyG 2.0.x ``MLP(channels, dropout, batch_norm)``: Linear, then per further layer
    BatchNorm1d (or nothing), ReLU, dropout, Linear. Input (E, channels[0])."""

    def __init__(self, channels: Sequence[int], *, dropout: float = 0.0, batch_norm: bool = True):
        super().__init__()
        channels = [int(c) for c in channels]
        if len(channels) < 2:
            raise ValueError("an MLP needs at least two channel sizes")
        self.channels = channels
        self.dropout = float(dropout)
        self.lins = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(channels))
        self.norms = nn.ModuleList(
            nn.BatchNorm1d(c) if batch_norm else nn.Identity() for c in channels[1:-1]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.after_first(self.lins[0](x))

    def after_first(self, x: torch.Tensor) -> torch.Tensor:
        """The layers after the first Linear, on its output ``x``."""
        for lin, norm in zip(self.lins[1:], self.norms, strict=True):
            x = F.relu(norm(x))
            x = F.dropout(x, p=self.dropout, training=self.training)
            x = lin(x)
        return x


#: Queries per block of :meth:`PointConv._eval_max`.
_EVAL_CHUNK = 128


class PointConv(nn.Module):
    """PyG ``PointNetConv`` (no self loops, no global nn): at each query position q,
    ``max_j MLP(cat(x_j, pos_j - q))`` over its neighbours j; 0 where it has none.

    The first Linear is evaluated per point and per query instead of per edge:
    ``W [x_j; pos_j - q] + b = (W_x x_j + W_p pos_j) - (W_p q - b)`` (the same function; it
    saves building the (edges, C + 3) messages)."""

    def __init__(self, channels: Sequence[int]):
        super().__init__()
        self.mlp = MLP(channels)

    def forward(self, x, pos, query, idx, valid):
        """``x`` (B, N, C) or None, ``pos`` (B, N, 3), ``query`` (B, M, 3), neighbours
        ``idx``/``valid`` (B, M, K) from :func:`~.ops.radius_neighbours`: (B, M, C_out)."""
        lin0 = self.mlp.lins[0]
        c = 0 if x is None else x.shape[-1]
        w_x, w_p = lin0.weight[:, :c], lin0.weight[:, c:]
        per_point = pos @ w_p.T if x is None else x @ w_x.T + pos @ w_p.T  # (B, N, H)
        per_query = query @ w_p.T - lin0.bias  # (B, M, H)
        if not self.mlp.training:
            return self._eval_max(per_point, per_query, idx, valid)
        b_i, m_i, _ = torch.nonzero(valid, as_tuple=True)
        h = per_point[b_i, idx[valid]] - per_query[b_i, m_i]
        h = self.mlp.after_first(h)  # BN statistics over the real edges only
        B, M, K = idx.shape
        out = h.new_full((B, M, K, h.shape[-1]), -math.inf)
        out = out.masked_scatter(valid.unsqueeze(-1), h)
        out = out.max(dim=2).values
        return torch.where(valid.any(-1, keepdim=True), out, torch.zeros_like(out))

    @torch.no_grad()
    def _eval_max(self, per_point, per_query, idx, valid, chunk: int = _EVAL_CHUNK):
        """The eval-mode forward: BN is per channel, so run the grid of (query, slot)
        through the MLP and mask the max; ``chunk`` queries at a time (their (chunk, K, H)
        blocks stay in cache; the same values as one block, the tests compare them)."""
        B, M, _ = idx.shape
        H = per_point.shape[-1]
        out = per_point.new_empty((B, M, self.mlp.channels[-1]))
        for b in range(B):
            for s in range(0, M, chunk):
                i = idx[b, s : s + chunk]
                h = per_point[b].index_select(0, i.reshape(-1)).view(*i.shape, H)
                h.sub_(per_query[b, s : s + chunk].unsqueeze(1))
                h = self.mlp.after_first(h.view(-1, H)).view(*i.shape, -1)
                h.masked_fill_(~valid[b, s : s + chunk].unsqueeze(-1), -math.inf)
                out[b, s : s + chunk] = h.amax(dim=1)
        return torch.where(valid.any(-1, keepdim=True), out, torch.zeros_like(out))


class SetAbstraction(nn.Module):
    """FPS of ``ratio`` of the points, then a :class:`PointConv` over radius ``r``."""

    def __init__(self, ratio, radius_m, max_neighbours, channels, *, random_start, order):
        super().__init__()
        self.ratio = float(ratio)
        self.radius_m = float(radius_m)
        self.max_neighbours = int(max_neighbours)
        self.random_start = bool(random_start)
        self.order = order
        self.conv = PointConv(channels)

    @property
    def mlp(self) -> MLP:
        return self.conv.mlp

    def forward(self, x, pos, generator=None):
        n = fps_count(pos.shape[1], self.ratio)
        sel = farthest_point_sampling(pos, n, random_start=self.random_start, generator=generator)
        q = gather_points(pos, sel)
        idx, valid = radius_neighbours(pos, q, self.radius_m, self.max_neighbours, order=self.order)
        return self.conv(x, pos, q, idx, valid), q


class PointNet2(nn.Module):
    """The fork's ``PointNet2`` trunk: (B, N, 3) centred positions + (B, N, 1) feature ->
    (B, N, 32) dense features."""

    def __init__(self, arch: dict):
        super().__init__()
        f, p = arch["in_features"], 3
        kw = {"random_start": arch["fps_random_start"], "order": arch["neighbour_order"]}
        cap = arch["sa_max_neighbours"]
        self.sa1 = SetAbstraction(
            arch["sa1_ratio"], arch["sa1_radius_m"], cap, [f + p, 32, 32], **kw
        )
        self.sa2 = SetAbstraction(
            arch["sa2_ratio"], arch["sa2_radius_m"], cap, [32 + p, 32, 64], **kw
        )
        self.sa3 = MLP([64 + p, 64, 64])
        self.fp3 = MLP([64 + 64, 64, 64])
        self.fp2 = MLP([64 + 32, 32, 32])
        self.fp1 = MLP([32 + f, 32, 32, 32])
        self.head = MLP(
            [32, 32, 32, arch["out_features"]], dropout=arch["head_dropout"], batch_norm=False
        )

    @staticmethod
    def _flat(mlp: MLP, x: torch.Tensor) -> torch.Tensor:
        return mlp(x.reshape(-1, x.shape[-1])).reshape(*x.shape[:-1], -1)

    def forward(self, x0, pos0, generator=None):
        x1, pos1 = self.sa1(x0, pos0, generator)
        x2, pos2 = self.sa2(x1, pos1, generator)
        g = global_max_pool(self._flat(self.sa3, torch.cat([x2, pos2], dim=-1)))
        # fp3: the global feature sits at the origin; k = 1 gives it to every SA2 point
        x = knn_interpolate(g.unsqueeze(1), pos2.new_zeros((pos2.shape[0], 1, 3)), pos2, k=1)
        x = self._flat(self.fp3, torch.cat([x, x2], dim=-1))
        x = knn_interpolate(x, pos2, pos1, k=3)
        x = self._flat(self.fp2, torch.cat([x, x1], dim=-1))
        x = knn_interpolate(x, pos1, pos0, k=3)
        x = self._flat(self.fp1, torch.cat([x, x0], dim=-1))
        return self._flat(self.head, x)


class Detector(nn.Module):
    """Score per point: MLP [32, 16, 8], Linear(8, 1), Softplus."""

    def __init__(self, in_features: int):
        super().__init__()
        self.mlp = MLP([in_features, 16, 8])
        self.score = nn.Linear(8, 1)

    def forward(self, dense: torch.Tensor) -> torch.Tensor:
        """(B, N, C) dense features -> (B, N) scores (> 0)."""
        h = self.mlp(dense.reshape(-1, dense.shape[-1]))
        return F.softplus(self.score(h)).reshape(dense.shape[:-1])


class BathyNN(nn.Module):
    """The BathyNN network (see the module docstring); ``arch`` rebuilds it."""

    def __init__(self, **arch):
        super().__init__()
        base = copy.deepcopy(BATHYNN_PROFILES["full"])
        unknown = set(arch) - set(base)
        if unknown:
            raise ValueError(f"unknown BathyNN architecture keys: {sorted(unknown)}")
        base.update(arch)
        if base["neighbour_order"] not in ("index", "nearest"):
            raise ValueError(f"unknown neighbour_order {base['neighbour_order']!r}")
        self.arch = _jsonable(base)
        a = self.arch
        self.method = "bathynn"
        self.profile = "custom"
        self.voxel_size_m = None  # BathyNN works on points, not voxels
        self.backbone = PointNet2(a)
        self.detector = Detector(a["out_features"])
        self.descriptor = PointConv([a["out_features"] + 3, 32, a["desc_features"]])

    # --- sizes ----------------------------------------------------------------------------
    @property
    def num_candidates(self) -> int:
        """Keypoint candidates per cloud: ``int(size_submap * candidate_ratio)`` (5110)."""
        return int(self.arch["size_submap"] * self.arch["candidate_ratio"])

    @property
    def min_points(self) -> int:
        """The fewest points a cloud may have (the candidate count)."""
        return max(self.num_candidates, 1)

    # --- forward pieces -------------------------------------------------------------------
    def input_feature(self, pos: torch.Tensor) -> torch.Tensor:
        """(B, N, 1) ``sin(depth_period * pos[..., periodic_axis])`` of centred positions."""
        a = self.arch
        return torch.sin(a["depth_period"] * pos[..., a["periodic_axis"] : a["periodic_axis"] + 1])

    def dense_features(self, pos: torch.Tensor, generator=None) -> torch.Tensor:
        """(B, N, 32) dense features of centred clouds ``pos`` (B, N, 3)."""
        if pos.dim() != 3 or pos.shape[-1] != 3:
            raise ValueError(f"BathyNN input must be (B, N, 3), got {tuple(pos.shape)}")
        n = pos.shape[1]
        n_sa2 = fps_count(fps_count(n, self.arch["sa1_ratio"]), self.arch["sa2_ratio"])
        if n < self.min_points or n_sa2 < 3:
            raise ValueError(
                f"BathyNN needs clouds of at least {self.min_points} points "
                f"(the {self.num_candidates} keypoint candidates of a {self.arch['size_submap']}"
                f"-point submap), got {n}"
            )
        return self.backbone(self.input_feature(pos), pos, generator)

    def scores(self, dense: torch.Tensor) -> torch.Tensor:
        """(B, N) detector scores."""
        return self.detector(dense)

    def candidates(self, pos: torch.Tensor) -> torch.Tensor:
        """(B, num_candidates) indices of the points nearest the centre in XY (nearest
        first; ``topk`` of minus the XY norm of the centred positions, as the fork)."""
        d = pos[..., :2].norm(dim=-1)
        return torch.topk(-d, self.num_candidates, dim=1).indices

    def training_keypoints(self, pos: torch.Tensor, generator=None) -> torch.Tensor:
        """(B, num_keypoints) keypoint indices: FPS over the candidates (training)."""
        cand = self.candidates(pos)
        k = min(int(self.arch["num_keypoints"]), cand.shape[1])
        sel = farthest_point_sampling(
            gather_points(pos, cand),
            k,
            random_start=self.arch["fps_random_start"],
            generator=generator,
        )
        return torch.gather(cand, 1, sel)

    def describe(
        self,
        dense: torch.Tensor,
        pos: torch.Tensor,
        query: torch.Tensor,
        *,
        query_mask: torch.Tensor | None = None,
        chunk: int | None = None,
    ) -> torch.Tensor:
        """(B, M, 32) L2-normalised descriptors at ``query`` (B, M, 3) (centred frame) from the
        cloud's dense features ``dense`` and positions ``pos``. ``query_mask`` (B, M) bool
        marks padding queries (False) that get no edges (so no share in the BN statistics)
        and a zero descriptor. ``chunk`` splits the queries (eval mode only: in training the
        BN statistics would differ per chunk)."""
        a = self.arch
        step = query.shape[1] if not chunk or self.training else int(chunk)
        outs = []
        for s in range(0, query.shape[1], max(step, 1)):
            q = query[:, s : s + step]
            idx, valid = radius_neighbours(
                pos, q, a["desc_radius_m"], a["desc_max_neighbours"], order=a["neighbour_order"]
            )
            if query_mask is not None:
                valid = valid & query_mask[:, s : s + step].unsqueeze(-1)
            outs.append(F.normalize(self.descriptor(dense, pos, q, idx, valid), dim=-1))
        if not outs:
            return dense.new_zeros((dense.shape[0], 0, a["desc_features"]))
        return torch.cat(outs, dim=1)


def _jsonable(arch: dict) -> dict:
    out = {}
    for k, v in arch.items():
        if isinstance(v, bool | str) or v is None:
            out[k] = v
        elif isinstance(v, int) and k not in ("depth_period",):
            out[k] = int(v)
        else:
            out[k] = float(v)
    return out


def model_from_arch(arch: dict, profile: str = "custom") -> BathyNN:
    """Rebuild a :class:`BathyNN` from its ``arch`` dict."""
    model = BathyNN(**arch)
    model.profile = profile
    return model


def profile_arch(profile: str) -> dict:
    """The ``arch`` dict of a BathyNN of ``profile`` (without building it)."""
    return profile_arch_from(BATHYNN_PROFILES, profile, "BathyNN")


def build_bathynn(profile: str = "tiny", **overrides) -> BathyNN:
    """A freshly initialised BathyNN of the given profile (``tiny``, ``cpu`` or ``full``).

    ``overrides`` replace entries of :data:`BATHYNN_PROFILES` (e.g. ``size_submap``).
    """
    return model_from_arch(
        profile_arch_from(BATHYNN_PROFILES, profile, "BathyNN", overrides), profile
    )
