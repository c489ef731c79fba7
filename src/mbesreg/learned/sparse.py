"""Sparse convolution on integer voxel coordinates, in plain PyTorch (no compiled extension).

A :class:`SparseTensor` is a set of occupied voxels with one feature row each. Its
coordinates are integer rows ``(batch, c_1, ..., c_D)`` in units of the finest voxel (at
1 m voxels, metres rounded down); a tensor at *tensor stride* ``s`` has coordinates that are
multiples of ``s`` (MinkowskiEngine's convention). The coordinate sets of one input, at
every stride, and the kernel maps between them live in a
:class:`~mbesreg.learned.kernel_map.CoordinateManager`, shared by every tensor derived from
that input, so each kernel map is built once per cloud (per forward pass) and reused by all
layers, the transposed convolutions and the backward pass (offset order, look-up and map
layout: :mod:`mbesreg.learned.kernel_map`).

Convolution (as MinkowskiEngine computes it)::

    out[o] = sum_k  in[o + offset_k * s_in] @ W[k]          (W: (kernel volume, C_in, C_out))

for every output coordinate ``o`` and kernel offset ``offset_k`` whose neighbour exists.
The output coordinates of a stride-``m`` convolution are ``floor(c / (m s_in)) * m s_in`` of
the input coordinates; a transposed convolution maps a tensor at stride ``m s`` back onto the
(cached) coordinate set at stride ``s`` by reusing the strided map with input and output
swapped, i.e. it is the exact adjoint of the strided convolution with the same ``W``.
On a fully occupied grid this is ``torch.nn.functional.conv3d`` (``padding = K // 2``, stride
``m``) with ``weight[c_out, c_in, i_x, i_y, i_z] = W[k, c_in, c_out]`` for the dense layout
``(x, y, z)``, and the transposed convolution is ``conv_transpose3d`` with
``weight[c_in, c_out, i_x, i_y, i_z] = W[k, c_in, c_out]`` (tested).

Two evaluations of the same sum (:func:`sparse_conv` picks one per call, see
:func:`conv_method`):

* ``"im2col"``: gather the input rows of the (N_out, K) neighbour matrix (a zero row for
  missing neighbours) into an (N_out, K C_in) matrix and multiply it once by ``W`` viewed as
  (K C_in, C_out), in chunks of output rows; the input gradient is the same product over
  the adjoint matrix with ``W`` transposed per offset (no scatter);
* ``"offsets"``: per group of consecutive kernel offsets, one gather of the pairs' input
  rows, one product with ``W[k]`` per offset into a shared buffer and one ``index_add_``
  into the output (a centre offset of a stride-1 kernel is a plain product); the sums run
  in the offset order of the pre-optimisation per-offset loop (the same bits). The usual
  choice on 2.5-D surfaces and for the sparse maps of 6-D hypercubes.

Both keep only ``feats`` and ``kernel`` for the backward pass and gather again there, and
skip deterministic mode's NaN fill of their buffers
(:func:`~mbesreg.learned.kernel_map.no_nan_fill`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from .kernel_map import (
    HYPERCROSS,
    HYPERCUBE,
    CoordinateManager,
    KernelMap,
    kernel_offsets,
    kernel_volume,
    no_nan_fill,
)

__all__ = [
    "HYPERCROSS",
    "HYPERCUBE",
    "CoordinateManager",
    "KernelMap",
    "SparseBatchNorm",
    "SparseConv",
    "SparseTensor",
    "cat",
    "conv_method",
    "global_avg_pool",
    "global_max_pool",
    "global_sum_pool",
    "kernel_offsets",
    "kernel_volume",
    "relu",
    "sparse_conv",
]

_METHODS = ("auto", "im2col", "offsets")
# Gathered feature entries per im2col chunk (1 MiB of float32, cache-sized; one buffer
# reused over the chunks of a product).
_IM2COL_CHUNK = 1 << 18
# Gathered pair entries (rows x channels) per group of offsets of the per-offset form.
_PAIR_CHUNK = 1 << 21
# im2col only where the cost model puts it below this fraction of the per-offset cost.
_IM2COL_MARGIN = 0.75


@dataclass
class SparseTensor:
    """Features on a sparse voxel set: ``feats[i]`` belongs to ``coords[i]``.

    Attributes:
        feats: (N, C) float features.
        manager: the :class:`CoordinateManager` holding the coordinates and kernel maps.
        stride: tensor stride (the coordinates are ``manager.coords(stride)``).
    """

    feats: torch.Tensor
    manager: CoordinateManager = field(repr=False)
    stride: int = 1

    def __post_init__(self):
        n = self.manager.coords(self.stride).shape[0]
        if self.feats.ndim != 2 or self.feats.shape[0] != n:
            raise ValueError(
                f"feats must be ({n}, C) for {n} coordinates, got {tuple(self.feats.shape)}"
            )

    @classmethod
    def from_coords(cls, coords: torch.Tensor, feats: torch.Tensor) -> SparseTensor:
        """A stride-1 tensor from (N, 1 + D) unique integer coordinates and (N, C) features."""
        manager = CoordinateManager(torch.as_tensor(coords).to(feats.device))
        return cls(feats, manager, 1)

    @property
    def coords(self) -> torch.Tensor:
        """(N, 1 + D) int64 coordinates (batch index first)."""
        return self.manager.coords(self.stride)

    @property
    def dimension(self) -> int:
        return self.manager.dimension

    def replace(self, feats: torch.Tensor) -> SparseTensor:
        """The same coordinates with new features."""
        return SparseTensor(feats, self.manager, self.stride)

    def __len__(self) -> int:
        return int(self.feats.shape[0])


def _pair_rows(kmap: KernelMap, transpose: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(source rows, destination rows) of all pairs, read backwards for ``transpose``."""
    p = kmap.pairs
    return (p.out_rows, p.in_rows) if transpose else (p.in_rows, p.out_rows)


