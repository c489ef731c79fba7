"""GSF reader (mbesreg.io.gsf) and the shared georeferencing helpers (mbesreg.io.georef)."""

from __future__ import annotations

import struct

import numpy as np
import pyproj
import pytest
from support import real_file

from mbesreg.cube import SPLIT_NAMES, open_cube, write_cube
from mbesreg.io import detect_format, get_reader
from mbesreg.io.georef import (
    beam_offsets_from_twtt,
    check_projected_epsg,
    grid_convergence_scale,
    interp_angle_deg,
    interp_linear,
    lonlat_to_grid,
    offsets_to_grid,
    utm_epsg,
)
from mbesreg.io.gsf import GSFReader

EX1811 = "EX1811_EM302_0059_20181102_212138.gsf"
EX1604 = "EX1604_EM302_0029_20160323_185603.gsf"
EX1604_SHA256 = "94a625b9508bf35289f99426deb9201e4ab5e146eb91dab8c8b1f85b6616ee14"


def read_all(reader, path, chunk_pings=1000):
    blocks = list(reader.read(path, chunk_pings=chunk_pings))
    return (
        np.concatenate([b.xyz for b in blocks]),
        np.concatenate([b.nav for b in blocks]),
        np.concatenate([b.time for b in blocks]),
        np.concatenate([b.ping_in_file for b in blocks]),
        blocks,
    )


def vessel_frame(xyz, nav, epsg):
    """(along, across) of each beam from its ping's position, along the grid heading (m)."""
    lon, lat = pyproj.Transformer.from_crs(epsg, 4326, always_xy=True).transform(
        nav[:, 0], nav[:, 1]
    )
    gamma, _k = grid_convergence_scale(lon, lat, epsg)
    h = np.radians(nav[:, 5] - gamma)[:, None]
    dx = xyz[..., 0] - nav[:, :1]
    dy = xyz[..., 1] - nav[:, 1:2]
    return dx * np.sin(h) + dy * np.cos(h), dx * np.cos(h) - dy * np.sin(h)


# -- georef helpers -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("lon", "lat", "epsg"),
    [
        (-64.597, 17.847, 32620),
        (167.476, 8.712, 32658),
        (-122.377, 37.757, 32610),
        (115.765, -32.154, 32750),
        (-179.99, -10.0, 32701),
        (179.99, 10.0, 32660),
        (5.0, 60.0, 32632),  # Norway exception (zone 31 by longitude)
        (10.0, 78.0, 32633),  # Svalbard exception (zone 32 by longitude)
        (0.0, 0.0, 32631),
    ],
)
def test_utm_epsg_zone_rules(lon, lat, epsg):
    assert utm_epsg(lon, lat) == epsg


def test_utm_epsg_rejects_bad_positions():
    with pytest.raises(ValueError, match="invalid position"):
        utm_epsg(np.nan, 10.0)
    with pytest.raises(ValueError, match="invalid position"):
        utm_epsg(10.0, 91.0)


def test_check_projected_epsg():
    assert check_projected_epsg(32712) == 32712
    with pytest.raises(ValueError, match="not a projected CRS"):
        check_projected_epsg(4326)
    with pytest.raises(ValueError, match="not a known CRS"):
        check_projected_epsg(999999)


