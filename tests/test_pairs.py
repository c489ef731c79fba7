"""Pairs: counts, crop, transform, frames, determinism (protocol section 3)."""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree
from support import LEVELS, TERRAIN_LEVELS, TERRAIN_OF_BLOCK

from mbesreg.geometry import apply_transform, invert_transform, rotation_angle_deg
from mbesreg.pairs import (
    PAIR_COLUMNS,
    PairConfig,
    PairStreams,
    along_track_axis,
    build_pairs,
    count_pairs,
    crop_cloud,
    index_step,
    make_pair,
    open_pairs,
    pair_index,
)
from mbesreg.pipeline import compute_metrics
from mbesreg.submaps import open_submaps


def test_index_step_is_exact():
    assert [index_step(r) for r in LEVELS] == [4, 3, 2, 1, 0]
    with pytest.raises(ValueError, match=r"0\.3 is not one of"):
        index_step(0.3)


def test_pair_counts_and_schema(small_survey):
    store = open_submaps(small_survey.submaps)
    n = len(store.split_ids("test"))
    for r in LEVELS:
        d = open_pairs(*small_survey.pairs("test", r))
        k = index_step(r)
        assert len(d) == n - k
        assert list(d.table.columns) == list(PAIR_COLUMNS)
        assert d.src.shape == (n - k, 7000, 3)
        assert d.ref.shape == (n - k, 7000, 3)
        assert d.src.dtype == np.float32
        assert d.table["pair_id"].is_unique
        assert (d.table["ref_submap"] - d.table["src_submap"] == k).all()
        assert d.table["index"].tolist() == list(range(n - k))
        assert d.table["overlap"].eq(r).all()
        assert d.table["terrain"].eq("glacial").all() and d.table["block"].eq("test").all()
        assert d.table["registrability"].dtype == np.float64


def test_pair_ids_unique_across_levels(small_survey):
    ids = pd.concat([open_pairs(*small_survey.pairs("test", r)).table["pair_id"] for r in LEVELS])
    assert ids.is_unique


def test_transform_ranges_and_same_transform_at_every_level(small_survey):
    tables = [open_pairs(*small_survey.pairs("test", r)).table for r in LEVELS]
    n = min(len(t) for t in tables)
    for i in range(n):
        Ts = [np.array(t["T_ref_src_gt"].iloc[i]).reshape(4, 4) for t in tables]
        for T in Ts[1:]:
            assert np.array_equal(T, Ts[0])  # pair i carries the same transform at every level
        T_pert = invert_transform(Ts[0])  # what was applied to the source
        yaw = np.degrees(np.arctan2(T_pert[1, 0], T_pert[0, 0]))
        assert 0.0 <= yaw < 10.0
        assert np.allclose(T_pert[2, :3], [0, 0, 1])  # about +z only
        assert np.all(np.abs(T_pert[:3, 3]) <= [40, 40, 2])
        assert rotation_angle_deg(Ts[0][:3, :3]) == pytest.approx(yaw, abs=1e-9)


def test_clouds_are_in_the_pair_frame(small_survey):
    d = open_pairs(*small_survey.pairs("test", 0.6))
    store = open_submaps(small_survey.submaps)
    for j in range(len(d)):
        row = d.table.iloc[j]
        m = store.manifest.set_index("submap_id")
        a, b = m.loc[row.src_submap], m.loc[row.ref_submap]
        expect = (
            a.n_soundings * np.array([a.origin_x, a.origin_y, a.origin_z])
            + b.n_soundings * np.array([b.origin_x, b.origin_y, b.origin_z])
        ) / (a.n_soundings + b.n_soundings)
        assert np.allclose(row.centroid, expect, rtol=0, atol=1e-6)
        # the reference is not transformed: its mean sits near the origin of the frame
        assert np.linalg.norm(d.ref[j].mean(axis=0)[:2]) < 80


def test_gt_maps_the_transformed_source_back_before_jitter(small_survey):
    store = open_submaps(small_survey.submaps)
    ids = store.split_ids("test")
    src_abs, ref_abs = store.points(int(ids[0])), store.points(int(ids[2]))
    centroid = (src_abs.mean(0) + ref_abs.mean(0)) / 2
    cfg = PairConfig()
    pair = make_pair(src_abs, ref_abs, centroid, PairStreams(0, "test", 0), cfg, jitter=False)
    back = apply_transform(pair["T_ref_src_gt"], pair["src"])
    # every point mapped back lands exactly on a point of the untransformed source
    d, _ = cKDTree(src_abs - centroid).query(back)
    assert d.max() < 1e-9
    jittered = make_pair(src_abs, ref_abs, centroid, PairStreams(0, "test", 0), cfg)
    noise = jittered["src"] - pair["src"]
    assert np.all(np.abs(noise) <= [2.5, 2.5, 1.0])
    assert 0.45 < noise[:, 0].std() < 0.55
    assert 0.17 < noise[:, 2].std() < 0.23


def test_crop_keeps_70_percent_and_never_cuts_across_track():
    rng = np.random.default_rng(1)
    # a 320 x 90 m strip along y (travel along y, swath across x)
    strip = np.column_stack(
        [rng.uniform(-160, 160, 20000), rng.uniform(-45, 45, 20000), rng.normal(0, 1, 20000)]
    )
    a = along_track_axis(strip)
    assert abs(a[1]) > 0.99  # the smallest-variance axis is along track (y)
    cfg = PairConfig()
    limit = np.degrees(np.arccos(0.9))  # 25.84 deg
    for k in range(300):
        kept, u = crop_cloud(strip, np.random.default_rng(k), cfg)
        assert kept.shape[0] == pytest.approx(0.7 * 20000, abs=2)
        ang = np.degrees(np.arccos(min(abs(float(u @ a)), 1.0)))
        assert ang > limit
        c = strip[:, :2].mean(axis=0)
        assert np.all((kept[:, :2] - c) @ u > np.percentile((strip[:, :2] - c) @ u, 30))


