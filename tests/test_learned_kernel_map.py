"""Kernel maps: the dense-grid and sorted-key look-ups against brute force and the
per-query look-up, coarse coordinate sets, the adjoint, sparse and chunked maps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbesreg.learned import kernel_map as km
from mbesreg.learned.kernel_map import (
    HYPERCROSS,
    HYPERCUBE,
    CoordinateManager,
    kernel_offsets,
    neighbour_matrix,
    no_nan_fill,
)

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cloud(dimension: int, n: int, low: int, high: int, seed: int, batches: int = 2):
    rng = np.random.default_rng(seed)
    pts = rng.integers(low, high, (n, dimension))
    rows = np.concatenate([rng.integers(0, batches, (n, 1)), pts], axis=1)
    return torch.from_numpy(np.unique(rows, axis=0))


def _brute_neighbours(coords_in, coords_out, offsets):
    table = {tuple(r): i for i, r in enumerate(coords_in.tolist())}
    n_in = len(coords_in)
    out = np.full((len(coords_out), len(offsets)), n_in, dtype=np.int64)
    for o, c in enumerate(coords_out.tolist()):
        for k, off in enumerate(offsets.tolist()):
            out[o, k] = table.get((c[0], *[c[1 + d] + off[d] for d in range(len(off))]), n_in)
    return out


@pytest.mark.parametrize(
    ("dimension", "kernel_size", "region"),
    [(3, 3, HYPERCUBE), (3, 5, HYPERCUBE), (3, 3, HYPERCROSS), (6, 3, HYPERCROSS),
     (6, 3, HYPERCUBE)],
)  # fmt: skip
def test_grid_and_sorted_lookups_equal_brute_force(dimension, kernel_size, region):
    coords_in = _cloud(dimension, 300, -6, 6, seed=dimension + kernel_size)
    rng = np.random.default_rng(11)  # outputs on and next to inputs, partly outside the box
    moved = coords_in[1::2].clone()
    moved[:, 1:] += torch.from_numpy(rng.integers(-1, 2, (len(moved), dimension)))
    coords_out = torch.unique(torch.cat([coords_in[::4], moved]), dim=0)
    offsets = kernel_offsets(dimension, kernel_size, region)
    want = _brute_neighbours(coords_in, coords_out, offsets)
    assert (want < len(coords_in)).sum() > 50  # the sets do overlap
    for method in ("grid", "sorted", "auto"):
        got = neighbour_matrix(coords_in, coords_out, offsets, method)
        assert got.shape == (len(coords_out), len(offsets))
        assert np.array_equal(got.numpy(), want), method


def test_lookup_methods_and_key_range_are_checked():
    c = torch.tensor([[0, 0, 0, 0], [0, 1, 0, 0]])
    with pytest.raises(ValueError, match="look-up method"):
        neighbour_matrix(c, c, kernel_offsets(3, 3), "hash")
    huge = torch.tensor([[0, 0, 0, 0], [0, 2**40, 2**40, 2**40]])
    with pytest.raises(ValueError, match="too large"):
        neighbour_matrix(huge, huge, kernel_offsets(3, 3))
    empty = torch.zeros((0, 4), dtype=torch.int64)
    assert neighbour_matrix(empty, c, kernel_offsets(3, 3)).eq(0).all()  # all "absent"


@pytest.mark.parametrize("dimension", [3, 6])
def test_coarse_coordinates_are_the_sorted_unique_rows(dimension):
    c = _cloud(dimension, 400, -9, 9, seed=3, batches=3)
    mgr = CoordinateManager(c)
    assert torch.equal(mgr.coords(1), c)  # stride 1 keeps the given rows and order
    for stride in (2, 4, 8):
        q = c.clone()
        q[:, 1:] = torch.div(q[:, 1:], stride, rounding_mode="floor") * stride
        assert torch.equal(mgr.coords(stride), torch.unique(q, dim=0)), stride


def _per_query_pairs(mgr, in_stride, out_stride, kernel_size, region, dilation):
    """Pairs per offset by one :meth:`CoordinateManager.lookup` per offset (the reference)."""
    out_c = mgr.coords(out_stride)
    pairs = []
    for off in kernel_offsets(mgr.dimension, kernel_size, region).tolist():
        q = out_c.clone()
        q[:, 1:] += torch.tensor(off) * (in_stride * dilation)
        found = mgr.lookup(in_stride, q)
        o = torch.nonzero(found >= 0).squeeze(1)
        pairs.append((found[o], o))
    return pairs


@pytest.mark.parametrize(
    ("dimension", "region", "in_stride", "out_stride", "kernel_size", "dilation"),
    [(3, HYPERCUBE, 1, 1, 5, 1), (3, HYPERCUBE, 1, 2, 3, 1), (3, HYPERCUBE, 2, 4, 3, 1),
     (3, HYPERCUBE, 2, 2, 3, 2), (6, HYPERCROSS, 1, 2, 3, 1), (6, HYPERCUBE, 2, 2, 3, 1)],
)  # fmt: skip
def test_kernel_map_pairs_equal_the_per_query_lookup(
    dimension, region, in_stride, out_stride, kernel_size, dilation
):
    mgr = CoordinateManager(_cloud(dimension, 500, -8, 8, seed=5))
    kmap = mgr.kernel_map(in_stride, out_stride, kernel_size, region, dilation)
    want = _per_query_pairs(mgr, in_stride, out_stride, kernel_size, region, dilation)
    assert len(kmap) == len(want)
    for k, (i, o) in enumerate(want):
        assert torch.equal(kmap.in_idx[k], i) and torch.equal(kmap.out_idx[k], o), k
    assert kmap.num_pairs() == sum(len(i) for i, _ in want)
    centre = [all(v == 0 for v in off) for off in kernel_offsets(dimension, kernel_size, region)]
    assert kmap.identity == [c and in_stride == out_stride for c in centre]


def test_neighbours_and_adjoint_are_consistent():
    mgr = CoordinateManager(_cloud(3, 400, 0, 8, seed=7))
    kmap = mgr.kernel_map(1, 2, 3)
    assert kmap.has_matrix
    nbr, adj = kmap.neighbours, kmap.adjoint
    assert nbr.shape == (kmap.n_out, 27) and adj.shape == (kmap.n_in, 27)
    got = {(o, k, i) for o, row in enumerate(nbr.tolist()) for k, i in enumerate(row)
           if i < kmap.n_in}  # fmt: skip
    back = {(o, k, i) for i, row in enumerate(adj.tolist()) for k, o in enumerate(row)
            if o < kmap.n_out}  # fmt: skip
    assert got == back and len(got) == kmap.num_pairs()
    pairs = {(int(o), k, int(i)) for k in range(27)
             for i, o in zip(kmap.in_idx[k], kmap.out_idx[k], strict=True)}  # fmt: skip
    assert pairs == got


def test_one_by_one_kernel_maps_rows_onto_themselves():
    mgr = CoordinateManager(_cloud(3, 100, 0, 5, seed=8))
    kmap = mgr.kernel_map(1, 1, 1)
    n = mgr.coords(1).shape[0]
    assert kmap.identity == [True] and kmap.num_pairs() == n
    assert torch.equal(kmap.neighbours[:, 0], torch.arange(n))
    assert torch.equal(kmap.in_idx[0], torch.arange(n))


def test_sparse_six_dimensional_map_keeps_only_the_pairs(monkeypatch):
    c = _cloud(6, 300, 0, 12, seed=9)
    sparse = CoordinateManager(c).kernel_map(1, 1, 3, HYPERCUBE)
    assert not sparse.has_matrix and sparse.neighbours is None and sparse.adjoint is None
    assert sparse.num_pairs() < sparse.n_out * len(sparse) / 16
    monkeypatch.setattr(km, "_DENSE_MIN_FILL", 0.0)
    dense = CoordinateManager(c).kernel_map(1, 1, 3, HYPERCUBE)
    assert dense.has_matrix
    for k in range(len(dense)):
        assert torch.equal(sparse.in_idx[k], dense.in_idx[k])
        assert torch.equal(sparse.out_idx[k], dense.out_idx[k])


def test_chunked_build_equals_one_block(monkeypatch):
    c = _cloud(3, 600, -10, 10, seed=10)
    whole = CoordinateManager(c).kernel_map(1, 2, 5)
    monkeypatch.setattr(km, "_DENSE_MAX_ENTRIES", 0)  # pairs only, built block by block
    monkeypatch.setattr(km, "_QUERY_CHUNK", 1000)
    chunked = CoordinateManager(c).kernel_map(1, 2, 5)
    assert not chunked.has_matrix
    assert chunked.pairs.counts == whole.pairs.counts
    assert torch.equal(chunked.pairs.in_rows, whole.pairs.in_rows)
    assert torch.equal(chunked.pairs.out_rows, whole.pairs.out_rows)


def test_grid_size_limit_switches_to_the_sorted_lookup(monkeypatch):
    c = _cloud(3, 300, -20, 20, seed=12)
    grid = CoordinateManager(c).kernel_map(1, 1, 3)
    offsets = kernel_offsets(3, 3)
    assert km._NeighbourLookup(c, c, offsets, "auto").method == "grid"
    monkeypatch.setattr(km, "GRID_MAX_CELLS", 10)
    assert km._NeighbourLookup(c, c, offsets, "auto").method == "sorted"
    searched = CoordinateManager(c).kernel_map(1, 1, 3)
    assert grid.pairs.counts == searched.pairs.counts
    assert torch.equal(grid.pairs.in_rows, searched.pairs.in_rows)
    assert torch.equal(grid.pairs.out_rows, searched.pairs.out_rows)


@pytest.mark.parametrize("before", [True, False])
def test_no_nan_fill_restores_the_setting(before):
    det = torch.utils.deterministic
    prev = det.fill_uninitialized_memory
    seen = []

    def inside():
        with no_nan_fill():
            seen.append(det.fill_uninitialized_memory)
            raise RuntimeError("inside")

    try:
        det.fill_uninitialized_memory = before
        with pytest.raises(RuntimeError, match="inside"):
            inside()
        assert seen == [False]
        assert det.fill_uninitialized_memory is before
    finally:
        det.fill_uninitialized_memory = prev
