"""The summary's intervals (mbesreg.metrics.intervals) on hand-built groups."""

from __future__ import annotations

from itertools import product

import numpy as np
import pandas as pd
import pytest
from test_metrics_aggregate import _table

from mbesreg.metrics import metric_columns, summarize
from mbesreg.metrics.intervals import (
    cluster_resamples,
    exact_rate_bounds,
    interval_columns,
    mid_quantiles,
    pair_blocks,
    ratio_terms,
    summary_intervals,
    wilson_interval,
)


def _group(recalled, rte=None, success=None) -> pd.DataFrame:
    n = len(recalled)
    df = pd.DataFrame({c: np.zeros(n) for c in metric_columns(True)})
    df["success"] = [True] * n if success is None else success
    df["recalled"] = recalled
    df["rte_m"] = np.linspace(1.0, 3.0, n) if rte is None else rte
    df["rre_deg"] = 1.0
    df["hit_by_one"] = 0.8
    df["hit_by_both"] = 0.4
    df["fmr"] = np.nan
    return df


@pytest.mark.parametrize("feature", [False, True])
def test_ratio_terms_reproduce_summarize(feature):
    df = _table(feature)
    runtime = np.array([0.5, 1.0, 2.0, 4.0])
    names, X, D, root, rate = ratio_terms(df, runtime)
    assert names == interval_columns()
    with np.errstate(invalid="ignore", divide="ignore"):
        value = X.sum(axis=0) / D.sum(axis=0)
    value = np.where(root, np.sqrt(value), value)
    expected = {**summarize(df), "runtime_s_mean": runtime.mean()}
    for j, c in enumerate(names):
        if feature or not (c in ("fmr", "ir") or c.startswith(("ir_", "fmr_"))):
            assert value[j] == pytest.approx(expected[c], nan_ok=True), c
    assert rate[names.index("recall")] and rate[names.index("fmr_tau0.05")]
    assert not rate[names.index("ir")] and root[names.index("t_rmse")]


def test_wilson_interval_known_values():
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    z2 = 1.959964**2
    assert wilson_interval(10, 10)[0] == pytest.approx(10 / (10 + z2), abs=1e-6)
    assert all(np.isnan(wilson_interval(0, 0)))


def test_a_rate_is_never_narrower_than_wilson():
    # all ten recalled: every resample gives recall 1, the bootstrap interval is [1, 1]
    df = _group([True] * 10)
    boot = summary_intervals(df, pair_blocks(np.arange(10)), wilson_floor=False)
    assert (boot["recall_ci_low"], boot["recall_ci_high"]) == (1.0, 1.0)
    ci = summary_intervals(df, pair_blocks(np.arange(10)))
    assert ci["recall_ci_low"] == pytest.approx(wilson_interval(10, 10)[0])
    assert ci["recall_ci_high"] == 1.0
    # all pairs in one cluster: no bootstrap at all; the rate keeps Wilson's, a mean has none
    df = _group([True] * 5 + [False] * 5)
    one = summary_intervals(df, np.zeros(10, dtype=int))
    assert (one["recall_ci_low"], one["recall_ci_high"]) == pytest.approx(
        (0.2366, 0.7634), abs=1e-4
    )
    assert np.isnan(one["rte_m_mean_ci_low"]) and np.isnan(one["rte_m_mean_ci_high"])
    # wherever the bootstrap is the wider, it is kept
    wide = summary_intervals(df, pair_blocks(np.arange(10)))  # two blocks: [0, 1]
    assert (wide["recall_ci_low"], wide["recall_ci_high"]) == (0.0, 1.0)


def test_cluster_bootstrap_is_wider_than_iid_when_clusters_are_correlated():
    # 40 pairs in 8 blocks of 5; blocks alternate between all recalled and all missed
    recalled = np.repeat([True, False] * 4, 5)
    rte = np.repeat([1.0, 0.0, 3.0, 0.0, 1.5, 0.0, 2.5, 0.0], 5)
    df = _group(list(recalled), rte)
    blocks = pair_blocks(np.arange(40), 5)
    assert blocks.tolist() == np.repeat(np.arange(8), 5).tolist()
    clustered = summary_intervals(df, blocks)
    iid = summary_intervals(df, None)
    for c in ("recall", "rte_m_mean"):
        w_cluster = clustered[f"{c}_ci_high"] - clustered[f"{c}_ci_low"]
        w_iid = iid[f"{c}_ci_high"] - iid[f"{c}_ci_low"]
        assert w_cluster > 1.5 * w_iid, (c, w_cluster, w_iid)
    # the clustered recall: a resample's recalled blocks are Binomial(8, 1/2), so the rate's
    # interval spans about [2/8, 6/8]; pair-level resampling gives about 0.5 +- 0.155
    assert 0.1 < clustered["recall_ci_low"] < 0.3 and 0.7 < clustered["recall_ci_high"] < 0.9
    assert iid["recall_ci_low"] == pytest.approx(0.352, abs=0.02)  # Wilson 20 / 40


