"""Metric thresholds scaled for surveys at another scale (metrics.distance_scale)."""

from __future__ import annotations

import numpy as np

from mbesreg.metrics import evaluate_pair, feature_match_metrics


def test_scaled_survey_gives_the_same_feature_metrics():
    rng = np.random.default_rng(0)
    src = rng.uniform(-50, 50, (500, 3))
    ref = src + rng.normal(0, 1.5, src.shape)  # correspondence errors ~ a few metres
    idx = np.arange(500)
    full = feature_match_metrics(src, ref, idx, idx, np.eye(4))
    small = feature_match_metrics(0.1 * src, 0.1 * ref, idx, idx, np.eye(4), distance_scale=0.1)
    assert 0.05 < full["ir"] < 0.95
    assert small["ir"] == full["ir"]
    assert small["ir_d0.5"] == full["ir_d0.5"]
    assert small["fmr_tau0.10"] == full["fmr_tau0.10"]
    unscaled = feature_match_metrics(0.1 * src, 0.1 * ref, idx, idx, np.eye(4))
    assert unscaled["ir"] == 1.0  # at 2 m every 10x smaller error is an inlier


def test_scaled_recall_threshold():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-5, 5, (300, 3))
    T = np.eye(4)
    T[0, 3] = 3.0  # 3 m off: recalled at RTE < 10 m, not at RTE < 1 m
    row = evaluate_pair(pts, pts, np.eye(4), T, success=True, resolution=0.2)
    assert row["recalled"]
    row = evaluate_pair(pts, pts, np.eye(4), T, success=True, resolution=0.2, distance_scale=0.1)
    assert not row["recalled"]
