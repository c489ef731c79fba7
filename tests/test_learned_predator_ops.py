"""Predator's point operations against brute force: grid subsampling, capped radius
neighbours, the per-layer collate, the neighbour calibration and the kernel points."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbesreg.learned.data import make_synthetic_pair
from mbesreg.learned.predator.kernels import center_disposition, layer_kernel_points
from mbesreg.learned.predator.ops import (
    calibrate_neighbors,
    collate,
    grid_subsample,
    radius_neighbors,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _brute_grid(points, dl):
    cells = {}
    for p in points:
        cells.setdefault(tuple(np.floor(p / dl).astype(int)), []).append(p)
    return {k: np.mean(v, axis=0) for k, v in cells.items()}


def _brute_neighbors(q, s, r):
    d = np.linalg.norm(q[:, None] - s[None], axis=2)
    return [np.argsort(row, kind="stable")[: int((row < r).sum())] for row in d]


@pytest.mark.parametrize("dl", [0.7, 2.0])
def test_grid_subsample_is_the_cell_barycentre(dl):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-10, 10, (800, 3))
    out = grid_subsample(pts, dl)
    ref = _brute_grid(pts, dl)
    assert out.shape == (len(ref), 3)
    keys = [tuple(np.floor(p / dl).astype(int)) for p in out]
    assert keys == sorted(ref)  # one row per cell, in cell order
    np.testing.assert_allclose(out, np.array([ref[k] for k in keys]), atol=1e-12)


@pytest.mark.parametrize("cap", [None, 0, 5, 12])
def test_radius_neighbors_match_brute_force(cap):
    rng = np.random.default_rng(1)
    s = rng.uniform(0, 10, (400, 3))
    q = rng.uniform(0, 10, (150, 3))
    r = 1.7
    m = radius_neighbors(q, s, r, cap)
    ref = _brute_neighbors(q, s, r)
    longest = max(len(x) for x in ref)
    width = longest if not cap else min(cap, longest)
    assert m.dtype == np.int64 and m.shape == (len(q), width)
    for row, expect in zip(m, ref, strict=True):
        expect = expect[:width]
        np.testing.assert_array_equal(row[: len(expect)], expect)  # nearest first
        assert np.all(row[len(expect) :] == len(s))  # shadow index


def test_radius_neighbors_of_empty_and_isolated_queries():
    s = np.zeros((3, 3))
    m = radius_neighbors(np.array([[100.0, 0, 0]]), s, 1.0, 4)
    assert m.tolist() == [[3]]
    assert radius_neighbors(np.zeros((0, 3)), s, 1.0).shape == (0, 1)


def test_collate_layers_against_brute_force():
    pair = make_synthetic_pair(3, n_points=600, size_m=(40.0, 30.0))
    clouds = [pair.points_src, pair.points_ref]
    limits = [20, 25, 30, 30]
    b = collate(clouds, first_subsampling_dl=1.0, conv_radius=4.25, neighbor_limits=limits)
    layer = [np.asarray(c, dtype=np.float64) for c in clouds]
    for lvl in range(4):
        r = 4.25 * 2**lvl
        stacked = np.concatenate(layer)
        np.testing.assert_allclose(b["points"][lvl].numpy(), stacked, atol=1e-5)
        assert b["lengths"][lvl] == [len(c) for c in layer]
        nxt = [grid_subsample(c, 2.0 ** (lvl + 1)) for c in layer] if lvl < 3 else None
        checks = [("neighbors", layer, layer, r)]
        if nxt is not None:
            checks += [("pools", nxt, layer, r), ("upsamples", layer, nxt, 2 * r)]
        for key, queries, supports, radius in checks:
            m = b[key][lvl].numpy()
            shadow = sum(len(s) for s in supports)
            row, off = 0, 0
            for qc, sc in zip(queries, supports, strict=True):
                for q, expect in zip(qc, _brute_neighbors(qc, sc, radius), strict=True):
                    got = m[row]
                    k = min(len(expect), limits[lvl])
                    # the k nearest (ties, e.g. the barycentre of two points, in any order)
                    d_got = np.linalg.norm(sc[got[:k] - off] - q, axis=1)
                    d_exp = np.linalg.norm(sc[expect[:k]] - q, axis=1)
                    np.testing.assert_allclose(d_got, d_exp, atol=1e-9)
                    assert len(set(got[:k].tolist())) == k
                    assert np.all(got[k:] == shadow)
                    row += 1
                off += len(sc)
            assert row == len(m)
        if nxt is None:
            assert b["pools"][lvl].shape == (0, 1) and b["upsamples"][lvl].shape == (0, 1)
        else:
            layer = nxt
    assert b["features"].shape == (len(pair.points_src) + len(pair.points_ref), 1)


def test_calibrate_neighbors_is_the_80th_percentile():
    pair = make_synthetic_pair(4, n_points=800, size_m=(40.0, 30.0))
    clouds = (pair.points_src, pair.points_ref)
    limits = calibrate_neighbors([clouds], samples_threshold=10**9)
    b = collate(clouds, neighbor_limits=[0, 0, 0, 0])
    for lvl, m in enumerate(b["neighbors"]):
        counts = np.sort((m < m.shape[0]).sum(dim=1).numpy())
        # the cap is the number of counts c for which fewer than 80 % are < c
        expect = sum(np.mean(counts < c) < 0.8 for c in range(1, 906))
        assert limits[lvl] == expect


def test_kernel_points_center_disposition():
    kp = center_disposition(15)
    assert kp.shape == (15, 3)
    np.testing.assert_array_equal(kp[0], 0.0)
    np.testing.assert_allclose(np.linalg.norm(kp[1:], axis=1), 0.66)
    d = np.linalg.norm(kp[1:, None] - kp[None, 1:], axis=2)[np.triu_indices(14, 1)]
    assert d.min() > 0.55  # well spread (Thomson optimum for 14 points: 0.588 at r = 0.66)
    np.testing.assert_array_equal(center_disposition(15), kp)  # deterministic
    a = layer_kernel_points(15, 4.25, np.random.default_rng(0))
    b = layer_kernel_points(15, 4.25, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32
    # scaled by the radius, rotated about z only: the heights keep their distribution
    np.testing.assert_allclose(np.linalg.norm(a[1:], axis=1), 0.66 * 4.25, atol=0.15)


def test_nearest_upsamples_are_the_first_column():
    pair = make_synthetic_pair(4, n_points=3000, size_m=(80.0, 60.0))
    clouds = [pair.points_src, pair.points_ref]
    limits = [30, 40, 50, 50]
    full = collate(clouds, conv_radius=4.25, neighbor_limits=limits)
    near = collate(clouds, conv_radius=4.25, neighbor_limits=limits, nearest_upsamples=True)
    for lvl in range(3):
        assert near["upsamples"][lvl].shape == (full["upsamples"][lvl].shape[0], 1)
        assert torch.equal(near["upsamples"][lvl][:, 0], full["upsamples"][lvl][:, 0])
    for key in ("neighbors", "pools"):
        assert all(torch.equal(a, b) for a, b in zip(near[key], full[key], strict=True))