def test_bounds_are_deterministic_and_rates_need_no_seed():
    rng = np.random.default_rng(3)
    n = 60  # 12 blocks: more resamples than the default count, so means are sampled
    df = _group(list(rng.uniform(size=n) < 0.6), rng.gamma(2.0, 1.0, n))
    blocks = pair_blocks(np.arange(n), 5)
    assert not cluster_resamples(blocks).exact
    a = summary_intervals(df, blocks, seed=0)
    b = summary_intervals(df, blocks, seed=0)
    c = summary_intervals(df, blocks, seed=1)
    assert pd.Series(a).equals(pd.Series(b))  # same seed, same bounds (NaN where NaN)
    assert a["recall_ci_low"] == c["recall_ci_low"]  # a rate's distribution is exact
    assert a["rte_m_mean_ci_low"] != c["rte_m_mean_ci_low"]  # a mean's is sampled
    assert a["rte_m_mean_ci_low"] == pytest.approx(c["rte_m_mean_ci_low"], rel=0.05)


def test_exact_rate_distribution_matches_enumeration():
    # 4 clusters of (recalled, successful) counts; all 4^4 ordered draws, equally likely
    xc, dc = (3, 1, 0, 2), (3, 2, 1, 2)
    rates, weights = [], []
    for draw in product(range(4), repeat=4):
        rates.append(sum(xc[i] for i in draw) / sum(dc[i] for i in draw))
        weights.append(1 / 256)
    expected = mid_quantiles(np.array([rates]), np.array(weights), (0.025, 0.975))[:, 0]
    assert exact_rate_bounds(xc, dc, (0.025, 0.975)) == pytest.approx(tuple(expected))
    # the listed resamples of few clusters are the same distribution
    r = cluster_resamples(np.arange(4))
    assert r.exact and len(r.counts) == 35 and r.prob.sum() == pytest.approx(1.0)
    listed = (r.counts @ np.array(xc)) / (r.counts @ np.array(dc))
    assert mid_quantiles(listed[None, :], r.prob, (0.025, 0.975))[:, 0] == pytest.approx(expected)


def test_mid_quantiles():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 501))
    got = mid_quantiles(x, np.full(501, 1 / 501), (0.025, 0.975))
    np.testing.assert_allclose(got, np.quantile(x, (0.025, 0.975), axis=1, method="hazen"))
    # values 0, 1, 2 with probabilities 0.3, 0.4, 0.3 sit at 0.15, 0.5, 0.85
    y = np.array([[0.0, 1.0, 2.0]])
    got = mid_quantiles(y, np.array([0.3, 0.4, 0.3]), (0.1, 0.325, 0.5, 0.9))[:, 0]
    np.testing.assert_allclose(got, [0.0, 0.5, 1.0, 2.0])
    # NaN resamples are left out, an all-NaN row gives NaN
    z = np.array([[np.nan, 1.0, 2.0, 3.0], [np.nan] * 4])
    got = mid_quantiles(z, np.full(4, 0.25), (0.0, 0.5))
    np.testing.assert_allclose(got[:, 0], [1.0, 2.0])
    assert np.isnan(got[:, 1]).all()


