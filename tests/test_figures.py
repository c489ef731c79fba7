"""The figures (mbesreg.figures) on a synthetic pair and cube; the plot styles and the
significance matrices (mbesreg.significance). The summary figures: test_figures_summary.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import zarr
from matplotlib.figure import Figure
from support import assert_written_twice_identically

from mbesreg import figures
from mbesreg.cube import write_cube
from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z
from mbesreg.io.base import FileInfo, PingBlock, Reader
from mbesreg.plotstyle import KNOWN_STYLES, effective_overlap_label, method_styles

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
    assert_written_twice_identically(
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
    assert_written_twice_identically(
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
    assert_written_twice_identically(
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
