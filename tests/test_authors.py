"""Importing the authors' result files (mbesreg.authors, ``mbesreg import-results``)."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pandas as pd
import pytest
from support import AUTHORS_ROOT, authors_pair, patch_path, save_results
from support import E_AUTHORS_OURS as E_OURS

from mbesreg.authors import (
    AUTHORS_FLIP,
    AuthorsResultsError,
    authors_predictions,
    authors_to_ours,
    import_authors_results,
    match_authors_results,
    read_authors_results,
    reexpress_prediction,
)
from mbesreg.cli import main as cli
from mbesreg.evaluate import evaluate_file, read_predictions
from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z
from mbesreg.io.dotson import PATCH_FOLDER
from mbesreg.metrics.transformation import relative_rotation_error_deg, transformation_errors
from mbesreg.predict import PREDICTION_COLUMNS

#: The authors' test pairs: idx -> (src patch, ref patch, success). Patches 0 -> 2, 1 -> 3 and
#: 2 -> 4 are our first three pairs at overlap 0.6 (step 2); 20 -> 22 is none of ours.
AUTHORS_PAIRS = {0: (0, 2, True), 1: (1, 3, True), 2: (2, 4, False), 3: (20, 22, True)}


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@pytest.fixture
def results_folder(tmp_path):
    rng = np.random.default_rng(7)
    pairs = {i: authors_pair(i, s, r, ok, rng) for i, (s, r, ok) in AUTHORS_PAIRS.items()}
    d = tmp_path / "fpfh"
    d.mkdir()
    save_results(d / "pairs_0_to_1_res.npz", {0: pairs[0], 1: pairs[1]})
    save_results(d / "pairs_2_to_3_res.npz", {2: pairs[2], 3: pairs[3]})
    np.savez(d / "pred_metrics.npz", all_metrics={"x": [1.0]}, summary={"x": 1.0},
             allow_pickle=True)  # fmt: skip
    return d, pairs


@pytest.fixture(scope="module")
def ours(small_survey):
    pairs_path, _ = small_survey.pairs("test", 0.6)
    manifest_path = small_survey.submaps / "manifest.parquet"
    return pairs_path, pd.read_parquet(pairs_path), manifest_path, pd.read_parquet(manifest_path)


def test_fixture_is_the_authors_layout(results_folder):
    d, _ = results_folder
    with np.load(d / "pairs_0_to_1_res.npz", allow_pickle=True) as z:
        assert sorted(z.files) == ["allow_pickle", "config", "results"]  # the spurious array
        assert z["results"].shape == () and set(z["results"].item()) == {0, 1}


def test_read_parses_paths_splits_and_matrices(results_folder):
    d, pairs = results_folder
    df = read_authors_results(d)
    assert df["authors_idx"].tolist() == [0, 1, 2, 3]  # pred_metrics.npz skipped
    assert df["src_patch"].tolist() == [0, 1, 2, 20]
    assert df["ref_patch"].tolist() == [2, 3, 4, 22]
    assert (df["split"] == "test").all()
    assert df["src_path"][0] == patch_path("test", 0)
    assert df["success"].tolist() == [True, True, False, True]
    assert df["source_file"][2].endswith("pairs_2_to_3_res.npz")
    T_gt = df["T_gt_authors"][1]
    assert T_gt.shape == (4, 4) and T_gt.dtype == np.float64
    np.testing.assert_array_equal(T_gt[:3], pairs[1]["transform_gt"].astype(np.float64))
    np.testing.assert_array_equal(df["T_pred_authors"][1], pairs[1]["transform_pred"])
    # a list of files reads the same; a bare path string and no split are accepted
    same = read_authors_results(sorted(d.glob("pairs_*")))
    assert same["authors_idx"].tolist() == [0, 1, 2, 3]
    p = dict(pairs[0], src_idx="/x/patches/5.npz", ref_idx=["/x/patches/7.npz"])
    save_results(d.parent / "one.npz", {0: p})
    one = read_authors_results(d.parent / "one.npz")
    assert one["src_patch"][0] == 5 and one["split"][0] is None


def test_config_is_never_unpickled(tmp_path, results_folder):
    # their config is an EasyDict; reading must not need the easydict package
    _, pairs = results_folder
    mod = types.ModuleType("_mbesreg_fake_easydict")

    class EasyDict(dict):
        pass

    EasyDict.__module__, EasyDict.__qualname__ = mod.__name__, "EasyDict"
    mod.EasyDict = EasyDict
    sys.modules[mod.__name__] = mod
    try:
        save_results(tmp_path / "pairs_0_to_0_res.npz", {0: pairs[0]}, EasyDict(a=1))
    finally:
        del sys.modules[mod.__name__]
    with np.load(tmp_path / "pairs_0_to_0_res.npz", allow_pickle=True) as z:
        with pytest.raises(ModuleNotFoundError):
            z["config"]
    assert len(read_authors_results(tmp_path)) == 1


def test_frame_flip_and_reexpression_in_float64():
    F = AUTHORS_FLIP
    T = make_transform(rot_x(0.3), [1.0, 2.0, 3.0])
    ours = authors_to_ours(T)
    np.testing.assert_allclose(ours[:3, 3], [1.0, 2.0, -3.0])
    np.testing.assert_allclose(ours[:3, :3], rot_x(-0.3), atol=1e-15)  # roll flips sign
    np.testing.assert_array_equal(authors_to_ours(ours), T)
    rng = np.random.default_rng(0)
    T_gt_a = make_transform(rot_z(0.1) @ rot_x(0.02), [12.0, -30.0, 1.5])
    E_a = make_transform(rot_z(np.radians(2.0)), [0.6, 0.0, 0.8])
    T_pred_a = E_a @ T_gt_a
    T_gt_ours = make_transform(rot_z(0.15), [-20.0, 7.0, -1.0])
    T_pred_ours = reexpress_prediction(T_pred_a, T_gt_a, T_gt_ours)
    E = F @ E_a @ F
    np.testing.assert_allclose(T_pred_ours @ invert_transform(T_gt_ours), E, atol=1e-12)
    # the raw source lands where theirs does: theirs placed in their frame, mapped to ours
    raw = rng.uniform(-50, 50, (20, 3))  # ours: E, N, elevation
    theirs_src = apply_transform(invert_transform(T_gt_a), raw * [1, 1, -1])
    placed_theirs = apply_transform(T_pred_a, theirs_src) * [1, 1, -1]
    ours_src = apply_transform(invert_transform(T_gt_ours), raw)
    np.testing.assert_allclose(apply_transform(T_pred_ours, ours_src), placed_theirs, atol=1e-9)
    # rotation error identical, translation error not (it depends on t_gt)
    err = transformation_errors(T_pred_ours, T_gt_ours)
    rre_theirs = relative_rotation_error_deg(T_pred_a[:3, :3], T_gt_a[:3, :3])
    assert err["rre_deg"] == pytest.approx(rre_theirs, abs=1e-9)
    assert err["rre_deg"] == pytest.approx(2.0, abs=1e-9)
    rte_theirs = np.linalg.norm(T_pred_a[:3, 3] - T_gt_a[:3, 3])
    assert abs(err["rte_m"] - rte_theirs) > 0.1
    R_E, t_E = E[:3, :3], E[:3, 3]
    expect = np.linalg.norm((R_E - np.eye(3)) @ T_gt_ours[:3, 3] + t_E)
    assert err["rte_m"] == pytest.approx(expect, abs=1e-9)


def test_match_by_patch_index_and_report_both_ways(results_folder, ours):
    d, _ = results_folder
    _, table, _, manifest = ours
    assert len(table) == 7  # patches (0, 2) .. (6, 8) of the test split
    matched, report = match_authors_results(read_authors_results(d), table, manifest)
    assert matched["pair_id"].tolist() == ["test-0.6-00000", "test-0.6-00001", "test-0.6-00002"]
    assert matched["authors_idx"].tolist() == [0, 1, 2]
    assert (report.n_results, report.n_pairs, report.n_matched) == (4, 7, 3)
    assert report.unmatched_results == (3,)
    assert report.unmatched_pairs == tuple(f"test-0.6-0000{k}" for k in range(3, 7))
    text = report.summary()
    assert "matched 3 of 4 authors' result(s) to 3 of 7 pair(s)" in text
    assert "1 authors' result(s) match no pair: idx 3" in text
    assert "4 pair(s) have no authors' result" in text and "test-0.6-00003" in text
    # their split is a path component: val results match none of our test pairs
    df = read_authors_results(d).assign(split="val")
    assert match_authors_results(df, table, manifest)[1].n_matched == 0
    # no split in their paths: match on the pairs table's split
    df = read_authors_results(d).assign(split=None)
    assert match_authors_results(df, table, manifest)[1].n_matched == 3


def test_predictions_reexpress_and_keep_raw_values(results_folder, ours):
    d, pairs = results_folder
    _, table, _, manifest = ours
    preds = authors_predictions(read_authors_results(d), table, manifest, method="fpfh-a")
    assert list(preds.columns) == list(PREDICTION_COLUMNS)
    assert preds["pair_id"].tolist() == table["pair_id"].tolist()
    assert preds["status"].tolist() == ["ok", "ok", "authors: failure"] + ["authors: no result"] * 4
    assert preds["success"].tolist() == [True, True, False] + [False] * 4
    assert (preds["adapter"] == "external").all() and (preds["threads"] == 0).all()
    assert preds["runtime_s"].isna().all() and preds["corr_src"].isna().all()
    for j in range(3):
        T = np.reshape(preds["T_ref_src_pred"][j], (4, 4))
        G = np.reshape(table["T_ref_src_gt"][j], (4, 4))
        np.testing.assert_allclose(T @ invert_transform(G), E_OURS, atol=1e-9)
        theirs = pairs[j]
        R_gt = theirs["transform_gt"][:, :3].astype(np.float64)
        rre_theirs = relative_rotation_error_deg(theirs["transform_pred"][:3, :3], R_gt)
        # the same rotation error (their float32 yaw-only R_gt is a scaled rotation, which
        # the atan2 form of the angle ignores, so it agrees to rounding)
        assert transformation_errors(T, G)["rre_deg"] == pytest.approx(rre_theirs, abs=1e-9)
        diag = json.loads(preds["diagnostics"][j])
        assert diag["authors_idx"] == j and diag["src_path"] == theirs["src_idx"][0]
        np.testing.assert_array_equal(diag["T_pred_authors"], theirs["transform_pred"].ravel())
        np.testing.assert_array_equal(np.reshape(diag["T_gt_authors"], (4, 4))[:3],
                                      theirs["transform_gt"])  # fmt: skip
        assert diag["source"].endswith("_res.npz") and len(diag["sha256"]) == 64
    for j in range(3, 7):
        np.testing.assert_array_equal(np.reshape(preds["T_ref_src_pred"][j], (4, 4)), np.eye(4))
        assert json.loads(preds["diagnostics"][j])["src_patch"] == j


def test_import_writes_a_file_that_evaluate_accepts(results_folder, ours, small_survey, tmp_path):
    d, _ = results_folder
    pairs_path, table, manifest_path, _ = ours
    out = tmp_path / "fpfh-authors.parquet"
    written, report = import_authors_results(
        d, pairs_path.parent, manifest_path, out, method="fpfh-authors"
    )
    assert report.n_matched == 3 and len(written) == 7
    preds = read_predictions(out, table["pair_id"])
    assert preds["success"].tolist() == [True, True, False] + [False] * 4
    metrics, row = evaluate_file(out, pairs_path.parent)
    assert row["method"] == "fpfh-authors"
    np.testing.assert_allclose(metrics["rre_deg"][:3], 2.0, atol=1e-6)
    assert row["success_rate"] == pytest.approx(2 / 7)


def _rewrite(d, key, change):
    """Rewrite the file holding pair ``key`` with ``change`` applied to its dict (a None
    value deletes the entry)."""
    f = d / ("pairs_0_to_1_res.npz" if key < 2 else "pairs_2_to_3_res.npz")
    with np.load(f, allow_pickle=True) as z:
        results = z["results"].item()
    for k, v in change.items():
        if v is None:
            del results[key][k]
        else:
            results[key][k] = v
    save_results(f, results)
    return f


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"transform_pred": None}, r"pairs_0_to_1_res\.npz: pair 1: missing key\(s\) "
                                   r"'transform_pred'"),
        ({"src_idx": [f"{AUTHORS_ROOT}/test/{PATCH_FOLDER}/abc.npz"]},
         r"pair 1: src_idx '.*abc\.npz' does not name an integer patch file"),
        ({"ref_idx": ["a.npz", "b.npz"]}, r"pair 1: ref_idx holds 2 values, not one"),
        ({"transform_gt": np.eye(3)}, r"pair 1: transform_gt has shape \(3, 3\)"),
        ({"transform_pred": np.ones((4, 4))}, r"pair 1: transform_pred is not a rigid"),
        ({"idx": 5}, r"pair 1: its 'idx' is 5, not its key 1"),
    ],
)  # fmt: skip
def test_bad_pair_dicts_name_the_file_and_pair(results_folder, change, message):
    d, _ = results_folder
    _rewrite(d, 1, change)
    with pytest.raises(AuthorsResultsError, match=message):
        read_authors_results(d)


def test_bad_files(results_folder, tmp_path):
    d, pairs = results_folder
    empty = tmp_path / "empty"
    empty.mkdir()
    np.savez(empty / "pred_metrics.npz", summary={"x": 1}, allow_pickle=True)
    with pytest.raises(AuthorsResultsError, match=r"empty: no result files"):
        read_authors_results(empty)
    with pytest.raises(AuthorsResultsError, match=r"nowhere: results folder or file not found"):
        read_authors_results(tmp_path / "nowhere")
    np.savez(d / "pairs_4_to_4_res.npz", config={"a": 1}, allow_pickle=True)
    with pytest.raises(AuthorsResultsError, match=r"pairs_4_to_4_res\.npz: no 'results' array"):
        read_authors_results(d)
    (d / "pairs_4_to_4_res.npz").write_bytes(b"not a zip")
    with pytest.raises(AuthorsResultsError, match=r"pairs_4_to_4_res\.npz: not a readable"):
        read_authors_results(d)
    save_results(d / "pairs_4_to_4_res.npz", {1: pairs[1]})  # idx 1 again
    with pytest.raises(AuthorsResultsError,
                       match=r"pairs_4_to_4_res\.npz: pair idx 1 already read from .*"
                       r"pairs_0_to_1_res\.npz"):  # fmt: skip
        read_authors_results(d)
    save_results(d / "pairs_4_to_4_res.npz", {4: dict(pairs[1], idx=4)})  # same patches as 1
    gt = [list(np.eye(4).ravel())]
    table = pd.DataFrame({"pair_id": ["p"], "split": ["test"], "src_submap": [0],
                          "ref_submap": [1], "T_ref_src_gt": gt})  # fmt: skip
    manifest = pd.DataFrame({"submap_id": [0, 1], "split": "test", "index_in_split": [1, 3]})
    with pytest.raises(AuthorsResultsError, match=r"authors' idx 1, 4 are the same pair"):
        match_authors_results(read_authors_results(d), table, manifest)


def test_manifest_that_does_not_fit_the_pairs(results_folder, ours, tmp_path):
    d, _ = results_folder
    pairs_path, _, _, manifest = ours
    bad = tmp_path / "manifest.parquet"
    manifest[manifest["submap_id"] != 4].to_parquet(bad, index=False)
    with pytest.raises(AuthorsResultsError, match=r"manifest\.parquet: no submap 4, used by "):
        import_authors_results(d, pairs_path, bad, tmp_path / "o.parquet", method="m")
    manifest.assign(split="val").to_parquet(bad, index=False)
    with pytest.raises(AuthorsResultsError, match=r"lies in another split"):
        import_authors_results(d, pairs_path, bad, tmp_path / "o.parquet", method="m")
    assert not (tmp_path / "o.parquet").exists()


def test_cli_prints_the_report_and_fails_cleanly(results_folder, ours, tmp_path, capsys):
    d, _ = results_folder
    pairs_path, _, manifest_path, _ = ours
    out = tmp_path / "p.parquet"
    argv = ["import-results", str(d), "--pairs", str(pairs_path.parent), "--submaps",
            str(manifest_path), "--method", "fpfh-authors", "--out", str(out)]  # fmt: skip
    assert cli(argv) == 0
    text = capsys.readouterr().out
    assert "matched 3 of 4 authors' result(s) to 3 of 7 pair(s)" in text
    assert f"{out}: 7 prediction rows (fpfh-authors)" in text
    assert cli([*argv, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n_matched"] == 3 and report["unmatched_results"] == [3]
    assert report["unmatched_pairs"][0] == "test-0.6-00003" and report["rows"] == 7
    # bad input: exit 2, one line naming the file, and no output file
    out.unlink()
    assert cli([*argv[:3], str(tmp_path / "none"), *argv[4:]]) == 2
    assert "none: not found (expected pairs.parquet or its pairs folder)" in capsys.readouterr().err
    assert cli([*argv[:5], str(tmp_path), *argv[6:]]) == 2
    assert f"{tmp_path}: not a submaps folder (no manifest.parquet)" in capsys.readouterr().err
    _rewrite(d, 2, {"transform_gt": np.eye(3)})
    assert cli(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert (
        err.startswith("mbesreg: error: ") and "pairs_2_to_3_res.npz: pair 2: transform_gt" in err
    )
    assert not out.exists()
