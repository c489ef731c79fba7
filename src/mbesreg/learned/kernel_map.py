"""Kernel offsets, coordinate sets per tensor stride and kernel maps of sparse convolutions.

Coordinates are integer rows ``(batch, c_1, ..., c_D)`` in units of the finest voxel; a set
at *tensor stride* ``s`` holds multiples of ``s`` (MinkowskiEngine's convention). A
:class:`CoordinateManager` keeps the sets of one input at every stride and the kernel maps
between them, so each map is built once per cloud (per forward pass) and shared by every
layer, the transposed convolutions and the backward pass.

Kernel offsets follow MinkowskiEngine (``kernel_region.hpp``):

* hypercube, odd size ``K``: flat index ``k = i_1 + K i_2 + K^2 i_3 + ...`` (the first spatial
  axis, x, runs fastest), offset ``i_d - K // 2`` along axis ``d``;
* hypercross, odd size ``K`` (volume ``1 + D (K - 1)``): index 0 is the centre, then for each
  axis in order the offsets ``+1, ..., +r, -r, ..., -1`` (``r = K // 2``).

A kernel map is the *neighbour matrix* of a convolution: row ``o`` of the output set,
column ``k`` of the kernel holds the input row at ``o + offset_k * s_in`` (``n_in`` where
there is none), kept with its (input row, output row) pairs grouped by offset
(:class:`KernelMap`). It is found by hashing every coordinate row (in units of the input
stride) to one int64 key in mixed radix over the coordinate box padded by the kernel's
reach, so the key of a neighbour is the output's key plus a constant per offset; the keys
of all offsets are looked up at once, in a dense ``key -> row`` grid when the padded box is
small (up to :data:`GRID_MAX_CELLS` cells, the usual case in 3-D) and else by
``torch.searchsorted`` in the sorted keys of the input set (as in 6-D). Coordinate sets at
coarser strides are ``unique`` of the same keys, in lexicographic row order. Everything
runs on the device of the coordinates (CPU or CUDA).
"""

from __future__ import annotations

import contextlib
import itertools
import math
from dataclasses import dataclass

import torch

__all__ = [
    "GRID_MAX_CELLS",
    "HYPERCROSS",
    "HYPERCUBE",
    "CoordinateManager",
    "KernelMap",
    "Pairs",
    "kernel_offsets",
    "kernel_volume",
    "neighbour_matrix",
    "no_nan_fill",
]

HYPERCUBE = "hypercube"
HYPERCROSS = "hypercross"
_REGIONS = (HYPERCUBE, HYPERCROSS)

#: Largest padded coordinate box (cells) looked up in a dense grid; larger ones are searched.
GRID_MAX_CELLS = 1 << 22
# Queries (output rows x offsets) per look-up chunk (bounds the temporary memory).
_QUERY_CHUNK = 1 << 21
# Largest neighbour matrix (rows x offsets) a kernel map keeps (64 MiB of int64).
_DENSE_MAX_ENTRIES = 1 << 23
# A map with fewer neighbours than this fraction of its (rows x offsets) keeps only its
# per-offset pair lists, not the neighbour matrix (6-D hypercubes: mostly empty offsets).
_DENSE_MIN_FILL = 1.0 / 16.0
_KEY_LIMIT = 2**62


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


@contextlib.contextmanager
def no_nan_fill():
    """Skip deterministic mode's NaN fill of new tensors within the block.

    With ``torch.use_deterministic_algorithms(True)`` every new tensor (``torch.empty`` and
    the outputs of gathers, products and indexing) is first filled with NaN; code that
    writes every entry before reading it, as the kernel maps and the convolution here do,
    pays that fill for nothing (about 15 % of a training step). Restores the setting.
    """
    det = torch.utils.deterministic
    prev = det.fill_uninitialized_memory
    det.fill_uninitialized_memory = False
    try:
        yield
    finally:
        det.fill_uninitialized_memory = prev


def _radix(lo: torch.Tensor, hi: torch.Tensor) -> tuple[list[int], list[int]] | None:
    """Extents and row-major multipliers of the box ``[lo, hi]``; None if keys overflow."""
    extent = [int(v) for v in (hi - lo + 1).tolist()]
    if math.prod(extent) >= _KEY_LIMIT:
        return None
    return extent, [math.prod(extent[d + 1 :]) for d in range(len(extent))]


def _keys(c: torch.Tensor, lo: torch.Tensor, mult: list[int]) -> torch.Tensor:
    """Mixed-radix int64 key of each row (lexicographic row order = key order)."""
    key = (c[:, 0] - lo[0]) * mult[0]
    for d in range(1, c.shape[1]):
        key += (c[:, d] - lo[d]) * mult[d]
    return key


