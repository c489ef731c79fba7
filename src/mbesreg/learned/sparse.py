"""Sparse convolution on integer voxel coordinates, in plain PyTorch (no compiled extension).

A :class:`SparseTensor` is a set of occupied voxels with one feature row each. Its
coordinates are integer rows ``(batch, c_1, ..., c_D)`` in units of the finest voxel (at
1 m voxels, metres rounded down); a tensor at *tensor stride* ``s`` has coordinates that are
multiples of ``s`` (MinkowskiEngine's convention). The coordinate sets of one input, at
every stride, and the kernel maps between them live in a :class:`CoordinateManager`, shared
by every tensor derived from that input, so each kernel map is built once per cloud (per
forward pass) and reused by all layers, the transposed convolutions and the backward pass.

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

Kernel offsets follow MinkowskiEngine (``kernel_region.hpp``):

* hypercube, odd size ``K``: flat index ``k = i_1 + K i_2 + K^2 i_3 + ...`` (the first spatial
  axis, x, runs fastest), offset ``i_d - K // 2`` along axis ``d``;
* hypercross, odd size ``K`` (volume ``1 + D (K - 1)``): index 0 is the centre, then for each
  axis in order the offsets ``+1, ..., +r, -r, ..., -1`` (``r = K // 2``).

Neighbour look-up hashes each coordinate row to one int64 key (mixed radix over the
coordinate box of the set), sorts the keys once per coordinate set and finds queries with
``torch.searchsorted``. Everything runs on the device of the coordinates (CPU or CUDA).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

__all__ = [
    "HYPERCROSS",
    "HYPERCUBE",
    "CoordinateManager",
    "KernelMap",
    "SparseBatchNorm",
    "SparseConv",
    "SparseTensor",
    "cat",
    "global_avg_pool",
    "global_max_pool",
    "global_sum_pool",
    "kernel_offsets",
    "kernel_volume",
    "relu",
    "sparse_conv",
]

HYPERCUBE = "hypercube"
HYPERCROSS = "hypercross"
_REGIONS = (HYPERCUBE, HYPERCROSS)

# Queries per look-up chunk when building kernel maps (bounds the temporary memory).
_QUERY_CHUNK = 1 << 20


def kernel_volume(dimension: int, kernel_size: int, region: str = HYPERCUBE) -> int:
    """Number of kernel offsets of a ``kernel_size`` kernel in ``dimension`` dimensions."""
    if region == HYPERCUBE:
        return kernel_size**dimension
    if region == HYPERCROSS:
        return 1 + dimension * (kernel_size - 1)
    raise ValueError(f"unknown kernel region {region!r}; use one of {_REGIONS}")


def kernel_offsets(dimension: int, kernel_size: int, region: str = HYPERCUBE) -> torch.Tensor:
    """Kernel offsets in MinkowskiEngine's order, as a (kernel volume, D) int64 tensor.

    Offsets are in units of the input tensor stride (multiply by it to get voxel units).
    Only odd kernel sizes are supported (MinkowskiEngine anchors even kernels differently).
    """
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise ValueError(f"kernel_size must be odd and >= 1, got {kernel_size}")
    if dimension < 1:
        raise ValueError(f"dimension must be >= 1, got {dimension}")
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
    raise ValueError(f"unknown kernel region {region!r}; use one of {_REGIONS}")


@dataclass
class KernelMap:
    """Pairs (input row, output row) per kernel offset of one convolution.

    ``in_idx[k]`` / ``out_idx[k]`` are int64 index tensors of equal length; ``identity[k]``
    marks an offset that maps every row onto itself (the centre of a stride-1 kernel), which
    the convolution evaluates as a plain matrix product.
    """

    in_idx: list[torch.Tensor]
    out_idx: list[torch.Tensor]
    identity: list[bool]
    n_in: int
    n_out: int

    def __len__(self) -> int:
        return len(self.in_idx)

    def num_pairs(self) -> int:
        """Total number of (input, output) pairs over all offsets."""
        return int(sum(int(i.numel()) for i in self.in_idx))


@dataclass
class _Table:
    lo: torch.Tensor  # (1+D,) minimum of coords // stride
    hi: torch.Tensor  # (1+D,) maximum
    mult: torch.Tensor  # (1+D,) mixed-radix multipliers
    keys: torch.Tensor  # (N,) sorted keys
    order: torch.Tensor  # (N,) row index of each sorted key


class CoordinateManager:
    """Coordinate sets per tensor stride and cached kernel maps of one (batched) input.

    Args:
        coords: (N, 1 + D) integer coordinates ``(batch, c_1, ..., c_D)`` at tensor stride 1,
            one row per occupied voxel, without duplicates (see :func:`unique_coordinates`).
    """

    def __init__(self, coords: torch.Tensor):
        coords = torch.as_tensor(coords)
        if coords.ndim != 2 or coords.shape[1] < 2:
            raise ValueError(f"coords must be (N, 1 + D), got shape {tuple(coords.shape)}")
        if coords.dtype.is_floating_point:
            raise TypeError("coords must be integers (voxel indices)")
        coords = coords.to(torch.int64).contiguous()
        self.dimension = coords.shape[1] - 1
        self.device = coords.device
        self._coords: dict[int, torch.Tensor] = {1: coords}
        self._tables: dict[int, _Table] = {}
        self._maps: dict[tuple, KernelMap] = {}
        self.maps_built = 0  # how many kernel maps were computed (the rest came from the cache)
        table = self._table(1)
        if table.keys.numel() > 1 and bool((table.keys[1:] == table.keys[:-1]).any()):
            raise ValueError("coords contain duplicate rows; voxelise/unique them first")

    @property
    def num_batches(self) -> int:
        """Number of batch items (1 + the largest batch index)."""
        c = self._coords[1]
        return int(c[:, 0].max().item()) + 1 if c.numel() else 0

    def coords(self, stride: int) -> torch.Tensor:
        """(N_s, 1 + D) int64 coordinates at tensor ``stride`` (multiples of ``stride``)."""
        stride = int(stride)
        if stride < 1:
            raise ValueError(f"tensor stride must be >= 1, got {stride}")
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
        if c.shape[0] == 0:
            zero = torch.zeros(c.shape[1], dtype=torch.int64, device=c.device)
            empty = torch.zeros(0, dtype=torch.int64, device=c.device)
            table = _Table(zero, zero - 1, zero, empty, empty)
        else:
            lo = c.min(dim=0).values
            hi = c.max(dim=0).values
            extent = [int(v) for v in (hi - lo + 1).tolist()]
            if math.prod(extent) >= 2**62:
                raise ValueError(f"coordinate box {extent} too large to hash into int64 keys")
            mult = [math.prod(extent[d + 1 :]) for d in range(len(extent))]
            mult_t = torch.tensor(mult, dtype=torch.int64, device=c.device)
            keys = ((c - lo) * mult_t).sum(dim=1)
            keys, order = torch.sort(keys)
            table = _Table(lo, hi, mult_t, keys, order)
        self._tables[stride] = table
        return table

    def lookup(self, stride: int, query: torch.Tensor) -> torch.Tensor:
        """Row index of each query coordinate in the set at ``stride``, or -1 if absent.

        ``query`` is (M, 1 + D) int64 and must hold multiples of ``stride`` (as every
        kernel-map query does).
        """
        table = self._table(stride)
        n = table.keys.numel()
        if n == 0 or query.shape[0] == 0:
            return torch.full((query.shape[0],), -1, dtype=torch.int64, device=query.device)
        q = query.clone()
        q[:, 1:] = torch.div(q[:, 1:], stride, rounding_mode="floor")
        inside = ((q >= table.lo) & (q <= table.hi)).all(dim=1)
        q = torch.minimum(torch.maximum(q, table.lo), table.hi)
        keys = ((q - table.lo) * table.mult).sum(dim=1)
        pos = torch.searchsorted(table.keys, keys).clamp_(max=n - 1)
        found = inside & (table.keys[pos] == keys)
        return torch.where(found, table.order[pos], torch.full_like(pos, -1))

    def kernel_map(
        self,
        in_stride: int,
        out_stride: int,
        kernel_size: int,
        region: str = HYPERCUBE,
        dilation: int = 1,
    ) -> KernelMap:
        """The (cached) map of a convolution from tensor stride ``in_stride`` to ``out_stride``.

        The kernel is centred on each output coordinate and its offsets are scaled by
        ``in_stride * dilation`` (MinkowskiEngine's convention). A transposed convolution
        from ``out_stride`` back to ``in_stride`` uses the same map with the roles swapped.
        """
        key = (int(in_stride), int(out_stride), int(kernel_size), region, int(dilation))
        if key in self._maps:
            return self._maps[key]
        if out_stride % in_stride:
            raise ValueError(f"out stride {out_stride} is not a multiple of in stride {in_stride}")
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
                is_identity = in_stride == out_stride and centre[j]
                in_idx.append(i)
                out_idx.append(o)
                identity.append(is_identity)
        kmap = KernelMap(in_idx, out_idx, identity, n_in=n_in, n_out=n_out)
        self._maps[key] = kmap
        self.maps_built += 1
        return kmap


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


def _pairs(kmap: KernelMap, k: int, transpose: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(source rows, destination rows) of offset ``k``, read backwards for ``transpose``."""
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
    """The sparse convolution with a hand-written backward that keeps only its input.

    Autograd through the gather / matmul / scatter loop would keep every offset's gathered
    input rows for the backward pass (about kernel-neighbours x the input's size per layer);
    this keeps ``feats`` and ``kernel`` and gathers again in the backward:
    ``grad_feats[src] += grad_out[dst] @ W[k]^T`` and ``grad_W[k] = feats[src]^T grad_out[dst]``
    per offset (the same sums, in the same offset order).
    """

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


def sparse_conv(
    feats: torch.Tensor,
    kernel: torch.Tensor,
    kmap: KernelMap,
    *,
    transpose: bool = False,
) -> torch.Tensor:
    """Gather, multiply per offset and scatter-add: the sparse convolution on features.

    ``kernel`` is (K, C_in, C_out). With ``transpose`` the map is read output-to-input
    (the adjoint of the strided convolution that built it). Differentiable in ``feats`` and
    ``kernel`` (once: no double backward); the backward pass keeps only the two inputs,
    not the gathered rows of every offset.
    """
    if kernel.shape[0] != len(kmap):
        raise ValueError(f"kernel has {kernel.shape[0]} offsets, the map {len(kmap)}")
    if torch.is_grad_enabled() and (feats.requires_grad or kernel.requires_grad):
        return _SparseConvFunction.apply(feats, kernel, kmap, bool(transpose))
    return _conv_forward(feats, kernel, kmap, bool(transpose))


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
