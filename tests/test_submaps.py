"""Submaps: counts, ping ranges, voxelisation equal to Open3D's, the ragged store."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pandas as pd
import pytest

from mbesreg.cube import open_cube
from mbesreg.submaps import (
    build_submaps,
    n_submaps_for,
    open_submaps,
    submap_starts,
    voxel_downsample,
)

MANIFEST_COLUMNS = [
    "submap_id", "split", "index_in_split", "ping_start", "ping_end", "n_soundings",
    "n_voxels", "origin_x", "origin_y", "origin_z", "min_x", "min_y", "min_z", "max_x",
    "max_y", "max_z", "time_start", "time_end", "file_start", "file_end", "block", "terrain",
]  # fmt: skip


def test_submap_count_formula():
    # ceil((n_pings - 99) / 20): 946 for the DotsonEast test split of 19,009 pings
    assert n_submaps_for(19009) == 946
    assert n_submaps_for(145341) == 7263
    assert n_submaps_for(24218) == 1206
    assert n_submaps_for(99) == 0
    assert n_submaps_for(100) == 1
    assert n_submaps_for(120) == 2
    assert n_submaps_for(119) == 1
    assert submap_starts(160).tolist() == [0, 20, 40, 60]


def test_manifest(small_survey):
    m = pd.read_parquet(small_survey.submaps / "manifest.parquet")
    assert list(m.columns) == MANIFEST_COLUMNS
    for split, (a, n) in {"train": (0, 120), "test": (120, 260)}.items():
        s = m[m["split"] == split]
        assert len(s) == int(np.ceil((n - 99) / 20))
        assert (s["ping_end"] - s["ping_start"] == 100).all()
        assert s["ping_start"].iloc[0] == a
        assert (np.diff(s["ping_start"]) == 20).all()
        assert (s["ping_end"] <= a + n).all()
        assert s["index_in_split"].tolist() == list(range(len(s)))
        assert s["block"].eq(split).all() and s["terrain"].eq("glacial").all()
    assert m["submap_id"].tolist() == list(range(len(m)))
    assert (m["n_voxels"] < m["n_soundings"]).all()
    assert (m["n_voxels"] > 15000).all()  # ~20-30k 1 m voxels per 100-ping submap


def test_store_matches_the_cube(small_survey):
    store = open_submaps(small_survey.submaps)
    cube = open_cube(small_survey.cube)
    row = store.manifest.iloc[3]
    raw = cube.xyz[row.ping_start : row.ping_end].reshape(-1, 3)
    raw = raw[np.all(np.isfinite(raw), axis=1)]
    assert raw.shape[0] == row.n_soundings
    assert np.allclose(store.origin(3), raw.mean(axis=0), rtol=0, atol=1e-9)
    expect = voxel_downsample(raw - raw.mean(axis=0), 1.0) + raw.mean(axis=0)
    got = store.points(3)
    assert got.shape == expect.shape
    assert np.abs(got - expect).max() < 1e-4  # float32 local coordinates


def test_voxel_downsample_equals_open3d():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 50, (20000, 3)) * [1, 1, 0.2] + [460000.3, 1770000.7, -850.2]
    p = p - p.mean(axis=0)
    ours = voxel_downsample(p, 1.0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    theirs = np.asarray(pcd.voxel_down_sample(1.0).points)
    assert ours.shape == theirs.shape
    key = np.lexsort(ours.T[::-1])
    key2 = np.lexsort(theirs.T[::-1])
    assert np.abs(ours[key] - theirs[key2]).max() < 1e-9


def test_too_short_split_is_an_error(small_survey, tmp_path):
    with pytest.raises(ValueError, match=r"split 'train' has 120 pings, fewer than one submap"):
        build_submaps(
            small_survey.cube,
            tmp_path / "m.parquet",
            tmp_path / "s.zarr",
            pings_per_submap=150,
            progress=False,
        )
    assert not (tmp_path / "m.parquet").exists()
    assert not (tmp_path / "s.zarr").exists()


def test_a_block_too_short_for_a_submap_is_an_error(terrain_survey, tmp_path):
    # the split (640 pings) holds 161-ping submaps, none of its 160-ping blocks does
    with pytest.raises(ValueError, match=r"block 'test' of split 'test' has 160 pings, fewer"):
        build_submaps(terrain_survey.cube, tmp_path / "m.parquet", tmp_path / "s.zarr",
                      pings_per_submap=161, progress=False)  # fmt: skip
    assert not (tmp_path / "m.parquet").exists()
