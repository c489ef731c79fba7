"""Feature correspondences, inlier ratio and feature match recall (reference notes 4.5)."""

from __future__ import annotations

import numpy as np
import pytest

from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z
from mbesreg.metrics import (
    FMR_RATIOS,
    IR_DISTANCES_M,
    feature_match_metrics,
    feature_sweep_columns,
    mutual_nearest_neighbours,
)


def test_mutual_nearest_neighbours_on_hand_made_features():
    f_src = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    f_ref = np.array(
        [
            [0.1, 0.0],  # <-> src 0
            [9.0, 0.0],  # <-> src 1
            [5.0, 5.1],  # nearest src 2 (7.0 vs 7.14 to src 1); src 2's nearest ref is this one
            [0.2, 0.0],  # nearest src 0, but src 0's nearest ref is ref 0: dropped
        ]
    )
    idx_src, idx_ref = mutual_nearest_neighbours(f_src, f_ref)
    assert idx_src.dtype == np.int32
    assert idx_ref.dtype == np.int32
    np.testing.assert_array_equal(idx_src, [0, 1, 2])
    np.testing.assert_array_equal(idx_ref, [0, 1, 2])


def test_mutual_nearest_neighbours_of_a_permutation():
    rng = np.random.default_rng(0)
    f_ref = rng.normal(size=(300, 33))
    perm = rng.permutation(300)
    f_src = f_ref[perm] + rng.normal(0, 1e-3, (300, 33))
    idx_src, idx_ref = mutual_nearest_neighbours(f_src, f_ref)
    assert len(idx_ref) == 300
    np.testing.assert_array_equal(perm[idx_src], idx_ref)


def test_mutual_nearest_neighbours_edge_cases():
    idx_src, idx_ref = mutual_nearest_neighbours(np.empty((0, 4)), np.ones((3, 4)))
    assert len(idx_src) == 0
    assert idx_ref.dtype == np.int32
    with pytest.raises(ValueError, match="features"):
        mutual_nearest_neighbours(np.ones((3, 4)), np.ones((3, 5)))


def _pair_with_distances(distances):
    """Source points whose correspondences lie at the given distances under the ground truth."""
    T_gt = make_transform(rot_z(np.radians(8.0)), [1.0, -2.0, 0.5])
    n = len(distances)
    ref = np.c_[np.arange(n) * 50.0, np.zeros(n), np.full(n, -30.0)]
    # Offsets along z, which the ground-truth mapping of src must reproduce exactly enough.
    src_in_ref = ref + np.c_[np.zeros(n), np.zeros(n), np.asarray(distances, dtype=float)]
    src = apply_transform(invert_transform(T_gt), src_in_ref)
    return src, ref, T_gt


def test_inlier_ratio_and_fmr_on_hand_made_correspondences():
    dist = [0.2, 1.0, 1.9, 2.0 + 1e-6, 2.6, 5.1, 9.9, 12.0]
    src, ref, T_gt = _pair_with_distances(dist)
    corr = np.arange(len(dist), dtype=np.int32)
    out = feature_match_metrics(src, ref, corr, corr, T_gt)
    assert out["n_corr"] == 8
    assert out["ir"] == pytest.approx(3 / 8)
    assert out["fmr"] is True
    assert out["ir_d0.0"] == 0.0
    assert out["ir_d0.5"] == pytest.approx(1 / 8)
    assert out["ir_d2.0"] == pytest.approx(3 / 8)
    assert out["ir_d2.5"] == pytest.approx(4 / 8)  # 2.000001 counts, 2.6 does not
    assert out["ir_d10.0"] == pytest.approx(7 / 8)
    assert out["fmr_d0.0"] is False
    assert out["fmr_d0.5"] is True  # 1/8 > 5 %
    assert out["fmr_tau0.20"] is True
    assert out["fmr_tau0.00"] is True


