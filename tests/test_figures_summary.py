"""The summary figures (mbesreg.figures.summary, .heatmap) on synthetic summary tables."""

from __future__ import annotations

import zlib

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from support import assert_written_twice_identically

from mbesreg import figures
from mbesreg.metrics import feature_sweep_columns, metric_columns
from mbesreg.tables import summary_table

METHODS = ["gicp", "fpfh", "custom", "gt", "null"]
LEVELS = [0.2, 0.6, 1.0]

# ---------------------------------------------------------------------------------------------
# Synthetic summary


def _group(method: str, r: float, n: int = 4):
    rng = np.random.default_rng(zlib.crc32(f"{method}:{r}".encode()))
    df = pd.DataFrame({c: np.zeros(n) for c in metric_columns(True)})
    good = method != "null"
    df["success"] = [True] * (n - 1) + [method in ("gt", "null") or r > 0.5]
    df["recalled"] = good
    df["rre_deg"] = 0.0 if method == "gt" else rng.uniform(0, 4, n)
    df["rte_m"] = 0.0 if method == "gt" else rng.uniform(0, 8, n)
    df["consistency"] = {"gt": 0.5, "null": 20.0}.get(method, 1.0 + (1 - r))
    df["hit_by_both"] = 0.5 * r
    df["hit_by_one"] = 0.9
    df["predicted_overlap"] = df["hit_by_both"]
    if method == "fpfh":
        df["fmr"] = [1.0, 1.0, 0.0, float(r > 0.3)]
        df["ir"] = 0.1
    else:
        for c in ["fmr", "ir", *feature_sweep_columns()]:
            df[c] = np.nan
    df.insert(0, "pair_id", [f"test-{r:.1f}-{i:05d}" for i in range(n)])
    pred = pd.DataFrame({"pair_id": df["pair_id"], "runtime_s": 0.1, "status": "ok"})
    return (method, "test", r, df, pred)


@pytest.fixture(scope="module")
def summary() -> pd.DataFrame:
    return summary_table([_group(m, r) for m in METHODS for r in LEVELS], methods=METHODS)


def _line_colors(fig: Figure) -> dict[str, str]:
    return {
        line.get_label(): to_hex(line.get_color()) for ax in fig.axes for line in ax.get_lines()
    }


# ---------------------------------------------------------------------------------------------
# Summary figures


def _row_legends(fig: Figure) -> list[tuple[str, list[str]]]:
    """(title, labels) of each axes legend, in the order of the axes."""
    return [
        (leg.get_title().get_text(), [t.get_text() for t in leg.get_texts()])
        for ax in fig.axes
        if (leg := ax.get_legend()) is not None
    ]


def test_method_families_and_rows():
    assert figures.method_family("gicp") == "local"
    assert figures.method_family("icp_p2p", "icp") == "local"
    assert figures.method_family("fcgf_4dof", "fcgf") == "learned"
    assert figures.method_family("fpfh_4dof_gicp", "two_stage") == "ours"
    assert figures.method_family("heightnet") == "ours"
    assert figures.method_family("gt") == "baseline"
    assert figures.method_family("mine", "external") == "other"
    assert figures.method_family("mine") == "other"
    rows = figures.family_rows(
        ["null", "gt", "stage2", "fcgf", "gicp", "icp_a"], {"stage2": "two_stage", "icp_a": "icp"}
    )
    assert [(r.family, r.methods) for r in rows] == [
        ("local", ("gicp", "icp_a")),
        ("learned", ("fcgf",)),
        ("ours", ("stage2",)),
    ]
    assert all(r.baselines == ("null", "gt") for r in rows)
    assert rows[0].drawn == ("gicp", "icp_a", "null", "gt")
    (only,) = figures.family_rows(["gt", "null"])
    assert (only.family, only.methods, only.baselines) == ("baseline", ("gt", "null"), ())
    assert figures.family_rows([]) == []


