"""Aggregation per (method, split, level) on small hand-built tables (reference notes 4.3, 4.6)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mbesreg.metrics import (
    feature_sweep_columns,
    metric_columns,
    summarize,
    summarize_groups,
    summary_columns,
)


def _table(feature: bool) -> pd.DataFrame:
    """Four pairs: three successful (two of them recalled), one failure that is 'recalled'."""
    rows = {
        "success": [True, True, True, False],
        "recalled": [True, True, False, True],
        "rre_deg": [1.0, 3.0, 20.0, 1.0],
        "rte_m": [2.0, 4.0, 30.0, 1.0],
        "consistency": [0.5, 1.5, 2.5, 9.0],
        "std_of_mean": [0.1, 0.2, 0.3, 9.0],
        "std_of_points": [0.2, 0.4, 0.6, 9.0],
        "hit_by_both": [0.4, 0.2, 0.0, 0.9],
        "hit_by_one": [0.8, 0.6, 0.6, 0.9],
        "registration_mse": [4.0, 16.0, 100.0, 1e6],
        "r_mse": [1.0, 9.0, 400.0, 1e6],
        "r_mae": [1.0, 3.0, 20.0, 1e3],
        "t_mse": [4.0, 16.0, 900.0, 1e6],
        "t_mae": [2.0, 4.0, 30.0, 1e3],
    }
    df = pd.DataFrame(rows)
    df["predicted_overlap"] = df["hit_by_both"]
    df["predicted_overlap_ratio"] = df["hit_by_both"] / df["hit_by_one"]
    df["registration_rmse"] = np.sqrt(df["registration_mse"])
    if feature:
        df["fmr"] = [1.0, 0.0, 1.0, 1.0]
        df["ir"] = [0.3, 0.01, 0.2, 0.5]
        for c in feature_sweep_columns():
            df[c] = [1.0, 0.0, 0.0, 0.0] if c.startswith("fmr") else [0.4, 0.2, 0.0, 0.2]
    else:
        for c in ["fmr", "ir", *feature_sweep_columns()]:
            df[c] = np.nan
    return df[metric_columns(True)]


def test_summarize_hand_built_table():
    s = summarize(_table(feature=False))
    assert list(s) == summary_columns()
    assert s["n_pairs"] == 4
    assert s["n_success"] == 3
    assert s["n_recalled"] == 2
    assert s["success_rate"] == 0.75
    # Over the three successful pairs only (the failure's 9.0 values are excluded).
    assert s["consistency"] == pytest.approx(1.5)
    assert s["std_of_mean"] == pytest.approx(0.2)
    assert s["std_of_points"] == pytest.approx(0.4)
    assert s["predicted_overlap"] == pytest.approx(0.2)
    assert s["hit_by_one"] == pytest.approx(2 / 3)
    # Ratio of means (0.2 / (2/3)), not the mean of the per-pair ratios (0.5 + 1/3 + 0) / 3.
    assert s["predicted_overlap_ratio"] == pytest.approx(0.3)
    assert s["recall"] == pytest.approx(2 / 3)
    assert s["recall_all"] == pytest.approx(0.5)
    # Over the two recalled successful pairs.
    assert s["rre_deg_mean"] == pytest.approx(2.0)
    assert s["rre_deg_rmse"] == pytest.approx(np.sqrt(5.0))
    assert s["rte_m_mean"] == pytest.approx(3.0)
    assert s["rte_m_rmse"] == pytest.approx(np.sqrt(10.0))
    assert s["registration_rmse"] == pytest.approx(np.sqrt(40.0))
    assert s["r_mae"] == pytest.approx(8.0)
    assert s["r_rmse"] == pytest.approx(np.sqrt(410 / 3))
    assert s["t_mae"] == pytest.approx(12.0)
    assert s["t_rmse"] == pytest.approx(np.sqrt(920 / 3))
    # No correspondences in this method.
    assert np.isnan(s["fmr"])
    assert np.isnan(s["ir"])
    assert all(np.isnan(s[c]) for c in feature_sweep_columns())
    # Recall sweeps over the successful pairs, strict: rte [2, 4, 30], rre [1, 3, 20].
    assert s["recall_rte0"] == 0.0
    assert s["recall_rte2"] == 0.0
    assert s["recall_rte3"] == pytest.approx(1 / 3)
    assert s["recall_rte5"] == pytest.approx(2 / 3)
    assert s["recall_rte19"] == pytest.approx(2 / 3)
    assert s["recall_rre1"] == 0.0
    assert s["recall_rre2"] == pytest.approx(1 / 3)
    assert s["recall_rre9"] == pytest.approx(2 / 3)
    assert "recall_rte20" not in s
    assert "recall_rre10" not in s


def test_feature_metrics_average_over_all_pairs():
    s = summarize(_table(feature=True))
    assert s["fmr"] == pytest.approx(0.75)  # the failed pair counts: (1 + 0 + 1 + 1) / 4
    assert s["ir"] == pytest.approx(1.01 / 4)
    assert s["ir_d2.0"] == pytest.approx(0.2)
    assert s["fmr_tau0.05"] == pytest.approx(0.25)


def test_missing_correspondences_of_a_feature_method_count_as_no_match():
    df = _table(feature=True)
    df.loc[3, ["fmr", "ir", *feature_sweep_columns()]] = np.nan
    s = summarize(df)
    assert s["fmr"] == pytest.approx(0.5)
    assert s["ir"] == pytest.approx(0.51 / 4)


def test_no_recalled_or_no_successful_pairs_give_nan():
    df = _table(feature=False)
    df["recalled"] = False
    s = summarize(df)
    assert s["recall"] == 0.0
    assert s["recall_all"] == 0.0
    assert np.isnan(s["rre_deg_mean"])
    assert np.isnan(s["rte_m_rmse"])
    df["success"] = False
    s = summarize(df)
    assert s["success_rate"] == 0.0
    assert s["recall_all"] == 0.0
    assert np.isnan(s["recall"])
    assert np.isnan(s["consistency"])
    assert np.isnan(s["predicted_overlap_ratio"])
    assert np.isnan(s["recall_rte5"])


def test_summarize_groups_per_method_and_level():
    a = _table(feature=False).assign(method="gicp", split="test", level=0.2)
    b = _table(feature=True).assign(method="fpfh", split="test", level=0.2)
    c = _table(feature=False).iloc[:2].assign(method="gicp", split="test", level=0.4)
    out = summarize_groups(pd.concat([a, b, c], ignore_index=True))
    assert list(out.columns[:3]) == ["method", "split", "level"]
    assert len(out) == 3
    by_key = out.set_index(["method", "level"])
    assert by_key.loc[("gicp", 0.2), "n_pairs"] == 4
    assert by_key.loc[("gicp", 0.4), "n_pairs"] == 2
    assert by_key.loc[("gicp", 0.4), "recall"] == 1.0
    assert by_key.loc[("fpfh", 0.2), "fmr"] == pytest.approx(0.75)
    assert np.isnan(by_key.loc[("gicp", 0.2), "fmr"])
    single = summarize_groups(_table(feature=False))
    assert len(single) == 1
    assert single["consistency"][0] == pytest.approx(1.5)