def test_correspondence_order_matters():
    dist = [0.5, 3.0]
    src, ref, T_gt = _pair_with_distances(dist)
    # Swapping the pairing makes both correspondences 50 m wrong.
    out = feature_match_metrics(src, ref, [0, 1], [1, 0], T_gt)
    assert out["ir"] == 0.0
    assert out["ir_d10.0"] == 0.0


def test_fmr_ratio_threshold_is_strict():
    # 1 inlier of 20: IR = 0.05 exactly, which is not > 0.05.
    dist = [0.1] + [8.0] * 19
    src, ref, T_gt = _pair_with_distances(dist)
    corr = np.arange(20)
    out = feature_match_metrics(src, ref, corr, corr, T_gt)
    assert out["ir"] == 0.05
    assert out["fmr"] is False
    assert out["fmr_tau0.04"] is True
    assert out["fmr_tau0.05"] is False
    assert out["fmr_d2.0"] is False
    assert out["fmr_d8.5"] is True  # all 20 are below 8.5 m


def test_no_correspondences():
    src, ref, T_gt = _pair_with_distances([1.0])
    out = feature_match_metrics(src, ref, np.empty(0, np.int32), np.empty(0, np.int32), T_gt)
    assert out["n_corr"] == 0
    assert out["ir"] == 0.0
    assert out["fmr"] is False
    assert all(out[c] in (0.0, False) for c in feature_sweep_columns())


def test_bad_correspondences_are_rejected():
    src, ref, T_gt = _pair_with_distances([1.0, 2.0])
    with pytest.raises(ValueError, match="length"):
        feature_match_metrics(src, ref, [0, 1], [0], T_gt)
    with pytest.raises(IndexError):
        feature_match_metrics(src, ref, [0, 2], [0, 1], T_gt)


def test_threshold_constants_and_columns():
    assert len(IR_DISTANCES_M) == 21
    assert IR_DISTANCES_M[0] == 0.0
    assert IR_DISTANCES_M[4] == 2.0
    assert IR_DISTANCES_M[-1] == 10.0
    assert len(FMR_RATIOS) == 21
    assert FMR_RATIOS[5] == 0.05
    assert FMR_RATIOS[-1] == 0.2
    cols = feature_sweep_columns()
    assert len(cols) == 63
    assert len(set(cols)) == 63
    assert cols[:2] == ["ir_d0.0", "ir_d0.5"]
    assert "fmr_d10.0" in cols
    assert cols[-1] == "fmr_tau0.20"


def _mutual_nn_reference(f_src, f_ref):
    """Plain loops: exact squared distances, ties to the lowest index."""

    def nearest(q, data):
        d = ((data - q) ** 2).sum(axis=1)
        return int(np.flatnonzero(d == d.min())[0])

    j_of_i = [nearest(q, f_src) for q in f_ref]
    i_of_j = [nearest(q, f_ref) for q in f_src]
    keep = [i for i, j in enumerate(j_of_i) if i_of_j[j] == i]
    return np.array([j_of_i[i] for i in keep]), np.array(keep)