@pytest.mark.parametrize(("lon", "lat", "epsg"), [(-64.6, 17.85, 32620), (115.77, -32.15, 32750)])
@pytest.mark.parametrize("heading", [0.0, 137.0, 300.0])
def test_offsets_to_grid_matches_geodesic(lon, lat, epsg, heading):
    """A beam 2.5 km to starboard and 300 m ahead lands where a geodesic puts it (< 5 cm)."""
    along, across = 300.0, 2500.0
    x, y, x0, y0 = offsets_to_grid(
        np.array([lon]), np.array([lat]), np.array([heading]),
        np.array([[along]]), np.array([[across]]), epsg,
    )  # fmt: skip
    az = heading + np.degrees(np.arctan2(across, along))
    lon2, lat2, _ = pyproj.Geod(ellps="WGS84").fwd(lon, lat, az, np.hypot(along, across))
    xe, ye = lonlat_to_grid(lon2, lat2, epsg)
    assert np.hypot(x[0, 0] - xe, y[0, 0] - ye) < 0.05
    # ignoring the meridian convergence would misplace it by metres
    gamma, _k = grid_convergence_scale(lon, lat, epsg)
    assert abs(gamma) > 0.3
    h = np.radians(heading)
    xn = x0[0] + along * np.sin(h) + across * np.cos(h)
    yn = y0[0] + along * np.cos(h) - across * np.sin(h)
    assert np.hypot(xn - xe, yn - ye) > 10.0


def test_offsets_to_grid_nan_position_gives_nan_beams():
    x, y, x0, _y0 = offsets_to_grid(
        np.array([np.nan, 10.0]), np.array([0.0, 50.0]), np.array([0.0, 0.0]),
        np.zeros((2, 3)), np.ones((2, 3)), 32632,
    )  # fmt: skip
    assert np.isnan(x[0]).all()
    assert np.isnan(x0[0])
    assert np.isfinite(x[1]).all()
    assert np.isfinite(y[1]).all()


def test_beam_offsets_from_twtt_roll_and_pitch():
    twtt = np.array([[0.02, 0.02, 0.02]])  # 15 m slant range at 1500 m/s
    angle = np.radians([[-30.0, 0.0, 30.0]])
    along, across, down = beam_offsets_from_twtt(twtt, angle, np.array([1500.0]), [0.0], [0.0])
    np.testing.assert_allclose(across, [[-7.5, 0.0, 7.5]], atol=1e-12)
    np.testing.assert_allclose(down, 15.0 * np.cos(np.radians([[30.0, 0.0, 30.0]])), atol=1e-12)
    np.testing.assert_allclose(along, 0.0, atol=1e-12)
    # rolled 10 deg starboard down: the array's vertical points 10 deg to port
    _al, across, down = beam_offsets_from_twtt(twtt, angle, np.array([1500.0]), [10.0], [0.0])
    np.testing.assert_allclose(np.degrees(np.arctan2(across, down)), [[-40.0, -10.0, 20.0]])
    # bow up 5 deg: the beams look forward
    along, _ac, down = beam_offsets_from_twtt(twtt, angle, np.array([1500.0]), [0.0], [5.0])
    np.testing.assert_allclose(along[0, 1], 15.0 * np.sin(np.radians(5.0)))
    np.testing.assert_allclose(down[0, 1], 15.0 * np.cos(np.radians(5.0)))


def test_interp_linear_extrapolates_only_briefly():
    t_src = np.array([10.0, 11.0, 12.0])
    v = np.array([0.0, 1.0, 4.0])
    out = interp_linear(np.array([9.5, 10.5, 11.5, 12.5, 20.0]), t_src, v, max_extrapolate_s=1.0)
    np.testing.assert_allclose(out[:4], [-0.5, 0.5, 2.5, 5.5])
    assert np.isnan(out[4])
    assert np.isnan(interp_linear(np.array([1.0]), np.array([]), np.array([]))).all()


def test_interp_angle_deg_across_north():
    out = interp_angle_deg(np.array([0.5, 1.5]), np.array([0.0, 1.0, 2.0]), [350.0, 10.0, 30.0])
    np.testing.assert_allclose(out, [0.0, 20.0], atol=1e-9)


# -- GSF on the shared files ----------------------------------------------------------------


@pytest.fixture(scope="module")
def ex1811():
    path = real_file(EX1811)
    reader = GSFReader()
    return (path, reader.info(path), *read_all(reader, path, chunk_pings=20))


