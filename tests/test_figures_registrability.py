"""The recall-against-registrability figure (mbesreg.figures.registrability) on hand cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from support import assert_written_twice_identically

from mbesreg import figures
from mbesreg.figures.registrability import RECALL_BY_BIN_COLUMNS, bin_index

#: Registrability of nine pairs: one without relief, one NaN, seven spread over 3 decades.
REG = [0.0, 1e-4, 2e-4, 4e-4, 8e-4, 1e-3, 1e-2, 1e-1, np.nan]
IDS = [f"test-0.6-{i:05d}" for i in range(len(REG))]


def _pairs() -> pd.DataFrame:
    return pd.DataFrame({"pair_id": IDS, "registrability": REG})


def _metrics() -> pd.DataFrame:
    T, F = True, False
    rows = {  # method: (success, recalled) of pairs 0..8
        "gicp": ([T] * 5 + [F] + [T] * 3, [T, T, F, T, T, T, F, T, T]),
        "gt": ([T] * 9, [T] * 9),
    }
    out = [
        pd.DataFrame({"method": m, "split": "test", "pair_id": IDS, "success": s, "recalled": r})
        for m, (s, r) in rows.items()
    ]
    # a method scored on one pair only (of bin 0)
    out.append(pd.DataFrame({"method": ["lonely"], "split": "test", "pair_id": [IDS[1]],
                             "success": [True], "recalled": [False]}))  # fmt: skip
    return pd.concat(out, ignore_index=True)


def test_quantile_bins_by_hand():
    bins = figures.registrability_bins(REG, n_bins=2)
    # the 7 positive values; quantiles 0, 0.5, 1: 1e-4, 8e-4 (the median), 1e-1
    np.testing.assert_allclose(bins.edges, [1e-4, 8e-4, 1e-1])
    np.testing.assert_array_equal(bins.n_pairs, [3, 4])  # [1e-4, 8e-4) and [8e-4, 1e-1]
    np.testing.assert_allclose(bins.median, [2e-4, 5.5e-3])
    assert bins.n_unbinned == 2  # 0 and NaN
    np.testing.assert_array_equal(
        bin_index(np.array([*REG, 1.0, 5e-5]), bins.edges), [-1, 0, 0, 0, 1, 1, 1, 1, -1, -1, -1]
    )
    # tied values merge edges: fewer bins
    tied = figures.registrability_bins([1.0, 1.0, 1.0, 1.0, 2.0], n_bins=4)
    np.testing.assert_allclose(tied.edges, [1.0, 2.0])
    np.testing.assert_array_equal(tied.n_pairs, [5])
    single = figures.registrability_bins([3.0, 3.0], n_bins=3)
    np.testing.assert_array_equal(single.n_pairs, [2])
    empty = figures.registrability_bins([0.0, np.nan])
    assert (empty.n_bins, empty.n_unbinned) == (0, 2)
    with pytest.raises(ValueError, match="n_bins"):
        figures.registrability_bins(REG, n_bins=0)


def test_recall_per_bin_by_hand():
    bins, table = figures.recall_by_registrability(_metrics(), _pairs(), n_bins=2)
    assert bins.n_bins == 2
    assert list(table.columns) == list(RECALL_BY_BIN_COLUMNS)
    assert table[["method", "bin"]].values.tolist() == [
        ["gicp", 0], ["gicp", 1], ["gt", 0], ["gt", 1], ["lonely", 0], ["lonely", 1]
    ]  # fmt: skip
    gicp = table[table["method"] == "gicp"]
    # bin 0 (pairs 1-3): recalled 1 and 3 -> 2 of 3; bin 1 (pairs 4-7): 4 recalled, 5 not
    # successful, 6 not recalled, 7 recalled -> 2 of 4
    assert gicp["n_pairs"].tolist() == [3, 4]
    assert gicp["n_recalled"].tolist() == [2, 2]
    np.testing.assert_allclose(gicp["recall"], [2 / 3, 0.5])
    # Wilson 95 %: 2 of 3 -> [0.2077, 0.9385], 2 of 4 -> [0.1500, 0.8500]
    np.testing.assert_allclose(gicp["recall_ci_low"], [0.2077, 0.1500], atol=1e-4)
    np.testing.assert_allclose(gicp["recall_ci_high"], [0.9385, 0.8500], atol=1e-4)
    np.testing.assert_allclose(gicp["registrability_median"], [2e-4, 5.5e-3])
    np.testing.assert_allclose(gicp["registrability_low"], [1e-4, 8e-4])
    gt = table[table["method"] == "gt"]
    np.testing.assert_allclose(gt["recall"], [1.0, 1.0])
    lonely = table[table["method"] == "lonely"]
    assert lonely["n_pairs"].tolist() == [1, 0]
    assert lonely["recall"].iloc[0] == 0.0 and np.isnan(lonely["recall"].iloc[1])
    assert np.isnan(lonely["recall_ci_low"].iloc[1])
    # a method order restricts and orders the rows
    _, sub = figures.recall_by_registrability(_metrics(), _pairs(), n_bins=2, methods=["gt"])
    assert sub["method"].tolist() == ["gt", "gt"]
    with pytest.raises(ValueError, match="not in the pairs"):
        figures.recall_by_registrability(_metrics(), _pairs().iloc[1:], n_bins=2)
    with pytest.raises(ValueError, match="appears twice"):
        figures.recall_by_registrability(_metrics(), pd.concat([_pairs(), _pairs()]))


def test_registrability_figure_panels():
    fig = figures.plot_registrability(_metrics(), _pairs(), n_bins=2, adapters={"lonely": "fcgf"})
    axes = [ax for ax in fig.axes if ax.get_lines()]
    assert [ax.get_title() for ax in axes] == ["Local (ICP, GICP)", "Learned"]
    assert all(ax.get_xscale() == "log" for ax in axes)
    labels = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert labels == ["GICP", "GT"]
    line = next(ln for ln in axes[0].get_lines() if ln.get_label() == "GICP")
    np.testing.assert_allclose(line.get_ydata(), [200 / 3, 50])
    # offset sideways by a factor 10^((k - 1/2) / 2 * 0.4 * spacing), spacing the bins'
    # log10 distance, GICP first of the panel's two lines
    spacing = np.log10(5.5e-3 / 2e-4)
    np.testing.assert_allclose(line.get_xdata(), np.array([2e-4, 5.5e-3]) * 10 ** (-0.1 * spacing))
    assert fig.get_suptitle().endswith("\n2 pairs without a positive registrability not shown")
    assert "test split, 9 pairs" in fig.get_suptitle()


def _write_inputs(tmp_path):
    pairs = _pairs()
    paths = []
    for k, part in enumerate((pairs.iloc[:4], pairs.iloc[4:])):  # two levels' files
        p = tmp_path / f"pairs{k}.parquet"
        part.assign(split="test").to_parquet(p, index=False)
        paths.append(p)
    metrics = {}
    for m, df in _metrics().groupby("method", sort=False):
        p = tmp_path / f"{m}.parquet"
        val = df.assign(split="val", pair_id="val-0.6-" + df["pair_id"])  # other split: left out
        pd.concat([df, val]).drop(columns="method").to_parquet(p, index=False)
        metrics[m] = p
    return metrics, paths


def test_registrability_figure_from_files(tmp_path):
    metrics, pairs = _write_inputs(tmp_path)
    m, p = figures.read_registrability_inputs(metrics, pairs, "test")
    assert len(p) == 9 and set(m["split"]) == {"test"}
    assert m["method"].tolist()[:9] == ["gicp"] * 9
    assert_written_twice_identically(
        lambda png, pdf: figures.write_registrability_figure(
            metrics, pairs, png, pdf, split="test", n_bins=2
        ),
        tmp_path,
        min_png=10_000,
    )


def test_registrability_inputs_name_the_bad_file(tmp_path):
    metrics, pairs = _write_inputs(tmp_path)
    bad = tmp_path / "bad_pairs.parquet"
    _pairs().drop(columns="registrability").to_parquet(bad, index=False)
    with pytest.raises(ValueError, match=r"bad_pairs\.parquet: no column registrability"):
        figures.read_registrability_inputs(metrics, [bad], "test")
    bad_m = tmp_path / "bad_metrics.parquet"
    pd.read_parquet(metrics["gicp"]).drop(columns="recalled").to_parquet(bad_m, index=False)
    with pytest.raises(ValueError, match=r"bad_metrics\.parquet: no column recalled"):
        figures.read_registrability_inputs({"gicp": bad_m}, pairs, "test")
    with pytest.raises(ValueError, match=r"gicp\.parquet: pairs \['test-0\.6-00004'"):
        figures.read_registrability_inputs(metrics, pairs[:1], "test")
