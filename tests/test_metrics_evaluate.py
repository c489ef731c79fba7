"""Registration MSE and the per-pair metrics table (evaluate_pair, evaluate_predictions)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mbesreg.geometry import (
    apply_transform,
    as_matrix16,
    invert_transform,
    make_transform,
    rot_z,
)
from mbesreg.metrics import (
    BASE_COLUMNS,
    consistency_metrics,
    evaluate_pair,
    evaluate_predictions,
    feature_match_metrics,
    feature_sweep_columns,
    metric_columns,
    registration_mse,
    transformation_errors,
)


def _seafloor(rng, n=600, size=(40.0, 20.0)):
    xy = rng.uniform((0, 0), size, (n, 2))
    z = -30.0 + 2.0 * np.sin(xy[:, 0] / 6.0) + np.cos(xy[:, 1] / 4.0)
    return np.c_[xy, z]


def _pair(seed: int, n: int = 600):
    """A pair whose source is an exact copy of the reference moved by the inverse ground truth."""
    rng = np.random.default_rng(seed)
    ref = _seafloor(rng, n)
    T_gt = make_transform(rot_z(np.radians(rng.uniform(0, 10))), rng.uniform(-20, 20, 3))
    perm = rng.permutation(n)
    src = apply_transform(invert_transform(T_gt), ref[perm])
    return src, ref, T_gt, perm


def test_registration_mse_of_a_known_offset():
    src, ref, T_gt, _ = _pair(0)
    offset = np.array([0.3, 0.0, 0.6])
    T_pred = make_transform(np.eye(3), offset) @ T_gt
    mse, n_corr = registration_mse(src, ref, T_gt, T_pred)
    assert n_corr == len(ref)  # exact copies: every point is its partner's mutual NN
    assert mse == pytest.approx((0.09 + 0.0 + 0.36) / 3, abs=1e-9)
    mse_gt, _ = registration_mse(src, ref, T_gt, T_gt)
    assert mse_gt == pytest.approx(0.0, abs=1e-20)


def test_registration_mse_keeps_only_mutual_pairs():
    ref = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [10.0, 0.0, 0.0]])
    src = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 1.0]])
    # ref 0 <-> src 0; ref 1's nearest is src 0, whose nearest ref is ref 0: dropped;
    # ref 2 <-> src 1 at 1 m, kept although far (no distance threshold).
    mse, n_corr = registration_mse(src, ref, np.eye(4), np.eye(4))
    assert n_corr == 2
    assert mse == pytest.approx((0.0 + 1.0) / (2 * 3))


def test_registration_mse_of_an_empty_cloud():
    mse, n_corr = registration_mse(np.empty((0, 3)), np.ones((3, 3)), np.eye(4), np.eye(4))
    assert np.isnan(mse)
    assert n_corr == 0


def test_evaluate_pair_columns_and_values():
    src, ref, T_gt, _ = _pair(1)
    T_pred = make_transform(rot_z(np.radians(1.0)), [0.5, -0.2, 0.1]) @ T_gt
    row = evaluate_pair(src, ref, T_gt, T_pred, success=True)
    assert list(row) == metric_columns(True)
    assert list(row)[: len(BASE_COLUMNS)] == list(BASE_COLUMNS)
    terr = transformation_errors(T_pred, T_gt)
    cons = consistency_metrics(src, ref, T_pred)
    for key in ("rre_deg", "rte_m", "r_mse", "r_mae", "t_mse", "t_mae"):
        assert row[key] == pytest.approx(terr[key], abs=1e-12)
    for key in ("consistency", "std_of_mean", "std_of_points", "hit_by_both", "hit_by_one"):
        assert row[key] == pytest.approx(cons[key], abs=1e-12)
    assert row["predicted_overlap"] == row["hit_by_both"]
    assert row["predicted_overlap_ratio"] == pytest.approx(cons["hit_ratio"])
    assert row["registration_rmse"] == pytest.approx(np.sqrt(row["registration_mse"]))
    assert row["recalled"] is True
    assert row["success"] is True
    # Not a feature method: IR, FMR and the sweeps are NaN.
    assert np.isnan(row["ir"])
    assert np.isnan(row["fmr"])
    assert all(np.isnan(row[c]) for c in feature_sweep_columns())


def test_evaluate_pair_of_the_ground_truth_and_of_a_failure():
    src, ref, T_gt, _ = _pair(2)
    gt_row = evaluate_pair(src, ref, T_gt, T_gt, success=True)
    assert gt_row["rre_deg"] == 0.0
    assert gt_row["rte_m"] == 0.0
    assert gt_row["registration_mse"] == pytest.approx(0.0, abs=1e-20)
    # Source and reference coincide exactly under the ground truth.
    assert gt_row["consistency"] == pytest.approx(0.0, abs=1e-9)
    # An unsuccessful identity prediction is still scored in full.
    fail = evaluate_pair(src, ref, T_gt, np.eye(4), success=False)
    assert fail["success"] is False
    assert fail["rte_m"] == pytest.approx(np.linalg.norm(T_gt[:3, 3]))
    assert fail["consistency"] > 0


def test_evaluate_pair_with_correspondences():
    src, ref, T_gt, perm = _pair(3)
    # Correct correspondences for the first 100 reference points, wrong ones for 50 more.
    inv = np.argsort(perm)  # src index of each reference point
    corr_ref = np.arange(150, dtype=np.int32)
    corr_src = inv[corr_ref].astype(np.int32)
    corr_src[100:] = inv[(corr_ref[100:] + 300) % len(ref)]
    row = evaluate_pair(
        src, ref, T_gt, np.eye(4), success=False, corr_src=corr_src, corr_ref=corr_ref
    )
    fm = feature_match_metrics(src, ref, corr_src, corr_ref, T_gt)
    assert row["ir"] == pytest.approx(fm["ir"])
    assert row["ir"] >= 100 / 150
    assert row["fmr"] == 1.0
    for c in feature_sweep_columns():
        assert row[c] == float(fm[c])
    with pytest.raises(ValueError, match="together"):
        evaluate_pair(src, ref, T_gt, T_gt, success=True, corr_src=corr_src)


def _run_inputs(n_pairs: int = 3):
    pairs, clouds_src, clouds_ref = [], [], []
    for k in range(n_pairs):
        src, ref, T_gt, _ = _pair(10 + k, n=400)
        pairs.append({"pair_id": f"test_{k:04d}", "T_ref_src_gt": as_matrix16(T_gt)})
        clouds_src.append(src.astype(np.float32))
        clouds_ref.append(ref.astype(np.float32))
    return pd.DataFrame(pairs), np.stack(clouds_src), np.stack(clouds_ref)


def test_evaluate_predictions_joins_on_pair_id():
    pairs_df, clouds_src, clouds_ref = _run_inputs()
    gts = [np.asarray(v).reshape(4, 4) for v in pairs_df["T_ref_src_gt"]]
    preds = pd.DataFrame(
        {
            "pair_id": pairs_df["pair_id"][::-1].to_numpy(),  # shuffled order
            "T_ref_src_pred": [as_matrix16(gts[2]), as_matrix16(np.eye(4)), as_matrix16(gts[0])],
            "success": [True, False, True],
            "corr_src": [np.arange(5), None, [0, 1]],
            "corr_ref": [np.arange(5), None, [0, 1]],
        }
    )
    out = evaluate_predictions(pairs_df, clouds_src, clouds_ref, preds, progress=True)
    assert list(out.columns) == ["pair_id", *metric_columns(True)]
    assert list(out["pair_id"]) == list(pairs_df["pair_id"])
    assert list(out["success"]) == [True, False, True]
    assert out["rre_deg"][0] == 0.0
    assert out["rte_m"][2] == 0.0
    assert out["rte_m"][1] == pytest.approx(np.linalg.norm(gts[1][:3, 3]))
    assert np.isnan(out["ir"][1])
    assert not np.isnan(out["ir"][0])
    expected = evaluate_pair(
        clouds_src[2],
        clouds_ref[2],
        gts[2],
        gts[2],
        success=True,
        corr_src=np.arange(5),
        corr_ref=np.arange(5),
    )
    for key, value in expected.items():
        assert out[key][2] == pytest.approx(value, nan_ok=True), key


def test_evaluate_predictions_rejects_missing_and_duplicate_predictions():
    pairs_df, clouds_src, clouds_ref = _run_inputs(2)
    pred = {"T_ref_src_pred": as_matrix16(np.eye(4)), "success": True}
    missing = pd.DataFrame([{"pair_id": "test_0000", **pred}])
    with pytest.raises(ValueError, match="no prediction"):
        evaluate_predictions(pairs_df, clouds_src, clouds_ref, missing, progress=False)
    dup = pd.DataFrame([{"pair_id": "test_0000", **pred}] * 2 + [{"pair_id": "test_0001", **pred}])
    with pytest.raises(ValueError, match="twice"):
        evaluate_predictions(pairs_df, clouds_src, clouds_ref, dup, progress=False)
    with pytest.raises(ValueError, match="clouds"):
        evaluate_predictions(pairs_df, clouds_src[:1], clouds_ref, missing, progress=False)


def test_evaluate_predictions_of_no_pairs():
    pairs_df = pd.DataFrame({"pair_id": pd.Series(dtype=object), "T_ref_src_gt": []})
    preds = pd.DataFrame({"pair_id": [], "T_ref_src_pred": [], "success": []})
    out = evaluate_predictions(pairs_df, [], [], preds, progress=False)
    assert len(out) == 0
    assert list(out.columns) == ["pair_id", *metric_columns(True)]
    assert out["rre_deg"].dtype == np.float64


def test_metric_columns_without_features():
    assert metric_columns(False) == list(BASE_COLUMNS)
    assert metric_columns(True) == [*BASE_COLUMNS, *feature_sweep_columns()]
