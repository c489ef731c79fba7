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
    read_summary,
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
    assert gicp[:7] == ["gicp", "30", "4", "75.0", "66.7", "50.0", "2.00"]
    assert gicp[header.index("FMR (%)")] == "–"
    assert gicp[header.index("Runtime (s)")] == "0.250"
    fpfh = [c.strip() for c in lines[2 + 5].strip("|").split("|")]  # fpfh at r = 0.2
    assert fpfh[0] == "fpfh"
    assert fpfh[header.index("FMR (%)")] == "75.0"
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
    assert body[0].startswith("GICP & 50 & 4 & 100.0")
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
