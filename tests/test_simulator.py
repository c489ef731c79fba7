"""The survey simulator: determinism, sonar geometry, fill rate, terrain relief."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pandas as pd
import pytest
from support import REAL_MBES, SMALL_SURVEY

from mbesreg.cube import open_cube
from mbesreg.simulate.noise import fbm, gradient_noise
from mbesreg.simulate.sonar import SonarConfig, beam_angles_deg, body_to_world
from mbesreg.simulate.survey import SimulatorConfig, simulate_survey
from mbesreg.simulate.terrain import GridTerrain, ProceduralTerrain, TerrainConfig, load_bag
from mbesreg.simulate.vehicle import BlockPlan, lawnmower
from mbesreg.submaps import open_submaps


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.mark.slow
def test_simulation_is_byte_identical_for_the_same_seed(small_survey, tmp_path):
    again = tmp_path / "raw"
    simulate_survey(SMALL_SURVEY, again, progress=False)
    assert _digest(again) == _digest(small_survey.raw)


def test_a_different_seed_gives_a_different_survey(small_survey, tmp_path):
    cfg = {"seed": 4, "blocks": {"test": {"n_pings": 120, "origin_m": [0, 1500]}}}
    simulate_survey(cfg, tmp_path / "raw", progress=False)
    a = pd.read_csv(next(small_survey.raw.glob("*0013*.xyz.gz")), sep="\t", nrows=500)
    b = pd.read_csv(next((tmp_path / "raw").glob("*.xyz.gz")), sep="\t", nrows=500)
    assert not np.allclose(a["Z"].to_numpy()[:100], b["Z"].to_numpy()[:100])


def test_survey_description_lists_files_and_splits(small_survey):
    desc = json.loads((small_survey.raw / "survey.json").read_text())
    assert [f["split"] for f in desc["files"]] == ["train", "test"]
    assert [f["file_id"] for f in desc["files"]] == [12, 13]
    assert sum(f["pings"] for f in desc["files"]) == 120 + 260
    assert desc["epsg"] == 32712 and desc["n_beams"] == 400
    for f in desc["files"]:
        assert (small_survey.raw / f["name"]).is_file()
        assert (small_survey.raw / f["name"].replace(".xyz.gz", ".nav.csv")).is_file()


def test_swath_width_fill_rate_and_altitude(small_survey):
    cube = open_cube(small_survey.cube)
    xyz = cube.xyz[...]
    nav = cube.array("nav")
    valid = np.isfinite(xyz[..., 2])
    # 84-92 % of beams filled, as in the real mission; more missing at the outer beams
    assert 0.84 <= valid.mean() <= 0.92
    assert valid[:, 190:210].mean() > valid[:, :20].mean() + 0.2
    # ~100 m altitude: vehicle z minus the nadir soundings
    nadir = np.nanmedian(xyz[:, 195:205, 2], axis=1)
    altitude = nav[:, 2] - nadir
    assert 90 < np.median(altitude) < 110
    # swath width ~ 2 x altitude x tan 60 deg (flat-seafloor geometry): per ping, from the
    # outermost beams with a sounding on each side, scaled to their nominal angles
    angles = np.radians(beam_angles_deg(SonarConfig()))
    first = np.argmax(valid, axis=1)
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    rows = np.arange(len(xyz))
    width = np.linalg.norm(xyz[rows, last, :2] - xyz[rows, first, :2], axis=1)
    expected = altitude * (np.tan(-angles[first]) + np.tan(angles[last]))
    ratio = np.median(width / expected)
    assert 0.85 < ratio < 1.15, ratio
    full = 2 * np.median(altitude) * np.tan(np.radians(60.0))
    assert 0.8 * full < np.median(width) < 1.15 * full


def test_beams_point_starboard_for_positive_angles():
    R = body_to_world(np.array([0.0]), np.array([0.0]), np.array([0.0]))[0]  # heading north
    theta = np.radians(30.0)
    d = R @ np.array([0.0, -np.sin(theta), -np.cos(theta)])
    assert d[0] > 0.49 and d[2] < -0.86  # starboard of a north-going vehicle is east
    a = beam_angles_deg(SonarConfig())
    assert a.shape == (400,) and a[0] == -60.0 and a[-1] == 60.0
    assert np.allclose(np.diff(a), 120.0 / 399)


def test_submap_relief_is_in_the_real_range(small_survey):
    store = open_submaps(small_survey.submaps)
    # 10-60 m of relief inside a submap footprint, as in the real data (robust to the rare
    # spikes the sonar model adds: the 0.5-99.5 percentile range)
    relief = [
        np.subtract(*np.percentile(store.points(k)[:, 2], [99.5, 0.5])) for k in range(len(store))
    ]
    assert 10.0 <= np.median(relief) <= 60.0
    depth = -np.array([store.origin(k)[2] for k in range(len(store))])
    assert np.all((depth > 750) & (depth < 950))


def test_lawnmower_lines_alternate_and_turn():
    plan = BlockPlan("test", 1000, (0.0, 0.0), 90.0, 400.0, 200.0)
    turn = np.pi * 100.0
    s = np.array([0.0, 200.0, 400.0 + turn / 2, 400.0 + turn + 200.0])
    x, y, h, line, in_turn = lawnmower(s, plan)
    assert np.allclose(x[:2], [0.0, 200.0]) and np.allclose(y[:2], 0.0)
    assert line.tolist() == [0, 0, 0, 1] and in_turn.tolist() == [False, False, True, False]
    # mid-turn: 100 m past the end of the line, half-way to the next line (to starboard)
    assert np.isclose(x[2], 500.0) and np.isclose(y[2], -100.0)
    # second line runs back west, 200 m to starboard (south) of the first
    assert np.isclose(x[3], 200.0) and np.isclose(y[3], -200.0)
    assert np.isclose(np.cos(h[3]), -1.0)


def test_noise_is_deterministic_and_tile_independent():
    x = np.linspace(-50, 50, 101)
    y = np.linspace(10, 20, 101)
    a = gradient_noise(x, y, 7)
    assert np.array_equal(a, gradient_noise(x, y, 7))
    assert not np.allclose(a, gradient_noise(x, y, 8))
    assert np.all(np.abs(a) < 1.0)
    f = fbm(x, y, 1, wavelength_max_m=100, wavelength_min_m=2)
    assert 0.05 < f.std() < 1.0
    terrain = ProceduralTerrain(TerrainConfig(), 0, (0, 600, 0, 600))
    t0 = terrain._tile(0, 0)
    t1 = terrain._tile(1, 0)
    assert np.array_equal(t0[-1], t1[0])  # neighbouring tiles share their edge exactly


def test_grid_terrain_no_data_is_not_surveyable():
    Z = np.full((50, 40), -50.0)
    Z[25:, :] = np.nan
    t = GridTerrain(Z, 2.0)
    h = t.height(np.array([10.0, 70.0]), np.array([10.0, 10.0]))
    assert h[0] == pytest.approx(-50.0) and np.isnan(h[1])


def test_bag_terrain_is_read(tmp_path):
    bag = REAL_MBES / "NAVO_JD211_2m_UTM.bag"
    if not bag.is_file():
        pytest.skip(f"real BAG file not found: {bag}")
    t = load_bag(bag)
    assert t.resolution_m == 2.0
    assert t.Z.shape == (1707, 1478) or t.Z.shape == (1478, 1707)
    finite = np.isfinite(t.Z)
    assert 0.40 < finite.mean() < 0.50  # 46 % of the cells hold data
    assert -53.0 < np.nanmin(t.Z) and np.nanmax(t.Z) < -50.9


def test_simulating_over_a_bag(tmp_path):
    bag = REAL_MBES / "NAVO_JD211_2m_UTM.bag"
    if not bag.is_file():
        pytest.skip(f"real BAG file not found: {bag}")
    t = load_bag(bag)
    ii, jj = np.nonzero(np.isfinite(t.Z))
    # start the line in the middle of the surveyed part of the grid
    x0, y0 = float(np.median(ii)) * 2.0, float(np.median(jj)) * 2.0
    cfg = {
        "seed": 1,
        "terrain": "bag",
        "bag_path": str(bag),
        "vehicle": {"altitude_m": 20.0},
        "blocks": {"test": {"n_pings": 30, "origin_m": [x0 - 20, y0], "line_length_m": 300}},
    }
    desc = simulate_survey(cfg, tmp_path / "raw", progress=False)
    df = pd.read_csv(tmp_path / "raw" / desc["files"][0]["name"], sep="\t")
    assert len(df) > 1000
    assert 50.9 < df["Z"].median() < 53.5  # depth (positive down) of the BAG surface


def test_unknown_simulator_keys_are_rejected():
    with pytest.raises(ValueError, match=r"unknown keys in simulator\.vehicle: sped"):
        SimulatorConfig.from_dict({"vehicle": {"sped": 2.0}})
    with pytest.raises(ValueError, match="unknown split 'tst'"):
        SimulatorConfig.from_dict({"blocks": {"tst": {"n_pings": 10}}})