@pytest.mark.realdata
def test_gsf_sniff_and_info(ex1811):
    path, info, *_ = ex1811
    assert GSFReader().sniff(path)
    assert detect_format(path) == "gsf"
    assert info.sonar == "Kongsberg EM302"
    assert info.epsg == 32620  # lon -64.6 deg, lat 17.8 deg N
    assert info.n_beams == 432
    assert info.extra["gsf_version"] == "GSF-v03.07"
    assert info.extra["pings"] == 50


@pytest.mark.realdata
def test_gsf_ex1811_shape_values_and_chunks(ex1811):
    _path, _info, xyz, nav, t, ping, blocks = ex1811
    assert xyz.shape == (50, 432, 3)
    assert [b.n_pings for b in blocks] == [20, 20, 10]
    np.testing.assert_array_equal(ping, np.arange(50))
    valid = np.isfinite(xyz[..., 2])
    assert np.isfinite(xyz[valid]).all()
    assert np.isnan(xyz[~valid]).all()
    assert valid.mean() == pytest.approx(20959 / 21600, abs=1e-9)  # 97.03 %: BeamFlags == 0
    z = xyz[..., 2][valid]
    assert -2317.0 < z.min() < -2316.0
    assert -1166.0 < z.max() < -1165.0
    # nav: position in UTM 20N near 17.85 N / 64.6 W, heading 133-144 deg
    assert np.isfinite(nav[:, [0, 1, 3, 4, 5]]).all()
    assert 329_000 < nav[:, 0].min() < nav[:, 0].max() < 333_000
    assert 1_972_000 < nav[:, 1].min() < nav[:, 1].max() < 1_975_000
    assert 132.9 <= nav[:, 5].min()
    assert nav[:, 5].max() <= 143.6
    assert np.all(np.diff(t) > 0)
    assert t[-1] - t[0] == pytest.approx(298.5, abs=0.1)
    assert t[0] == pytest.approx(1541193704.56, abs=0.01)  # 2018-11-02T21:21:44.56Z


@pytest.mark.realdata
def test_gsf_ex1811_beam_geometry(ex1811):
    _path, info, xyz, nav, *_ = ex1811
    along, across = vessel_frame(xyz, nav, info.epsg)
    valid = np.isfinite(xyz[..., 2])
    width = np.nanmax(across, axis=1) - np.nanmin(across, axis=1)
    assert 4400 < width.max() < 4500  # the ~4.4 km swath
    assert 3850 < width.min()
    # beams are ordered port -> starboard
    for i in range(len(xyz)):
        a = across[i][valid[i]]
        assert a[0] < -1000
        assert a[-1] > 1000
        assert (np.diff(a) > 0).mean() > 0.97
    # the EM302 sector: outermost beams 45-56 deg off vertical on both sides, as seen from
    # the soundings themselves (depth below the sea surface, distance from the ping position)
    angle = np.degrees(np.arctan2(np.abs(across), -xyz[..., 2]))
    port = np.nanmax(np.where(across < 0, angle, np.nan))
    stbd = np.nanmax(np.where(across > 0, angle, np.nan))
    assert 45 < port < 56
    assert 45 < stbd < 56
    assert abs(port - stbd) < 3
    # along-track offsets stay within a few hundred metres of the ping
    assert np.nanmax(np.abs(along)) < 200


@pytest.mark.realdata
def test_gsf_ex1811_pings_move_along_heading(ex1811):
    *_, nav, _t, _p, _b = ex1811
    step = np.diff(nav[:, :2], axis=0)
    assert np.median(np.hypot(*step.T)) == pytest.approx(25.4, abs=1.0)  # ~4.1 kn at 6 s
    course = np.degrees(np.arctan2(step[:, 0], step[:, 1])) % 360
    diff = (course - nav[1:, 5] + 180) % 360 - 180
    assert np.median(np.abs(diff)) < 10  # course follows the heading (a few deg of crab)


