"""Consistency metrics (protocol 5, reference notes 4.1): hand-computed cases and the exact match
with the per-cell reference implementation in benchmarks/baselines."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from baselines.consistency_percell import consistency_metrics_percell

from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z
from mbesreg.metrics import consistency_metrics

KEYS = ("consistency", "std_of_mean", "std_of_points", "hit_by_both", "hit_by_one", "hit_ratio")
IMPLEMENTATIONS = [
    pytest.param(consistency_metrics, id="vectorised"),
    pytest.param(consistency_metrics_percell, id="percell"),
]


def _plane(z: float, step: float = 0.5, size=(20.0, 10.0)) -> np.ndarray:
    g = np.stack(
        np.meshgrid(np.arange(0, size[0] + step / 2, step), np.arange(0, size[1] + step / 2, step)),
        axis=-1,
    ).reshape(-1, 2)
    return np.c_[g, np.full(len(g), z)]


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_parallel_planes_03_apart(impl):
    src, ref = _plane(0.0), _plane(0.3)
    out = impl(src, ref, np.eye(4), resolution=2.0)
    assert out["consistency"] == pytest.approx(0.3, abs=1e-9)
    assert out["std_of_mean"] == pytest.approx(0.15, abs=1e-9)
    assert out["std_of_points"] == pytest.approx(0.15, abs=1e-9)
    # x in [0, 20], y in [0, 10]: 11 x 6 cells centred at x = 1..21, y = 1..11; every 1 m disc
    # holds grid points of both clouds except the corner one at (21, 11), sqrt(2) m from (20, 10).
    assert out["hit_by_both"] == pytest.approx(65 / 66, abs=1e-15)
    assert out["hit_by_one"] == pytest.approx(65 / 66, abs=1e-15)
    assert out["hit_ratio"] == 1.0


def test_parallel_planes_under_a_non_identity_transform():
    T_ref_src = make_transform(rot_z(np.radians(30.0)), [12.0, -5.0, 0.2])
    ref = _plane(0.3)
    src = apply_transform(invert_transform(T_ref_src), _plane(0.0))
    out = consistency_metrics(src, ref, T_ref_src)
    assert out["consistency"] == pytest.approx(0.3, abs=1e-9)
    assert out["hit_by_both"] == pytest.approx(65 / 66, abs=1e-15)


def _layout():
    """Three cells along x (res 2, centres x = 1, 3, 5 at y = 1), points at known distances."""
    ref = np.array(
        [
            [0.0, 1.0, 0.0],  # R_a: cell 0 at distance 1 (boundary), cell 1 at distance 3
            [1.0, 0.0, 1.0],  # R_b: cell 0 at distance 1 (boundary)
            [3.0, 1.0, 7.0],  # R_c: centre of cell 1
        ]
    )
    src = np.array(
        [
            [1.0, 1.0, 2.0],  # S_a: centre of cell 0
            [5.0, 1.0, 4.0],  # S_b: centre of cell 2 (only the source hits cell 2)
            [3.0, 1.0, 6.0],  # S_c: centre of cell 1
        ]
    )
    return src, ref


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_hand_computed_cell_layout(impl):
    src, ref = _layout()
    out = impl(src, ref, np.eye(4), resolution=2.0, return_grid=True)
    # Cells 0 and 1 are hit by both, cell 2 by the source only.
    assert out["hit_by_both"] == pytest.approx(2 / 3, abs=1e-15)
    assert out["hit_by_one"] == 1.0
    assert out["hit_ratio"] == pytest.approx(2 / 3, abs=1e-15)
    # z over S1 and R1: cell 0 {2, 0, 1}, cell 1 {6, 7}, cell 2 {4} (std 0, not counted).
    assert out["std_of_points"] == pytest.approx((np.sqrt(2 / 3) + 0.5) / 2, abs=1e-12)
    # |mean z(S1) - mean z(R1)| / 2: cell 0 |2 - 0.5| / 2, cell 1 |6 - 7| / 2.
    assert out["std_of_mean"] == pytest.approx((0.75 + 0.5) / 2, abs=1e-12)
    # Cell 0: ref->src max(min(sqrt5, ...), min(sqrt2, ...)) = sqrt5, src->ref sqrt2.
    # Cell 1: both directions 1 (6 vs 7 straight above). Cell 2: src->ref only, S_b to R_c.
    expected_grid = np.array([[np.sqrt(5)], [1.0], [np.sqrt(13)]])
    np.testing.assert_allclose(out["grid"], expected_grid, atol=1e-12)
    assert out["consistency"] == pytest.approx((np.sqrt(5) + 1 + np.sqrt(13)) / 3, abs=1e-12)
    np.testing.assert_array_equal(out["grid_min_xy"], [0.0, 0.0])
    assert out["resolution"] == 2.0


def test_disc_boundary_is_inclusive():
    # Grid: x in [0, 1], y in [0, 2] -> 1 x 2 cells centred at (1, 1) and (1, 3). The source
    # hits cell 0 only; the reference point at (1, 2) is exactly 1 m from both centres.
    src = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    ref = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.5]])
    inside = consistency_metrics(src, ref, np.eye(4))
    assert inside["hit_by_both"] == 0.5
    assert inside["hit_by_one"] == 1.0
    ref[1, 1] = np.nextafter(2.0, 3.0)  # now just outside cell 0's disc, still inside cell 1's
    outside = consistency_metrics(src, ref, np.eye(4))
    assert outside["hit_by_both"] == 0.0
    assert outside["hit_by_one"] == 1.0


def _seafloor_pair(rng, n=1500, size=(70.0, 30.0), shift=(6.0, 2.0)):
    k = rng.uniform(0.05, 0.4, 8)
    phase = rng.uniform(0, 2 * np.pi, 8)
    direction = rng.uniform(0, 2 * np.pi, 8)

    def z(xy):
        arg = xy[:, :1] * (k * np.cos(direction)) + xy[:, 1:2] * (k * np.sin(direction)) + phase
        return -40.0 + (1.5 * np.sin(arg)).sum(axis=1)

    ref_xy = rng.uniform((0, 0), size, (n, 2))
    src_xy = rng.uniform((0, 0), size, (n, 2)) + shift
    ref = np.c_[ref_xy, z(ref_xy)] + rng.normal(0, (0.3, 0.3, 0.1), (n, 3))
    src = np.c_[src_xy, z(src_xy)] + rng.normal(0, (0.3, 0.3, 0.1), (n, 3))
    return src, ref


def _assert_same(a: dict, b: dict):
    for key in KEYS:
        assert a[key] == pytest.approx(b[key], abs=1e-9, nan_ok=True), key
    assert a["grid"].shape == b["grid"].shape
    np.testing.assert_allclose(a["grid"], b["grid"], atol=1e-9, rtol=0)
    np.testing.assert_array_equal(a["grid_min_xy"], b["grid_min_xy"])


@pytest.mark.parametrize(
    ("seed", "yaw_deg", "t", "resolution"),
    [
        (0, 0.0, (0.0, 0.0, 0.0), 2.0),
        (1, 4.0, (-3.0, 1.5, 0.4), 2.0),
        (2, -7.5, (10.0, -4.0, -1.0), 2.0),
        (3, 2.0, (0.7, 0.3, 0.0), 1.0),
        (4, 1.0, (0.0, 0.0, 0.0), 3.0),
    ],
)
def test_vectorised_equals_percell_reference(seed, yaw_deg, t, resolution):
    rng = np.random.default_rng(seed)
    src, ref = _seafloor_pair(rng)
    T = make_transform(rot_z(np.radians(yaw_deg)), t)
    src32, ref32 = src.astype(np.float32), ref.astype(np.float32)
    fast = consistency_metrics(src32, ref32, T, resolution=resolution, return_grid=True)
    slow = consistency_metrics_percell(src32, ref32, T, resolution=resolution, return_grid=True)
    _assert_same(fast, slow)
    assert fast["consistency"] > 0
    assert 0 < fast["hit_by_both"] < fast["hit_by_one"] <= 1


def test_vectorised_equals_percell_on_grid_aligned_points():
    # Points on a binary-exact lattice land exactly on disc boundaries: the <= test must agree.
    rng = np.random.default_rng(7)
    g = _plane(0.0, step=0.25, size=(16.0, 8.0))[:, :2] + 1000.0
    src = np.c_[g, rng.normal(0, 0.2, len(g))]
    ref = np.c_[g[rng.permutation(len(g))[:800]] + 0.5, rng.normal(0.1, 0.2, 800)]
    T = make_transform(np.eye(3), [1.0, -0.5, 0.0])
    _assert_same(
        consistency_metrics(src, ref, T, return_grid=True),
        consistency_metrics_percell(src, ref, T, return_grid=True),
    )


def test_empty_overlap():
    rng = np.random.default_rng(8)
    src, ref = _seafloor_pair(rng, n=300, size=(20.0, 10.0))
    T = make_transform(np.eye(3), [200.0, 0.0, 0.0])
    fast = consistency_metrics(src, ref, T, return_grid=True)
    _assert_same(fast, consistency_metrics_percell(src, ref, T, return_grid=True))
    assert fast["consistency"] == 0.0
    assert fast["std_of_mean"] == 0.0
    assert fast["hit_by_both"] == 0.0
    assert fast["hit_by_one"] > 0
    assert fast["hit_ratio"] == 0.0
    assert not fast["grid"].any()


def test_one_empty_cloud():
    src = np.empty((0, 3))
    ref = _plane(0.0)
    out = consistency_metrics(src, ref, np.eye(4))
    assert out["consistency"] == 0.0
    assert out["hit_by_both"] == 0.0
    assert out["hit_by_one"] == pytest.approx(65 / 66, abs=1e-15)
    with pytest.raises(ValueError, match="both clouds are empty"):
        consistency_metrics(src, np.empty((0, 3)), np.eye(4))


def test_identical_depths_have_zero_std():
    # numpy.std of ten copies of 0.3 is about 6e-17, not 0; the metric reports exactly 0.
    src = np.array([[1.0, 1.0, 0.3]] * 10)
    ref = np.array([[30.0, 30.0, 0.0]])
    assert np.std(src[:, 2]) > 0
    assert consistency_metrics(src, ref, np.eye(4))["std_of_points"] == 0.0


def test_wild_transform_is_cheap_and_grid_is_refused():
    src, ref = _plane(0.0), _plane(0.3)
    T = make_transform(np.eye(3), [3e6, -2e6, 0.0])  # a 1.5e6 x 1e6 cell bounding box
    out = consistency_metrics(src, ref, T)
    assert out["consistency"] == 0.0
    assert out["hit_by_one"] < 1e-6
    with pytest.raises(ValueError, match="cells"):
        consistency_metrics(src, ref, T, return_grid=True)


def test_non_finite_transform_gives_nan():
    src, ref = _layout()
    out = consistency_metrics(src, ref, np.full((4, 4), np.nan), return_grid=True)
    assert all(np.isnan(out[k]) for k in KEYS)
    assert out["grid"] is None


def test_bad_input_is_rejected():
    src, ref = _layout()
    with pytest.raises(ValueError, match="shape"):
        consistency_metrics(src[:, :2], ref, np.eye(4))
    with pytest.raises(ValueError, match="4x4"):
        consistency_metrics(src, ref, np.eye(3))
    with pytest.raises(ValueError, match="resolution"):
        consistency_metrics(src, ref, np.eye(4), resolution=0.0)


def test_absurd_transform_gives_nan_instead_of_overflowing():
    src, ref = _layout()
    out = consistency_metrics(src, ref, make_transform(np.eye(3), [1e10, 1e10, 0.0]))
    assert np.isnan(out["consistency"])
    assert np.isnan(out["hit_by_one"])