def test_mutual_nearest_neighbours_of_repeated_descriptors():
    # per-point features of a voxel method: every point carries its voxel's descriptor
    rng = np.random.default_rng(5)
    classes_src = rng.integers(-4, 5, size=(40, 8)).astype(np.float64)  # small ints: exact
    classes_ref = classes_src[rng.permutation(40)[:30]] + rng.integers(0, 2, size=(30, 8))
    f_src = classes_src[rng.integers(0, 40, size=300)]
    f_ref = classes_ref[rng.integers(0, 30, size=250)]
    want_src, want_ref = _mutual_nn_reference(f_src, f_ref)
    got_src, got_ref = mutual_nearest_neighbours(f_src, f_ref)
    np.testing.assert_array_equal(got_ref, want_ref)
    np.testing.assert_array_equal(got_src, want_src)
    assert len(got_ref) > 5
    # each matched point is the first of its descriptor (the lowest-index tie)
    for i in got_ref:
        assert (f_ref[:i] != f_ref[i]).any(axis=1).all()
    plain_src, plain_ref = mutual_nearest_neighbours(f_src, f_ref, dedupe=False)
    np.testing.assert_array_equal(plain_ref, want_ref)
    np.testing.assert_array_equal(plain_src, want_src)


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("scale", [1e-3, 1.0, 300.0])
def test_nearest_rows_matches_exhaustive_search_with_ties(scale, k):
    # float32 first, float64 where it cannot decide: the result is the exhaustive float64
    # search's (a stable sort: lowest index on ties), at descriptor scales from normalised
    # to FPFH's, for the nearest row and for the k nearest in order
    from mbesreg.metrics.features import nearest_rows

    def exhaustive(a, b):
        return np.argsort(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1), axis=1, kind="stable")

    rng = np.random.default_rng(7)
    x = rng.normal(size=(500, 33)) * scale
    y = rng.normal(size=(700, 33)) * scale
    y[10] = y[20]  # an exact tie in the data
    x[5] = y[20]  # a query on that tie: index 10 wins
    x[6] = y[300] * (1 + 1e-12)  # closer than float32 can resolve
    x[7] = (y[40] + y[41]) / 2  # nearly equidistant from two rows
    got = nearest_rows(x, y, k, 64)
    assert got.shape == (500, k) and got.dtype == np.int64
    np.testing.assert_array_equal(got, exhaustive(x, y)[:, :k])
    assert got[5, 0] == 10 and got[6, 0] == 300
    if k > 1:
        assert got[5, 1] == 20
    # many exact ties (exact where the values are: integers times a power of two)
    grid_x = rng.integers(0, 3, size=(400, 8)) * 2.0 ** np.round(np.log2(scale))
    grid_y = rng.integers(0, 3, size=(450, 8)) * 2.0 ** np.round(np.log2(scale))
    np.testing.assert_array_equal(
        nearest_rows(grid_x, grid_y, k, 100), exhaustive(grid_x, grid_y)[:, :k]
    )
    # the candidates ranked a few rows at a time: the same result
    np.testing.assert_array_equal(nearest_rows(grid_x, grid_y, k, 100, max_candidates=50),
                                  exhaustive(grid_x, grid_y)[:, :k])  # fmt: skip
    # k above the number of data rows: all of them, in order; no queries: no rows
    np.testing.assert_array_equal(nearest_rows(x[:4], y[:2], 5), exhaustive(x[:4], y[:2]))
    assert nearest_rows(x[:0], y, k).shape == (0, k)


def _as_pairs(idx_src, idx_ref):
    return sorted(zip(idx_src.tolist(), idx_ref.tolist(), strict=True))


def test_mutual_nearest_neighbours_search_options_on_a_hand_made_tie():
    # ref 0 lies halfway between src 0 and src 1 (an exact tie, in float32 and float64);
    # ref 1 is src 2 itself; src 3 is a copy of src 2 (a repeated descriptor)
    pad = np.zeros((4, 3))  # 5-D: "auto" takes the brute-force search
    f_src = np.c_[[[0.0, 0.0], [2.0, 0.0], [9.0, 9.0], [9.0, 9.0]], pad]
    f_ref = np.c_[[[1.0, 0.0], [9.0, 9.0]], pad[:2]]
    want_src, want_ref = [0, 2], [0, 1]  # the tie to the lowest index, both ways
    for kw in ({}, {"dedupe": False}, {"search": "brute"},
               {"search": "torch", "dedupe": False}):  # fmt: skip
        i, j = mutual_nearest_neighbours(f_src, f_ref, **kw)
        np.testing.assert_array_equal(i, want_src, err_msg=str(kw))
        np.testing.assert_array_equal(j, want_ref, err_msg=str(kw))
    # the k-d tree settles the tie its own way, but still matches each row at most once
    i, j = mutual_nearest_neighbours(f_src, f_ref, search="kdtree", dedupe=False)
    assert len(set(i.tolist())) == len(i) == len(set(j.tolist())) and (2 in i or 3 in i)
    i, j = mutual_nearest_neighbours(f_src, f_ref, search="kdtree")  # deduped: the first
    assert _as_pairs(i, j)[-1] == (2, 1)