def test_consistency_figure(summary, tmp_path):
    fig = figures.plot_consistency(summary)
    axes = [ax for ax in fig.axes if ax.get_lines()]
    assert len(axes) == 9  # 3 families (local, features, other) x 3 columns
    assert [ax.get_ylabel() for ax in axes[:3]] == [
        "Consistency error (m)",
        "Predicted overlap (%)",
        "Success rate (%)",
    ]
    assert [ax.get_title() for ax in axes[:3]] == [
        "Consistency error",
        "Predicted overlap",
        "Success rate",
    ]
    assert [ax.get_xlabel() for ax in axes[-3:]] == ["Effective overlap (%)"] * 3
    for ax in axes:
        lo, hi = ax.get_xlim()
        assert lo > hi  # 50 -> 10 %
        assert list(ax.get_xticks()) == [50, 30, 10]
        for line in ax.get_lines():  # points offset from their level stay inside the axis
            assert (hi < line.get_xdata()).all() and (line.get_xdata() < lo).all()
    # one row per family, the baselines in each, the legend titled by the family
    assert _row_legends(fig) == [
        ("Local (ICP, GICP)", ["GICP", "GT", "Null (identity)"]),
        ("Classical features (FPFH)", ["FPFH", "GT", "Null (identity)"]),
        ("Other methods", ["custom", "GT", "Null (identity)"]),
    ]
    gt_line = next(line for line in axes[0].get_lines() if line.get_label() == "GT")
    assert gt_line.get_linestyle() == "--"
    assert to_hex(gt_line.get_color()) == "#000000"
    succ = next(line for line in axes[2].get_lines() if line.get_label() == "GICP")
    # each line's points sit a fixed offset off the level: (k - 1) / 3 * 0.4 * 20 for the
    # k-th of the 3 lines of its row (levels 20 points apart), GICP first
    np.testing.assert_allclose(succ.get_xdata(), np.array([50, 30, 10]) - 8 / 3)
    np.testing.assert_allclose(succ.get_ydata(), [100, 100, 75])
    # its error bars are the 95 % intervals: at 10 %, 3 of 4 successful -> [22.7, 100] %
    segments = [seg for c in axes[2].collections for seg in c.get_segments()]
    bar = next(seg for seg in segments if np.allclose(seg[:, 0], 10 - 8 / 3))
    np.testing.assert_allclose(sorted(bar[:, 1]), [22.69, 100.0], atol=0.01)
    ovl = next(line for line in axes[4].get_lines() if line.get_label() == "FPFH")
    np.testing.assert_allclose(ovl.get_ydata(), [50, 30, 10])
    # the rows of a column share the y axis
    assert axes[0].get_ylim() == axes[3].get_ylim() == axes[6].get_ylim()
    assert_written_twice_identically(
        lambda png, pdf: figures.write_consistency_figure(summary, png, pdf), tmp_path
    )


def test_summary_figure_families_from_adapters(summary):
    # with its adapter, "custom" is a two-stage method: it leaves the "other" row
    fig = figures.plot_consistency(summary, adapters={"custom": "two_stage", "fpfh": "gicp"})
    assert _row_legends(fig) == [
        ("Local (ICP, GICP)", ["GICP", "FPFH", "GT", "Null (identity)"]),
        ("Ours (HeightNet) and two-stage", ["custom", "GT", "Null (identity)"]),
    ]
    # only the baselines: one row of them
    fig = figures.plot_consistency(summary, methods=["gt", "null"])
    assert _row_legends(fig) == [("Baselines", ["GT", "Null (identity)"])]


def test_summary_figure_missing_column_names_the_file(summary, tmp_path):
    csv = tmp_path / "summary.csv"
    summary.drop(columns=["consistency"]).to_csv(csv, index=False)
    with pytest.raises(ValueError, match=r"summary\.csv: no column consistency"):
        figures.plot_consistency(csv)
    with pytest.raises(ValueError, match="the summary table: no column recall_all"):
        figures.recall_matrices(summary.drop(columns=["recall_all"]))


def test_transformation_figure_and_csv_input(summary, tmp_path):
    csv = tmp_path / "summary.csv"
    summary.to_csv(csv, index=False, lineterminator="\n")
    fig = figures.plot_transformation(csv)  # a summary.csv path works too
    axes = [ax for ax in fig.axes if ax.get_lines()]
    assert [ax.get_ylabel() for ax in axes[:3]] == [
        "Registration recall (%)",
        "Mean RRE (deg)",
        "Mean RTE (m)",
    ]
    assert "Null (identity)" in _row_legends(fig)[0][1]  # read back as a name, not NaN
    rec = next(line for line in axes[0].get_lines() if line.get_label() == "GICP")
    np.testing.assert_allclose(rec.get_ydata(), 100 * summary.query("method == 'gicp'")["recall"])
    fig_all = figures.plot_transformation(summary, recall_column="recall_all")
    rec_all = next(line for line in fig_all.axes[0].get_lines() if line.get_label() == "GICP")
    np.testing.assert_allclose(rec_all.get_ydata(), [100, 100, 75])
    with pytest.raises(ValueError, match="recall_column"):
        figures.plot_transformation(summary, recall_column="rre")
    assert_written_twice_identically(
        lambda png, pdf: figures.write_transformation_figure(summary, png, pdf), tmp_path
    )


