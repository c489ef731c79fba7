"""Predator (Huang et al., CVPR 2021) as the MBES fork ran it: KPFCNN with the ``kitti``
block list, in plain torch.

Layout (``C`` = ``first_feats_dim``, ``G`` = ``gnn_feats_dim``, ``D`` = ``final_feats_dim``;
layer ``l`` has grid ``2**l`` x ``first_subsampling_dl``, radius ``conv_radius`` x grid):

=========  ===========================================  ============================
encoder    block (input -> output channels)             fork module
=========  ===========================================  ============================
0          simple KPConv 1 -> C/2, layer 0              ``encoder_blocks.0``
1          resnet bottleneck C/2 -> C                   ``encoder_blocks.1``
2          strided bottleneck C -> C (to layer 1)       ``encoder_blocks.2``
3, 4       bottleneck C -> 2C, 2C -> 2C                 ``encoder_blocks.3``, ``.4``
5          strided 2C -> 2C (to layer 2)                ``encoder_blocks.5``
6, 7       4C                                           ...
8          strided 4C (to layer 3)
9, 10      8C
=========  ===========================================  ============================

A bottleneck block is: 1x1 (if the width changes) to out/4, KPConv out/4 -> out/4, 1x1 to
out (no activation), plus a shortcut (a max pool over the pooling neighbourhood when
strided, a 1x1 when the width changes), LeakyReLU 0.1. Every "batch norm" is the fork's
``BatchNormBlock``, which is an ``InstanceNorm1d`` without affine parameters over all
stacked points: it has no parameters and no running statistics, so ``bn_momentum`` (0.02)
is kept in ``arch`` for the record only and train and eval modes compute the same.

Then a 1x1 bottleneck 8C -> G, the GNN ``self, cross, self`` on the coarsest points of each
cloud (self: DGCNN edge convolutions on the k = 10 nearest points, instance norms and
LeakyReLU 0.2; cross: 4-head attention + a 2-layer MLP, residual; the reference cloud's
update already sees the updated source), a 1x1 projection G -> G and a 1x1 overlap score
G -> 1. The matchability prior of each coarse point is the softmax (temperature
``exp(epsilon) + 0.03``, ``epsilon`` learnt, initially -5) over its cosine similarity to
the other cloud's points, applied to their overlap scores. The decoder takes
``[score, prior, features]`` (G + 2), and three times nearest-upsamples, concatenates the
encoder's skip and applies a 1x1: (G + 2 + 4C) -> (G + 2) / 2, (+ 2C) -> G / 4 (rounded as
the fork), (+ C) -> D + 2 (no norm, no activation). Outputs: D-dim L2-normalised
descriptors, overlap and saliency (matchability) sigmoids, per layer-0 point.

Kernel points are non-trainable parameters (in the state dict, as in the fork) drawn per
convolution from a seeded generator (:mod:`.kernels`). ``full`` has **22,766,643**
parameters counting them (495) and ``epsilon``, as the fork's log line counts.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .._arch import count_parameters, profile_arch_from
from .kernels import layer_kernel_points
from .ops import Batch

__all__ = [
    "ENCODER_LAYERS",
    "PREDATOR_PROFILES",
    "Predator",
    "build_predator",
    "count_parameters",
    "model_from_arch",
    "profile_arch",
]

#: Encoder blocks of the ``kitti`` list: (kind, layer, output width as a multiple of C).
ENCODER_LAYERS: tuple[tuple[str, int, int], ...] = (
    ("simple", 0, 1),
    ("resnetb", 0, 1),
    ("strided", 0, 1),
    ("resnetb", 1, 2),
    ("resnetb", 1, 2),
    ("strided", 1, 2),
    ("resnetb", 2, 4),
    ("resnetb", 2, 4),
    ("strided", 2, 4),
    ("resnetb", 3, 8),
    ("resnetb", 3, 8),
)
NUM_LAYERS = 4

_FULL = {
    "first_feats_dim": 256,
    "gnn_feats_dim": 256,
    "final_feats_dim": 32,
    "in_feats_dim": 1,
    "num_kernel_points": 15,
    "kp_extent": 2.0,
    "conv_radius": 4.25,
    "first_subsampling_dl": 1.0,
    "bn_momentum": 0.02,
    "dgcnn_k": 10,
    "num_head": 4,
    "gnn_layers": ["self", "cross", "self"],
    # neighbour caps per layer (Predator calibrates them on the training set: 80 % of the
    # neighbourhoods fit); these are the calibration on make_synthetic_pair(seed),
    # seeds 0-3 (7000 points a cloud)
    "neighbor_limits": [61, 73, 93, 91],
    "kernel_seed": 0,
}

#: Architecture of each profile (keyword arguments of :class:`Predator`).
PREDATOR_PROFILES: dict[str, dict] = {
    "full": _FULL,
    "cpu": {**_FULL, "first_feats_dim": 64, "gnn_feats_dim": 64},
    "tiny": {**_FULL, "first_feats_dim": 32, "gnn_feats_dim": 32},
}


def _tracked(x: torch.Tensor) -> bool:
    return torch.is_grad_enabled() and x.requires_grad


def gather_rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows ``idx`` (any int64 shape) of ``x`` (N, C) padded with a zero row at index N (the
    shadow neighbour): ``(*idx.shape, C)``. Without autograd, ``index_select`` of the flat
    indices: the same copy as ``x[idx]``, several times faster on CPU; with it, ``x[idx]``,
    whose backward pass accumulates the gradient as training always has."""
    padded = torch.cat([x, torch.zeros_like(x[:1])], dim=0)
    if _tracked(padded):
        return padded[idx]
    return padded.index_select(0, idx.reshape(-1)).view(*idx.shape, x.shape[1])


