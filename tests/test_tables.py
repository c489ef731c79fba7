"""The summary table (mbesreg.tables) on small synthetic metrics and prediction files."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from mbesreg.metrics import feature_sweep_columns, metric_columns, summary_columns
from mbesreg.tables import (
    SummaryEntry,
    build_summary,
    pair_clusters,
    read_summary,
    select_terrain,
    summarize_entry,
    summary_table,
    summary_table_columns,
    summary_table_latex,
    summary_table_markdown,
    write_summary,
)

METHODS = ["gicp", "fpfh", "my_method", "gt", "null"]
LEVELS = [0.2, 0.6, 1.0]


def _metrics(
    split: str,
    r: float,
    success: list[bool],
    recalled: list[bool],
    rre: list[float],
    rte: list[float],
    fmr: list[float] | None = None,
) -> pd.DataFrame:
    """Per-pair metrics rows with the evaluate_pair columns (unspecified ones derived/fixed)."""
    n = len(success)
    df = pd.DataFrame({c: np.zeros(n) for c in metric_columns(True)})
    df["success"] = success
    df["recalled"] = recalled
    df["rre_deg"] = rre
    df["rte_m"] = rte
    df["consistency"] = np.linspace(0.5, 1.5, n) * (1.0 + r)
    df["hit_by_both"] = 0.4 * r
    df["hit_by_one"] = 0.8
    df["predicted_overlap"] = df["hit_by_both"]
    df["predicted_overlap_ratio"] = df["hit_by_both"] / df["hit_by_one"]
    df["registration_mse"] = 1.0
    df["registration_rmse"] = 1.0
    if fmr is None:
        for c in ["ir", "fmr", *feature_sweep_columns()]:
            df[c] = np.nan
    else:
        df["fmr"] = fmr
        df["ir"] = [0.1 * f for f in fmr]
    df.insert(0, "pair_id", [f"{split}-{r:.1f}-{i:05d}" for i in range(n)])
    return df


def _predictions(metrics: pd.DataFrame, runtime: list[float], status=None) -> pd.DataFrame:
    n = len(metrics)
    return pd.DataFrame(
        {
            "pair_id": metrics["pair_id"],
            "T_ref_src_pred": [np.eye(4).reshape(16).tolist()] * n,
            "success": metrics["success"],
            "status": status or ["ok"] * n,
            "runtime_s": runtime,
        }
    )


def _groups(split: str = "test"):
    """(method, split, r, metrics, predictions) for every method and level."""
    out = []
    for m in METHODS:
        for r in LEVELS:
            if m == "gicp" and r == 0.6:
                met = _metrics(
                    split,
                    r,
                    success=[True, True, False, True],
                    recalled=[True, False, True, True],
                    rre=[1.0, 20.0, 0.5, 3.0],
                    rte=[2.0, 30.0, 1.0, 4.0],
                )
                pred = _predictions(met, [0.1, 0.3, 0.2, 5.0], ["ok", "ok", "error: x", "timeout"])
            elif m in ("gt", "null"):
                good = m == "gt"
                met = _metrics(split, r, [True] * 4, [good] * 4, [0.0 if good else 8.0] * 4,
                               [0.0 if good else 25.0] * 4)  # fmt: skip
                pred = _predictions(met, [2e-5] * 4)
            else:
                fmr = [1.0, 0.0, 1.0, 1.0] if m == "fpfh" else None
                met = _metrics(split, r, [True] * 4, [True, True, True, r > 0.5],
                               [1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 3.0, 3.0], fmr)  # fmt: skip
                pred = _predictions(met, [1.0, 2.0, 3.0, 4.0])
            out.append((m, split, r, met, pred))
    return out


def _write_entries(tmp_path, groups) -> list[SummaryEntry]:
    entries = []
    for m, split, r, met, pred in groups:
        mp = tmp_path / "metrics" / m / split / f"overlap~{r:.1f}.parquet"
        pp = tmp_path / "predictions" / m / split / f"overlap~{r:.1f}.parquet"
        mp.parent.mkdir(parents=True, exist_ok=True)
        pp.parent.mkdir(parents=True, exist_ok=True)
        met.to_parquet(mp, index=False)
        pred.to_parquet(pp, index=False)
        entries.append(SummaryEntry(m, split, r, mp, pp))
    return entries


def test_summary_schema_and_order(tmp_path):
    entries = _write_entries(tmp_path, _groups())
    df = build_summary(entries[::-1], methods=METHODS)  # input order must not matter
    assert list(df.columns) == summary_table_columns()
    for c in ("method", "split", "overlap", "effective_overlap", "n_pairs", "success_rate",
              "recall", "recall_all", "rre_deg_mean", "rre_deg_rmse", "rte_m_mean",
              "rte_m_rmse", "consistency", "predicted_overlap", "fmr", "ir",
              "runtime_s_median", "std_of_mean", "std_of_points", "predicted_overlap_ratio",
              "registration_rmse", "recall_rte5"):  # fmt: skip
        assert c in df.columns
    assert len(df) == len(METHODS) * len(LEVELS)
    assert list(dict.fromkeys(df["method"])) == METHODS
    for m in METHODS:
        assert list(df.loc[df["method"] == m, "overlap"]) == [1.0, 0.6, 0.2]
    np.testing.assert_allclose(df["effective_overlap"], 0.5 * df["overlap"])
    assert df["n_pairs"].dtype == np.int64
    assert (df["n_pairs"] == 4).all()


def test_summary_hand_computed_aggregates(tmp_path):
    df = build_summary(_write_entries(tmp_path, _groups()), methods=METHODS)
    row = df[(df["method"] == "gicp") & (df["overlap"] == 0.6)].iloc[0]
    assert row["success_rate"] == 0.75
    # recalled and successful: pairs 0 and 3 (pair 2 is 'recalled' but failed)
    assert row["n_recalled"] == 2
    assert row["recall"] == pytest.approx(2 / 3)
    assert row["recall_all"] == pytest.approx(0.5)
    assert row["rre_deg_mean"] == pytest.approx(2.0)
    assert row["rre_deg_rmse"] == pytest.approx(math.sqrt((1 + 9) / 2))
    assert row["rte_m_mean"] == pytest.approx(3.0)
    assert row["rte_m_rmse"] == pytest.approx(math.sqrt((4 + 16) / 2))
    # runtimes over all four pairs, failures included
    assert row["runtime_s_median"] == pytest.approx(0.25)
    assert row["runtime_s_mean"] == pytest.approx(5.6 / 4)
    assert row["runtime_s_max"] == 5.0
    assert row["n_errors"] == 1
    assert row["n_timeouts"] == 1
    # consistency over the successful pairs 0, 1, 3
    cons = np.linspace(0.5, 1.5, 4) * 1.6
    assert row["consistency"] == pytest.approx(cons[[0, 1, 3]].mean())
    assert row["predicted_overlap"] == pytest.approx(0.24)
    assert math.isnan(row["fmr"])
    fp = df[(df["method"] == "fpfh") & (df["overlap"] == 0.2)].iloc[0]
    assert fp["fmr"] == pytest.approx(0.75)
    assert fp["ir"] == pytest.approx(0.075)
    assert fp["recall"] == 0.75
    assert fp["runtime_s_median"] == 2.5
    gt = df[(df["method"] == "gt") & (df["overlap"] == 1.0)].iloc[0]
    assert gt["recall"] == 1.0
    assert gt["rre_deg_mean"] == 0.0
    null = df[(df["method"] == "null") & (df["overlap"] == 1.0)].iloc[0]
    assert null["recall"] == 0.0
    assert math.isnan(null["rre_deg_mean"])  # no recalled pair: NaN, not 0


def test_summarize_entry_matches_summarize_and_checks_pairs():
    met = _metrics("test", 0.4, [True, False], [True, True], [1.0, 1.0], [1.0, 1.0])
    pred = _predictions(met, [0.5, 1.5])
    out = summarize_entry(met, pred)
    assert list(out)[: len(summary_columns())] == summary_columns()
    assert out["runtime_s_median"] == 1.0
    with pytest.raises(ValueError, match="different pairs"):
        summarize_entry(met, pred.iloc[:1])
    with pytest.raises(ValueError, match="repeat"):
        summarize_entry(met, pd.concat([pred, pred.iloc[:1]]))


def test_runtime_joined_on_pair_id_not_row_order():
    met = _metrics("test", 0.4, [True] * 3, [True] * 3, [1.0] * 3, [1.0] * 3)
    pred = _predictions(met, [1.0, 2.0, 30.0]).iloc[::-1].reset_index(drop=True)
    assert summarize_entry(met, pred)["runtime_s_median"] == 2.0


def test_duplicate_group_is_an_error():
    g = _groups()[:1]
    with pytest.raises(ValueError, match="given twice"):
        summary_table(g + g)


def test_markdown_table():
    df = summary_table(_groups(), methods=METHODS)
    md = summary_table_markdown(df)
    lines = md.splitlines()
    assert md.endswith("\n")
    assert len(lines) == 2 + len(df)
    header = [h.strip() for h in lines[0].strip("|").split("|")]
    assert header[:4] == ["Method", "Overlap (%)", "Pairs", "Success (%)"]
    assert "Split" not in header  # one split only
    assert "Runtime (s)" in header
    assert set(lines[1].replace("|", "").split()) <= {":" + "-" * k for k in range(2, 30)} | {
        "-" * k + ":" for k in range(2, 30)
    }
    assert len({len(line) for line in lines}) == 1  # padded columns
    gicp = [c.strip() for c in lines[2 + 1].strip("|").split("|")]  # gicp at r = 0.6
    assert gicp[:3] == ["gicp", "30", "4"]
    # value [low, high]: 3 of 4 pairs successful, each pair its own cluster. A resample's
    # count is Binomial(4, 3/4): P = 1, 12, 54, 108, 81 (/256) for 0..4, at mid-probabilities
    # 0.5, 7, 40, 121, 215.5 (/256); the 2.5 % point lies 0.9077 of the way from 0 to 0.25
    # (0.2269), the 97.5 % point above the last (1.0); Wilson's [0.3006, 0.9544] is inside.
    assert gicp[3] == "75.0 [22.7, 100.0]"
    assert [c.split(" [")[0] for c in gicp[4:7]] == ["66.7", "50.0", "2.00"]
    assert gicp[header.index("FMR (%)")] == "–"
    assert gicp[header.index("Runtime (s)")] == "0.250"  # the median has no interval
    fpfh = [c.strip() for c in lines[2 + 5].strip("|").split("|")]  # fpfh at r = 0.2
    assert fpfh[0] == "fpfh"
    assert fpfh[header.index("FMR (%)")] == "75.0 [22.7, 100.0]"
    # all 4 successful: the bootstrap collapses to [1, 1], Wilson gives 4 / (4 + 1.96^2)
    assert fpfh[header.index("Success (%)")] == "100.0 [51.0, 100.0]"
    assert "Terrain" not in header  # one terrain
    gt = [c.strip() for c in lines[2 + 9].strip("|").split("|")]
    assert gt[0] == "gt"
    assert gt[header.index("Runtime (s)")] == "<0.001"
    assert [line.split("|")[1].strip() for line in lines[2:]] == [
        m for m in METHODS for _ in LEVELS
    ]


def test_markdown_shows_split_column_with_several_splits():
    df = summary_table(_groups("val") + _groups("test"), methods=METHODS)
    lines = summary_table_markdown(df).splitlines()
    assert [h.strip() for h in lines[0].strip("|").split("|")][1] == "Split"
    splits = [line.split("|")[2].strip() for line in lines[2:]]
    assert splits == ["val"] * 15 + ["test"] * 15  # protocol order: train, val, test


def test_latex_table():
    df = summary_table(_groups(), methods=METHODS)
    tex = summary_table_latex(df)
    lines = tex.splitlines()
    assert lines[1].startswith("\\begin{tabular}{l")
    assert lines[2] == "\\toprule"
    assert lines[-2] == "\\bottomrule"
    assert lines[-1] == "\\end{tabular}"
    assert "Success (\\%)" in lines[3]
    body = [line for line in lines if line.endswith("\\\\")][1:]
    assert len(body) == len(df)
    assert tex.count("\\addlinespace") == len(METHODS) - 1
    assert body[0].startswith("GICP & 50 & 4 & 100.0 [51.0, 100.0] & ")
    assert any(line.startswith("my\\_method & ") for line in body)
    assert any(line.startswith("Null (identity) & ") for line in body)
    assert "--" in body[0]  # gicp has no FMR
    assert all("%" not in line.replace("\\%", "") for line in lines[1:])  # all escaped
    gt_row = next(line for line in body if line.startswith("GT & "))
    assert gt_row.endswith("& $<$0.001 \\\\")
    assert "nan" not in tex.lower()


def test_write_summary_files_are_byte_stable_and_round_trip(tmp_path):
    entries = _write_entries(tmp_path, _groups())
    paths_a = [tmp_path / "a" / f"summary.{s}" for s in ("csv", "md", "tex")]
    paths_b = [tmp_path / "b" / f"summary.{s}" for s in ("csv", "md", "tex")]
    df = write_summary(entries, *paths_a, methods=METHODS)
    write_summary(entries, *paths_b, methods=METHODS)
    for a, b in zip(paths_a, paths_b, strict=True):
        assert a.read_bytes() == b.read_bytes()
        assert a.stat().st_size > 500
    assert paths_a[1].read_text() == summary_table_markdown(df)
    back = read_summary(paths_a[0])
    assert list(back.columns) == summary_table_columns()
    assert list(back["method"].unique()) == METHODS  # "null" is a name, not a missing value
    pd.testing.assert_frame_equal(back, df, check_dtype=False)


def test_pivot_markdown():
    from mbesreg.tables import pivot_markdown

    df = pd.DataFrame(
        {
            "method": ["a", "a", "b", "b"],
            "split": ["test"] * 4,
            "effective_overlap": [0.1, 0.5, 0.1, 0.5],
            "recall": [0.25, 1.0, np.nan, 0.5],
        }
    )
    md = pivot_markdown(df, "recall", scale=100, fmt="{:.0f}")
    assert md.splitlines() == [
        "| method | 50 % | 10 % |",
        "|---|---:|---:|",
        "| `a` | 100 | 25 |",
        "| `b` | 50 | – |",
    ]


# ---------------------------------------------------------------------------------------------
# Terrains and the intervals' clusters (pairs.parquet's src_submap and terrain)


def _level(n: int, recalled: list[bool], consistency: list[float] | None = None):
    met = _metrics("test", 0.6, [True] * n, recalled, [1.0] * n, [2.0] * n)
    if consistency is not None:
        met["consistency"] = consistency
    return met, _predictions(met, [1.0] * n)


def test_terrains_give_a_row_each_and_a_pooled_row():
    met, pred = _level(12, [True] * 6 + [True, False] * 3)
    pairs = pd.DataFrame(
        {
            "pair_id": met["pair_id"],
            "src_submap": [*range(6), *range(100, 106)],
            "terrain": ["glacial"] * 6 + ["sand_waves"] * 6,
        }
    )
    df = summary_table([("gicp", "test", 0.6, met, pred, pairs)])
    assert list(df.columns[:5]) == ["method", "split", "terrain", "overlap", "effective_overlap"]
    assert list(df["terrain"]) == ["all", "glacial", "sand_waves"]
    assert list(df["n_pairs"]) == [12, 6, 6]
    np.testing.assert_allclose(df["recall_all"], [9 / 12, 1.0, 0.5])
    # 6 of 6 recalled: the bootstrap says [1, 1]; Wilson's low is 6 / (6 + 1.96^2)
    glacial = df[df["terrain"] == "glacial"].iloc[0]
    assert glacial["recall_all_ci_low"] == pytest.approx(0.6097, abs=1e-4)
    assert glacial["recall_all_ci_high"] == 1.0
    assert select_terrain(df)["terrain"].tolist() == ["all"]
    assert select_terrain(df, "sand_waves")["recall_all"].tolist() == [0.5]
    with pytest.raises(ValueError, match="rocky"):
        select_terrain(df, "rocky")
    header = summary_table_markdown(df).splitlines()[0]
    assert "Terrain" in header
    assert "\\midrule" in summary_table_latex(df).split("\\midrule", 1)[1]  # between terrains


def test_one_terrain_gives_its_rows_only_and_no_column_means_all():
    met, pred = _level(4, [True] * 4)
    pairs = pd.DataFrame({"pair_id": met["pair_id"], "src_submap": range(4)})
    df = summary_table([("gicp", "test", 0.6, met, pred, pairs.assign(terrain="glacial"))])
    assert df["terrain"].tolist() == ["glacial"]
    assert len(select_terrain(df)) == 1  # the only terrain stands for the pool
    df = summary_table([("gicp", "test", 0.6, met, pred, pairs)])
    assert df["terrain"].tolist() == ["all"]


def test_intervals_resample_blocks_of_neighbouring_source_submaps():
    # 10 pairs, source submaps 20..29: two blocks of 5; the first block is recalled, the
    # second not, and their consistency is 1 m and 3 m
    met, pred = _level(10, [True] * 5 + [False] * 5, [1.0] * 5 + [3.0] * 5)
    pairs = pd.DataFrame({"pair_id": met["pair_id"], "src_submap": range(20, 30)})
    clustered = summary_table([("gicp", "test", 0.6, met, pred, pairs)], block_submaps=5).iloc[0]
    iid = summary_table([("gicp", "test", 0.6, met, pred)]).iloc[0]
    # two blocks: resamples AA, AB, BB with probabilities 1/4, 1/2, 1/4 give recall 1, 0.5, 0
    # (consistency 1, 2, 3 m); the 2.5 and 97.5 % points lie beyond the mid-probabilities
    # 1/8 and 7/8: the extremes
    assert (clustered["recall_all_ci_low"], clustered["recall_all_ci_high"]) == (0.0, 1.0)
    assert (clustered["consistency_ci_low"], clustered["consistency_ci_high"]) == (1.0, 3.0)
    # resampling single pairs ignores that they come in correlated blocks: narrower
    assert iid["recall_all_ci_high"] - iid["recall_all_ci_low"] < 0.7
    assert iid["consistency_ci_high"] - iid["consistency_ci_low"] < 1.5
    # with one block (all ten pairs within 5 submaps of each other at block_submaps=10) a
    # mean has no interval, a rate still Wilson's
    one = summary_table([("gicp", "test", 0.6, met, pred, pairs)], block_submaps=10).iloc[0]
    assert math.isnan(one["consistency_ci_low"]) and math.isnan(one["consistency_ci_high"])
    assert one["recall_all_ci_low"] == pytest.approx(0.2366, abs=1e-4)  # Wilson 5 of 10
    assert one["recall_all_ci_high"] == pytest.approx(0.7634, abs=1e-4)


def test_survey_lines_never_share_a_block():
    # source submaps 0..9, the first 3 on one line and the next 7 on another: blocks of 5
    # per line give 3 blocks (0-2 | 3-7, 8-9), not the 2 of ids 0-4, 5-9
    met, _ = _level(10, [True] * 3 + [False] * 7)
    pairs = pd.DataFrame({"pair_id": met["pair_id"], "src_submap": range(10),
                          "block": ["line-a"] * 3 + ["line-b"] * 7})  # fmt: skip
    terrain, clusters = pair_clusters(met, pairs, 5)
    assert clusters.tolist() == [0] * 3 + [1] * 5 + [2] * 2
    assert set(terrain) == {"all"}


def test_build_summary_reads_pairs_files_and_names_a_missing_pair(tmp_path):
    entries = _write_entries(tmp_path, _groups())
    met = pd.read_parquet(entries[0].metrics_path)
    pairs_path = tmp_path / "pairs.parquet"
    pd.DataFrame({"pair_id": met["pair_id"], "src_submap": range(len(met))}).to_parquet(pairs_path)
    ok = [SummaryEntry(e.method, e.split, e.overlap, e.metrics_path, e.predictions_path,
                       pairs_path) for e in entries if e.overlap == entries[0].overlap]  # fmt: skip
    df = build_summary(ok, methods=METHODS)
    assert len(df) == len(METHODS) and set(df["terrain"]) == {"all"}
    short = tmp_path / "short.parquet"
    pd.read_parquet(pairs_path).iloc[1:].to_parquet(short)
    bad = [SummaryEntry(ok[0].method, ok[0].split, ok[0].overlap, ok[0].metrics_path,
                        ok[0].predictions_path, short)]  # fmt: skip
    with pytest.raises(ValueError, match=r"overlap~0\.2\.parquet.*not in .*short\.parquet"):
        build_summary(bad)


def test_pooled_row_bootstrap_is_stratified_by_terrain():
    # glacial: 10 blocks of 5 pairs, all recalled; plain: 10 blocks, none recalled. The
    # pooled row's resamples hold 10 blocks of each terrain, so its recall is 0.5 in every
    # one of them and its interval is the Wilson floor of 50 of 100
    met, pred = _level(100, [True] * 50 + [False] * 50)
    pairs = pd.DataFrame(
        {
            "pair_id": met["pair_id"],
            "src_submap": [*range(50), *range(50)],
            "terrain": ["glacial"] * 50 + ["plain"] * 50,
        }
    )
    pooled = summary_table([("gicp", "test", 0.6, met, pred, pairs)]).iloc[0]
    assert pooled["terrain"] == "all"
    assert pooled["recall_all_ci_low"] == pytest.approx(0.4038, abs=1e-4)  # Wilson 50 / 100
    assert pooled["recall_all_ci_high"] == pytest.approx(0.5962, abs=1e-4)
