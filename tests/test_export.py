"""Exporting pairs for other frameworks (mbesreg.export, ``mbesreg export-pairs``)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import zarr

from mbesreg.cli import main as cli
from mbesreg.evaluate import evaluate_file, read_predictions
from mbesreg.export import ExportError, export_pairs
from mbesreg.io.dotson import patch_paths, read_patch
from mbesreg.pairs import PairConfig, build_pairs, submap_points
from mbesreg.submaps import SubmapWriter, build_submaps_from_dotson, open_submaps

NPZ_KEYS = {"points_src", "points_ref", "T_ref_src_gt", "pair_id", "split", "overlap",
            "centroid", "index", "src_submap", "ref_submap"}  # fmt: skip
PATCH_KEYS = {"submap", "idx", "ping_id_start", "ping_id_end", "beam_id_start", "beam_id_end",
              "start_filename", "end_filename"}  # fmt: skip


@pytest.fixture(scope="module")
def level(small_survey):
    """The small survey's test pairs at overlap 0.6 (7 pairs of 9 submaps)."""
    pairs_path, _ = small_survey.pairs("test", 0.6)
    return pairs_path.parent


@pytest.fixture(scope="module")
def npz_export(level, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "npz"
    index = export_pairs(level, out, progress=False)
    return out, index


def test_npz_files_hold_exactly_our_clouds(level, npz_export):
    out, index = npz_export
    table = pd.read_parquet(level / "pairs.parquet")
    g = zarr.open_group(level / "clouds.zarr", mode="r")
    assert index["pair_id"].tolist() == table["pair_id"].tolist()
    assert pd.read_csv(out / "index.csv").equals(index)
    assert sorted(p.name for p in out.iterdir()) == sorted([*index["file"], "index.csv"])
    for j, r in table.iterrows():
        with np.load(out / index["file"][j], allow_pickle=False) as z:
            assert set(z.files) == NPZ_KEYS
            for name in ("src", "ref"):
                cloud = z[f"points_{name}"]
                assert cloud.dtype == np.float32 and cloud.shape == (7000, 3)
                assert cloud.tobytes() == g[name][j].tobytes()  # byte for byte
            T = z["T_ref_src_gt"]
            assert T.dtype == np.float64
            np.testing.assert_array_equal(T, np.reshape(r["T_ref_src_gt"], (4, 4)))
            assert str(z["pair_id"]) == r["pair_id"] and str(z["split"]) == "test"
            assert float(z["overlap"]) == 0.6
            np.testing.assert_array_equal(z["centroid"], r["centroid"])
            assert (int(z["src_submap"]), int(z["ref_submap"])) == (r["src_submap"],
                                                                    r["ref_submap"])  # fmt: skip


def test_predictions_made_from_the_export_come_back(level, npz_export, tmp_path):
    # the way back ("point 2"): a framework reads the files and returns pair_id + transform
    out, index = npz_export
    ids, Ts = [], []
    for f in index["file"]:
        with np.load(out / f, allow_pickle=False) as z:
            ids.append(str(z["pair_id"]))
            Ts.append(z["T_ref_src_gt"])
    npz = tmp_path / "theirs.npz"
    np.savez(npz, pair_id=np.array(ids), T_ref_src_pred=np.stack(Ts))
    csv = tmp_path / "theirs.csv"
    cols = {f"t{i}{j}": [T[i, j] for T in Ts] for i in range(4) for j in range(4)}
    pd.DataFrame({"pair_id": ids, **cols}).to_csv(csv, index=False)
    table = pd.read_parquet(level / "pairs.parquet")
    for path in (npz, csv):
        preds = read_predictions(path, table["pair_id"])
        assert preds["success"].all()
    _, row = evaluate_file(npz, level)
    assert row["recall_all"] == 1.0


def test_authors_tree_is_read_back_by_read_patch(level, small_survey, tmp_path):
    out = tmp_path / "authors"
    pairs = export_pairs(level, out, format="authors", manifest=small_survey.submaps,
                         progress=False)  # fmt: skip
    table = pd.read_parquet(level / "pairs.parquet")
    assert pairs["pair_id"].tolist() == table["pair_id"].tolist()
    assert pairs["src_patch"].tolist() == list(range(7))
    assert pairs["ref_patch"].tolist() == list(range(2, 9))
    assert (pairs["step"] == 2).all() and (pairs["split"] == "test").all()
    assert pd.read_csv(out / "pairs.csv").equals(pairs)
    files = patch_paths(out, "test")  # 0.npz .. 8.npz, consecutive
    assert [p.name for p in files] == [f"{i}.npz" for i in range(9)]
    store = open_submaps(small_survey.submaps)
    man = store.manifest.set_index("submap_id", drop=False)
    ids = man.index[man["split"] == "test"]  # the 9 test submaps, all used at step 2
    for i, (path, sid) in enumerate(zip(files, ids, strict=True)):
        with np.load(path, allow_pickle=False) as z:
            assert set(z.files) == PATCH_KEYS
            sub = z["submap"]
        assert sub.dtype == np.float32 and sub.shape == (man.loc[sid, "n_voxels"], 3)
        voxels = submap_points(store, man, sid)
        np.testing.assert_allclose(sub[:, 2], -voxels[:, 2], atol=1e-3)  # depth down
        patch = read_patch(path)
        np.testing.assert_array_equal(patch.xyz, voxels.astype(np.float32).astype(np.float64))
        assert patch.idx == i
        assert patch.ping_id_start == 20 * i and patch.ping_id_end == 20 * i + 100
        assert patch.start_filename == man.loc[sid, "file_start"]
        assert patch.last_filename == man.loc[sid, "file_end"]
    # and the importer takes the exported tree as a release
    back = build_submaps_from_dotson(out, tmp_path / "b" / "manifest.parquet",
                                     tmp_path / "b" / "submaps.zarr", splits=["test"],
                                     progress=False)  # fmt: skip
    orig = man.loc[ids].reset_index(drop=True)
    assert back["index_in_split"].tolist() == list(range(9))
    assert (back["ping_start"] == orig["ping_start"] - orig["ping_start"].min()).all()
    assert back["n_soundings"].tolist() == orig["n_voxels"].tolist()
    assert back["file_start"].tolist() == orig["file_start"].tolist()
    assert back["file_end"].tolist() == orig["file_end"].tolist()


def _boundary_survey(root):
    """Submaps of one split whose pings 0..119 lie in file 77 and 120..259 in file 78, as
    the dotson import writes them (file ids as text), and their pairs at overlap 1.0."""
    rng = np.random.default_rng(4)
    with SubmapWriter(root / "manifest.parquet", root / "submaps.zarr", voxel_size=1.0,
                      progress=False) as w:  # fmt: skip
        for j in range(8):
            s = 20 * j
            xy = rng.uniform(0, 60, (800, 2)) + np.array([460_000.0, 1_770_000.0 + s])
            z = -850.0 + np.sin(xy[:, 0] / 9.0)
            w.add(np.c_[xy, z], split="test", index_in_split=j, ping_start=s, ping_end=s + 100,
                  time_start=np.nan, time_end=np.nan, file_start="77" if s < 120 else "78",
                  file_end="77" if s + 99 < 120 else "78")  # fmt: skip
    build_pairs(root, "test", 1.0, root / "pairs" / "pairs.parquet", root / "pairs" / "clouds.zarr",
                PairConfig(), progress=False)  # fmt: skip
    return root / "pairs"


def test_authors_file_names_across_a_file_boundary(tmp_path):
    level = _boundary_survey(tmp_path)
    out = tmp_path / "authors"
    export_pairs(level, out, format="authors", manifest=tmp_path / "manifest.parquet",
                 store=tmp_path / "submaps.zarr", progress=False)  # fmt: skip
    files = patch_paths(out, "test")
    assert len(files) == 8
    with np.load(files[1], allow_pickle=False) as z:  # pings 20..119: the next ping opens 78
        assert int(z["start_filename"]) == 77 and int(z["end_filename"]) == 78
        assert int(z["end_id_in_file"]) == 0 and "start_id_in_file" not in z.files
    assert read_patch(files[1]).last_filename == "77"
    with np.load(files[0], allow_pickle=False) as z:  # pings 0..99, ping 100 still in 77
        assert int(z["end_filename"]) == 77 and "end_id_in_file" not in z.files
    with np.load(files[7], allow_pickle=False) as z:  # no submap starts at its end: file_end
        assert int(z["start_filename"]) == 78 and int(z["end_filename"]) == 78
    pairs = pd.read_csv(out / "pairs.csv")
    assert (pairs["src_patch"] == pairs["ref_patch"]).all() and (pairs["step"] == 0).all()


def test_errors_leave_nothing(level, small_survey, tmp_path, monkeypatch):
    with pytest.raises(ExportError, match=r"not a pairs folder \(no pairs\.parquet\)"):
        export_pairs(tmp_path, tmp_path / "o")
    half = tmp_path / "half"
    half.mkdir()
    (half / "pairs.parquet").write_bytes((level / "pairs.parquet").read_bytes())
    with pytest.raises(ExportError, match=r"half: not a pairs folder \(no clouds\.zarr\)"):
        export_pairs(half, tmp_path / "o")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match=r"busy: already exists and is not an empty folder"):
        export_pairs(level, busy)
    assert [p.name for p in busy.iterdir()] == ["keep.txt"]
    with pytest.raises(ExportError, match=r"needs the submaps manifest \(--submaps\)"):
        export_pairs(level, tmp_path / "o", format="authors")
    with pytest.raises(ExportError, match=r"unknown export format 'ply'"):
        export_pairs(level, tmp_path / "o", format="ply")
    # submaps of another survey: the pairs' centroids do not fit
    other = _boundary_survey(tmp_path / "other")
    with pytest.raises(ExportError, match=r"centroid differs .*\(not the submaps these pairs"):
        export_pairs(other, tmp_path / "o", format="authors", manifest=small_survey.submaps)
    # a failure half-way through leaves neither the output nor a temporary folder
    calls = []
    savez = np.savez

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise OSError("disk full")
        return savez(*args, **kwargs)

    monkeypatch.setattr(np, "savez", failing)
    with pytest.raises(OSError, match="disk full"):
        export_pairs(level, tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o.")]


def test_cli(level, small_survey, tmp_path, capsys):
    out = tmp_path / "npz"
    assert cli(["export-pairs", str(level), "--out", str(out), "--no-progress"]) == 0
    assert capsys.readouterr().out.strip() == f"{out}: 7 pair files (npz) and index.csv"
    assert cli(["export-pairs", str(level), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mbesreg: error: ") and err.count("\n") == 1
    assert f"{out}: already exists and is not an empty folder" in err
    authors = tmp_path / "authors"
    argv = ["export-pairs", str(level), "--out", str(authors), "--format", "authors"]
    assert cli(argv) == 2
    assert "needs the submaps manifest (--submaps)" in capsys.readouterr().err
    assert cli([*argv, "--submaps", str(small_survey.submaps / "manifest.parquet")]) == 0
    text = capsys.readouterr().out
    assert f"{authors}: 9 patch files (authors' layout) and pairs.csv for 7 pairs" in text
    assert cli(["export-pairs", str(level), "--out", str(tmp_path / "x"), "--submaps", "m"]) == 2
    assert "--submaps and --store are for --format authors only" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