def test_resampling_and_shuffle(small_survey):
    d = open_pairs(*small_survey.pairs("test", 1.0))
    t = d.table
    assert (t["n_src_cropped"] > 7000).all()  # the normal case: without replacement
    for j in range(len(d)):
        assert np.unique(d.src[j], axis=0).shape[0] > 6990  # jitter makes duplicates unique


def test_pair_files_are_byte_identical_on_rerun(small_survey, tmp_path):
    p, c = tmp_path / "pairs.parquet", tmp_path / "clouds.zarr"
    build_pairs(small_survey.submaps, "test", 0.4, p, c, PairConfig(), progress=False)
    p0, c0 = small_survey.pairs("test", 0.4)
    assert p.read_bytes() == p0.read_bytes()
    files = sorted(f.relative_to(c) for f in c.rglob("*") if f.is_file())
    assert files == sorted(f.relative_to(c0) for f in c0.rglob("*") if f.is_file())
    for f in files:
        assert (
            hashlib.sha256((c / f).read_bytes()).digest()
            == hashlib.sha256((c0 / f).read_bytes()).digest()
        )


def test_too_few_submaps_for_a_level(small_survey, tmp_path):
    with pytest.raises(ValueError, match=r"split 'train' has 2 submaps; overlap 0\.4"):
        build_pairs(
            small_survey.submaps,
            "train",
            0.4,
            tmp_path / "p.parquet",
            tmp_path / "c.zarr",
            progress=False,
        )
    assert not (tmp_path / "p.parquet").exists()
    assert not (tmp_path / "c.zarr").exists()
    with pytest.raises(ValueError, match="split 'val' has no submaps"):
        build_pairs(
            small_survey.submaps,
            "val",
            1.0,
            tmp_path / "p.parquet",
            tmp_path / "c.zarr",
            progress=False,
        )


def test_pair_index_keeps_pairs_within_a_block():
    # a split of two blocks (4 and 3 submaps) listed out of ping order, and another split
    man = pd.DataFrame({
        "submap_id": [10, 11, 12, 13, 14, 15, 16, 17],
        "split": ["test"] * 7 + ["val"],
        "ping_start": [60, 0, 20, 40, 100, 120, 140, 200],
        "block": ["a", "a", "a", "a", "b", "b", "b", "val"],
    })  # fmt: skip
    # in ping order: a = 11, 12, 13, 10 (positions 0-3); b = 14, 15, 16 (positions 4-6)
    assert pair_index(man, "test", 0.8) == [(0, 11, 12), (1, 12, 13), (2, 13, 10),
                                            (4, 14, 15), (5, 15, 16)]  # fmt: skip
    assert pair_index(man, "test", 0.4) == [(0, 11, 10)]  # k = 3: only block a is long enough
    assert pair_index(man, "test", 0.2) == []
    assert [count_pairs(man, "test", r) for r in LEVELS] == [0, 1, 3, 5, 7]
    # without a block column a split is one block
    assert count_pairs(man.drop(columns="block"), "test", 0.2) == 3


def test_pairs_of_a_survey_of_several_terrains(terrain_survey):
    man = pd.read_parquet(terrain_survey.submaps / "manifest.parquet").set_index("submap_id")
    for r in TERRAIN_LEVELS:
        d = open_pairs(*terrain_survey.pairs("test", r))
        t = d.table
        k = index_step(r)
        assert len(t) == 4 * (4 - k)  # four blocks of four submaps
        assert list(t.columns) == list(PAIR_COLUMNS) and d.src.shape == (len(t), 7000, 3)
        # both submaps of every pair lie in the pair's block, k positions apart
        assert (man.loc[t["src_submap"], "block"].to_numpy() == t["block"]).all()
        assert (man.loc[t["ref_submap"], "block"].to_numpy() == t["block"]).all()
        assert (t["ref_submap"] - t["src_submap"] == k).all()
        assert (t["terrain"] == t["block"].map(TERRAIN_OF_BLOCK)).all()
        assert t.groupby("block").size().to_dict() == dict.fromkeys(TERRAIN_OF_BLOCK, 4 - k)
        # i counts over the whole split: the pair ids and the streams never repeat
        assert t["pair_id"].is_unique
        assert t["index"].tolist() == [4 * b + j for b in range(4) for j in range(4 - k)]
    with pytest.raises(ValueError, match=r"no block of split 'test' has more than 4 submaps"):
        build_pairs(terrain_survey.submaps, "test", 0.2, terrain_survey.root / "p.parquet",
                    terrain_survey.root / "c.zarr", progress=False)  # fmt: skip
    assert not (terrain_survey.root / "p.parquet").exists()


def test_metrics_rows_carry_the_pairs_terrain(terrain_survey, tmp_path):
    pairs, clouds = terrain_survey.pairs("test", 0.8)
    t = pd.read_parquet(pairs)
    preds = pd.DataFrame({"pair_id": t["pair_id"], "T_ref_src_pred": t["T_ref_src_gt"],
                          "success": True})  # fmt: skip
    preds.to_parquet(tmp_path / "pred.parquet", index=False)
    m = compute_metrics(pairs, clouds, tmp_path / "pred.parquet", tmp_path / "m.parquet")
    back = pd.read_parquet(tmp_path / "m.parquet")
    assert list(back.columns[:4]) == ["pair_id", "terrain", "block", "registrability"]
    assert back["terrain"].tolist() == t["terrain"].tolist()
    assert np.array_equal(back["registrability"], t["registrability"])
    assert back["recalled"].all() and len(m) == len(t)
