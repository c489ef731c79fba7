"""`mbesreg evaluate`: one predictions file scored on one pairs folder, without Snakemake."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import zarr

from mbesreg.cli import main as cli
from mbesreg.evaluate import PredictionsError, evaluate_file, read_predictions
from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z


def _surface(rng, n):
    x = rng.uniform(-40, 40, n)
    y = rng.uniform(-20, 20, n)
    return np.c_[x, y, 3 * np.sin(x / 8) + 2 * np.cos(y / 6)]


T_GT = make_transform(rot_z(np.radians(5)), [3.0, -2.0, 0.5])
IDS = [f"test-0.6-{k:05d}" for k in range(3)]


@pytest.fixture(scope="module")
def pairs_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("pairs") / "overlap~0.6"
    root.mkdir()
    rng = np.random.default_rng(1)
    n = 500
    ref = np.stack([_surface(rng, n) for _ in IDS]).astype(np.float32)
    src = np.stack([apply_transform(invert_transform(T_GT), r) for r in ref]).astype(np.float32)
    pd.DataFrame({"pair_id": IDS, "split": "test", "overlap": 0.6, "index": range(3),
                  "T_ref_src_gt": [T_GT.reshape(16).tolist()] * 3}).to_parquet(
        root / "pairs.parquet", index=False)  # fmt: skip
    g = zarr.open_group(root / "clouds.zarr", mode="w", zarr_format=3)
    g.create_array("src", data=src)
    g.create_array("ref", data=ref)
    return root


def _preds(T_list):
    return pd.DataFrame(
        {"pair_id": IDS, "T_ref_src_pred": [T.reshape(16).tolist() for T in T_list]}
    )


def test_minimal_parquet_scores_like_the_tables(pairs_folder, tmp_path):
    # pair 0 exact, pair 1 off by 20 m (not recalled), pair 2 identity (a failure)
    off = make_transform(np.eye(3), [20.0, 0.0, 0.0]) @ T_GT
    path = tmp_path / "mine.parquet"
    _preds([T_GT, off, np.eye(4)]).to_parquet(path, index=False)
    metrics, row = evaluate_file(path, pairs_folder)
    assert list(metrics["pair_id"]) == IDS
    np.testing.assert_allclose(metrics["rte_m"], [0.0, 20.0, np.linalg.norm(T_GT[:3, 3])],
                               atol=1e-9)  # fmt: skip
    assert row["method"] == "mine" and row["split"] == "test"
    assert row["overlap"] == 0.6 and row["effective_overlap"] == pytest.approx(0.3)
    assert row["success_rate"] == pytest.approx(2 / 3)  # identity: the protocol's failure
    assert row["recall_all"] == pytest.approx(1 / 3)
    assert np.isnan(row["fmr"])  # no correspondences given
    # the summary row's intervals too (no src_submap here: each pair its own cluster)
    assert row["terrain"] == "all"
    assert row["recall_all_ci_low"] == 0.0
    # a resample's recalled count is Binomial(3, 1/3): 2 and 3 at mid-probabilities 23/27
    # and 53/54; 0.975 lies 0.95 of the way -> 2/3 + 0.95 / 3, above Wilson's 0.7923
    assert row["recall_all_ci_high"] == pytest.approx(2 / 3 + 0.95 / 3)


def test_csv_with_matrix_columns(pairs_folder, tmp_path):
    cols = {f"t{i}{j}": [T_GT[i, j]] * 3 for i in range(4) for j in range(4)}
    path = tmp_path / "m.csv"
    pd.DataFrame({"pair_id": IDS, **cols, "runtime_s": [1.0, 2.0, 6.0]}).to_csv(path, index=False)
    _, row = evaluate_file(path, pairs_folder, method="csv-method")
    assert row["method"] == "csv-method" and row["recall_all"] == 1.0
    assert row["runtime_s_median"] == 2.0 and row["runtime_s_mean"] == 3.0


def test_npz_with_4x4_matrices(pairs_folder, tmp_path):
    path = tmp_path / "m.npz"
    T = np.stack([T_GT, T_GT, np.eye(4)])
    np.savez(path, pair_id=np.array(IDS), T_ref_src_pred=T, runtime_s=np.array([1.0, 1.0, 4.0]))
    _, row = evaluate_file(path, pairs_folder)
    assert row["method"] == "m" and row["recall_all"] == pytest.approx(2 / 3)
    assert row["runtime_s_mean"] == 2.0
    np.savez(tmp_path / "bad.npz", pair_id=np.array(IDS), T_ref_src_pred=np.zeros((3, 9)))
    with pytest.raises(PredictionsError, match=r"bad\.npz: T_ref_src_pred must be \(3, 16\)"):
        read_predictions(tmp_path / "bad.npz", IDS)
    np.savez(tmp_path / "ids.npz", T_ref_src_pred=T)
    with pytest.raises(PredictionsError, match=r"ids\.npz: no pair_id array"):
        read_predictions(tmp_path / "ids.npz", IDS)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda df: df.iloc[:2], r"no prediction for pair\(s\) test-0\.6-00002"),
        (lambda df: pd.concat([df, df.iloc[:1]]), r"more than once: test-0\.6-00000"),
        (lambda df: df.assign(pair_id=["x", *IDS[1:]]), r"not in the pairs: x"),
        (lambda df: df.assign(T_ref_src_pred=[[np.nan] * 16, *df["T_ref_src_pred"][1:]]),
         r"non-finite T_ref_src_pred for pair\(s\) test-0\.6-00000"),
        (lambda df: df.assign(T_ref_src_pred=[(2 * np.eye(4)).reshape(16).tolist()] * 3),
         r"not a rigid transform .* test-0\.6-00000, test-0\.6-00001, test-0\.6-00002"),
        (lambda df: df.assign(T_ref_src_pred=[[1.0] * 15] * 3), r"must hold 16 values"),
    ],
)  # fmt: skip
def test_bad_predictions_name_the_file_and_rows(pairs_folder, tmp_path, change, message):
    path = tmp_path / "bad.parquet"
    change(_preds([T_GT] * 3)).to_parquet(path, index=False)
    with pytest.raises(PredictionsError, match=rf"bad\.parquet: .*{message}"):
        read_predictions(path, IDS)


def test_cli_prints_the_row_and_writes_metrics(pairs_folder, tmp_path, capsys):
    path = tmp_path / "p.parquet"
    _preds([T_GT] * 3).to_parquet(path, index=False)
    out = tmp_path / "metrics.parquet"
    assert cli(["evaluate", str(path), "--pairs", str(pairs_folder), "--json",
                "--metrics-out", str(out)]) == 0  # fmt: skip
    row = json.loads(capsys.readouterr().out)
    assert row["method"] == "p" and row["recall_all"] == 1.0 and row["fmr"] is None
    assert len(pd.read_parquet(out)) == 3
    assert cli(["evaluate", str(path), "--pairs", str(pairs_folder)]) == 0
    table = capsys.readouterr().out
    assert table.startswith("| Method") and "| p " in table


def test_cli_errors_are_one_line(pairs_folder, tmp_path, capsys):
    assert cli(["evaluate", str(tmp_path / "none.parquet"), "--pairs", str(pairs_folder)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mbesreg: error:") and "none.parquet: predictions file not found" in err
    path = tmp_path / "p.parquet"
    _preds([T_GT] * 3).to_parquet(path, index=False)
    assert cli(["evaluate", str(path), "--pairs", str(tmp_path)]) == 2
    assert "not a pairs folder (no pairs.parquet)" in capsys.readouterr().err