def test_mutual_nearest_neighbours_order_dtype_and_dot_similarity():
    f_src = np.array([[0.0, 5.0], [1.0, 0.0], [10.0, 0.0]])
    f_ref = np.array([[9.5, 0.0], [0.0, 4.0]])
    # L2: ref 0 <-> src 2, ref 1 <-> src 0
    i, j = mutual_nearest_neighbours(f_src, f_ref, index_dtype=np.int64)
    assert i.dtype == j.dtype == np.int64
    np.testing.assert_array_equal(i, [2, 0])  # by reference index (the default)
    np.testing.assert_array_equal(j, [0, 1])
    i, j = mutual_nearest_neighbours(f_src, f_ref, order="src")
    np.testing.assert_array_equal(i, [0, 2])
    np.testing.assert_array_equal(j, [1, 0])
    # the largest inner product: src 2 (10 x 9.5) beats every other for ref 0, src 0 (5 x 4)
    # for ref 1; src 1 (1 x 9.5) has ref 0 as its best but ref 0 prefers src 2
    i, j = mutual_nearest_neighbours(f_src, f_ref, search="torch",
                                     similarity="dot", order="src", dedupe=False)  # fmt: skip
    np.testing.assert_array_equal(i, [0, 2])
    np.testing.assert_array_equal(j, [1, 0])
    # dot and L2 differ where the norms do: a long vector wins the dot product
    long = np.array([[1.0, 0.0], [3.0, 0.5]])
    one = np.array([[1.0, 0.0]])
    kw = {"search": "torch", "dedupe": False}
    assert _as_pairs(*mutual_nearest_neighbours(long, one, **kw)) == [(0, 0)]
    assert _as_pairs(*mutual_nearest_neighbours(long, one, similarity="dot", **kw)) == [(1, 0)]
    with pytest.raises(ValueError, match="similarity"):
        mutual_nearest_neighbours(long, one, similarity="dot")
    with pytest.raises(ValueError, match="search"):
        mutual_nearest_neighbours(long, one, search="faiss")
    with pytest.raises(ValueError, match="order"):
        mutual_nearest_neighbours(long, one, order="both")


@pytest.mark.parametrize("dim", [3, 32])
def test_every_search_finds_the_same_pairs_without_ties(dim):
    # random float64 descriptors are far from ties: every search (and HeightNet's cosine
    # similarity on unit vectors, the benchmark's ground-truth matching on points) agrees
    from mbesreg.metrics import gt_mutual_nearest_neighbours

    rng = np.random.default_rng(dim)
    f_ref = rng.normal(size=(400, dim))
    f_src = f_ref[rng.permutation(400)[:300]] + rng.normal(0.0, 0.3, (300, dim))
    want = _as_pairs(*mutual_nearest_neighbours(f_src, f_ref, search="brute"))
    assert len(want) > 100
    for kw in ({}, {"search": "kdtree"}, {"search": "torch", "dedupe": False},
               {"search": "brute", "order": "src", "chunk": 7}):  # fmt: skip
        assert _as_pairs(*mutual_nearest_neighbours(f_src, f_ref, **kw)) == want, kw
    u_src = f_src / np.linalg.norm(f_src, axis=1, keepdims=True)
    u_ref = f_ref / np.linalg.norm(f_ref, axis=1, keepdims=True)
    unit = _as_pairs(*mutual_nearest_neighbours(u_src, u_ref, search="brute"))
    dot = mutual_nearest_neighbours(u_src, u_ref, search="torch", similarity="dot",
                                    dedupe=False)  # fmt: skip
    assert _as_pairs(*dot) == unit
    if dim == 3:
        gt = gt_mutual_nearest_neighbours(f_src, f_ref, np.eye(4))
        assert gt[0].dtype == np.int64 and _as_pairs(*gt) == want
        assert np.all(np.diff(gt[1]) > 0)  # ordered by reference index