def test_correspondence_figure_only_feature_methods(summary, tmp_path):
    fig = figures.plot_correspondence(summary)
    # methods without FMR data (the baselines too) are left out: one row, FPFH alone
    assert _row_legends(fig) == [("Classical features (FPFH)", ["FPFH"])]
    (line,) = fig.axes[0].get_lines()
    np.testing.assert_allclose(line.get_ydata(), [75, 75, 50])
    assert fig.axes[0].get_ylabel() == "FMR (%)"
    # the feature method keeps its colour across figures
    assert _line_colors(fig)["FPFH"] == _line_colors(figures.plot_consistency(summary))["FPFH"]
    assert_written_twice_identically(
        lambda png, pdf: figures.write_correspondence_figure(summary, png, pdf), tmp_path
    )


def test_correspondence_figure_without_feature_method(summary, tmp_path):
    no_feat = summary[summary["method"] != "fpfh"]
    fig = figures.plot_correspondence(no_feat)
    assert _row_legends(fig) == []
    assert fig.axes[0].get_lines() == []
    assert any("no feature-based method" in t.get_text() for t in fig.axes[0].texts)
    figures.save_figure(fig, tmp_path / "c.png", tmp_path / "c.pdf")
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_split_selection(summary):
    two = pd.concat([summary, summary.assign(split="val")], ignore_index=True)
    fig = figures.plot_consistency(two)  # several splits: test by default
    assert "test split" in fig.get_suptitle()
    assert "val split" in figures.plot_consistency(two, split="val").get_suptitle()
    with pytest.raises(ValueError, match="not in the summary"):
        figures.plot_consistency(summary, split="train")
    with pytest.raises(ValueError, match="several splits"):
        figures.plot_consistency(two[two["split"] == "val"].assign(split="x").pipe(
            lambda d: pd.concat([d, d.assign(split="y")])))  # fmt: skip
    # a method order restricts and orders the lines
    fig = figures.plot_consistency(summary, methods=["null", "gicp", "gt"])
    assert _row_legends(fig) == [("Local (ICP, GICP)", ["GICP", "Null (identity)", "GT"])]


def test_summary_figures_show_the_pooled_terrain(summary):
    # per-terrain copies whose values differ: the figures draw the pooled rows by default
    worse = {"success_rate": 0.0, "success_rate_ci_low": 0.0, "success_rate_ci_high": 0.2}
    parts = [summary.assign(terrain=t, **worse) for t in ("rocky", "sandy")]
    two = pd.concat([summary, *parts], ignore_index=True)
    fig = figures.plot_consistency(two)
    assert fig.get_suptitle().endswith("(test split, pooled over 2 terrains)")
    succ = next(line for line in fig.axes[2].get_lines() if line.get_label() == "GICP")
    np.testing.assert_allclose(succ.get_ydata(), [100, 100, 75])
    fig = figures.plot_consistency(two, terrain="rocky")
    assert fig.get_suptitle().endswith("(test split, terrain rocky)")
    succ = next(line for line in fig.axes[2].get_lines() if line.get_label() == "GICP")
    np.testing.assert_allclose(succ.get_ydata(), [0, 0, 0])


# ---------------------------------------------------------------------------------------------
# Recall heat map


def _hand_group(method: str, r: float, recalled: list[bool]):
    """Eight pairs, the first four on terrain rock, the others on sand, each its own block."""
    n = len(recalled)
    df = pd.DataFrame({c: np.zeros(n) for c in metric_columns(True)})
    df["success"] = True
    df["recalled"] = recalled
    df["rre_deg"], df["rte_m"], df["consistency"] = 1.0, 1.0, 1.0
    df["hit_by_both"], df["hit_by_one"], df["predicted_overlap"] = 0.5, 1.0, 0.5
    for c in ["fmr", "ir", *feature_sweep_columns()]:
        df[c] = np.nan
    ids = [f"test-{r:.1f}-{i:05d}" for i in range(n)]
    df.insert(0, "pair_id", ids)
    pred = pd.DataFrame({"pair_id": ids, "runtime_s": 0.1, "status": "ok"})
    pairs = pd.DataFrame(
        {"pair_id": ids, "src_submap": 10 * np.arange(n), "terrain": ["rock"] * 4 + ["sand"] * 4}
    )
    return (method, "test", r, df, pred, pairs)


@pytest.fixture(scope="module")
def terrain_summary() -> pd.DataFrame:
    T, F = True, False
    recalled = {
        "fpfh": {1.0: [F] * 8, 0.2: [F] * 8},
        "gicp": {1.0: [T, T, T, T, T, T, F, F], 0.2: [T, F, F, F, F, F, F, F]},
        "gt": {1.0: [T] * 8, 0.2: [T] * 8},
    }
    groups = [_hand_group(m, r, hits) for m, lv in recalled.items() for r, hits in lv.items()]
    return summary_table(groups, methods=["fpfh", "gicp", "gt"])


