"""Kongsberg .all reader (mbesreg.io.kongsberg_all)."""

from __future__ import annotations

import datetime
import struct

import numpy as np
import pyproj
import pytest
from support import read_pings as read_all
from support import real_file

from mbesreg.cube import open_cube, write_cube
from mbesreg.io import ReaderError, detect_format
from mbesreg.io.kongsberg_all import KongsbergAllReader

EM710 = "Investigator_EM710_0000_20200107_035504.all"
EM710_SHA256 = "f4d072a561d0ba7777b539aafe36eff0f28746f01865adfa86141909d8bd36ba"


def datagram_offsets(data: bytes, type_byte: int) -> list[int]:
    out, pos = [], 0
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        if data[pos + 5] == type_byte:
            out.append(pos)
        pos += 4 + n
    return out


@pytest.fixture(scope="module")
def em710():
    path = real_file(EM710)
    reader = KongsbergAllReader()
    return (path, reader.info(path), *read_all(reader, path, chunk_pings=64))


@pytest.mark.realdata
def test_all_sniff_and_info(em710):
    path, info, *_ = em710
    assert KongsbergAllReader().sniff(path)
    assert detect_format(path) == "all"
    assert info.sonar == "Kongsberg EM710"
    assert info.epsg == 32750  # 32.15 S, 115.77 E
    assert info.n_beams == 400
    assert info.extra["pings"] == 158
    assert info.extra["heads_serial"] == [229]
    assert info.extra["position_fixes"] == 7  # the active system's of 14 'P' datagrams
    assert info.extra["datagrams"]["X"] == 158


@pytest.mark.realdata
def test_all_shape_values_and_time(em710):
    *_, xyz, nav, t, blocks = em710
    assert xyz.shape == (158, 400, 3)
    assert [b.n_pings for b in blocks] == [64, 64, 30]
    valid = np.isfinite(xyz[..., 2])
    assert valid.mean() == pytest.approx(1 - 264 / 63200, abs=1e-9)  # 99.58 %: bit 7 clear
    z = xyz[..., 2][valid]
    # 11-15 m below the water line: XYZ88 depth (from the transducer) + 7.52 m transducer
    assert -15.48 < z.min() < -15.46
    assert -10.92 < z.max() < -10.90
    np.testing.assert_allclose(nav[:, 2], -7.53, atol=0.02)  # transducer elevation
    first = datetime.datetime(2020, 1, 7, 3, 55, 3, 989000, tzinfo=datetime.UTC).timestamp()
    assert t[0] == pytest.approx(first, abs=1e-6)
    assert t[-1] - t[0] == pytest.approx(6.913, abs=1e-6)
    assert np.isfinite(nav).all()
    np.testing.assert_allclose(nav[:, 5], 90.68, atol=0.02)  # heading from XYZ88
    # roll/pitch from the motion sensor whose heading matches XYZ88's (-0.64 / -0.67 deg)
    np.testing.assert_allclose(nav[:, 3], -0.65, atol=0.1)
    np.testing.assert_allclose(nav[:, 4], -0.68, atol=0.1)


@pytest.mark.realdata
def test_all_position_decoding(em710):
    *_, nav, _t, _b = em710
    lon, lat = pyproj.Transformer.from_crs(32750, 4326, always_xy=True).transform(
        nav[:, 0], nav[:, 1]
    )
    # P datagram: lat = raw / 2e7 (the GGA inside says 3209.223260 S = -32.1537210 deg)
    np.testing.assert_allclose(lat, -32.153721, atol=2e-6)
    np.testing.assert_allclose(lon, 115.765056, atol=2e-6)
    # the ship was alongside: the reference point moves by centimetres
    assert np.ptp(nav[:, 0]) < 0.05
    assert np.ptp(nav[:, 1]) < 0.05


@pytest.mark.realdata
def test_all_beam_geometry(em710):
    _path, _info, xyz, nav, _t, _b = em710
    h = np.radians(nav[:, 5] - 0.657)[:, None]  # grid heading: UTM 50S convergence 0.657 deg
    dx, dy = xyz[..., 0] - nav[:, :1], xyz[..., 1] - nav[:, 1:2]
    along = dx * np.sin(h) + dy * np.cos(h)
    across = dx * np.cos(h) - dy * np.sin(h)
    # XYZ88 offsets are from the positioning reference point: the transducer is ~10.15 m
    # forward of it; rotated by the heading the beams land there, not 10 m to one side
    assert np.nanmin(along) > 9.85
    assert np.nanmax(along) < 10.25
    # port -> starboard; the starboard side is blocked by the wharf at ~7 m
    assert np.nanmedian(across[:, :50]) < -15
    assert 5 < np.nanmax(across) < 8.5
    mono = np.nanmean([(np.diff(a[np.isfinite(a)]) > 0).mean() for a in across])
    assert mono > 0.8
    depth = -xyz[..., 2]
    angle = np.degrees(np.arctan2(np.abs(across), depth))
    assert np.nanmax(np.where(across < 0, angle, np.nan)) == pytest.approx(59.4, abs=1.0)