class _NeighbourLookup:
    """Keys of two coordinate sets in one padded box, and a look-up of offset columns."""

    def __init__(self, coords_in, coords_out, offsets, method: str):
        self.n_in, self.n_out = coords_in.shape[0], coords_out.shape[0]
        self.k_vol = offsets.shape[0]
        dev = self.device = coords_out.device
        self.empty = self.n_in == 0 or self.n_out == 0
        if self.empty:
            return
        offsets = offsets.to(dev)
        reach = offsets.abs().max(dim=0).values
        lo = torch.minimum(coords_in.min(dim=0).values, coords_out.min(dim=0).values)
        hi = torch.maximum(coords_in.max(dim=0).values, coords_out.max(dim=0).values)
        lo[1:] -= reach
        hi[1:] += reach
        radix = _radix(lo, hi)
        if radix is None:
            raise ValueError(f"coordinate box {(hi - lo + 1).tolist()} too large for int64 keys")
        extent, mult = radix
        k_in = _keys(coords_in, lo, mult)
        self.k_out = _keys(coords_out, lo, mult)
        self.delta = (offsets * torch.tensor(mult[1:], device=dev)).sum(dim=1)
        cells = math.prod(extent)
        if method == "auto":
            method = "grid" if cells <= GRID_MAX_CELLS else "sorted"
        self.method = method
        if method == "grid":
            self.grid = torch.full((cells,), self.n_in, dtype=torch.int64, device=dev)
            self.grid[k_in] = torch.arange(self.n_in, dtype=torch.int64, device=dev)
        elif method == "sorted":
            self.sorted_keys, order = torch.sort(k_in)
            self.order = torch.cat([order, order.new_full((1,), self.n_in)])
        else:
            raise ValueError(f"unknown look-up method {method!r}; use 'auto', 'grid' or 'sorted'")

    def offset_rows(self, k0: int, k1: int) -> torch.Tensor:
        """(k1 - k0, n_out): the input row of every output at offsets ``k0 .. k1 - 1``
        (``n_in`` where there is none)."""
        if self.empty:
            return torch.full(
                (k1 - k0, self.n_out), self.n_in, dtype=torch.int64, device=self.device
            )
        q = (self.delta[k0:k1].unsqueeze(1) + self.k_out).view(-1)
        if self.method == "grid":
            return self.grid.index_select(0, q).view(k1 - k0, self.n_out)
        pos = torch.searchsorted(self.sorted_keys, q).clamp_(max=self.n_in - 1)
        pos = torch.where(self.sorted_keys.index_select(0, pos) == q, pos, self.n_in)
        return self.order.index_select(0, pos).view(k1 - k0, self.n_out)

    def blocks(self):
        """:meth:`offset_rows` over chunks of offsets of at most ``_QUERY_CHUNK`` queries."""
        per_chunk = max(1, _QUERY_CHUNK // max(self.n_out, 1))
        for k0 in range(0, self.k_vol, per_chunk):
            yield self.offset_rows(k0, min(k0 + per_chunk, self.k_vol))


def neighbour_matrix(
    coords_in: torch.Tensor,
    coords_out: torch.Tensor,
    offsets: torch.Tensor,
    method: str = "auto",
) -> torch.Tensor:
    """(N_out, K) int64: the row of ``coords_in`` at ``coords_out[o] + (0, offsets[k])``.

    ``coords_in`` (N_in, 1 + D) must be unique rows; absent neighbours get ``N_in``.
    Coordinates and offsets are in the same units (here: the input tensor stride).
    ``method``: ``"grid"`` (dense key grid over the padded box), ``"sorted"``
    (``searchsorted`` in the sorted keys), or ``"auto"`` (the grid up to
    :data:`GRID_MAX_CELLS` cells). Raises ValueError when the padded box does not fit
    int64 keys.
    """
    lk = _NeighbourLookup(coords_in, coords_out, offsets, method)
    return lk.offset_rows(0, lk.k_vol).T.contiguous()


@dataclass
class Pairs:
    """The (input row, output row) pairs of a kernel map, concatenated over the offsets.

    ``in_rows`` / ``out_rows`` (P,) int64 hold offset 0's pairs first, then offset 1's,
    ..., each offset's by ascending output row; ``counts[k]`` pairs belong to offset ``k``
    (``starts[k]`` is where they begin).
    """

    in_rows: torch.Tensor
    out_rows: torch.Tensor
    counts: list[int]

    @property
    def starts(self) -> list[int]:
        return [0, *itertools.accumulate(self.counts)][:-1]

    def offsets(self) -> torch.Tensor:
        """(P,) int64 offset index of every pair."""
        k = torch.arange(len(self.counts), dtype=torch.int64, device=self.in_rows.device)
        counts = torch.tensor(self.counts, dtype=torch.int64, device=self.in_rows.device)
        return torch.repeat_interleave(k, counts, output_size=self.in_rows.numel())

    @classmethod
    def of_offset_rows(cls, rows: torch.Tensor, n_in: int) -> Pairs:
        """The pairs of a (K_b, N_out) block of :meth:`_NeighbourLookup.offset_rows`."""
        k_vol, n_out = rows.shape
        flat = rows.reshape(-1)
        valid = flat < n_in
        pos = torch.nonzero(valid).squeeze(1)
        counts = valid.view(k_vol, n_out).sum(dim=1).tolist()
        return cls(flat.index_select(0, pos), pos.remainder(max(n_out, 1)), counts)

    @classmethod
    def concat(cls, parts: list[Pairs]) -> Pairs:
        return cls(
            torch.cat([p.in_rows for p in parts]),
            torch.cat([p.out_rows for p in parts]),
            [c for p in parts for c in p.counts],
        )


class KernelMap:
    """The neighbours of one convolution from ``n_in`` input rows to ``n_out`` output rows.

    Equivalent forms (all int64):

    * ``pairs`` (:class:`Pairs`), the (input row, output row) pairs grouped by offset, also
      as lists per offset: ``in_idx[k]`` / ``out_idx[k]``, output rows ascending;
    * ``neighbours``: (n_out, K), the input row of output ``o`` at offset ``k``, or ``n_in``
      (a zero row) where there is none; ``adjoint``: (n_in, K), the output row of input
      ``i`` at offset ``k`` or ``n_out`` (each (input, offset) has at most one output); both
      built on first use (the map keeps one neighbour matrix), None for a sparse map (see
      below).

    ``identity[k]`` marks an offset that maps every row onto itself (the centre of a
    stride-1 kernel). A map whose pairs fill less than 1/16 of ``n_out x K``, or whose
    matrix would exceed ``_DENSE_MAX_ENTRIES`` entries (6-D hypercubes: mostly empty
    offsets), keeps only the pairs.

    Args:
        offset_rows: (K, n_out) input row per (offset, output row), ``n_in`` for none;
        pairs: the pairs, for a map without ``offset_rows``.
    """

    def __init__(
        self,
        n_in: int,
        n_out: int,
        identity: list[bool],
        *,
        offset_rows: torch.Tensor | None = None,
        pairs: Pairs | None = None,
    ):
        self.n_in, self.n_out = int(n_in), int(n_out)
        self.identity = list(identity)
        self._rows = offset_rows
        self._neighbours: torch.Tensor | None = None
        self._adjoint: torch.Tensor | None = None
        if offset_rows is not None:
            pairs = Pairs.of_offset_rows(offset_rows, self.n_in)
            if sum(pairs.counts) < _DENSE_MIN_FILL * offset_rows.numel():
                self._rows = None
        elif pairs is None:
            raise ValueError("a kernel map needs offset rows or pairs")
        self.pairs = pairs
        self._num_pairs = sum(pairs.counts)

    @classmethod
    def build(cls, lookup: _NeighbourLookup, identity: list[bool]) -> KernelMap:
        """The map of a look-up: with its neighbour matrix if small enough, else the pairs."""
        if lookup.n_out * lookup.k_vol <= _DENSE_MAX_ENTRIES:
            rows = torch.cat(list(lookup.blocks()))
            return cls(lookup.n_in, lookup.n_out, identity, offset_rows=rows)
        parts = [Pairs.of_offset_rows(rows, lookup.n_in) for rows in lookup.blocks()]
        return cls(lookup.n_in, lookup.n_out, identity, pairs=Pairs.concat(parts))

    def __len__(self) -> int:
        return len(self.identity)

    def num_pairs(self) -> int:
        """Total number of (input, output) pairs over all offsets."""
        return self._num_pairs

    @property
    def in_idx(self) -> list[torch.Tensor]:
        return list(torch.split(self.pairs.in_rows, self.pairs.counts))

    @property
    def out_idx(self) -> list[torch.Tensor]:
        return list(torch.split(self.pairs.out_rows, self.pairs.counts))

    @property
    def has_matrix(self) -> bool:
        """Whether the map keeps its neighbour matrix (else only the pairs)."""
        return self._rows is not None or self._neighbours is not None

    @property
    def neighbours(self) -> torch.Tensor | None:
        """(n_out, K) input row per (output row, offset), ``n_in`` where none (contiguous;
        replaces the (K, n_out) matrix the map keeps until then)."""
        if self._neighbours is None and self._rows is not None:
            self._neighbours, self._rows = self._rows.T.contiguous(), None
        return self._neighbours

    @property
    def adjoint(self) -> torch.Tensor | None:
        """(n_in, K) output row per (input row, offset), ``n_out`` where none."""
        if self._adjoint is None and self.has_matrix:
            k_vol, p = len(self), self.pairs
            adj = torch.full(
                (self.n_in * k_vol,), self.n_out, dtype=torch.int64, device=p.in_rows.device
            )
            adj[p.in_rows * k_vol + p.offsets()] = p.out_rows  # distinct targets: no sums
            self._adjoint = adj.view(self.n_in, k_vol)
        return self._adjoint


@dataclass
class _Table:
    lo: torch.Tensor  # (1+D,) minimum of coords // stride
    hi: torch.Tensor  # (1+D,) maximum
    mult: list[int]  # (1+D) mixed-radix multipliers
    keys: torch.Tensor  # (N,) sorted keys
    order: torch.Tensor  # (N,) row index of each sorted key


class CoordinateManager:
    """Coordinate sets per tensor stride and cached kernel maps of one (batched) input.

    Args:
        coords: (N, 1 + D) integer coordinates ``(batch, c_1, ..., c_D)`` at tensor stride 1,
            one row per occupied voxel, without duplicates (voxelised, see
            :func:`mbesreg.learned.data.voxelize`).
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

    def _scaled(self, stride: int, unit: int) -> torch.Tensor:
        """Coordinates at ``stride`` in units of ``unit`` (batch column unchanged)."""
        c = self.coords(stride)
        if unit == 1:
            return c
        c = c.clone()
        c[:, 1:] = torch.div(c[:, 1:], unit, rounding_mode="floor")
        return c

    def coords(self, stride: int) -> torch.Tensor:
        """(N_s, 1 + D) int64 coordinates at tensor ``stride`` (multiples of ``stride``),
        rows in lexicographic order for ``stride > 1``."""
        stride = int(stride)
        if stride < 1:
            raise ValueError(f"tensor stride must be >= 1, got {stride}")
        if stride not in self._coords:
            q = self._coords[1].clone()
            q[:, 1:] = torch.div(q[:, 1:], stride, rounding_mode="floor")
            radix = _radix(q.min(dim=0).values, q.max(dim=0).values) if q.numel() else None
            if radix is None:
                c = torch.unique(q, dim=0)
            else:
                extent, mult = radix
                lo = q.min(dim=0).values
                keys = torch.unique(_keys(q, lo, mult))
                c = torch.stack([keys // mult[d] % extent[d] for d in range(q.shape[1])], dim=1)
                c += lo
            c[:, 1:] *= stride
            self._coords[stride] = c
        return self._coords[stride]

    def _table(self, stride: int) -> _Table:
        if stride in self._tables:
            return self._tables[stride]
        c = self._scaled(stride, stride)
        if c.shape[0] == 0:
            zero = torch.zeros(c.shape[1], dtype=torch.int64, device=c.device)
            empty = torch.zeros(0, dtype=torch.int64, device=c.device)
            table = _Table(zero, zero - 1, zero, empty, empty)
        else:
            lo = c.min(dim=0).values
            hi = c.max(dim=0).values
            radix = _radix(lo, hi)
            if radix is None:
                raise ValueError(f"coordinate box {(hi - lo + 1).tolist()} too large to hash")
            keys, order = torch.sort(_keys(c, lo, radix[1]))
            table = _Table(lo, hi, radix[1], keys, order)
        self._tables[stride] = table
        return table

    def lookup(self, stride: int, query: torch.Tensor) -> torch.Tensor:
        """Row index of each query coordinate in the set at ``stride``, or -1 if absent.

        ``query`` is (M, 1 + D) int64 and must hold multiples of ``stride``.
        """
        table = self._table(stride)
        n = table.keys.numel()
        if n == 0 or query.shape[0] == 0:
            return torch.full((query.shape[0],), -1, dtype=torch.int64, device=query.device)
        q = query.clone()
        q[:, 1:] = torch.div(q[:, 1:], stride, rounding_mode="floor")
        inside = ((q >= table.lo) & (q <= table.hi)).all(dim=1)
        q = torch.minimum(torch.maximum(q, table.lo), table.hi)
        keys = _keys(q, table.lo, table.mult)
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
        offsets = kernel_offsets(self.dimension, kernel_size, region) * int(dilation)
        centre = (offsets == 0).all(dim=1).tolist()
        identity = [in_stride == out_stride and c for c in centre]
        with no_nan_fill():
            if all(identity):  # a 1x1 kernel on its own coordinates: every row onto itself
                n = self.coords(in_stride).shape[0]
                rows = torch.arange(n, dtype=torch.int64, device=self.device).unsqueeze(0)
                kmap = KernelMap(n, n, identity, offset_rows=rows)
            else:
                lookup = _NeighbourLookup(
                    self._scaled(in_stride, in_stride),
                    self._scaled(out_stride, in_stride),
                    offsets,
                    "auto",
                )
                kmap = KernelMap.build(lookup, identity)
        self._maps[key] = kmap
        self.maps_built += 1
        return kmap
