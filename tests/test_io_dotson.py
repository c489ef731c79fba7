"""Reader of the released DotsonEast patch folders (mbesreg.io.dotson)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mbesreg.cube import write_cube
from mbesreg.io import ReaderError
from mbesreg.io.dotson import PATCH_FOLDER, patch_paths, read_patch
from mbesreg.io.npy import NpyPingsReader
from mbesreg.submaps import (
    build_submaps,
    build_submaps_from_dotson,
    open_submaps,
    voxel_downsample,
)

N_BEAMS = 12
#: survey order as in DotsonEast: train files first, then test, then val.
#: split -> [(file id, pings in the file), ...]; every split has (n - 100) % 20 == 0 pings,
#: so its last patch ends on its last ping.
LAYOUT = {
    "train": [(12, 120), (13, 60)],  # patch 1 ends exactly on the first ping of file 13
    "test": [(77, 120)],
    "val": [(85, 140)],
}


def survey_pings(n_pings: int, first_ping: int, seed: int) -> np.ndarray:
    """(pings, beams, 3) like the authors' arrays: UTM E/N, depth DOWN, zeros = no sounding.

    A smooth seafloor 800-900 m deep at DotsonEast magnitudes (E 4.6e5, N 1.77e6). Values
    are multiples of 1/8 m, so float32 storage (the release's) keeps them exactly.
    """
    rng = np.random.default_rng(seed)
    ping = first_ping + np.arange(n_pings)[:, None]
    beam = np.arange(N_BEAMS)[None, :]
    e = 460_000.0 + 25.0 * (beam - N_BEAMS / 2) + 0.3 * np.sin(ping / 7.0)
    n = 1_770_000.0 + 0.9 * ping + 0.05 * beam
    d = 850.0 + 40.0 * np.sin(e / 90.0) * np.cos(n / 70.0) + 0.02 * (beam - 6) ** 2
    a = np.stack([e, n, d], axis=-1)
    a = np.round(a * 8.0) / 8.0
    assert np.array_equal(a.astype(np.float32).astype(np.float64), a)
    a[rng.random((n_pings, N_BEAMS)) < 0.1] = 0.0  # beams without a bottom detection
    return a


def split_pings() -> dict[str, np.ndarray]:
    out, first = {}, 0
    for s, files in LAYOUT.items():
        n = sum(k for _, k in files)
        out[s] = survey_pings(n, first, seed=len(out))
        first += n
    return out


def write_patches(root, pings: dict[str, np.ndarray], *, start_as_text=False):
    """The authors' patch files: 100 pings every 20, all-zero beams dropped, float32."""
    for s, a in pings.items():
        fid = np.concatenate([np.full(k, f) for f, k in LAYOUT[s]])
        in_file = np.concatenate([np.arange(k) for _, k in LAYOUT[s]])
        d = root / s / PATCH_FOLDER
        d.mkdir(parents=True)
        for i, p0 in enumerate(range(0, a.shape[0] - 100 + 1, 20)):
            p1 = p0 + 100
            block = a[p0:p1].reshape(-1, 3)
            sub = block[~np.all(block == 0, axis=1)].astype(np.float32)
            end_fid = fid[p1] if p1 < len(fid) else fid[-1]  # the authors' never hit the end
            np.savez(
                d / f"{i}.npz",
                submap=sub,
                idx=i,
                ping_id_start=p0,
                ping_id_end=p1,
                beam_id_start=0,
                beam_id_end=N_BEAMS,
                start_filename=str(fid[p0]) if start_as_text else int(fid[p0]),
                start_id_in_file=int(in_file[p0]),
                end_filename=int(end_fid),
                end_id_in_file=int(in_file[p1]) if p1 < len(fid) else int(in_file[-1]) + 1,
            )


@pytest.fixture(scope="module")
def released(tmp_path_factory):
    """A synthetic release under ``root`` and its submaps output in ``out``."""
    base = tmp_path_factory.mktemp("dotson")
    pings = split_pings()
    write_patches(base / "root", pings)
    man = build_submaps_from_dotson(
        base / "root",
        base / "out" / "manifest.parquet",
        base / "out" / "submaps.zarr",
        progress=False,
    )
    return base, pings, man


def test_counts_order_and_ping_offsets(released):
    base, _pings, man = released
    assert len(man) == 5 + 2 + 3  # ceil((n - 99) / 20) for 180, 120, 140 pings
    assert man["submap_id"].tolist() == list(range(10))
    assert man["split"].tolist() == ["train"] * 5 + ["val"] * 3 + ["test"] * 2
    assert man.groupby("split")["index_in_split"].apply(list).to_dict() == {
        "train": [0, 1, 2, 3, 4],
        "val": [0, 1, 2],
        "test": [0, 1],
    }
    # survey order train (file 12), test (77), val (85): offsets 0, 180, 300
    starts = man.set_index(["split", "index_in_split"])["ping_start"]
    assert starts["train"].tolist() == [0, 20, 40, 60, 80]
    assert starts["test"].tolist() == [180, 200]
    assert starts["val"].tolist() == [300, 320, 340]
    assert (man["ping_end"] - man["ping_start"] == 100).all()
    store = open_submaps(base / "out")
    attrs = dict(store.group.attrs)
    assert attrs["pings_per_submap"] == 100
    assert attrs["ping_step"] == 20
    assert attrs["voxel_size_m"] == 1.0
    assert attrs["cube_attrs"]["epsg"] == 32712
    assert attrs["cube_attrs"]["z_convention"] == "elevation_up"
    info = attrs["dotson"]["splits"]
    assert {s: info[s]["ping_offset"] for s in info} == {"train": 0, "test": 180, "val": 300}
    assert {s: info[s]["n_patches"] for s in info} == {"train": 5, "test": 2, "val": 3}
    np.testing.assert_array_equal(store.split_ids("val"), [5, 6, 7])


def test_values_sign_origin_and_points(released):
    base, _pings, man = released
    store = open_submaps(base / "out")
    for sid, row in man.iterrows():
        path = base / "root" / row["split"] / PATCH_FOLDER / f"{row['index_in_split']}.npz"
        sub = np.load(path)["submap"]
        assert sub.dtype == np.float32
        raw = sub.astype(np.float64) * [1.0, 1.0, -1.0]  # depth down -> elevation up
        origin = raw.mean(axis=0)
        assert row["n_soundings"] == sub.shape[0]
        np.testing.assert_array_equal(store.origin(sid), origin)
        np.testing.assert_array_equal(
            row[["origin_x", "origin_y", "origin_z"]].to_numpy(np.float64), origin
        )
        np.testing.assert_array_equal(
            row[["min_x", "min_y", "min_z"]].to_numpy(np.float64), raw.min(axis=0)
        )
        np.testing.assert_array_equal(
            row[["max_x", "max_y", "max_z"]].to_numpy(np.float64), raw.max(axis=0)
        )
        assert -905.0 < row["min_z"] < row["max_z"] < -795.0  # elevation, under the sea
        assert 459_800 < row["origin_x"] < 460_200
        assert 1_770_000 < row["origin_y"] < 1_770_400
        vox = voxel_downsample(raw - origin, 1.0)
        local = store.local_points(sid)
        assert local.dtype == np.float32
        assert row["n_voxels"] == vox.shape[0] == local.shape[0]
        np.testing.assert_array_equal(local, vox.astype(np.float32))
        absolute = store.points(sid)
        assert absolute.dtype == np.float64
        np.testing.assert_allclose(absolute, vox + origin, rtol=0, atol=1e-4)
        assert np.isnan(row["time_start"])
        assert np.isnan(row["time_end"])
    train = man[man["split"] == "train"]
    assert train["file_start"].tolist() == ["12"] * 5
    # patch 1 covers pings 20..119 of file 12; its end ping 120 is the first of file 13
    assert train["file_end"].tolist() == ["12", "12", "13", "13", "13"]
    assert set(man.loc[man["split"] == "test", "file_start"]) == {"77"}


def test_same_output_as_build_submaps_from_a_cube(released, tmp_path):
    """The patches and a cube of the same pings give the same manifest, origins and points."""
    base, pings, man = released
    files = []
    for s, a in pings.items():
        first = 0
        for f, k in LAYOUT[s]:
            p = tmp_path / f"EM2040-{f:04d}-L01-20220120-000000.npy"
            np.save(p, a[first : first + k])
            files.append((p, s))
            first += k
    split_of = {p: s for p, s in files}
    write_cube(
        tmp_path / "cube.zarr",
        [p for p, _ in files],
        NpyPingsReader(epsg=32712),
        survey="dotson-test",
        split_of_file=split_of.get,
        progress=False,
    )
    ref = build_submaps(
        tmp_path / "cube.zarr",
        tmp_path / "manifest.parquet",
        tmp_path / "submaps.zarr",
        progress=False,
    )
    # the schema: same columns, same order, same dtypes
    assert man.columns.tolist() == ref.columns.tolist()
    assert man.dtypes.to_dict() == ref.dtypes.to_dict()
    back = pd.read_parquet(base / "out" / "manifest.parquet")
    assert back.columns.tolist() == ref.columns.tolist()
    assert back.dtypes.to_dict() == pd.read_parquet(tmp_path / "manifest.parquet").dtypes.to_dict()
    other = ("time_start", "time_end", "file_start", "file_end", "terrain")
    same = [c for c in ref.columns if c not in other]
    pd.testing.assert_frame_equal(man[same], ref[same])
    # the terrain: the one given (the workflow gives survey.terrain or the survey's name),
    # or the cube's survey name where its files carry no terrain
    assert man["terrain"].eq("survey").all() and ref["terrain"].eq("dotson-test").all()
    # the cube's file names carry the ids the patches store
    for col in ("file_start", "file_end"):
        assert ref[col].str.slice(7, 11).astype(int).astype(str).tolist() == man[col].tolist()
    a, b = open_submaps(base / "out"), open_submaps(tmp_path)
    np.testing.assert_array_equal(a.group["offsets"][...], b.group["offsets"][...])
    np.testing.assert_array_equal(a.group["origin"][...], b.group["origin"][...])
    np.testing.assert_array_equal(a.group["n_soundings"][...], b.group["n_soundings"][...])
    np.testing.assert_array_equal(a.group["points"][...], b.group["points"][...])
    assert sorted(a.group.array_keys()) == sorted(b.group.array_keys())


def test_split_subset_and_options(tmp_path):
    pings = split_pings()
    write_patches(tmp_path / "root", {"test": pings["test"]}, start_as_text=True)
    (tmp_path / "root" / "test" / PATCH_FOLDER / "README.txt").write_text("not a patch")
    with pytest.raises(ReaderError, match=r"train.*no patch folder for split 'train'"):
        build_submaps_from_dotson(
            tmp_path / "root",
            tmp_path / "o" / "manifest.parquet",
            tmp_path / "o" / "submaps.zarr",
            progress=False,
        )
    assert not (tmp_path / "o" / "manifest.parquet").exists()
    assert not (tmp_path / "o" / "submaps.zarr").exists()
    man = build_submaps_from_dotson(
        tmp_path / "root",
        tmp_path / "o" / "manifest.parquet",
        tmp_path / "o" / "submaps.zarr",
        splits=("test",),
        voxel_size=2.0,
        progress=False,
    )
    assert man["split"].tolist() == ["test", "test"]
    assert man["ping_start"].tolist() == [0, 20]  # only split built: offset 0
    assert man["file_start"].tolist() == ["77", "77"]
    raw = np.load(tmp_path / "root" / "test" / PATCH_FOLDER / "1.npz")["submap"]
    raw = raw.astype(np.float64) * [1.0, 1.0, -1.0]
    vox = voxel_downsample(raw - raw.mean(axis=0), 2.0)
    assert man.loc[1, "n_voxels"] == vox.shape[0]
    assert vox.shape[0] < voxel_downsample(raw - raw.mean(axis=0), 1.0).shape[0]
    store = open_submaps(tmp_path / "o")
    np.testing.assert_allclose(store.points(1), vox + raw.mean(axis=0), rtol=0, atol=1e-4)
    assert [p.name for p in patch_paths(tmp_path / "root", "test")] == ["0.npz", "1.npz"]
    with pytest.raises(ValueError, match="unknown split 'dev'"):
        build_submaps_from_dotson(tmp_path / "root", tmp_path / "m", tmp_path / "s", splits=["dev"])


def test_read_patch_keeps_float32_values_and_drops_nonfinite(tmp_path):
    sub = np.array(
        [[460_000.03125, 1_770_000.125, 850.5], [np.nan, 1.0, 2.0], [460_001.0, 1_770_001.0, 851]],
        dtype=np.float32,
    )
    p = tmp_path / "0.npz"
    np.savez(p, submap=sub, ping_id_start=0, ping_id_end=100, end_filename=13, end_id_in_file=0)
    patch = read_patch(p)
    assert patch.xyz.dtype == np.float64
    np.testing.assert_array_equal(
        patch.xyz, [[460_000.03125, 1_770_000.125, -850.5], [460_001.0, 1_770_001.0, -851.0]]
    )
    # the release's quantisation: float32 cannot hold northing to better than 1/8 m
    assert np.float32(1_770_000.1) == np.float32(1_770_000.125)
    assert patch.start_filename == ""
    assert patch.last_filename == "13"  # no start_filename to fall back on
    assert len(patch.sha256) == 64


def _one_split(tmp_path):
    pings = split_pings()
    root = tmp_path / "root"
    write_patches(root, {"test": pings["test"]})
    return root, root / "test" / PATCH_FOLDER


def _build(root, tmp_path):
    return build_submaps_from_dotson(
        root,
        tmp_path / "o" / "manifest.parquet",
        tmp_path / "o" / "submaps.zarr",
        splits=["test"],
        progress=False,
    )


def test_error_missing_root(tmp_path):
    with pytest.raises(ReaderError, match="DotsonEast root folder not found") as e:
        _build(tmp_path / "nowhere", tmp_path)
    assert e.value.path == tmp_path / "nowhere"


def test_error_split_folder_without_patches(tmp_path):
    d = tmp_path / "root" / "test" / PATCH_FOLDER
    d.mkdir(parents=True)
    (d / "notes.txt").write_text("x")
    with pytest.raises(ReaderError, match=r"split 'test' has no patch files") as e:
        _build(tmp_path / "root", tmp_path)
    assert e.value.path == d


def test_error_non_integer_stem(tmp_path):
    root, d = _one_split(tmp_path)
    (d / "1.npz").rename(d / "1a.npz")
    with pytest.raises(ReaderError, match=r"1a\.npz: patch file name is not an integer index"):
        _build(root, tmp_path)
    (d / "1a.npz").rename(d / "-1.npz")
    with pytest.raises(ReaderError, match=r"-1\.npz: patch file name is not an integer"):
        _build(root, tmp_path)


def test_error_missing_patch_index(tmp_path):
    root, d = _one_split(tmp_path)
    (d / "1.npz").rename(d / "2.npz")
    with pytest.raises(ReaderError, match=r"not consecutive from 0: expected 1\.npz, found 2\.npz"):
        _build(root, tmp_path)


def test_error_patch_without_submap(tmp_path):
    root, d = _one_split(tmp_path)
    np.savez(d / "1.npz", points=np.zeros((5, 3), np.float32), ping_id_start=20, ping_id_end=120)
    with pytest.raises(ReaderError, match=r"1\.npz: not a DotsonEast patch: no key 'submap'"):
        _build(root, tmp_path)
    assert not (tmp_path / "o" / "manifest.parquet").exists()
    assert not (tmp_path / "o" / "submaps.zarr").exists()


@pytest.mark.parametrize(
    ("submap", "problem"),
    [
        (np.zeros((5, 2), np.float32), r"must have shape \(M, 3\), got \(5, 2\)"),
        (np.zeros(15, np.float32), r"must have shape \(M, 3\), got \(15,\)"),
        (np.zeros((0, 3), np.float32), r"holds no finite point \(shape \(0, 3\)\)"),
        (np.full((4, 3), np.nan, np.float32), r"holds no finite point"),
    ],
)
def test_error_wrong_submap(tmp_path, submap, problem):
    root, d = _one_split(tmp_path)
    np.savez(d / "0.npz", submap=submap, ping_id_start=0, ping_id_end=100)
    with pytest.raises(ReaderError, match=r"0\.npz: 'submap' " + problem):
        _build(root, tmp_path)


def test_error_unreadable_patch_and_bad_ping_ranges(tmp_path):
    root, d = _one_split(tmp_path)
    good = (d / "1.npz").read_bytes()
    (d / "1.npz").write_bytes(b"garbage, not a zip archive" * 10)
    with pytest.raises(ReaderError, match=r"1\.npz: not a readable \.npz patch file"):
        _build(root, tmp_path)
    (d / "1.npz").write_bytes(good[: len(good) // 2])
    with pytest.raises(ReaderError, match=r"1\.npz: not a readable \.npz patch file"):
        _build(root, tmp_path)
    sub = np.ones((4, 3), np.float32)
    np.savez(d / "1.npz", submap=sub, ping_id_start=30, ping_id_end=20)
    with pytest.raises(ReaderError, match=r"1\.npz: bad ping range ping_id_start=30"):
        _build(root, tmp_path)
    np.savez(d / "0.npz", submap=sub, ping_id_start=40, ping_id_end=140)
    np.savez(d / "1.npz", submap=sub, ping_id_start=20, ping_id_end=150)
    with pytest.raises(ValueError, match=r"1\.npz: ping range 20\.\.150 does not follow 0\.npz"):
        _build(root, tmp_path)
    np.savez(d / "1.npz", submap=sub, ping_id_start=50.5, ping_id_end=150)
    with pytest.raises(ReaderError, match=r"key 'ping_id_start' is not one integer"):
        _build(root, tmp_path)
    np.savez(d / "1.npz", submap=sub, ping_id_start=[60, 61], ping_id_end=160)
    with pytest.raises(ReaderError, match=r"key 'ping_id_start' is not one integer \(2 values"):
        _build(root, tmp_path)
    np.savez(d / "1.npz", submap=sub, ping_id_start=60, ping_id_end=160, start_filename=[77, 78])
    with pytest.raises(ReaderError, match=r"1\.npz: key 'start_filename' holds 2 values"):
        _build(root, tmp_path)
    np.savez(d / "1.npz", submap=sub, ping_id_start=60, ping_id_end=160, idx=7)
    with pytest.raises(ValueError, match=r"1\.npz: its 'idx' key is 7, not 1"):
        _build(root, tmp_path)
    # keys the reader does not need are not loaded, even when they would need pickle
    np.savez(
        d / "1.npz",
        submap=sub,
        ping_id_start=60,
        ping_id_end=160,
        idx=1,
        extra=np.array([{"a": 1}], dtype=object),
    )
    assert read_patch(d / "1.npz").ping_id_end == 160
    assert len(_build(root, tmp_path)) == 2