def test_recall_matrices_per_terrain(terrain_summary):
    mats = figures.recall_matrices(terrain_summary)
    assert [m.terrain for m in mats] == ["all", "rock", "sand"]
    pooled, rock, sand = mats
    assert pooled.methods == ("gt", "gicp", "fpfh")  # by family: baselines, local, features
    assert pooled.families == ("baseline", "local", "feature")
    np.testing.assert_allclose(pooled.levels, [0.5, 0.1])
    np.testing.assert_allclose(pooled.value, [[1, 1], [0.75, 0.125], [0, 0]])
    np.testing.assert_allclose(rock.value, [[1, 1], [1.0, 0.25], [0, 0]])
    np.testing.assert_allclose(sand.value, [[1, 1], [0.5, 0.0], [0, 0]])
    # the intervals are the summary's: gicp on rock at 50 %, 4 of 4 in 4 blocks, is the
    # Wilson floor [0.510, 1] (the bootstrap alone collapses to [1, 1])
    np.testing.assert_allclose([rock.low[1, 0], rock.high[1, 0]], [0.5101, 1.0], atol=1e-4)
    row = terrain_summary.query("method == 'gicp' and terrain == 'all' and overlap == 0.2")
    assert pooled.low[1, 1] == row["recall_all_ci_low"].item()
    assert pooled.high[1, 1] == row["recall_all_ci_high"].item()
    # no interval columns: NaN intervals
    (bare,) = figures.recall_matrices(
        terrain_summary.query("terrain == 'rock'").drop(
            columns=["recall_all_ci_low", "recall_all_ci_high"]
        )
    )
    np.testing.assert_allclose(bare.value, rock.value)
    assert np.isnan(bare.low).all() and np.isnan(bare.high).all()
    # a method order restricts the rows; a missing level of a method is NaN
    (one,) = figures.recall_matrices(
        terrain_summary.query("terrain == 'all' and not (method == 'gicp' and overlap == 0.2)"),
        methods=["gicp", "fpfh"],
    )
    assert one.methods == ("gicp", "fpfh")
    np.testing.assert_allclose(one.value, [[0.75, np.nan], [0, 0]])


def test_recall_heatmap_prints_each_cell(terrain_summary, tmp_path):
    fig = figures.plot_recall(terrain_summary)
    axes = [ax for ax in fig.axes if ax.images]
    assert [ax.get_title() for ax in axes] == [
        "All terrains (pooled)",
        "Terrain rock",
        "Terrain sand",
    ]
    assert [t.get_text() for t in axes[0].get_yticklabels()] == ["GT", "GICP", "FPFH"]
    assert [t.get_text() for t in axes[1].get_yticklabels()] == ["", "", ""]
    assert [t.get_text() for t in axes[0].get_xticklabels()] == ["50 %", "10 %"]
    np.testing.assert_allclose(axes[1].images[0].get_array(), [[100, 100], [100, 25], [0, 0]])

    def cell(ax, j, i):
        (text,) = [t.get_text() for t in ax.texts if t.get_position() == (j, i)]
        return text

    assert cell(axes[1], 0, 1) == "100\n[51, 100]"  # gicp on rock at 50 %
    row = terrain_summary.query("method == 'gicp' and terrain == 'all' and overlap == 0.2")
    lo, hi = 100 * row["recall_all_ci_low"].item(), 100 * row["recall_all_ci_high"].item()
    assert cell(axes[0], 1, 1) == f"12\n[{lo:.0f}, {hi:.0f}]"  # 1 of 8: 12.5 % -> 12
    # family separators between the rows of different families
    assert sorted(line.get_ydata()[0] for line in axes[0].get_lines()) == [0.5, 1.5]
    (bare,) = [
        ax
        for ax in figures.plot_recall(
            terrain_summary.drop(columns=["recall_all_ci_low", "recall_all_ci_high"])
        ).axes
        if ax.images
    ][:1]
    assert cell(bare, 0, 1) == "75"  # no interval to print
    with pytest.raises(ValueError, match=r"none of the methods \['icp'\] in split test"):
        figures.plot_recall(terrain_summary, methods=["icp"])
    with pytest.raises(ValueError, match="no column recall"):
        figures.plot_recall(terrain_summary.drop(columns=["recall"]), column="recall")
    assert_written_twice_identically(
        lambda png, pdf: figures.write_recall_figure(terrain_summary, png, pdf), tmp_path
    )
