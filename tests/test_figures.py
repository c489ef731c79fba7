"""The figures (mbesreg.figures) on synthetic summaries, a synthetic pair and cube."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import zarr
from matplotlib.colors import to_hex
from matplotlib.figure import Figure

from mbesreg import figures
from mbesreg.cube import write_cube
from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z
from mbesreg.io.base import FileInfo, PingBlock, Reader
from mbesreg.metrics import feature_sweep_columns, metric_columns
from mbesreg.plotstyle import KNOWN_STYLES, effective_overlap_label, method_styles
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


def _assert_written_twice_identically(write, tmp_path: Path, min_png: int = 5000) -> None:
    """``write(png, pdf)`` twice: non-trivial files with identical bytes."""
    out = []
    for run in ("a", "b"):
        png, pdf = tmp_path / run / "fig.png", tmp_path / run / "fig.pdf"
        png.parent.mkdir(parents=True, exist_ok=True)
        write(png, pdf)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert pdf.read_bytes()[:5] == b"%PDF-"
        assert png.stat().st_size > min_png
        assert pdf.stat().st_size > 3000
        out.append((png.read_bytes(), pdf.read_bytes()))
    assert out[0][0] == out[1][0], "PNG differs between renders"
    assert out[0][1] == out[1][1], "PDF differs between renders"
    assert b"CreationDate" not in out[0][1]
    assert b"Matplotlib" not in out[0][1]


# ---------------------------------------------------------------------------------------------
# Styles


def test_method_styles_fixed_and_fallback():
    styles = method_styles(["custom", "gicp", "other", "gt", "null"])
    assert styles["gicp"] == KNOWN_STYLES["gicp"]
    assert styles["gt"].color == "black"
    assert styles["gt"].linestyle == "--"
    assert styles["null"].linestyle == ":"
    assert styles["custom"].color != styles["other"].color
    assert styles["custom"].label == "custom"
    # a fallback colour does not depend on the known methods around it
    assert method_styles(["custom"])["custom"] == styles["custom"]
    colors = [s.color for s in styles.values()]
    assert len(set(colors)) == len(colors)
    assert effective_overlap_label(0.6) == "30 %"
    assert effective_overlap_label([1.0, 0.2]) == ["50 %", "10 %"]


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
    _assert_written_twice_identically(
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
    _assert_written_twice_identically(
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
    _assert_written_twice_identically(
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
    with pytest.raises(ValueError, match="no column recall"):
        figures.plot_recall(terrain_summary.drop(columns=["recall"]), column="recall")
    _assert_written_twice_identically(
        lambda png, pdf: figures.write_recall_figure(terrain_summary, png, pdf), tmp_path
    )


# ---------------------------------------------------------------------------------------------
# Significance


def _comparisons() -> pd.DataFrame:
    from mbesreg.comparisons import comparison_table

    rows = []
    recalled = {  # 16 pairs per level: a always, b at 50 % only, c never
        "a": {1.0: [True] * 16, 0.2: [True] * 16},
        "b": {1.0: [True] * 16, 0.2: [False] * 16},
        "c": {1.0: [False] * 16, 0.2: [False] * 16},
    }
    for m, by_level in recalled.items():
        for r, hits in by_level.items():
            for i, hit in enumerate(hits):
                rows.append({"method": m, "split": "test", "overlap": r,
                             "pair_id": f"test-{r}-{i}", "success": True, "recalled": hit,
                             "rte_m": 1.0 + i, "rre_deg": 1.0})  # fmt: skip
    return comparison_table(pd.DataFrame(rows), ["a", "b", "c"])


def test_significance_matrix_and_figure(tmp_path):
    from mbesreg.significance import (
        plot_significance,
        significance_matrix,
        write_significance_figure,
    )

    comp = _comparisons()
    rec = comp[comp["metric"] == "recall"]
    # 16 discordant pairs one way: p = 2 * 0.5^16 = 3.1e-5, x 9 recall tests (Holm) < 0.05
    at10 = significance_matrix(rec[rec["effective_overlap"] == 0.1], ["a", "b", "c"])
    np.testing.assert_array_equal(at10, [[np.nan, 1, 1], [-1, np.nan, 0], [-1, 0, np.nan]])
    at50 = significance_matrix(rec[rec["effective_overlap"] == 0.5], ["a", "b", "c"])
    np.testing.assert_array_equal(at50, [[np.nan, 0, 1], [0, np.nan, 1], [-1, -1, np.nan]])
    fig = plot_significance(comp, methods=["a", "b", "c"])
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["50 % overlap (16 pairs)", "10 % overlap (16 pairs)", "all levels (32 pairs)"]
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["a", "b", "c"]
    assert "McNemar" in fig.get_suptitle()
    with pytest.raises(ValueError, match="metric"):
        plot_significance(comp, metric="fmr")
    _assert_written_twice_identically(
        lambda png, pdf: write_significance_figure(comp, png, pdf), tmp_path, min_png=3000
    )


# ---------------------------------------------------------------------------------------------
# Example pair


def _surface(rng, n: int) -> np.ndarray:
    x = rng.uniform(-40, 40, n)
    y = rng.uniform(-20, 20, n)
    z = 3 * np.sin(x / 8) + 2 * np.cos(y / 6)
    return np.c_[x, y, z]


def _simple_features(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    return np.c_[p[:, 2], np.sin(p[:, 0] / 5), np.cos(p[:, 1] / 5)]


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory):
    """pairs.parquet + clouds.zarr with two pairs, and per-method prediction files."""
    root = tmp_path_factory.mktemp("pairs")
    rng = np.random.default_rng(1)
    T_gt = make_transform(rot_z(np.radians(5)), [3.0, -2.0, 0.5])
    n, n_pairs = 400, 2
    src = np.empty((n_pairs, n, 3), dtype=np.float32)
    ref = np.empty((n_pairs, n, 3), dtype=np.float32)
    for k in range(n_pairs):
        ref[k] = _surface(rng, n)
        src[k] = apply_transform(invert_transform(T_gt), _surface(rng, n))
    ids = [f"test-0.6-{k:05d}" for k in range(n_pairs)]
    pd.DataFrame(
        {"pair_id": ids, "index": range(n_pairs), "T_ref_src_gt": [T_gt.reshape(16).tolist()] * 2}
    ).to_parquet(root / "pairs.parquet", index=False)
    g = zarr.open_group(root / "clouds.zarr", mode="w", zarr_format=3)
    g.create_array("src", data=src)
    g.create_array("ref", data=ref)
    preds = {
        "gicp": make_transform(np.eye(3), [0.5, 0.0, 0.0]) @ T_gt,
        "fpfh": make_transform(rot_z(np.radians(2)), [0.0, 0.0, 0.0]) @ T_gt,
        "gt": T_gt,
        "null": np.eye(4),
    }
    paths = {}
    for m, T in preds.items():
        p = root / f"{m}.parquet"
        pd.DataFrame(
            {
                "pair_id": ids,
                "T_ref_src_pred": [T.reshape(16).tolist(), np.eye(4).reshape(16).tolist()],
                "success": [m != "fpfh", False],
            }
        ).to_parquet(p, index=False)
        paths[m] = p
    return root / "pairs.parquet", root / "clouds.zarr", paths, T_gt


def test_load_example_pair(pair_files):
    pairs, clouds, preds, T_gt = pair_files
    pair = figures.load_example_pair(pairs, clouds, preds, index=0)
    assert pair.pair_id == "test-0.6-00000"
    assert pair.src.shape == (400, 3)
    assert pair.src.dtype == np.float64
    np.testing.assert_allclose(pair.T_ref_src_gt, T_gt)
    assert list(pair.predictions) == ["gicp", "fpfh", "gt", "null"]
    np.testing.assert_allclose(pair.predictions["gt"][0], T_gt)
    assert pair.predictions["fpfh"][1] is False
    with pytest.raises(ValueError, match="no pair with index 7"):
        figures.load_example_pair(pairs, clouds, preds, index=7)


def test_example_pair_figure(pair_files, tmp_path):
    pairs, clouds, preds, _ = pair_files
    pair = figures.load_example_pair(pairs, clouds, preds, index=0)
    fig = figures.plot_example_pair(pair, {"fpfh": _simple_features}, tsne_points=80, seed=3)
    titles = [ax.get_title() for ax in fig.axes]
    assert sum("t-SNE" in t for t in titles) == 1  # only the feature method has one
    assert sum("consistency error, mean" in t for t in titles) == 4
    assert any(t.startswith("FPFH: RRE 2.00 deg") and t.endswith("failed") for t in titles)
    assert any(t.startswith("GT: RRE 0.00 deg, RTE 0.00 m") for t in titles)
    cbars = [ax for ax in fig.axes if ax.get_ylabel() == "Consistency error (m)"]
    assert len(cbars) == 4
    _assert_written_twice_identically(
        lambda png, pdf: figures.write_example_pair_figure(
            pairs,
            clouds,
            preds,
            png,
            pdf,
            index=0,
            feature_fns={"fpfh": _simple_features},
            tsne_points=80,
            seed=3,
        ),
        tmp_path,
        min_png=20000,
    )


def test_example_pair_without_features_has_two_columns(pair_files):
    pairs, clouds, preds, _ = pair_files
    pair = figures.load_example_pair(pairs, clouds, preds, index=1)
    fig = figures.plot_example_pair(pair, None, methods=["gt", "null"])
    assert not any("t-SNE" in ax.get_title() for ax in fig.axes)
    assert sum(bool(ax.get_title()) for ax in fig.axes) == 4
    with pytest.raises(ValueError, match="no prediction"):
        figures.plot_example_pair(pair, None, methods=["icp"])


def test_tsne_of_features_subset_and_determinism():
    rng = np.random.default_rng(0)
    f_src, f_ref = rng.normal(size=(300, 4)), rng.normal(size=(50, 4))
    emb, is_src, idx = figures.tsne_of_features(f_src, f_ref, n_points=120, seed=5)
    assert emb.shape == (110, 2)  # 60 source, the reference has only 50
    assert is_src.sum() == 60
    assert len(set(idx[is_src])) == 60
    assert idx[~is_src].tolist() == list(range(50))
    emb2, _, idx2 = figures.tsne_of_features(f_src, f_ref, n_points=120, seed=5)
    np.testing.assert_array_equal(emb, emb2)
    np.testing.assert_array_equal(idx, idx2)
    colors = figures.position_colors(np.c_[np.arange(4.0), np.zeros(4), -np.arange(4.0)])
    np.testing.assert_allclose(colors[:, 0], [0, 1 / 3, 2 / 3, 1])
    np.testing.assert_allclose(colors[:, 1], 0.5)
    np.testing.assert_allclose(colors[:, 2], [1, 2 / 3, 1 / 3, 0])


def test_adapter_feature_function():
    assert figures.adapter_feature_function("gicp") is None
    assert figures.adapter_feature_function("null") is None
    fn = figures.adapter_feature_function("fpfh")
    pts = _surface(np.random.default_rng(2), 300)
    feat = fn(pts)
    assert feat.shape == (300, 33)
    assert np.isfinite(feat).all()


# ---------------------------------------------------------------------------------------------
# Trajectory

N_BEAMS = 16
PINGS_PER_FILE = 60


class _FakeReader(Reader):
    """Three lines of 60 pings; only the first file (train) has vehicle navigation."""

    name = "fake"

    def info(self, path: Path) -> FileInfo:
        return FileInfo(sonar="fake", epsg=32712, n_beams=N_BEAMS)

    def read(self, path: Path, *, chunk_pings: int = 1000):
        k = {12: 0, 77: 1, 85: 2}[int(path.name.split("-")[1])]  # line number
        p = np.arange(PINGS_PER_FILE, dtype=np.float64)
        x = 460_000.0 + 2.0 * (p + k * PINGS_PER_FILE)
        y = 1_770_000.0 + 50.0 * k + 0 * p
        across = np.linspace(-30, 30, N_BEAMS)
        xyz = np.empty((PINGS_PER_FILE, N_BEAMS, 3))
        xyz[..., 0] = x[:, None]
        xyz[..., 1] = y[:, None] + across[None, :]
        xyz[..., 2] = -800.0 - 0.1 * (x[:, None] - 460_000.0) - 0.01 * across[None, :] ** 2
        xyz[:, :3] = np.nan  # missing outer beams
        if k == 1:
            xyz[5] = np.nan  # a test ping without soundings
        nav = np.full((PINGS_PER_FILE, 6), np.nan)
        if k == 0:
            nav[:, 0], nav[:, 1], nav[:, 2] = x, y, -700.0
        for a in range(0, PINGS_PER_FILE, chunk_pings):
            b = min(a + chunk_pings, PINGS_PER_FILE)
            yield PingBlock(xyz[a:b], p[a:b] + 1.6e9, nav[a:b], np.arange(a, b, dtype=np.int64))


@pytest.fixture(scope="module")
def cube_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("cube")
    files = []
    for fid in (12, 77, 85):
        f = root / f"EM2040-{fid:04d}-line.fake"
        f.write_bytes(b"fake")
        files.append(f)
    split = {12: "train", 77: "test", 85: "val"}
    write_cube(
        root / "cube.zarr",
        files,
        _FakeReader(),
        survey="Synthetic",
        split_of_file=lambda f: split[int(f.name.split("-")[1])],
        chunk_pings=32,
        progress=False,
    )
    return root / "cube.zarr"


def test_ping_positions_nav_and_sounding_fallback(cube_path):
    from mbesreg.cube import open_cube

    cube = open_cube(cube_path)
    pos = figures.ping_positions(cube, np.array([3, 70, 65, 179]))
    assert pos["position_from_nav"].tolist() == [True, False, False, False]
    assert pos["x"].iloc[0] == 460_006.0
    assert pos["vehicle_depth"].iloc[0] == 700.0
    assert np.isnan(pos["vehicle_depth"].iloc[1])
    xyz = cube.xyz[70]
    ok = np.isfinite(xyz).all(axis=1)
    np.testing.assert_allclose(pos.loc[1, ["x", "y"]], xyz[ok, :2].mean(axis=0))
    assert pos["seafloor_depth"].iloc[1] == pytest.approx(-xyz[ok, 2].mean())
    assert pos.loc[2, ["x", "y", "seafloor_depth"]].isna().all()  # ping 65 has no soundings


def test_survey_track_and_test_area(cube_path):
    track = figures.survey_track(cube_path, every=10)
    t = track.track
    assert t["ping"].tolist() == list(range(0, 180, 10))
    assert t["split"].tolist() == ["train"] * 6 + ["test"] * 6 + ["val"] * 6
    assert track.depth_source == "seafloor"  # nav depth missing for most pings
    np.testing.assert_allclose(t["depth"], t["seafloor_depth"])
    # test pings 60..119 (ping 65 has no position): x = 460000 + 2 p, y around 1770050
    xa, xb, ya, yb = track.area
    assert xa == pytest.approx(460_120.0 - 100.0)
    assert xb == pytest.approx(460_238.0 + 100.0)
    assert yb - ya == pytest.approx(200.0, abs=1.0)
    assert track.crs == "EPSG:32712"
    assert figures.survey_track(cube_path, every=10, depth="vehicle").depth_source == "vehicle"
    with pytest.raises(ValueError, match="depth must be"):
        figures.survey_track(cube_path, depth="tide")


def test_trajectory_figure(cube_path, tmp_path):
    track = figures.survey_track(cube_path, every=5)
    fig = figures.plot_trajectory(track)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "Easting − 460000 (m, EPSG:32712)"
    assert ax.get_ylabel() == "Northing − 1769000 (m, EPSG:32712)"
    assert ax.get_aspect() == 1.0
    (rect,) = ax.patches
    assert rect.get_width() == pytest.approx(track.area[1] - track.area[0])
    assert rect.get_x() == pytest.approx(track.area[0] - 460_000.0)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["test area (± 100 m)"]
    assert fig.axes[1].get_ylabel() == "Seafloor depth (m)"
    _assert_written_twice_identically(
        lambda png, pdf: figures.write_trajectory_figure(cube_path, png, pdf, every=5), tmp_path
    )


def test_methods_with_identical_features_share_one_tsne(pair_files, monkeypatch):
    pairs, clouds, preds, _ = pair_files
    pair = figures.load_example_pair(pairs, clouds, preds, index=0)
    calls = []
    real = figures.tsne_of_features

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(figures.example_pair, "tsne_of_features", counting)

    def other(points):
        return np.tanh(_simple_features(points) ** 2)

    fns = {"gicp": _simple_features, "fpfh": _simple_features, "gt": other}
    fig = figures.plot_example_pair(pair, fns, tsne_points=80, seed=3)
    assert sum("t-SNE" in ax.get_title() for ax in fig.axes) == 3
    assert len(calls) == 2  # gicp and fpfh share their descriptors, gt's differ
    offsets = [
        c.get_offsets().data.copy()
        for ax in fig.axes
        if "t-SNE" in ax.get_title()
        for c in ax.collections[:1]
    ]
    np.testing.assert_array_equal(offsets[0], offsets[1])
    assert not np.array_equal(offsets[0], offsets[2])


def test_pdf_of_rasterised_artists_keeps_copies_not_whole_canvases(tmp_path):
    """Each rasterised artist reaches the PDF writer as a view into a canvas the size of the
    whole figure; while saving, the writer is handed a copy of the cropped pixels instead
    (the canvas can then be freed), the file's bytes are the same as matplotlib's own, and
    the writer is restored afterwards."""
    from matplotlib.backends import backend_pdf

    from mbesreg import plotstyle

    rng = np.random.default_rng(0)
    with plotstyle.rc_context():
        fig = Figure(figsize=(6, 8))
        for ax in fig.subplots(3, 2).flat:
            p = rng.random((500, 2))
            ax.scatter(p[:, 0], p[:, 1], s=1, linewidths=0, rasterized=True)
    original = backend_pdf.PdfFile.imageObject
    stored = []

    def spy(self, image):
        stored.append(image)
        return original(self, image)

    backend_pdf.PdfFile.imageObject = spy
    try:
        with plotstyle.rc_context():
            fig.savefig(tmp_path / "plain.pdf", format="pdf", metadata=figures.PDF_METADATA)
        n_plain = len(stored)
        figures.save_figure(fig, tmp_path / "copied.pdf")  # wraps the spy while it saves
        assert backend_pdf.PdfFile.imageObject is spy
    finally:
        backend_pdf.PdfFile.imageObject = original
    assert n_plain == 6 and all(im.base is not None for im in stored[:n_plain])  # views
    copies = stored[n_plain:]
    assert len(copies) == 6 and all(im.base is None for im in copies)
    assert (tmp_path / "copied.pdf").read_bytes() == (tmp_path / "plain.pdf").read_bytes()
    assert backend_pdf.PdfFile.imageObject is original