@torch.no_grad()
def _max_pool(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``gather_rows(x, idx).amax(dim=1)`` (the max of each row's neighbours, the shadow
    row 0) for blocks of rows gathered into one buffer: the same maxima."""
    padded = torch.cat([x, torch.zeros_like(x[:1])], dim=0)
    Nq, H = idx.shape
    C = x.shape[1]
    out = x.new_empty((Nq, C))
    step = max(1, min(Nq, _BLOCK_ELEMENTS // max(1, H * C)))
    buf = x.new_empty((step * H, C))
    for a in range(0, Nq, step):
        flat = idx[a : a + step].reshape(-1)
        g = buf[: len(flat)]
        torch.index_select(padded, 0, flat, out=g)
        torch.amax(g.view(-1, H, C), dim=1, out=out[a : a + step])
    return out


def instance_norm(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Normalise each channel of (N, C) features over the N points (biased variance)."""
    mean = x.mean(dim=0, keepdim=True)
    var = x.var(dim=0, unbiased=False, keepdim=True)
    return (x - mean) / torch.sqrt(var + eps)


def _norm_act(x: torch.Tensor, relu: bool = True) -> torch.Tensor:
    """:func:`instance_norm` of a layer's fresh output ``x``, then LeakyReLU 0.1 if
    ``relu``; in place when no gradient is tracked (the same values)."""
    if _tracked(x):
        x = instance_norm(x)
        return F.leaky_relu(x, 0.1) if relu else x
    mean = x.mean(dim=0, keepdim=True)
    var = x.var(dim=0, unbiased=False, keepdim=True)
    x.sub_(mean).div_(torch.sqrt(var + 1e-5))
    return F.leaky_relu(x, 0.1, inplace=True) if relu else x


class KPConv(nn.Module):
    """Rigid kernel point convolution: linear influence ``max(0, 1 - d / extent)``, sum
    over kernel points, divided by the number of neighbours with a positive feature sum
    (the fork's normaliser; at least 1). ``weights`` (K, C_in, C_out)."""

    def __init__(self, kernel_points: np.ndarray, in_channels: int, out_channels: int, extent):
        super().__init__()
        k = len(kernel_points)
        self.extent = float(extent)
        self.weights = nn.Parameter(torch.zeros(k, in_channels, out_channels))
        nn.init.kaiming_uniform_(self.weights, a=math.sqrt(5))
        self.kernel_points = nn.Parameter(
            torch.as_tensor(kernel_points, dtype=torch.float32), requires_grad=False
        )

    @torch.no_grad()
    def influence(self, q_pts, s_pts, neighb_inds) -> torch.Tensor:
        """(Nq, K, H) kernel point influences on the neighbours (no gradient: the points
        and the kernel points are fixed)."""
        kp = self.kernel_points
        flat = neighb_inds.reshape(-1)
        shadow = s_pts.new_full((1,), 1e6)
        # |rel - kp| coordinate by coordinate, rel = neighbour - query: three (Nq, H, K)
        # passes over contiguous per-coordinate gathers (1.7x faster than a norm over a
        # trailing axis of 3, same values up to rounding)
        d2 = None
        for i in range(3):
            s_i = torch.cat([s_pts[:, i], shadow]).index_select(0, flat)
            rel = s_i.view(neighb_inds.shape) - q_pts[:, i : i + 1]  # (Nq, H)
            t = (rel.unsqueeze(-1) - kp[:, i]).square_()
            d2 = t if d2 is None else d2.add_(t)
        w = d2.sqrt_().mul_(-1.0 / self.extent).add_(1.0).clamp_(min=0.0)
        return w.transpose(1, 2)

    def forward(self, q_pts, s_pts, neighb_inds, x):
        if not (_tracked(x) or _tracked(self.weights)):
            return self._forward_blocks(q_pts, s_pts, neighb_inds, x)
        w = self.influence(q_pts, s_pts, neighb_inds)
        nx = gather_rows(x, neighb_inds)  # (Nq, H, C_in)
        wf = torch.matmul(w, nx)  # (Nq, K, C_in)
        out = wf.reshape(len(wf), -1) @ self.weights.reshape(-1, self.weights.shape[2])
        n_valid = (nx.sum(dim=-1) > 0).sum(dim=-1).clamp(min=1)
        return out / n_valid.unsqueeze(1).to(out.dtype)

    @torch.no_grad()
    def _forward_blocks(self, q_pts, s_pts, neighb_inds, x):
        """:meth:`forward` without autograd, the influences and the kernel sums computed
        for blocks of queries of :data:`_BLOCK_ELEMENTS` (query, neighbour, kernel point)
        entries in buffers allocated once, which stay in cache; the same operations on the
        same values as in one block (``bmm`` multiplies each query's matrices on their
        own; the tests compare both)."""
        kp = self.kernel_points
        Nq, H = neighb_inds.shape
        K, C = len(kp), x.shape[1]
        padded = torch.cat([x, torch.zeros_like(x[:1])], dim=0)
        # neighbours with a positive feature sum: each row's sum, gathered
        positive = (padded.sum(dim=-1) > 0).index_select(0, neighb_inds.reshape(-1))
        n_valid = positive.view(Nq, H).sum(dim=-1).clamp(min=1)
        shadow = s_pts.new_full((1,), 1e6)
        coords = [torch.cat([s_pts[:, i], shadow]) for i in range(3)]
        wf = x.new_empty((Nq, K, C))
        step = max(1, min(Nq, _BLOCK_ELEMENTS // max(1, H * K)))
        d2_buf, t_buf = x.new_empty((step, K, H)), x.new_empty((step, K, H))
        kp_cols = [kp[:, i].view(1, K, 1) for i in range(3)]
        rel_buf, nx_buf = x.new_empty(step * H), x.new_empty((step * H, C))
        for a in range(0, Nq, step):
            flat = neighb_inds[a : a + step].reshape(-1)
            m = len(flat) // max(H, 1)
            d2, t, rel, nx = d2_buf[:m], t_buf[:m], rel_buf[: m * H], nx_buf[: m * H]
            for i in range(3):  # as influence(): rel = neighbour - query, per coordinate
                torch.index_select(coords[i], 0, flat, out=rel)
                r = rel.view(m, H).sub_(q_pts[a : a + m, i : i + 1])
                out = d2 if i == 0 else t
                torch.sub(r.unsqueeze(1), kp_cols[i], out=out).square_()
                if i:
                    d2.add_(t)
            w = d2.sqrt_().mul_(-1.0 / self.extent).add_(1.0).clamp_(min=0.0)
            torch.index_select(padded, 0, flat, out=nx)
            torch.matmul(w, nx.view(m, H, C), out=wf[a : a + m])
        out = wf.reshape(Nq, -1) @ self.weights.reshape(-1, self.weights.shape[2])
        return out / n_valid.unsqueeze(1).to(out.dtype)


#: (query, neighbour, kernel point) entries per block of :meth:`KPConv._forward_blocks`.
_BLOCK_ELEMENTS = 1 << 18


class Unary(nn.Module):
    """1x1 (bias-free), instance norm, LeakyReLU 0.1 (optional)."""

    def __init__(self, c_in: int, c_out: int, relu: bool = True):
        super().__init__()
        self.linear = nn.Linear(c_in, c_out, bias=False)
        self.relu = relu

    def forward(self, x):
        return _norm_act(self.linear(x), self.relu)


class EncoderBlock(nn.Module):
    """A ``simple`` KPConv block or a (strided) ResNet bottleneck KPConv block."""

    def __init__(self, kind: str, layer: int, c_in: int, c_out: int, kernel_points, extent):
        super().__init__()
        self.kind = kind
        self.layer = layer
        k_dim = c_out // 2 if kind == "simple" else c_out // 4
        self.down = Unary(c_in, k_dim) if kind != "simple" and c_in != k_dim else None
        self.conv = KPConv(kernel_points, c_in if kind == "simple" else k_dim, k_dim, extent)
        if kind != "simple":
            self.up = Unary(k_dim, c_out, relu=False)
            self.shortcut = Unary(c_in, c_out, relu=False) if c_in != c_out else None

    def forward(self, x, batch: Batch):
        pts = batch["points"]
        if self.kind == "strided":
            q, s, nb = pts[self.layer + 1], pts[self.layer], batch["pools"][self.layer]
        else:
            q, s, nb = pts[self.layer], pts[self.layer], batch["neighbors"][self.layer]
        if self.kind == "simple":
            return _norm_act(self.conv(q, s, nb, x))
        h = self.down(x) if self.down is not None else x
        h = _norm_act(self.conv(q, s, nb, h))
        h = self.up(h)
        if self.kind == "strided":  # max pool over the pooling neighbourhood
            x = gather_rows(x, nb).max(dim=1).values if _tracked(x) else _max_pool(x, nb)
        if self.shortcut is not None:
            x = self.shortcut(x)
        if _tracked(h) or _tracked(x):
            return F.leaky_relu(h + x, 0.1)
        return F.leaky_relu(h.add_(x), 0.1, inplace=True)


def _norm_over(x: torch.Tensor, dims, eps: float = 1e-5) -> torch.Tensor:
    mean = x.mean(dim=dims, keepdim=True)
    var = x.var(dim=dims, unbiased=False, keepdim=True)
    return (x - mean) / torch.sqrt(var + eps)


def knn_indices(coords: torch.Tensor, k: int) -> torch.Tensor:
    """(N, k) indices of the k nearest other points of (N, 3) coordinates."""
    if len(coords) < k + 1:
        raise ValueError(
            f"predator: a cloud has {len(coords)} points at the coarsest layer, the GNN's "
            f"k-nearest-neighbour graph needs at least {k + 1} (the cloud is too small)"
        )
    d2 = torch.cdist(coords, coords).square()
    return d2.topk(k + 1, dim=1, largest=False, sorted=True).indices[:, 1:]


class SelfLayer(nn.Module):
    """DGCNN edge convolutions on the coordinate kNN graph (the fork's ``SelfAttention``)."""

    def __init__(self, dim: int, k: int):
        super().__init__()
        self.k = k
        self.edge1 = nn.Linear(2 * dim, dim, bias=False)
        self.edge2 = nn.Linear(2 * dim, 2 * dim, bias=False)
        self.fuse = nn.Linear(4 * dim, dim, bias=False)

    def _edge(self, lin, x, idx):
        centre = x.unsqueeze(1).expand(-1, idx.shape[1], -1)
        e = lin(torch.cat([centre, x[idx] - centre], dim=2))  # (N, k, C)
        return F.leaky_relu(_norm_over(e, (0, 1)), 0.2).max(dim=1).values

    def forward(self, coords, x):
        idx = knn_indices(coords, self.k)
        x1 = self._edge(self.edge1, x, idx)
        x2 = self._edge(self.edge2, x1, idx)
        h = self.fuse(torch.cat([x, x1, x2], dim=1))
        return F.leaky_relu(_norm_over(h, (0,)), 0.2)


class CrossLayer(nn.Module):
    """Multi-head attention from one cloud to the other, then an MLP of [x, message].

    Channel ``c`` belongs to head ``c % heads`` (the fork's ``view(dim, heads)`` layout).
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"gnn_feats_dim {dim} is not divisible by num_head {heads}")
        self.heads = heads
        self.merge = nn.Linear(dim, dim)
        # the fork deep-copies the merge layer: all four start with the same weights
        self.query = copy.deepcopy(self.merge)
        self.key = copy.deepcopy(self.merge)
        self.value = copy.deepcopy(self.merge)
        self.mlp1 = nn.Linear(2 * dim, 2 * dim)
        self.mlp2 = nn.Linear(2 * dim, dim)
        nn.init.zeros_(self.mlp2.bias)

    def forward(self, x, source):
        n, c = x.shape
        h = self.heads
        q = self.query(x).reshape(n, c // h, h)
        k = self.key(source).reshape(len(source), c // h, h)
        v = self.value(source).reshape(len(source), c // h, h)
        scores = torch.einsum("dhn,dhm->hnm", q.permute(1, 2, 0), k.permute(1, 2, 0))
        prob = torch.softmax(scores / math.sqrt(c // h), dim=-1)
        msg = torch.einsum("hnm,mdh->ndh", prob, v).reshape(n, c)
        msg = self.merge(msg)
        y = F.relu(_norm_over(self.mlp1(torch.cat([x, msg], dim=1)), (0,)))
        return self.mlp2(y)


class Predator(nn.Module):
    """The KPFCNN of the module docstring; ``forward(batch)`` -> (feats, overlap, saliency).

    ``batch`` is a :class:`~.ops.Batch` of two stacked clouds (source, reference) from
    :func:`~.ops.collate` with this model's ``arch`` (see :meth:`collate`).
    """

    def __init__(
        self,
        *,
        first_feats_dim: int = 256,
        gnn_feats_dim: int = 256,
        final_feats_dim: int = 32,
        in_feats_dim: int = 1,
        num_kernel_points: int = 15,
        kp_extent: float = 2.0,
        conv_radius: float = 4.25,
        first_subsampling_dl: float = 1.0,
        bn_momentum: float = 0.02,
        dgcnn_k: int = 10,
        num_head: int = 4,
        gnn_layers=("self", "cross", "self"),
        neighbor_limits=(61, 73, 93, 91),
        kernel_seed: int = 0,
    ):
        super().__init__()
        self.arch = {
            "first_feats_dim": int(first_feats_dim),
            "gnn_feats_dim": int(gnn_feats_dim),
            "final_feats_dim": int(final_feats_dim),
            "in_feats_dim": int(in_feats_dim),
            "num_kernel_points": int(num_kernel_points),
            "kp_extent": float(kp_extent),
            "conv_radius": float(conv_radius),
            "first_subsampling_dl": float(first_subsampling_dl),
            "bn_momentum": float(bn_momentum),
            "dgcnn_k": int(dgcnn_k),
            "num_head": int(num_head),
            "gnn_layers": [str(s) for s in gnn_layers],
            "neighbor_limits": [int(v) for v in neighbor_limits],
            "kernel_seed": int(kernel_seed),
        }
        if len(self.arch["neighbor_limits"]) != NUM_LAYERS:
            raise ValueError(f"neighbor_limits needs {NUM_LAYERS} entries")
        unknown = set(self.arch["gnn_layers"]) - {"self", "cross"}
        if unknown:
            raise ValueError(f"unknown GNN layer types {sorted(unknown)} (self, cross)")
        self.method = "predator"
        self.profile = "custom"
        self.voxel_size_m = None
        c, g, d = int(first_feats_dim), int(gnn_feats_dim), int(final_feats_dim)
        self.final_feats_dim = d
        rng = np.random.default_rng(int(kernel_seed))
        blocks, c_in = [], int(in_feats_dim)
        for kind, layer, mult in ENCODER_LAYERS:
            c_out = c * mult
            radius = conv_radius * first_subsampling_dl * 2**layer
            extent = kp_extent * first_subsampling_dl * 2**layer
            kp = layer_kernel_points(num_kernel_points, radius, rng)
            blocks.append(EncoderBlock(kind, layer, c_in, c_out, kp, extent))
            c_in = c_out // 2 if kind == "simple" else c_out
        self.encoder = nn.ModuleList(blocks)
        self.skip_blocks = (2, 5, 8)  # the skips are the inputs of the strided blocks
        skip_dims = [c, 2 * c, 4 * c]
        self.bottleneck = nn.Linear(c_in, g)
        self.gnn = nn.ModuleList(
            SelfLayer(g, dgcnn_k) if name == "self" else CrossLayer(g, num_head)
            for name in self.arch["gnn_layers"]
        )
        self.proj = nn.Linear(g, g)
        self.score = nn.Linear(g, 1)
        self.epsilon = nn.Parameter(torch.tensor(-5.0))
        w1 = (g + 2) // 2
        w2 = w1 // 2
        self.decoder = nn.ModuleList(
            [
                Unary(g + 2 + skip_dims[2], w1),
                Unary(w1 + skip_dims[1], w2),
                nn.Linear(w2 + skip_dims[0], d + 2, bias=False),
            ]
        )

    # ---------------------------------------------------------------------------------
    def collate(self, src: np.ndarray, ref: np.ndarray) -> Batch:
        """The network input for one pair (CPU tensors; move with ``batch.to(device)``)."""
        from .ops import collate

        a = self.arch
        return collate(
            [src, ref],
            num_layers=NUM_LAYERS,
            first_subsampling_dl=a["first_subsampling_dl"],
            conv_radius=a["conv_radius"],
            neighbor_limits=a["neighbor_limits"],
            nearest_upsamples=True,
        )

    def _gnn(self, coords0, coords1, x0, x1):
        for name, layer in zip(self.arch["gnn_layers"], self.gnn, strict=True):
            if name == "cross":
                x0 = x0 + layer(x0, x1)
                x1 = x1 + layer(x1, x0)
            else:
                x0 = layer(coords0, x0)
                x1 = layer(coords1, x1)
        return x0, x1

    def forward(self, batch: Batch):
        x = batch["features"]
        skips = []
        for i, block in enumerate(self.encoder):
            if i in self.skip_blocks:
                skips.append(x)
            x = block(x, batch)
        n_src = int(batch["lengths"][-1][0])
        pts_c = batch["points"][-1]
        f = self.bottleneck(x)
        f0, f1 = self._gnn(pts_c[:n_src], pts_c[n_src:], f[:n_src], f[n_src:])
        f = self.proj(torch.cat([f0, f1], dim=0))
        s = self.score(f)  # (Nc, 1)
        fn = F.normalize(f, p=2, dim=1)
        sim = fn[:n_src] @ fn[n_src:].T
        temperature = torch.exp(self.epsilon) + 0.03
        prior = torch.cat(
            [
                torch.softmax(sim / temperature, dim=1) @ s[n_src:],
                torch.softmax(sim.T / temperature, dim=1) @ s[:n_src],
            ],
            dim=0,
        )
        x = torch.cat([s, prior, f], dim=1)
        for j, lin in enumerate(self.decoder):
            layer = NUM_LAYERS - 1 - j
            up = batch["upsamples"][layer - 1]
            x = gather_rows(x, up[:, 0])
            x = lin(torch.cat([x, skips.pop()], dim=1))
        d = self.final_feats_dim
        feats = F.normalize(x[:, :d], p=2, dim=1)
        overlap = torch.nan_to_num(torch.sigmoid(x[:, d]), nan=0.0, posinf=0.0, neginf=0.0)
        saliency = torch.nan_to_num(torch.sigmoid(x[:, d + 1]), nan=0.0, posinf=0.0, neginf=0.0)
        return feats, overlap, saliency


def model_from_arch(arch: dict, profile: str = "custom") -> Predator:
    """Rebuild a :class:`Predator` from its ``arch`` dict."""
    model = Predator(**arch)
    model.profile = profile
    return model


#: ``arch`` entries a profile does not fix: calibrated / data-dependent (neighbour caps,
#: grid) or without effect on the weights' layout (the kernel seed, the unused momentum).
_FREE_KEYS = ("neighbor_limits", "first_subsampling_dl", "kernel_seed", "bn_momentum")


def profile_arch(profile: str) -> dict:
    """What ``profile`` fixes of a Predator's ``arch`` (widths, kernel, GNN), without
    building it; the neighbour caps, grid size and kernel seed are left out."""
    arch = profile_arch_from(PREDATOR_PROFILES, profile, "Predator")
    return {k: v for k, v in arch.items() if k not in _FREE_KEYS}


def build_predator(profile: str = "tiny", **overrides) -> Predator:
    """A freshly initialised Predator of the given profile (``tiny``, ``cpu`` or ``full``).

    ``overrides`` replace entries of :data:`PREDATOR_PROFILES` (e.g. ``neighbor_limits``).
    """
    return model_from_arch(
        profile_arch_from(PREDATOR_PROFILES, profile, "Predator", overrides), profile
    )
