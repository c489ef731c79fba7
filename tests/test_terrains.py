"""Seafloor presets: each one measured per 100 m x 100 m tile (relief after plane removal,
slope, dominant wavelength), tile independence, determinism; surveys over several."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pandas as pd
import pytest
from support import REAL_MBES, SMALL_SURVEY, TERRAIN_OF_BLOCK

from mbesreg.simulate.presets import (
    PRESETS,
    SandWavesConfig,
    canonical_terrain,
    tile_statistics,
)
from mbesreg.simulate.survey import SimulatorConfig, simulate_survey
from mbesreg.simulate.terrain import ProceduralTerrain, TerrainConfig, load_bag

BOUNDS = (0.0, 600.0, 0.0, 600.0)
#: 100 m tiles, 3 x 3 of them, 150 m apart (each patch 201 x 201 nodes at 0.5 m)
CORNERS = [(100.0 + 150.0 * i, 100.0 + 150.0 * j) for i in range(3) for j in range(3)]


def _terrain(name: str, seed: int = 0, **params):
    if name == "glacial":
        return ProceduralTerrain(TerrainConfig(**params), seed, BOUNDS)
    cfg_cls, cls = PRESETS[name]
    return cls(cfg_cls(**params), seed, BOUNDS)


def _patch(terrain, x0: float, y0: float, size_m: float = 100.0) -> np.ndarray:
    gx0, gy0, res, Z = terrain.grid(x0, x0 + size_m, y0, y0 + size_m)
    a, b = round((x0 - gx0) / res), round((y0 - gy0) / res)
    n = round(size_m / res) + 1
    return Z[a : a + n, b : b + n]


def _tiles(terrain) -> pd.DataFrame:
    res = terrain.config.resolution_m
    return pd.DataFrame([tile_statistics(_patch(terrain, x, y), res) for x, y in CORNERS])


@pytest.fixture(scope="module")
def stats() -> dict[str, pd.DataFrame]:
    return {name: _tiles(_terrain(name)) for name in ("glacial", *PRESETS)}


def test_tile_statistics_of_known_surfaces():
    res = 0.5
    x = np.arange(201) * res
    X, Y = np.meshgrid(x, x, indexing="ij")
    plane = 0.05 * X - 0.02 * Y + 3.0
    s = tile_statistics(plane, res)
    assert s["slope_percent"] == pytest.approx(100 * np.hypot(0.05, 0.02), rel=1e-9)
    assert s["relief_std_m"] < 1e-9 and s["rms_slope"] < 1e-9
    # a 25 m sinusoid, 2 m crest to trough, crests along y (wave vector east: azimuth 90),
    # symmetric about the tile's centre (so the plane fit removes nothing of it)
    wave = 1.0 * np.cos(2 * np.pi * (X - 50.0) / 25.0)
    s = tile_statistics(wave, res)
    assert s["dominant_wavelength_m"] == pytest.approx(25.0, rel=0.01)
    assert s["dominant_azimuth_deg"] == pytest.approx(90.0, abs=1e-6)
    assert s["relief_std_m"] == pytest.approx(1 / np.sqrt(2), rel=0.02)
    assert s["rms_slope"] == pytest.approx(2 * np.pi / 25.0 / np.sqrt(2), rel=0.02)
    assert s["anisotropy"] > 0.999 and s["gradient_azimuth_deg"] == pytest.approx(90, abs=0.1)
    assert s["short_relief_std_m"] < 0.01  # nothing under 10 m


def test_glacial_is_the_seafloor_it_always_was():
    # the glacial floor's first tile (seed 0) as the simulator made it before the presets
    # shared its code (to float32 precision: the simulated files stay byte-identical)
    t = ProceduralTerrain(TerrainConfig(), 0, (-300.0, 1700.0, -500.0, 1800.0))
    Z = t._tile(0, 0).astype(np.float64)
    assert Z.shape == (513, 513)
    assert Z.mean() == pytest.approx(-838.6006971642149, abs=1e-4)
    assert Z.std() == pytest.approx(5.466537270772903, abs=1e-4)
    nodes = [Z[0, 0], Z[100, 300], Z[400, 50], Z[512, 512]]
    assert nodes == pytest.approx([-847.59998, -836.51727, -841.69244, -834.96893], abs=1e-3)


def test_glacial(stats):
    s = stats["glacial"]
    # the Dotson-like floor: metres of relief, a 6 % regional slope plus the landforms'
    assert 1.0 < s["relief_std_m"].median() < 3.0
    assert 3.0 < s["slope_percent"].median() < 13.0
    assert 0.1 < s["rms_slope"].median() < 0.4


def test_sediment_plain(stats):
    s, g = stats["sediment_plain"], stats["glacial"]
    # a plain: well under 2 m of relief in every tile, a gentle slope, far smoother than glacial
    assert s["relief_range_m"].max() < 2.0
    assert s["relief_std_m"].max() < 0.3
    assert s["slope_percent"].max() < 1.5
    assert s["rms_slope"].median() < 0.1 * g["rms_slope"].median()


def test_sediment_plain_mounds_are_sparse_and_small():
    t = _terrain("sediment_plain")
    m = t._mounds
    x0, x1, y0, y1 = t.bounds
    area_km2 = (x1 - x0) * (y1 - y0) / 1e6
    assert len(m.xy) == pytest.approx(15.0 * area_km2, rel=0.5)  # 15 per km2
    assert 0.3 <= m.h.min() and m.h.max() <= 1.2


def test_sand_waves(stats):
    s = stats["sand_waves"]
    # 30 m crests (the periodogram of a 100 m tile resolves it to within ~10 %)
    assert s["dominant_wavelength_m"].between(24.0, 36.0).all()
    assert s["relief_range_m"].between(0.5, 4.0).all()  # 1.5 m crest to trough
    # nearly one-dimensional, crests along 150 deg: gradients along 60 deg
    assert s["anisotropy"].min() > 0.95
    assert (abs(s["gradient_azimuth_deg"] - 60.0) < 15.0).all()
    # the crest direction drifts slowly: by a degree or more over the area, not more than
    # a few degrees between neighbouring tiles
    az = s["gradient_azimuth_deg"].to_numpy().reshape(3, 3)
    assert az.max() - az.min() > 1.0
    assert np.abs(np.diff(az, axis=0)).max() < 8.0 and np.abs(np.diff(az, axis=1)).max() < 8.0


@pytest.mark.parametrize(("wavelength_m", "height_m"), [(12.0, 0.6), (55.0, 3.5)])
def test_sand_wave_wavelength_and_height_follow_their_parameters(wavelength_m, height_m):
    t = _terrain("sand_waves", wavelength_m=wavelength_m, height_m=height_m,
                 height_variation=0.0, roughness_amplitude_m=0.0)  # fmt: skip
    s = _tiles(t)
    assert (abs(s["dominant_wavelength_m"] / wavelength_m - 1.0) < 0.2).all()
    # crest to trough: the 0.5-99.5 percentile range of one tile
    assert (abs(s["relief_range_m"] / height_m - 1.0) < 0.2).all()


def test_rocky(stats):
    s, g = stats["rocky"], stats["glacial"]
    # rough at every scale: steeper small-scale slopes, far more relief under 10 m
    assert s["relief_std_m"].median() > 1.0
    assert s["rms_slope"].median() > 2.0 * g["rms_slope"].median()
    assert s["short_relief_std_m"].median() > 3.0 * g["short_relief_std_m"].median()
    assert s["anisotropy"].median() < 0.4  # no preferred direction


def test_canyon(stats):
    s = stats["canyon"]
    # a steep regional slope (12 %) with channel walls on top
    assert s["slope_percent"].median() > 8.0
    assert s["relief_range_m"].max() > 15.0  # a channel tens of metres deep
    # the incisions run down the slope (towards 200 deg): relief varies across them
    assert s["anisotropy"].median() > 0.5
    assert (abs(s["gradient_azimuth_deg"] - 110.0) < 30.0).mean() > 0.6


def test_bag_surface_statistics():
    bag = REAL_MBES / "NAVO_JD211_2m_UTM.bag"
    if not bag.is_file():
        pytest.skip(f"real BAG file not found: {bag}")
    t = load_bag(bag)
    finite = np.isfinite(t.Z)
    rows = []
    n = 51  # 100 m tiles of 2 m cells
    for i in range(0, t.Z.shape[0] - n, n):
        for j in range(0, t.Z.shape[1] - n, n):
            if finite[i : i + n, j : j + n].all():
                rows.append(tile_statistics(t.Z[i : i + n, j : j + n], t.resolution_m))
    s = pd.DataFrame(rows)
    assert len(s) > 50
    # a flat 52 m deep bay: centimetres of relief, almost no slope
    assert s["relief_std_m"].median() < 0.1
    assert s["slope_percent"].median() < 0.5


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_are_deterministic_and_tiles_agree(name):
    a, b = _terrain(name), _terrain(name)
    assert np.array_equal(a._tile(0, 0), b._tile(0, 0))
    assert not np.allclose(a._tile(0, 0), _terrain(name, seed=1)._tile(0, 0))
    assert np.array_equal(a._tile(0, 0)[-1], a._tile(1, 0)[0])  # shared edge, exactly
    assert np.array_equal(a._tile(0, 0)[:, -1], a._tile(0, 1)[:, 0])


def test_terrain_names():
    assert canonical_terrain("procedural") == "glacial"
    assert canonical_terrain("rocky") == "rocky"
    with pytest.raises(ValueError, match="unknown terrain 'lava'"):
        canonical_terrain("lava")
    with pytest.raises(ValueError, match=r"simulator\.blocks\.test-x\.terrain: unknown"):
        SimulatorConfig.from_dict({"blocks": {"test-x": {"n_pings": 10, "terrain": "lava"}}})
    with pytest.raises(ValueError, match=r"unknown split 'tset' in block 'tset-x'"):
        SimulatorConfig.from_dict({"blocks": {"tset-x": {"n_pings": 10}}})
    with pytest.raises(ValueError, match=r"simulator\.blocks\.test-x\.vehicle: sped"):
        SimulatorConfig.from_dict({"blocks": {"test-x": {"n_pings": 10, "vehicle": {"sped": 1}}}})
    assert SandWavesConfig().wavelength_m == 30.0


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_a_labelled_block_changes_no_other_block(small_survey, tmp_path):
    cfg = json.loads(json.dumps(SMALL_SURVEY))
    cfg["blocks"]["test-plain"] = {"n_pings": 100, "origin_m": [400.0, 1500.0],
                                   "terrain": "sediment_plain"}  # fmt: skip
    desc = simulate_survey(cfg, tmp_path / "raw", progress=False)
    before, after = _digest(small_survey.raw), _digest(tmp_path / "raw")
    files = [f["name"] for f in desc["files"]]
    assert [f["block"] for f in desc["files"]] == ["train", "test", "test-plain"]
    assert [f["terrain"] for f in desc["files"]] == ["glacial", "glacial", "sediment_plain"]
    for name in files[:2]:  # train and test: the same bytes as without the new block
        assert after[name] == before[name], name
    assert desc["splits"] == {"train": 120, "test": 360}
    assert [b["name"] for b in desc["blocks"]] == ["train", "test", "test-plain"]


def test_block_transit_and_vehicle_overrides(tmp_path):
    cfg = {
        "seed": 2,
        "sonar": {"n_beams": 16},
        "blocks": {
            "test": {"n_pings": 50, "origin_m": [0.0, 0.0]},
            "test-low": {"n_pings": 50, "origin_m": [500.0, 0.0], "transit_s": 42.0,
                         "terrain": "sediment_plain", "vehicle": {"altitude_m": 40.0}},
        },
    }  # fmt: skip
    desc = simulate_survey(cfg, tmp_path / "raw", progress=False)
    navs = [pd.read_csv(tmp_path / "raw" / f["name"].replace(".xyz.gz", ".nav.csv"))
            for f in desc["files"]]  # fmt: skip
    assert navs[1]["time"].iloc[0] - navs[0]["time"].iloc[-1] == pytest.approx(42.0)
    # terrain following at the block's own altitude over a flat plain, ~850 m deep
    assert navs[0]["z"].median() == pytest.approx(-750.0, abs=30.0)
    assert navs[1]["z"].median() == pytest.approx(-850.0 + 40.0, abs=5.0)


def test_terrain_survey_files_and_submaps(terrain_survey):
    desc = json.loads((terrain_survey.raw / "survey.json").read_text())
    assert {f["block"]: f["terrain"] for f in desc["files"]} == TERRAIN_OF_BLOCK
    m = pd.read_parquet(terrain_survey.submaps / "manifest.parquet")
    assert m.groupby("block").size().to_dict() == dict.fromkeys(TERRAIN_OF_BLOCK, 4)
    assert m["split"].eq("test").all()
    assert m["index_in_split"].tolist() == list(range(16))
    for block, rows in m.groupby("block"):
        assert rows["terrain"].eq(TERRAIN_OF_BLOCK[block]).all()
        # no submap straddles two blocks: each lies within its block's one file
        assert (rows["file_start"] == rows["file_end"]).all()
        assert rows["file_start"].nunique() == 1