@pytest.mark.realdata
def test_all_truncated_file_reads_complete_pings(em710, tmp_path):
    path, _info, xyz, *_ = em710
    data = path.read_bytes()
    xs = datagram_offsets(data, 0x58)
    short = tmp_path / "cut.all"
    short.write_bytes(data[: xs[100] + 5000])
    with pytest.warns(UserWarning, match=r"truncated \.all file.*'X'.*dropped the last 5000"):
        xyz_cut, *_ = read_all(KongsbergAllReader(), short)
    assert xyz_cut.shape == (100, 400, 3)
    # fewer position fixes (the last ones are cut off): same soundings to < 1 cm
    np.testing.assert_allclose(xyz_cut, xyz[:100], rtol=0, atol=0.01)


@pytest.mark.realdata
def test_all_checksum_and_framing_errors(em710, tmp_path):
    path, *_ = em710
    data = bytearray(path.read_bytes())
    xs = datagram_offsets(bytes(data), 0x58)
    bad = tmp_path / "flipped.all"
    flipped = bytearray(data)
    flipped[xs[10] + 100] ^= 0xFF  # a byte inside the 11th XYZ88 datagram
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ReaderError, match=rf"flipped\.all: checksum mismatch .*byte {xs[10]}"):
        read_all(KongsbergAllReader(), bad)
    # without the check the bytes are read as they are
    xyz, *_ = read_all(KongsbergAllReader(verify_checksums=False), bad)
    assert xyz.shape == (158, 400, 3)
    broken = tmp_path / "broken.all"
    wrecked = bytearray(data)
    wrecked[xs[20] + 4] = 0x41  # STX overwritten: the framing is lost
    broken.write_bytes(bytes(wrecked))
    with pytest.raises(ReaderError, match=rf"corrupt datagram at byte {xs[20]}"):
        KongsbergAllReader().info(broken)


@pytest.mark.realdata
def test_all_round_trip_through_cube(em710, tmp_path):
    path, _info, xyz, nav, t, _b = em710
    write_cube(
        tmp_path / "wharf.zarr", [path], KongsbergAllReader(), survey="wharf",
        split_of_file=lambda _f: "val", progress=False,
    )  # fmt: skip
    cube = open_cube(tmp_path / "wharf.zarr")
    assert (cube.n_pings, cube.n_beams) == (158, 400)
    assert cube.attrs["crs"] == "EPSG:32750"
    assert cube.attrs["survey"] == "wharf"
    (src,) = cube.attrs["source_files"]
    assert src["sha256"] == EM710_SHA256
    assert src["sonar"] == "Kongsberg EM710"
    np.testing.assert_array_equal(cube.xyz[...], xyz)
    np.testing.assert_array_equal(cube.array("nav"), nav)
    np.testing.assert_array_equal(cube.array("time"), t)
    assert cube.split_ranges() == {"val": (0, 158)}


DUAL = "EM2040dual_Belgica_0077_20221109_123655.all"


@pytest.mark.realdata
def test_all_dual_head_pings_hold_both_heads():
    path = real_file(DUAL)
    reader = KongsbergAllReader()
    info = reader.info(path)
    # 9 XYZ88 datagrams: heads 2004 and 2031 for counters 59681-59684, 2004 alone for 59685
    assert info.extra["datagrams"]["X"] == 9
    assert info.extra["heads_serial"] == [2004, 2031]
    assert info.extra["pings"] == 5
    assert info.n_beams == 512  # 2 heads x 256 beams
    xyz, nav, t, _b = read_all(reader, path, chunk_pings=2)
    assert xyz.shape == (5, 512, 3)
    valid = np.isfinite(xyz[..., 0])
    np.testing.assert_array_equal(valid[:, :256].sum(axis=1), [256] * 5)
    np.testing.assert_array_equal(valid[:, 256:].sum(axis=1), [256] * 4 + [0])
    np.testing.assert_allclose(np.diff(t), 1.013, atol=1e-3)
    assert np.isfinite(nav).all()
    np.testing.assert_allclose(nav[0, [2, 5]], [-5.501, 311.58], atol=1e-3)
    # head 2004 looks to port, head 2031 to starboard (grid convergence at 3.14 E ~0.1 deg)
    h = np.radians(nav[:, 5])[:, None]
    across = (xyz[..., 0] - nav[:, :1]) * np.cos(h) - (xyz[..., 1] - nav[:, 1:2]) * np.sin(h)
    assert np.nanmin(across[:, :256]) < -19 and np.nanmax(across[:, :256]) < 6
    assert np.nanmin(across[:, 256:]) > -8 and np.nanmax(across[:, 256:]) > 16
    assert -15.5 < np.nanmin(xyz[..., 2]) < np.nanmax(xyz[..., 2]) < -14.9


@pytest.mark.realdata
def test_all_single_head_em2040():
    path = real_file("EM2040_SN213_20160413.all")
    info = KongsbergAllReader().info(path)
    assert (info.n_beams, info.extra["pings"], info.extra["heads_serial"]) == (400, 11, [213])
    xyz, *_ = read_all(KongsbergAllReader(), path)
    assert xyz.shape == (11, 400, 3)
