"""The pre-optimisation sparse convolution, kept as the baseline of ``bench_fcgf_step.py``.

This is :mod:`mbesreg.learned.sparse` as it was before the im2col / dense-grid kernel maps
(trimmed to what an FCGF training step needs): coordinate sets per tensor stride by
``torch.unique(dim=0)``, neighbour look-up by one sorted-key ``searchsorted`` per chunk of
kernel offsets (with clamping to the coordinate box), and the convolution as one gather,
matrix product and ``index_add_`` per kernel offset, with the hand-written backward that
keeps only its inputs. Kernel offsets, tensor strides and the kernel layout
``(kernel volume, C_in, C_out)`` are MinkowskiEngine's, as in the package.

:func:`use_baseline` routes every :class:`~mbesreg.learned.sparse.SparseConv` of a model
through this code (same parameters, same state dict); :func:`batched_input_v0` builds the
matching input tensor (this module's :class:`CoordinateManager`). Batch norm, ReLU and the
skip concatenation of the package work on these tensors unchanged.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from mbesreg.learned.sparse import HYPERCROSS, HYPERCUBE, SparseConv

__all__ = ["CoordinateManager", "SparseTensor", "batched_input_v0", "use_baseline"]

# Queries per look-up chunk when building kernel maps (bounds the temporary memory).
_QUERY_CHUNK = 1 << 20


def kernel_offsets(dimension: int, kernel_size: int, region: str = HYPERCUBE) -> torch.Tensor:
    """Kernel offsets in MinkowskiEngine's order, as a (kernel volume, D) int64 tensor."""
    r = kernel_size // 2
    if region == HYPERCUBE:
        flat = torch.arange(kernel_size**dimension, dtype=torch.int64)
        cols = [(flat // kernel_size**d) % kernel_size - r for d in range(dimension)]
        return torch.stack(cols, dim=1)
    if region == HYPERCROSS:
        rows = [[0] * dimension]
        for axis in range(dimension):
            for ind in range(kernel_size - 1):
                step = ind + 1 if ind < r else ind - 2 * r
                row = [0] * dimension
                row[axis] = step
                rows.append(row)
        return torch.tensor(rows, dtype=torch.int64).reshape(-1, dimension)
    raise ValueError(f"unknown kernel region {region!r}")


@dataclass
class KernelMap:
    """Pairs (input row, output row) per kernel offset of one convolution."""

    in_idx: list[torch.Tensor]
    out_idx: list[torch.Tensor]
    identity: list[bool]
    n_in: int
    n_out: int

    def __len__(self) -> int:
        return len(self.in_idx)


@dataclass
class _Table:
    lo: torch.Tensor
    hi: torch.Tensor
    mult: torch.Tensor
    keys: torch.Tensor
    order: torch.Tensor


class CoordinateManager:
    """Coordinate sets per tensor stride and cached kernel maps of one (batched) input."""

    def __init__(self, coords: torch.Tensor):
        coords = torch.as_tensor(coords).to(torch.int64).contiguous()
        self.dimension = coords.shape[1] - 1
        self.device = coords.device
        self._coords: dict[int, torch.Tensor] = {1: coords}
        self._tables: dict[int, _Table] = {}
        self._maps: dict[tuple, KernelMap] = {}
        table = self._table(1)
        if table.keys.numel() > 1 and bool((table.keys[1:] == table.keys[:-1]).any()):
            raise ValueError("coords contain duplicate rows; voxelise/unique them first")

    def coords(self, stride: int) -> torch.Tensor:
        stride = int(stride)
        if stride not in self._coords:
            base = self._coords[1]
            c = base.clone()
            c[:, 1:] = torch.div(base[:, 1:], stride, rounding_mode="floor") * stride
            self._coords[stride] = torch.unique(c, dim=0)
        return self._coords[stride]

    def _table(self, stride: int) -> _Table:
        if stride in self._tables:
            return self._tables[stride]
        c = self.coords(stride).clone()
        c[:, 1:] = torch.div(c[:, 1:], stride, rounding_mode="floor")
        lo = c.min(dim=0).values
        hi = c.max(dim=0).values
        extent = [int(v) for v in (hi - lo + 1).tolist()]
        mult = [math.prod(extent[d + 1 :]) for d in range(len(extent))]
        mult_t = torch.tensor(mult, dtype=torch.int64, device=c.device)
        keys = ((c - lo) * mult_t).sum(dim=1)
        keys, order = torch.sort(keys)
        table = _Table(lo, hi, mult_t, keys, order)
        self._tables[stride] = table
        return table

    def lookup(self, stride: int, query: torch.Tensor) -> torch.Tensor:
        table = self._table(stride)
        n = table.keys.numel()
        q = query.clone()
        q[:, 1:] = torch.div(q[:, 1:], stride, rounding_mode="floor")
        inside = ((q >= table.lo) & (q <= table.hi)).all(dim=1)
        q = torch.minimum(torch.maximum(q, table.lo), table.hi)
        keys = ((q - table.lo) * table.mult).sum(dim=1)
        pos = torch.searchsorted(table.keys, keys).clamp_(max=n - 1)
        found = inside & (table.keys[pos] == keys)
        return torch.where(found, table.order[pos], torch.full_like(pos, -1))

    def kernel_map(self, in_stride, out_stride, kernel_size, region=HYPERCUBE, dilation=1):
        key = (int(in_stride), int(out_stride), int(kernel_size), region, int(dilation))
        if key in self._maps:
            return self._maps[key]
        out_c = self.coords(out_stride)
        n_in = self.coords(in_stride).shape[0]
        n_out = out_c.shape[0]
        offsets = kernel_offsets(self.dimension, kernel_size, region).to(self.device)
        offsets = offsets * (in_stride * dilation)
        k_vol = offsets.shape[0]
        in_idx: list[torch.Tensor] = []
        out_idx: list[torch.Tensor] = []
        identity: list[bool] = []
        per_chunk = max(1, _QUERY_CHUNK // max(n_out, 1))
        for start in range(0, k_vol, per_chunk):
            offs = offsets[start : start + per_chunk]
            n_k = offs.shape[0]
            q = out_c.unsqueeze(0).repeat(n_k, 1, 1)
            q[:, :, 1:] += offs.unsqueeze(1)
            found = self.lookup(in_stride, q.reshape(-1, out_c.shape[1])).reshape(n_k, n_out)
            k_i, o_i = torch.nonzero(found >= 0, as_tuple=True)
            i_i = found[k_i, o_i]
            counts = (found >= 0).sum(dim=1).tolist()
            centre = (offs == 0).all(dim=1).tolist()
            for j, (o, i) in enumerate(
                zip(torch.split(o_i, counts), torch.split(i_i, counts), strict=True)
            ):
                in_idx.append(i)
                out_idx.append(o)
                identity.append(in_stride == out_stride and centre[j])
        kmap = KernelMap(in_idx, out_idx, identity, n_in=n_in, n_out=n_out)
        self._maps[key] = kmap
        return kmap


@dataclass
class SparseTensor:
    """Features on a sparse voxel set: ``feats[i]`` belongs to ``coords[i]``."""

    feats: torch.Tensor
    manager: CoordinateManager = field(repr=False)
    stride: int = 1

    def __post_init__(self):
        n = self.manager.coords(self.stride).shape[0]
        if self.feats.ndim != 2 or self.feats.shape[0] != n:
            raise ValueError(f"feats must be ({n}, C), got {tuple(self.feats.shape)}")

    @property
    def coords(self) -> torch.Tensor:
        return self.manager.coords(self.stride)

    @property
    def dimension(self) -> int:
        return self.manager.dimension

    def replace(self, feats: torch.Tensor) -> SparseTensor:
        return SparseTensor(feats, self.manager, self.stride)

    def __len__(self) -> int:
        return int(self.feats.shape[0])


def _pairs(kmap: KernelMap, k: int, transpose: bool) -> tuple[torch.Tensor, torch.Tensor]:
    src, dst = kmap.in_idx[k], kmap.out_idx[k]
    return (dst, src) if transpose else (src, dst)


def _conv_forward(feats, kernel, kmap: KernelMap, transpose: bool) -> torch.Tensor:
    out = feats.new_zeros((kmap.n_in if transpose else kmap.n_out, kernel.shape[2]))
    for k in range(len(kmap)):
        src, dst = _pairs(kmap, k, transpose)
        if kmap.identity[k]:
            out += feats @ kernel[k]
        elif src.numel():
            out.index_add_(0, dst, feats.index_select(0, src) @ kernel[k])
    return out


class _SparseConvFunction(torch.autograd.Function):
    """Per-offset gather / matmul / scatter with a backward that keeps only its inputs."""

    @staticmethod
    def forward(ctx, feats, kernel, kmap, transpose):
        ctx.save_for_backward(feats, kernel)
        ctx.kmap, ctx.transpose = kmap, transpose
        return _conv_forward(feats, kernel, kmap, transpose)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        feats, kernel = ctx.saved_tensors
        kmap, transpose = ctx.kmap, ctx.transpose
        need_feats, need_kernel = ctx.needs_input_grad[:2]
        grad_feats = torch.zeros_like(feats) if need_feats else None
        grad_kernel = torch.zeros_like(kernel) if need_kernel else None
        grad_out = grad_out.contiguous()
        for k in range(len(kmap)):
            src, dst = _pairs(kmap, k, transpose)
            if kmap.identity[k]:
                g, x = grad_out, feats
            elif src.numel():
                g, x = (
                    grad_out.index_select(0, dst),
                    feats.index_select(0, src) if need_kernel else None,
                )
            else:
                continue
            if need_feats:
                gx = g @ kernel[k].T
                if kmap.identity[k]:
                    grad_feats += gx
                else:
                    grad_feats.index_add_(0, src, gx)
            if need_kernel:
                grad_kernel[k] = x.T @ g
        return grad_feats, grad_kernel, None, None


def sparse_conv(feats, kernel, kmap: KernelMap, *, transpose: bool = False) -> torch.Tensor:
    """The per-offset sparse convolution (differentiable once in ``feats`` and ``kernel``)."""
    if torch.is_grad_enabled() and (feats.requires_grad or kernel.requires_grad):
        return _SparseConvFunction.apply(feats, kernel, kmap, bool(transpose))
    return _conv_forward(feats, kernel, kmap, bool(transpose))


def _conv_module_forward(self: SparseConv, x: SparseTensor) -> SparseTensor:
    """:meth:`SparseConv.forward` on this module's tensors."""
    if self.transpose:
        out_stride = x.stride // self.stride
        kmap = x.manager.kernel_map(
            out_stride, x.stride, self.kernel_size, self.region, self.dilation
        )
    else:
        out_stride = x.stride * self.stride
        kmap = x.manager.kernel_map(
            x.stride, out_stride, self.kernel_size, self.region, self.dilation
        )
    out = sparse_conv(x.feats, self.kernel, kmap, transpose=self.transpose)
    if self.bias is not None:
        out = out + self.bias
    return SparseTensor(out, x.manager, out_stride)


def use_baseline(model: nn.Module) -> nn.Module:
    """Route every :class:`SparseConv` of ``model`` through this baseline (in place)."""
    for m in model.modules():
        if isinstance(m, SparseConv):
            m.forward = types.MethodType(_conv_module_forward, m)
    return model


def batched_input_v0(coords_list, device="cpu", in_channels: int = 1) -> SparseTensor:
    """As :func:`mbesreg.learned.fcgf.batched_input`, on this module's coordinate manager."""
    rows = []
    for b, c in enumerate(coords_list):
        c = torch.as_tensor(np.asarray(c), dtype=torch.int64)
        rows.append(torch.cat([torch.full((c.shape[0], 1), b, dtype=torch.int64), c], dim=1))
    coords = torch.cat(rows, dim=0).to(device)
    feats = torch.ones((coords.shape[0], in_channels), dtype=torch.float32, device=device)
    return SparseTensor(feats, CoordinateManager(coords), 1)