@pytest.mark.realdata
def test_gsf_ex1604_small_fixture():
    path = real_file(EX1604)
    reader = GSFReader()
    info = reader.info(path)
    xyz, nav, _t, _p, _b = read_all(reader, path)
    assert xyz.shape == (8, 432, 3)
    assert info.epsg == 32658
    valid = np.isfinite(xyz[..., 2])
    assert valid.mean() == pytest.approx(2369 / 3456, abs=1e-9)
    assert np.nanmedian(xyz[..., 2]) == pytest.approx(-4000, abs=150)  # ~4 km deep
    assert -4146 < np.nanmin(xyz[..., 2])
    assert np.nanmax(xyz[..., 2]) < -3860
    # the ship turns from 350 to 54 deg in this file
    assert nav[0, 5] == pytest.approx(349.95)
    assert nav[-1, 5] == pytest.approx(54.45)


@pytest.mark.realdata
def test_gsf_explicit_epsg_reprojects(ex1811):
    path, _info, xyz, *_ = ex1811
    xyz21, *_ = read_all(GSFReader(epsg=32621), path)
    assert GSFReader(epsg=32621).info(path).epsg == 32621
    valid = np.isfinite(xyz[..., 2])
    np.testing.assert_array_equal(np.isfinite(xyz21[..., 2]), valid)
    np.testing.assert_array_equal(xyz21[..., 2][valid], xyz[..., 2][valid])
    lon, lat = pyproj.Transformer.from_crs(32620, 4326, always_xy=True).transform(
        xyz[..., 0][valid], xyz[..., 1][valid]
    )
    x21, y21 = lonlat_to_grid(lon, lat, 32621)
    # same place on the ground (to < 0.5 m: the offsets are scaled per zone)
    assert np.max(np.hypot(x21 - xyz21[..., 0][valid], y21 - xyz21[..., 1][valid])) < 0.5


@pytest.mark.realdata
def test_gsf_truncated_file_reads_complete_pings(ex1811, tmp_path):
    path, _info, xyz, *_ = ex1811
    data = path.read_bytes()
    # find the byte offset of the 31st ping record and cut in the middle of it
    pos, pings = 0, []
    while pos < len(data):
        n, word = struct.unpack_from(">II", data, pos)
        if word & 0x3FFFFF == 2:
            pings.append(pos)
        pos += 8 + n + (4 if word & 0x80000000 else 0)
    cut = pings[30] + 1000
    short = tmp_path / "cut.gsf"
    short.write_bytes(data[:cut])
    with pytest.warns(UserWarning, match=r"truncated GSF file.*byte \d+.*dropped the last 1000"):
        xyz_cut, *_ = read_all(GSFReader(), short)
    assert xyz_cut.shape == (30, 432, 3)
    np.testing.assert_array_equal(xyz_cut, xyz[:30])


@pytest.mark.realdata
def test_gsf_round_trip_through_cube(tmp_path):
    local = real_file(EX1604)
    reader = get_reader("gsf")
    xyz, nav, t, _p, _b = read_all(reader, local)
    cube = write_cube(
        tmp_path / "ex1604.zarr", [local], reader, survey="ex1604",
        split_of_file=lambda _f: "test", progress=False,
    )  # fmt: skip
    again = open_cube(tmp_path / "ex1604.zarr")
    assert again.n_pings == cube.n_pings == 8
    assert again.n_beams == 432
    attrs = again.attrs
    assert attrs["crs"] == "EPSG:32658"
    assert attrs["epsg"] == 32658
    assert attrs["z_convention"] == "elevation_up"
    assert attrs["sonar"].startswith("Kongsberg EM")
    (source,) = attrs["source_files"]
    assert source["name"] == EX1604
    assert source["pings"] == 8
    assert source["sha256"] == EX1604_SHA256
    assert source["extra"]["gsf_version"] == "GSF-v03.06"
    np.testing.assert_array_equal(again.xyz[...], xyz)
    np.testing.assert_array_equal(again.array("nav"), nav)
    np.testing.assert_array_equal(again.array("time"), t)
    assert (again.array("split") == SPLIT_NAMES.index("test")).all()
    assert again.split_ranges() == {"test": (0, 8)}