def test_pair_blocks():
    src = [10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
    assert pair_blocks(src, 5).tolist() == [0] * 5 + [1] * 5 + [2] * 2
    # per group (terrain, survey line), counted from its first source submap; never shared
    terrain = ["a"] * 6 + ["b"] * 6
    assert pair_blocks(src, 5, terrain).tolist() == [0] * 5 + [1] + [2] * 5 + [3]
    with pytest.raises(ValueError, match="block_submaps"):
        pair_blocks(src, 0)


def test_a_mean_over_pairs_of_one_block_has_no_interval():
    # 10 pairs in two blocks, the only recalled pair in the first: its RTE has no spread
    df = _group([True] + [False] * 9)
    ci = summary_intervals(df, pair_blocks(np.arange(10), 5))
    assert np.isnan(ci["rte_m_mean_ci_low"]) and np.isnan(ci["rte_m_mean_ci_high"])
    assert ci["consistency_ci_low"] <= ci["consistency_ci_high"]  # over all ten: two blocks


def test_nan_aggregates_have_nan_bounds():
    df = _group([False] * 6)  # nothing recalled: RTE over the recalled pairs is NaN
    ci = summary_intervals(df, None)
    assert np.isnan(ci["rte_m_mean_ci_low"]) and np.isnan(ci["rte_m_mean_ci_high"])
    assert np.isnan(ci["fmr_ci_low"])  # no pair has feature correspondences
    assert ci["recall_ci_low"] == 0.0 and ci["recall_ci_high"] == pytest.approx(0.3903, abs=1e-4)


# ---------------------------------------------------------------------------------------------
# The stratified bootstrap (a pool of several terrains)


def test_stratified_exact_rate_matches_enumeration():
    # stratum 0: clusters (1/1, 0/1); stratum 1: (1/2, 2/2, 0/2). A resample draws 2 of
    # stratum 0 and 3 of stratum 1: all 2^2 * 3^3 ordered draws are equally likely
    xc, dc, st = (1, 0, 1, 2, 0), (1, 1, 2, 2, 2), (0, 0, 1, 1, 1)
    rates = []
    for a in product((0, 1), repeat=2):
        for b in product((2, 3, 4), repeat=3):
            draw = (*a, *b)
            rates.append(sum(xc[i] for i in draw) / sum(dc[i] for i in draw))
    w = np.full(len(rates), 1 / len(rates))
    q = (0.025, 0.975)
    expected = mid_quantiles(np.array([rates]), w, q)[:, 0]
    assert exact_rate_bounds(xc, dc, q, st) == pytest.approx(tuple(expected))
    # pooling the five clusters in one stratum is a different (wider) distribution
    assert exact_rate_bounds(xc, dc, q) != pytest.approx(tuple(expected))
    # the listed resamples are the same distribution: 3 * 10 outcomes
    r = cluster_resamples(np.arange(5), strata=["a", "a", "b", "b", "b"])
    assert r.exact and len(r.counts) == 30 and r.prob.sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(r.counts[:, :2].sum(axis=1), 2)
    np.testing.assert_array_equal(r.counts[:, 2:].sum(axis=1), 3)
    listed = (r.counts @ np.array(xc)) / (r.counts @ np.array(dc))
    assert mid_quantiles(listed[None, :], r.prob, q)[:, 0] == pytest.approx(expected)


def test_stratified_sampled_resamples_keep_each_stratum_size():
    clusters = np.repeat(np.arange(20), 3)  # 20 clusters: too many outcomes, sampled
    strata = np.where(clusters < 8, "glacial", "plain")
    r = cluster_resamples(clusters, strata=strata)
    assert not r.exact and r.counts.shape == (4000, 20)
    np.testing.assert_array_equal(r.counts[:, :8].sum(axis=1), 8)
    np.testing.assert_array_equal(r.counts[:, 8:].sum(axis=1), 12)
    np.testing.assert_array_equal(r.cluster_strata, [0] * 8 + [1] * 12)
    # without strata: the unstratified draws, as before strata existed
    plain = cluster_resamples(clusters)
    old = np.random.default_rng(0).multinomial(20, np.full(20, 1 / 20), size=4000)
    np.testing.assert_array_equal(plain.counts, old)
    with pytest.raises(ValueError, match="two strata"):
        cluster_resamples([0, 0, 1], strata=["a", "b", "b"])
    # a stratum of one cluster is drawn whole; none of two: no bootstrap
    assert cluster_resamples([0, 1], strata=["a", "b"]) is None


def test_stratified_pool_of_two_different_terrains_has_no_mixing_variance():
    # terrain A: 10 blocks all recalled; terrain B: 10 blocks none. Unstratified, a
    # resample's share of A's blocks varies, and so does the pooled rate; stratified, every
    # resample holds 10 of each: the rate is 0.5 in all of them
    df = _group([True] * 50 + [False] * 50)
    blocks = pair_blocks(np.arange(100), 5)
    strata = ["A"] * 50 + ["B"] * 50
    pooled = summary_intervals(df, blocks, wilson_floor=False)
    strat = summary_intervals(df, blocks, wilson_floor=False, strata=strata)
    assert strat["recall_ci_low"] == strat["recall_ci_high"] == 0.5
    assert pooled["recall_ci_low"] < 0.35 and pooled["recall_ci_high"] > 0.65
    # with the Wilson floor the stratified interval is Wilson's for 50 of 100
    floored = summary_intervals(df, blocks, strata=strata)
    lo, hi = wilson_interval(50, 100)
    assert (floored["recall_ci_low"], floored["recall_ci_high"]) == (lo, hi)
