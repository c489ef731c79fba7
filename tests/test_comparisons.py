"""Paired tests between methods (mbesreg.comparisons) on hand-built per-pair tables."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest

from mbesreg.comparisons import (
    COMPARISON_COLUMNS,
    build_comparisons,
    comparison_table,
    holm,
    mcnemar_exact,
    read_comparisons,
    wilcoxon_paired,
    write_comparisons,
)
from mbesreg.tables import SummaryEntry


def test_mcnemar_exact_hand_computed():
    assert mcnemar_exact(5, 0) == 0.0625  # 2 * 0.5^5
    assert mcnemar_exact(0, 5) == 0.0625
    assert mcnemar_exact(5, 3) == pytest.approx(0.7265625)  # 2 * (1 + 8 + 28 + 56) / 256
    assert mcnemar_exact(0, 0) == 1.0  # no discordant pair
    # 5 of 6 pairs against 3 of 6, the second's a subset of the first's: 2 discordant
    assert mcnemar_exact(2, 0) == 0.5


def test_holm_hand_computed():
    # sorted: 0.005 x 4 = 0.02, 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 = 0.04 -> 0.06
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    # step-down: 0.5 x 2 = 1.0, then max(1.0, 0.9 x 1) = 1.0 (adjusted values never decrease)
    np.testing.assert_allclose(holm([0.5, 0.9]), [1.0, 1.0])
    np.testing.assert_allclose(holm([0.9, 0.01]), [0.9, 0.02])
    assert holm([0.2]).tolist() == [0.2]


def test_wilcoxon_paired():
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    b = a + np.array([1.0, 1.5, 2.0, 0.5, 3.0, 2.5])  # b is worse on every pair
    a_smaller, b_smaller, p, direction = wilcoxon_paired(a, b)
    assert (a_smaller, b_smaller, direction) == (6, 0, 1)
    assert p == pytest.approx(2 / 64)  # exact: all signs one way, 2 * 0.5^6
    assert wilcoxon_paired(b, a)[3] == -1
    assert wilcoxon_paired(a, a) == (0, 0, 1.0, 0)  # no nonzero difference


def _per_pair(methods: dict, levels=(1.0, 0.2), terrain=None) -> pd.DataFrame:
    """methods: name -> {level: list of recalled}; errors: 1 m / 1 deg times the method index."""
    rows = []
    for k, (m, by_level) in enumerate(methods.items()):
        for r in levels:
            for i, hit in enumerate(by_level[r]):
                rows.append(
                    {
                        "method": m,
                        "split": "test",
                        "overlap": r,
                        "pair_id": f"test-{r:.1f}-{i:05d}",
                        "success": True,
                        "recalled": hit,
                        "rte_m": (k + 1) * (1.0 + 0.1 * i),
                        "rre_deg": (k + 1) * (0.5 + 0.05 * i),
                        **({} if terrain is None else {"terrain": terrain(i)}),
                    }
                )
    return pd.DataFrame(rows)


def _methods():
    return {
        "heightnet": {1.0: [True] * 12, 0.2: [True] * 5 + [False]},
        "gicp": {1.0: [True] * 6 + [False] * 6, 0.2: [True] * 3 + [False] * 3},
        "null": {1.0: [False] * 12, 0.2: [False] * 6},
    }


def test_comparison_table_schema_and_values():
    df = comparison_table(_per_pair(_methods()), ["heightnet", "gicp", "null"])
    assert list(df.columns) == list(COMPARISON_COLUMNS)
    # 3 method pairs x 3 metrics x (2 levels + pooled)
    assert len(df) == 27
    assert set(df["terrain"]) == {"all"} and set(df["metric"]) == {"recall", "rte", "rre"}
    assert list(df["metric"].drop_duplicates()) == ["recall", "rte", "rre"]
    rec = df[df["metric"] == "recall"]
    assert [(0.5, "heightnet", "gicp"), (0.5, "heightnet", "null"), (0.5, "gicp", "null")] == [
        tuple(x) for x in rec[["effective_overlap", "method_a", "method_b"]].to_numpy()[:3]
    ]
    row = rec[(rec["effective_overlap"] == 0.1) & (rec["method_b"] == "gicp")].iloc[0]
    assert (row["n_pairs"], row["a_only"], row["b_only"]) == (6, 2, 0)
    assert row["p_value"] == 0.5
    pooled = rec[rec["effective_overlap"].isna() & (rec["method_b"] == "gicp")].iloc[0]
    assert (pooled["n_pairs"], pooled["a_only"], pooled["b_only"]) == (18, 8, 0)
    assert pooled["p_value"] == pytest.approx(2 * 0.5**8)
    # every recall p-value is the exact McNemar test of its discordant counts
    for a, b, p in zip(rec["a_only"], rec["b_only"], rec["p_value"], strict=True):
        expected = 1.0 if a + b == 0 else binomtest(a, a + b, 0.5).pvalue
        assert p == pytest.approx(expected)
    # Holm per metric: the 9 recall rows are one family
    np.testing.assert_allclose(rec["p_adjusted"], holm(rec["p_value"].to_numpy()))
    # heightnet vs null pooled: 17 of 18 discordant one way -> significant after Holm
    hn = rec[rec["effective_overlap"].isna() & (rec["method_b"] == "null")].iloc[0]
    assert hn["method_a"] == "heightnet" and hn["verdict"] == "a better"
    assert row["verdict"] == "no detectable difference"
    # errors over the pairs recalled by both: gicp's (index 1) are twice heightnet's
    rte = df[(df["metric"] == "rte") & (df["effective_overlap"] == 0.5)]
    hg = rte[rte["method_b"] == "gicp"].iloc[0]
    assert (hg["n_pairs"], hg["a_only"], hg["b_only"]) == (6, 6, 0)
    assert hg["p_value"] == pytest.approx(2 / 64)
    no_pairs = rte[rte["method_b"] == "null"].iloc[0]  # null recalls nothing
    assert (no_pairs["n_pairs"], no_pairs["p_value"]) == (0, 1.0)
    assert no_pairs["verdict"] == "no detectable difference"
    # a better / b better follow the direction: swap the order of the methods
    swapped = comparison_table(_per_pair(_methods()), ["null", "heightnet", "gicp"])
    s = swapped[(swapped["metric"] == "recall") & swapped["effective_overlap"].isna()]
    assert s[s["method_b"] == "heightnet"]["verdict"].tolist() == ["b better"]


def test_several_terrains_give_per_terrain_and_pooled_rows():
    df = comparison_table(
        _per_pair(_methods(), terrain=lambda i: "glacial" if i % 2 else "sediment_plain"),
        ["heightnet", "gicp", "null"],
    )
    assert list(dict.fromkeys(df["terrain"])) == ["all", "glacial", "sediment_plain"]
    assert len(df) == 3 * 27
    rec = df[(df["metric"] == "recall") & df["effective_overlap"].isna()]
    n = rec[rec["method_b"] == "gicp"].set_index("terrain")["n_pairs"]
    assert n.to_dict() == {"all": 18, "glacial": 9, "sediment_plain": 9}


def test_comparisons_files_round_trip(tmp_path):
    per_pair = _per_pair(_methods())
    entries = []
    for (m, r), g in per_pair.groupby(["method", "overlap"], sort=False):
        path = tmp_path / f"{m}-{r}.parquet"
        g.drop(columns=["method", "split", "overlap"]).to_parquet(path)
        pairs = tmp_path / f"pairs-{r}.parquet"
        ids = g["pair_id"]
        pd.DataFrame({"pair_id": ids, "src_submap": range(len(ids))}).to_parquet(pairs)
        entries.append(SummaryEntry(m, "test", r, path, path, pairs))
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    df = write_comparisons(entries, a, ["heightnet", "gicp", "null"])
    write_comparisons(entries, b, ["heightnet", "gicp", "null"])
    assert a.read_bytes() == b.read_bytes()
    back = read_comparisons(a)
    pd.testing.assert_frame_equal(back, df, check_dtype=False)
    assert back["method_b"].tolist().count("null") == 18  # "null" is a name, not missing
    assert math.isnan(back["effective_overlap"].iloc[-1])
    # a metrics pair missing from its pairs file is named
    short = tmp_path / "short.parquet"
    pd.read_parquet(entries[0].pairs_path).iloc[1:].to_parquet(short)
    bad = [SummaryEntry(*[*list(entries[0].__dict__.values())[:5], short])]
    with pytest.raises(ValueError, match=r"heightnet-1\.0\.parquet.*not in .*short"):
        build_comparisons(bad)


def test_error_rows_are_scipy_wilcoxon_on_the_pairs_recalled_by_both():
    from scipy.stats import wilcoxon

    rng = np.random.default_rng(4)
    rows = []
    for m in ("a", "b", "c", "d"):
        for i in range(30):
            rows.append({"method": m, "split": "test", "overlap": 0.6, "pair_id": f"p{i}",
                         "success": True, "recalled": bool(rng.uniform() < 0.8),
                         "rte_m": round(float(rng.gamma(2.0, 1.0)), 1),  # ties and zeros
                         "rre_deg": float(rng.gamma(2.0, 0.5))})  # fmt: skip
    per_pair = pd.DataFrame(rows)
    df = comparison_table(per_pair)
    table = per_pair.set_index(["method", "pair_id"])
    for metric, col in (("rte", "rte_m"), ("rre", "rre_deg")):
        for _, r in df[(df["metric"] == metric) & (df["effective_overlap"] == 0.3)].iterrows():
            a, b = table.loc[r["method_a"]], table.loc[r["method_b"]]
            both = a.index[a["recalled"] & b["recalled"]]
            d = a.loc[both, col] - b.loc[both, col]
            assert r["n_pairs"] == len(both)
            assert (r["a_only"], r["b_only"]) == ((d < 0).sum(), (d > 0).sum())
            assert r["p_value"] == pytest.approx(wilcoxon(d[d != 0]).pvalue), (metric, r)
