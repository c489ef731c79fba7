"""XTF reader with the R2Sonic BTH0 decoder (mbesreg.io.xtf)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from support import REAL_MBES, real_file
from support import read_pings as read_all

from mbesreg.cube import open_cube, write_cube
from mbesreg.io import detect_format
from mbesreg.io.xtf import XTFReader, decode_bth0

R2SONIC = "R2Sonic2026_150708_0001.xtf"
R2SONIC_SHA256 = "c23b1398e11df03ec31e73bf9e4114418b6277ce5b8ae669315b221342b1974b"


# -- the BTH0 decoder on a packet built here ---------------------------------------------


def _section(name: bytes, body: bytes) -> bytes:
    body += b"\0" * (-len(body) % 4)
    return struct.pack(">2sH", name, 4 + len(body)) + body


def make_bth0(ranges, steps, first, a_scale, r_scale, quality_nibbles, *, angles="A2"):
    n = len(ranges)
    h0 = struct.pack(">12s12sIII", b"2026", b"100996-2026", 1_436_399_535, 920_431_100, 7)
    h0 += struct.pack(">9f", 0.052, 1515.0, 400e3, 206.0, 3.5e-5, 0.017, 0.0087, 0.0, 0.0)
    h0 += struct.pack(">Hh", 30000, 0) + struct.pack(">7f", *([0.0] * 7))
    h0 += struct.pack(">IHH", 0, 0, n)
    body = _section(b"H0", h0)
    body += _section(b"R0", struct.pack(">f", r_scale) + struct.pack(f">{n}H", *ranges))
    if angles == "A2":
        a2 = struct.pack(">2f6f", first, a_scale, *([0.0] * 6)) + struct.pack(f">{n}H", *steps)
        body += _section(b"A2", a2)
    else:
        body += _section(b"A0", struct.pack(">2f6f", first, -first, *([0.0] * 6)))
    words = []
    for i in range(0, n, 8):
        chunk = [*quality_nibbles[i : i + 8], *([0] * 8)][:8]
        words.append(sum(q << (28 - 4 * k) for k, q in enumerate(chunk)))
    body += _section(b"Q0", struct.pack(f">{len(words)}I", *words))
    return b"BTH0" + struct.pack(">II", 12 + len(body), 0) + body


def test_decode_bth0_layout():
    ranges = [1000, 0, 2000, 1500, 1234, 999, 1, 65535, 42]
    steps = [100, 200, 300, 400, 500, 600, 700, 800, 900]
    quality = [0xB, 0x7, 0x3, 0x0, 0x8, 0x4, 0xF, 0xB, 0xC]
    pk = make_bth0(ranges, steps, -1.0, 1e-3, 2e-5, quality)
    ping = decode_bth0(b"pad" + pk, 3)
    assert ping.model == "2026"
    assert ping.serial == "100996-2026"
    assert ping.time_s == pytest.approx(1_436_399_535.9204311, abs=1e-6)
    assert ping.ping_number == 7
    assert ping.sound_speed_mps == pytest.approx(1515.0)
    assert ping.frequency_hz == pytest.approx(400e3)
    expected_twtt = np.array(ranges, float) * np.float32(2e-5)
    np.testing.assert_allclose(ping.twtt_s[[0, 2, 3, 7]], expected_twtt[[0, 2, 3, 7]])
    assert np.isnan(ping.twtt_s[1])  # range 0: no detection
    # angle[n] = first + (step[0] + ... + step[n]) * scale
    np.testing.assert_allclose(ping.angle_rad, -1.0 + np.cumsum(steps) * np.float32(1e-3))
    np.testing.assert_array_equal(ping.quality, quality)


def test_decode_bth0_equi_angle_and_errors():
    pk = make_bth0([10] * 5, [0] * 5, -1.2, 0.0, 1e-5, [0xB] * 5, angles="A0")
    ping = decode_bth0(pk)
    np.testing.assert_allclose(ping.angle_rad, np.linspace(-1.2, 1.2, 5), rtol=1e-6)
    with pytest.raises(ValueError, match="BTH0"):
        decode_bth0(b"XXXX" + pk[4:])
    with pytest.raises(ValueError, match="does not fit"):
        decode_bth0(pk[:-8])


# -- the shared R2Sonic file ------------------------------------------------------------


@pytest.fixture(scope="module")
def r2sonic():
    path = real_file(R2SONIC)
    reader = XTFReader()
    return (path, reader, reader.info(path), *read_all(reader, path, chunk_pings=400))


@pytest.mark.realdata
def test_xtf_sniff_and_info(r2sonic):
    path, _reader, info, *_ = r2sonic
    assert XTFReader().sniff(path)
    assert detect_format(path) == "xtf"
    assert info.sonar == "R2Sonic 2026"
    assert info.epsg == 32610  # San Francisco Bay, 122.4 W
    assert info.n_beams == 256
    assert info.extra["pings"] == 923
    assert info.extra["recording_program"] == "QINSy 223"
    assert info.extra["frequency_hz"] == pytest.approx(400e3)
    assert info.extra["head_offsets_not_applied"]["roll_deg"] == pytest.approx(1.77)


@pytest.mark.realdata
def test_xtf_shape_depths_and_time(r2sonic):
    *_, xyz, nav, t, blocks = r2sonic
    assert xyz.shape == (923, 256, 3)
    assert [b.n_pings for b in blocks] == [400, 400, 123]
    assert np.isfinite(xyz).all()  # every beam has a detection in this file
    z = xyz[..., 2]
    assert -11.5 < z.min() < -11.3  # 8-12 m deep
    assert -8.3 < z.max() < -8.2
    assert t[-1] - t[0] == pytest.approx(48.10, abs=0.01)
    assert np.diff(t) == pytest.approx(0.0522, abs=0.0005)  # 19.2 Hz pings
    assert t[0] == pytest.approx(1436399535.920, abs=0.001)  # 2015-07-08T23:52:15.92Z
    assert np.isfinite(nav[:, [0, 1, 3, 4, 5]]).all()
    assert 242 < nav[:, 5].min() < nav[:, 5].max() < 275
    assert np.abs(nav[:, 3]).max() == pytest.approx(4.19, abs=0.05)  # roll up to ~4 deg


@pytest.mark.realdata
def test_xtf_navigation_is_interpolated_to_ping_time(r2sonic):
    _path, reader, _info, _xyz, nav, *_ = r2sonic
    scan = reader._scan(REAL_MBES / R2SONIC)
    # type-107 fixes every 40 ms: pyxtf's "Microsecond" field counts 0.1 ms
    assert np.median(np.diff(scan.nav[:, 0])) == pytest.approx(0.040, abs=1e-4)
    step = np.hypot(*np.diff(nav[:, :2], axis=0).T)
    assert np.median(step) == pytest.approx(0.035, abs=0.005)  # 0.67 m/s at 19.2 Hz
    assert step.max() < 0.06  # no jumps: positions interpolated, not held
    line = np.hypot(*(nav[-1, :2] - nav[0, :2]))
    assert line == pytest.approx(29.9, abs=0.3)  # a ~32 m (path) line, 30 m end to end
    assert step.sum() == pytest.approx(32.2, abs=0.5)


@pytest.mark.realdata
def test_xtf_beam_geometry(r2sonic):
    *_, xyz, nav, _t, _b = r2sonic
    h = np.radians(nav[:, 5])[:, None]  # grid convergence here is 0.4 deg: negligible at 20 m
    dx, dy = xyz[..., 0] - nav[:, :1], xyz[..., 1] - nav[:, 1:2]
    across = dx * np.cos(h) - dy * np.sin(h)
    along = dx * np.sin(h) + dy * np.cos(h)
    depth = -xyz[..., 2]
    width = across.max(axis=1) - across.min(axis=1)
    assert 37.5 < width.min()
    assert width.max() < 40.5
    step_across = np.diff(across, axis=1)
    assert (step_across > 0).mean() > 0.999  # port -> starboard, beam by beam
    # 19 of 236k steps go back: by < 0.2 m (detection noise) except one outlier sounding
    # (ping 872 beam 219, 1.7 m above its neighbours: no cleaning is done)
    assert np.sort(step_across.ravel())[1] > -0.2
    nadir = depth[np.arange(len(xyz)), np.argmin(np.abs(across), axis=1)]
    ratio = width / nadir
    # the roll-stabilised +-62 deg sector: 2 tan(62 deg) = 3.76 over a flat bottom
    assert 3.6 < ratio.min()
    assert ratio.max() < 3.8
    angle = np.degrees(np.arctan2(across, depth))
    assert angle[:, 0].min() == pytest.approx(-62.0, abs=0.5)
    assert angle[:, -1].max() == pytest.approx(62.0, abs=0.5)
    assert np.abs(along).max() < 1.0  # pitch (<3 deg) moves beams < 1 m along track
    # consecutive pings move along the heading
    step = np.diff(nav[:, :2], axis=0)
    course = np.degrees(np.arctan2(*(nav[-1, :2] - nav[0, :2])))
    mean_heading = np.degrees(np.angle(np.exp(1j * h[:, 0]).mean()))
    assert abs((course - mean_heading + 180) % 360 - 180) < 6
    assert np.hypot(*step.T).min() > 0.01


@pytest.mark.realdata
def test_xtf_roll_is_removed_from_the_seafloor(r2sonic):
    """With roll applied with the right sign the seafloor does not tilt with the roll."""
    *_, xyz, nav, _t, _b = r2sonic
    h = np.radians(nav[:, 5])[:, None]
    across = (xyz[..., 0] - nav[:, :1]) * np.cos(h) - (xyz[..., 1] - nav[:, 1:2]) * np.sin(h)
    slope = np.array([np.polyfit(across[i], xyz[i, :, 2], 1)[0] for i in range(len(xyz))])
    roll = nav[:, 3]
    assert np.ptp(roll) > 7  # the boat rolls -4.2 .. +3.7 deg
    assert slope.std() < 0.005  # the seafloor's own 1.8 % cross slope, steady
    assert abs(np.corrcoef(slope, roll)[0, 1]) < 0.3
    # a wrong roll sign would tilt each ping by 2 x roll: tan(2 x 4 deg) = 0.14
    assert np.degrees(np.arctan(np.ptp(slope))) < 1.0


@pytest.mark.realdata
def test_xtf_truncated_file_reads_complete_pings(r2sonic, tmp_path):
    path, _reader, _info, xyz, *_ = r2sonic
    data = path.read_bytes()
    pos, pings = 1024, []
    while pos < len(data):
        htype = data[pos + 2]
        (n,) = struct.unpack_from("<I", data, pos + 10)
        if htype == 65:
            pings.append(pos)
        pos += n
    cut = pings[500] + 300
    short = tmp_path / "cut.xtf"
    short.write_bytes(data[:cut])
    with pytest.warns(UserWarning, match=r"truncated XTF file.*type 65.*dropped the last 300"):
        xyz_cut, *_ = read_all(XTFReader(), short)
    assert xyz_cut.shape == (500, 256, 3)
    np.testing.assert_allclose(xyz_cut, xyz[:500], rtol=0, atol=1e-6)


@pytest.mark.realdata
def test_xtf_round_trip_through_cube(r2sonic, tmp_path):
    path, reader, _info, xyz, nav, t, _b = r2sonic
    write_cube(
        tmp_path / "bay.zarr", [path], reader, survey="bay", split_of_file=lambda _f: None,
        chunk_pings=256, progress=False,
    )  # fmt: skip
    cube = open_cube(tmp_path / "bay.zarr")
    assert (cube.n_pings, cube.n_beams) == (923, 256)
    assert cube.xyz.chunks == (256, 256, 3)
    assert cube.attrs["crs"] == "EPSG:32610"
    assert cube.attrs["sonar"] == "R2Sonic 2026"
    (src,) = cube.attrs["source_files"]
    assert src["sha256"] == R2SONIC_SHA256
    assert src["pings"] == 923
    assert src["split"] is None
    np.testing.assert_array_equal(cube.xyz[...], xyz)
    np.testing.assert_array_equal(cube.array("nav"), nav)
    np.testing.assert_array_equal(cube.array("time"), t)
    assert (cube.array("split") == -1).all()