def _offset_groups(kmap: KernelMap, channels: int):
    """Runs of consecutive offsets whose pairs hold at most ``_PAIR_CHUNK`` entries x C.

    Yields ``(p0, p1, [(k, a, b), ...])``: the group's pair range and, per non-empty
    offset, its pairs ``a:b`` relative to ``p0``; an identity offset comes alone as
    ``(None, None, k)`` (evaluated without gathers), in its place in the offset order.
    """
    p = kmap.pairs
    limit = max(1, _PAIR_CHUNK // max(channels, 1))
    p0, members = 0, []
    for k, (start, count) in enumerate(zip(p.starts, p.counts, strict=True)):
        if count == 0:
            continue
        if members and (kmap.identity[k] or start + count - p0 > limit):
            yield p0, start, members
            members = []
        if kmap.identity[k]:
            yield None, None, k
            continue
        if not members:
            p0 = start
        members.append((k, start - p0, start + count - p0))
    if members:
        k, _, b = members[-1]
        yield p0, p0 + b, members


def _offsets_forward(feats, kernel, kmap: KernelMap, transpose: bool) -> torch.Tensor:
    src, dst = _pair_rows(kmap, transpose)
    out = feats.new_zeros((kmap.n_in if transpose else kmap.n_out, kernel.shape[2]))
    w = kernel.unbind(0)
    for p0, p1, members in _offset_groups(kmap, kernel.shape[1] + kernel.shape[2]):
        if p0 is None:
            out.addmm_(feats, w[members])
            continue
        x = feats.index_select(0, src[p0:p1])
        y = feats.new_empty((p1 - p0, kernel.shape[2]))
        for k, a, b in members:
            torch.mm(x[a:b], w[k], out=y[a:b])
        out.index_add_(0, dst[p0:p1], y)
    return out


def _offsets_backward(grad_out, feats, kernel, kmap, transpose, need_feats, need_kernel):
    """``grad_feats[src] += grad_out[dst] @ W[k]^T``, ``grad_W[k] = feats[src]^T grad_out[dst]``."""
    src, dst = _pair_rows(kmap, transpose)
    grad_feats = torch.zeros_like(feats) if need_feats else None
    grad_kernel = torch.zeros_like(kernel) if need_kernel else None
    wt = kernel.transpose(1, 2).unbind(0)
    gw = grad_kernel.unbind(0) if need_kernel else None
    for p0, p1, members in _offset_groups(kmap, kernel.shape[1] + kernel.shape[2]):
        if p0 is None:
            if need_feats:
                grad_feats.addmm_(grad_out, wt[members])
            if need_kernel:
                torch.mm(feats.T, grad_out, out=gw[members])
            continue
        g = grad_out.index_select(0, dst[p0:p1])
        xt = feats.index_select(0, src[p0:p1]).T if need_kernel else None
        gx = feats.new_empty((p1 - p0, kernel.shape[1])) if need_feats else None
        for k, a, b in members:
            ga = g[a:b]
            if need_feats:
                torch.mm(ga, wt[k], out=gx[a:b])
            if need_kernel:
                torch.mm(xt[:, a:b], ga, out=gw[k])
        if need_feats:
            grad_feats.index_add_(0, src[p0:p1], gx)
    return grad_feats, grad_kernel


def _chunks(index: torch.Tensor, channels: int):
    """Row slices of an (N, K) index matrix holding at most ``_IM2COL_CHUNK`` entries x C."""
    n, k = index.shape
    rows = max(1, _IM2COL_CHUNK // max(k * channels, 1))
    for start in range(0, n, rows):
        yield slice(start, min(start + rows, n))


def _padded(feats: torch.Tensor) -> torch.Tensor:
    """``feats`` with one zero row appended (the row of missing neighbours)."""
    return torch.cat([feats, feats.new_zeros((1, feats.shape[1]))])


def _gathered(padded: torch.Tensor, index: torch.Tensor, buf: torch.Tensor) -> torch.Tensor:
    """(n, K C) rows of ``padded`` at an (n, K) index block (offset-major per row), written
    into the front of the reused buffer ``buf``."""
    n = index.numel()
    out = buf[:n]
    torch.index_select(padded, 0, index.reshape(-1), out=out)
    return out.view(index.shape[0], -1)


def _chunk_buffer(feats: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    rows = max(1, _IM2COL_CHUNK // max(index.shape[1] * feats.shape[1], 1))
    return feats.new_empty((min(rows, index.shape[0]) * index.shape[1], feats.shape[1]))


def _im2col_product(feats, index, weight) -> torch.Tensor:
    """``out[o] = sum_k padded[index[o, k]] @ weight[k]``; ``weight`` is (K, C_src, C_dst)."""
    c_src, c_dst = weight.shape[1], weight.shape[2]
    w2d = weight.reshape(-1, c_dst)
    out = feats.new_empty((index.shape[0], c_dst))
    padded, buf = _padded(feats), _chunk_buffer(feats, index)
    for rows in _chunks(index, c_src):
        torch.mm(_gathered(padded, index[rows], buf), w2d, out=out[rows])
    return out


def _im2col_weight_grad(feats, index, grad_out) -> torch.Tensor:
    """``sum_o padded[index[o, k]]^T grad_out[o]`` for every k, as (K C_src, C_dst)."""
    padded, buf = _padded(feats), _chunk_buffer(feats, index)
    grad = feats.new_zeros((index.shape[1] * feats.shape[1], grad_out.shape[1]))
    for rows in _chunks(index, feats.shape[1]):
        grad.addmm_(_gathered(padded, index[rows], buf).T, grad_out[rows])
    return grad


def _im2col_index(kmap: KernelMap, transpose: bool, adjoint: bool) -> torch.Tensor:
    """The index matrix of the product (``adjoint``: of the input gradient's product)."""
    return kmap.adjoint if transpose != adjoint else kmap.neighbours


def _im2col_forward(feats, kernel, kmap: KernelMap, transpose: bool) -> torch.Tensor:
    return _im2col_product(feats, _im2col_index(kmap, transpose, False), kernel)


def _im2col_backward(grad_out, feats, kernel, kmap, transpose, need_feats, need_kernel):
    grad_feats = grad_kernel = None
    if need_feats:
        adj = _im2col_index(kmap, transpose, True)
        grad_feats = _im2col_product(grad_out, adj, kernel.transpose(1, 2))
    if need_kernel:
        fwd = _im2col_index(kmap, transpose, False)
        grad_kernel = _im2col_weight_grad(feats, fwd, grad_out).view_as(kernel)
    return grad_feats, grad_kernel


_FORWARD = {"im2col": _im2col_forward, "offsets": _offsets_forward}
_BACKWARD = {"im2col": _im2col_backward, "offsets": _offsets_backward}


def conv_method(
    kmap: KernelMap, c_in: int, c_out: int, transpose: bool = False, input_grad: bool = True
) -> str:
    """The cheaper evaluation of a convolution (forward and backward): ``"im2col"`` or
    ``"offsets"``; ``input_grad``: whether the backward pass needs the input's gradient.

    A cost model in units of one multiply-add of a large matrix product, fitted on a
    2-core CPU: im2col multiplies every (row, offset), found or not
    (``K C_in C_out (2 N_dst + N_src)``) and gathers 4 units per entry; the per-offset form
    multiplies only the ``P`` pairs but in small products (1.5 units per multiply-add),
    gathers and scatters each pair's rows (24 units per channel, 18 without the input's
    gradient) and pays 500,000 units per non-empty offset. im2col is taken only when
    clearly cheaper (below ``_IM2COL_MARGIN`` of the per-offset cost). On 2.5-D seafloor
    surfaces at 1 m (about 6 of 27 neighbours) that is im2col for FCGF's first layer (a
    5^3 kernel on the constant input, no input gradient) and the per-offset form, which
    sums in the offset order of the pre-optimisation code, everywhere else; in dense
    volumes it is im2col for stride-1 kernels. Maps without a neighbour matrix (mostly
    empty, see :class:`~mbesreg.learned.kernel_map.KernelMap`) and 1x1 kernels always run
    per offset.
    """
    if not kmap.has_matrix or all(kmap.identity):
        return "offsets"
    n_dst = kmap.n_in if transpose else kmap.n_out
    n_src = (kmap.n_out if transpose else kmap.n_in) if input_grad else 0
    k_vol = len(kmap)
    im2col = k_vol * (c_in * c_out * (2 * n_dst + n_src) + 4 * (2 * n_dst * c_in + n_src * c_out))
    products, moves = (4.5, 24) if input_grad else (3.0, 18)
    used = sum(1 for c in kmap.pairs.counts if c)
    offsets = kmap.num_pairs() * (products * c_in * c_out + moves * (c_in + c_out))
    offsets += 500_000 * used
    return "im2col" if im2col < _IM2COL_MARGIN * offsets else "offsets"


class _SparseConvFunction(torch.autograd.Function):
    """The sparse convolution with a hand-written backward that keeps only its input.

    Autograd through the gathers and products would keep the gathered input rows for the
    backward pass (about kernel-neighbours x the input's size per layer); this keeps
    ``feats`` and ``kernel`` and gathers again in the backward, by the same method as the
    forward: per offset ``grad_feats[src] += grad_out[dst] @ W[k]^T`` and
    ``grad_W[k] = feats[src]^T grad_out[dst]``, or the im2col products over the adjoint
    and the neighbour matrix.
    """

    @staticmethod
    def forward(ctx, feats, kernel, kmap, transpose, method):
        ctx.save_for_backward(feats, kernel)
        ctx.kmap, ctx.transpose, ctx.method = kmap, transpose, method
        with no_nan_fill():
            return _FORWARD[method](feats, kernel, kmap, transpose)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        feats, kernel = ctx.saved_tensors
        need_feats, need_kernel = ctx.needs_input_grad[:2]
        with no_nan_fill():
            grad_feats, grad_kernel = _BACKWARD[ctx.method](
                grad_out.contiguous(),
                feats,
                kernel,
                ctx.kmap,
                ctx.transpose,
                need_feats,
                need_kernel,
            )
        return grad_feats, grad_kernel, None, None, None


def sparse_conv(
    feats: torch.Tensor,
    kernel: torch.Tensor,
    kmap: KernelMap,
    *,
    transpose: bool = False,
    method: str = "auto",
) -> torch.Tensor:
    """The sparse convolution on features: ``out[o] = sum_k feats[nbr(o, k)] @ kernel[k]``.

    ``kernel`` is (K, C_in, C_out). With ``transpose`` the map is read output-to-input
    (the adjoint of the strided convolution that built it). ``method``: ``"im2col"``,
    ``"offsets"`` (see the module docstring) or ``"auto"`` (:func:`conv_method`); im2col
    needs a map with a neighbour matrix. Differentiable in ``feats`` and ``kernel`` (once:
    no double backward); the backward pass keeps only the two inputs, not the gathered rows.
    """
    if kernel.shape[0] != len(kmap):
        raise ValueError(f"kernel has {kernel.shape[0]} offsets, the map {len(kmap)}")
    if method not in _METHODS:
        raise ValueError(f"unknown convolution method {method!r}; use one of {_METHODS}")
    transpose = bool(transpose)
    grad = torch.is_grad_enabled() and (feats.requires_grad or kernel.requires_grad)
    if method == "auto":
        method = conv_method(kmap, kernel.shape[1], kernel.shape[2], transpose, feats.requires_grad)
    elif method == "im2col" and not kmap.has_matrix:
        raise ValueError("this kernel map keeps no neighbour matrix: use method 'offsets'")
    feats = feats.contiguous()
    if grad:
        return _SparseConvFunction.apply(feats, kernel, kmap, transpose, method)
    with no_nan_fill():
        return _FORWARD[method](feats, kernel, kmap, transpose)


class SparseConv(nn.Module):
    """MinkowskiEngine-style sparse (transposed) convolution.

    The parameter ``kernel`` is (kernel volume, C_in, C_out) with offsets in ME order;
    ``bias`` is (C_out,) when enabled. A strided convolution multiplies the tensor stride by
    ``stride``; a transposed one (``transpose=True``) divides it, landing on the cached
    coordinates of the finer stride.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        stride: int = 1,
        *,
        dilation: int = 1,
        bias: bool = False,
        dimension: int = 3,
        region: str = HYPERCUBE,
        transpose: bool = False,
    ):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.stride = stride
        self.dilation = dilation
        self.dimension = dimension
        self.region = region
        self.transpose = transpose
        vol = kernel_volume(dimension, kernel_size, region)
        self.kernel = nn.Parameter(torch.empty(vol, in_channels, out_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Uniform in +-1/sqrt(fan), fan = channels x kernel volume (MinkowskiEngine's rule)."""
        fan = (self.out_channels if self.transpose else self.in_channels) * self.kernel.shape[0]
        bound = 1.0 / math.sqrt(fan)
        nn.init.uniform_(self.kernel, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: SparseTensor) -> SparseTensor:
        if x.dimension != self.dimension:
            raise ValueError(f"layer is {self.dimension}-D, input {x.dimension}-D")
        if self.transpose:
            if x.stride % self.stride:
                raise ValueError(f"cannot divide tensor stride {x.stride} by {self.stride}")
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

    def extra_repr(self) -> str:
        kind = "transposed, " if self.transpose else ""
        return (
            f"{self.in_channels}, {self.out_channels}, {kind}kernel_size={self.kernel_size}, "
            f"stride={self.stride}, D={self.dimension}, region={self.region}, "
            f"bias={self.bias is not None}"
        )


class SparseBatchNorm(nn.Module):
    """Batch norm over the feature rows; the wrapped module is named ``bn`` as in ME."""

    def __init__(self, num_features: int, *, momentum: float = 0.1, eps: float = 1e-5):
        super().__init__()
        self.bn = nn.BatchNorm1d(num_features, eps=eps, momentum=momentum)

    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.replace(self.bn(x.feats))


def relu(x: SparseTensor) -> SparseTensor:
    """ReLU on the features."""
    return x.replace(torch.relu(x.feats))


def cat(*tensors: SparseTensor) -> SparseTensor:
    """Concatenate features of tensors on the same coordinates (same manager and stride)."""
    first = tensors[0]
    for t in tensors[1:]:
        if t.manager is not first.manager or t.stride != first.stride:
            raise ValueError("cat needs tensors on the same coordinates")
    return first.replace(torch.cat([t.feats for t in tensors], dim=1))


def _batch_index(x: SparseTensor) -> tuple[torch.Tensor, int]:
    b = x.coords[:, 0]
    return b, x.manager.num_batches


def global_sum_pool(x: SparseTensor) -> torch.Tensor:
    """(B, C) sum of the features of each batch item."""
    b, n_b = _batch_index(x)
    return x.feats.new_zeros((n_b, x.feats.shape[1])).index_add(0, b, x.feats)


def global_avg_pool(x: SparseTensor) -> torch.Tensor:
    """(B, C) mean of the features of each batch item."""
    b, n_b = _batch_index(x)
    counts = torch.bincount(b, minlength=n_b).clamp(min=1).to(x.feats.dtype)
    return global_sum_pool(x) / counts.unsqueeze(1)


def global_max_pool(x: SparseTensor) -> torch.Tensor:
    """(B, C) maximum of the features of each batch item (-inf for an empty item)."""
    b, n_b = _batch_index(x)
    init = x.feats.new_full((n_b, x.feats.shape[1]), -math.inf)
    idx = b.unsqueeze(1).expand_as(x.feats)
    return init.scatter_reduce(0, idx, x.feats, reduce="amax", include_self=True)
