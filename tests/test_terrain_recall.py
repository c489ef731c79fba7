"""Recall over all levels per terrain: counts, clusters across levels, intervals, errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mbesreg.metrics.intervals import wilson_interval
from mbesreg.terrain_recall import TerrainRecallError, rate_interval, terrain_recall


def test_rate_interval_hand_cases():
    # two clusters, one hit in each of (1 of 1) and (0 of 1): a resample of two draws has
    # rate 1, 0.5 or 0 with probabilities 1/4, 1/2, 1/4, so the percentile interval is
    # [0, 1], wider than Wilson's [0.095, 0.905] for 1 of 2
    assert rate_interval(np.array([1, 0]), np.array([0, 1])) == (0.0, 1.0)
    # all pairs in one cluster: nothing to resample, Wilson's interval alone
    lo, hi = rate_interval(np.array([1, 1, 0, 1]), np.zeros(4))
    assert (lo, hi) == pytest.approx(wilson_interval(3, 4))
    # many clusters of one pair each: never narrower than Wilson
    hit = np.r_[np.ones(30, int), np.zeros(10, int)]
    lo, hi = rate_interval(hit, np.arange(40))
    w_lo, w_hi = wilson_interval(30, 40)
    assert lo <= w_lo and hi >= w_hi and lo < 0.75 < hi
    assert np.isnan(rate_interval(np.array([], int), np.array([], int))).all()


def _run(tmp_path, recalled=(1, 1, 0, 1, 0, 0), success=(1, 1, 1, 1, 0, 1)):
    run = tmp_path / "results" / "demo-sim"
    # two levels; sand pairs 0..1 on block test-sand, plain pairs on test-plain
    ids = ["test-0.2-0", "test-0.2-1", "test-0.2-2", "test-1.0-0", "test-1.0-1", "test-1.0-2"]
    terrain = ["sand", "sand", "plain", "sand", "sand", "plain"]
    block = ["test-sand", "test-sand", "test-plain"] * 2
    src = [0, 6, 20, 0, 6, 20]
    for level, rows in (("0.2", slice(0, 3)), ("1.0", slice(3, 6))):
        d = run / "pairs" / "test" / f"overlap~{level}"
        d.mkdir(parents=True)
        pd.DataFrame({"pair_id": ids[rows], "src_submap": src[rows], "block": block[rows]}
                     ).to_parquet(d / "pairs.parquet")  # fmt: skip
    (run / "metrics").mkdir()
    metrics = pd.DataFrame({"pair_id": ids, "split": "test", "terrain": terrain,
                            "success": np.array(success, bool),
                            "recalled": np.array(recalled, bool)})  # fmt: skip
    metrics.to_parquet(run / "metrics" / "m.parquet")
    return run


def test_counts_per_terrain_and_pooled_over_levels(tmp_path):
    tr = terrain_recall(_run(tmp_path), ["m"]).set_index("terrain")
    assert list(tr.index) == ["sand", "plain", "all"]
    # sand: 4 pairs, recalled 1, 1, 1 (0.2) and 1, 0 (1.0, pair 1 failed) -> 3 of 4
    assert (tr.loc["sand", "n_pairs"], tr.loc["sand", "n_recalled"]) == (4, 3)
    # plain: 0 of 2; its two pairs start at the same submap: one cluster, Wilson alone
    assert (tr.loc["plain", "n_pairs"], tr.loc["plain", "n_recalled"]) == (2, 0)
    lo, hi = wilson_interval(0, 2)
    assert (tr.loc["plain", "recall_all_ci_low"], tr.loc["plain", "recall_all_ci_high"]) == (
        pytest.approx(lo), pytest.approx(hi))  # fmt: skip
    assert (tr.loc["all", "n_pairs"], tr.loc["all", "n_recalled"]) == (6, 3)
    assert tr.loc["sand", "recall_all"] == 0.75
    for t in tr.index:
        assert tr.loc[t, "recall_all_ci_low"] <= tr.loc[t, "recall_all"]
        assert tr.loc[t, "recall_all"] <= tr.loc[t, "recall_all_ci_high"]


def test_missing_files_and_pairs_are_named(tmp_path):
    run = _run(tmp_path)
    with pytest.raises(TerrainRecallError, match=r"metrics/x\.parquet: no such file"):
        terrain_recall(run, ["x"])
    pd.DataFrame({"pair_id": ["test-0.2-9"], "split": ["test"], "terrain": ["sand"],
                  "success": [True], "recalled": [True]}
                 ).to_parquet(run / "metrics" / "y.parquet")  # fmt: skip
    with pytest.raises(TerrainRecallError, match=r"y\.parquet: pair test-0.2-9 is in no pairs"):
        terrain_recall(run, ["y"])
    pd.DataFrame({"pair_id": ["a"]}).to_parquet(run / "metrics" / "z.parquet")
    with pytest.raises(TerrainRecallError, match=r"z\.parquet: columns missing: split, success"):
        terrain_recall(run, ["z"])


def test_rate_interval_stratified():
    # two terrains of 10 clusters each, one all hits, one all misses: stratified, every
    # resample's rate is 1/2 and the interval is Wilson's; unstratified it is wider
    hit = np.array([1] * 20 + [0] * 20)
    clusters = np.repeat(np.arange(20), 2)
    strata = np.array(["a"] * 20 + ["b"] * 20)
    w = wilson_interval(20, 40)
    assert rate_interval(hit, clusters, strata=strata) == w
    lo, hi = rate_interval(hit, clusters)
    assert lo < w[0] and hi > w[1]
    with pytest.raises(ValueError, match="two strata"):
        rate_interval(hit, np.zeros(40), strata=strata)
