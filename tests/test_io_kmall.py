"""Kongsberg .kmall reader (mbesreg.io.kongsberg_kmall) on the shared real files."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from support import read_pings as read_all
from support import real_file

from mbesreg.cli import main
from mbesreg.cube import open_cube, write_cube
from mbesreg.io import ReaderError, detect_format, get_reader
from mbesreg.io.georef import lonlat_to_grid
from mbesreg.io.kongsberg_kmall import KongsbergKmallReader, parse_installation

V0, V2 = "EM2040_MRZ_v0_RevF.kmall", "EM2040_MRZ_v2_RevH.kmall"
OSTEND = [f"EM2042_Ostend_20251127_{c}.kmall" for c in "abc"]
ALL_FILES = [V0, V2, *OSTEND]
#: (pings, MRZ version, EPSG) per file
EXPECTED = {
    V0: (1, 0, 32617),  # 45.05 N 83.44 W (not 59.45 N as the shared README says)
    V2: (1, 2, 32632),  # 59.45 N 10.48 E
    OSTEND[0]: (6, 3, 32631),
    OSTEND[1]: (5, 3, 32631),
    OSTEND[2]: (5, 3, 32631),
}
#: the sonar's own per-sounding latitude / longitude vs our grid positions (m);
#: measured: 0.36 mm on the Rev H file (43 m swath), < 0.01 mm on the others
GEOREF_TOL_M = 1e-3


def datagrams(data: bytes) -> list[tuple[int, bytes]]:
    """(offset, 3-letter type) of each datagram, by the lengths alone."""
    out, pos = [], 0
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        out.append((pos, data[pos + 5 : pos + 8]))
        pos += n
    return out


def mrz_facts(data: bytes, off: int) -> dict:
    """An independent decode of what the tests check: counts, position, deltas."""
    (ncmn,) = struct.unpack_from("<H", data, off + 24)
    counter, _fans, _fan = struct.unpack_from("<HBB", data, off + 26)
    pi = off + 24 + ncmn
    (npi,) = struct.unpack_from("<H", data, pi)
    ntx, nbtx, heading, _ss, txd, zwl = struct.unpack_from("<HHffff", data, pi + 92)
    lat, lon = struct.unpack_from("<dd", data, pi + 124)
    rx = pi + npi + ntx * nbtx
    nrx, nmax, nvalid, nbs = struct.unpack_from("<HHHH", data, rx)
    s0 = rx + nrx + struct.unpack_from("<H", data, rx + 28)[0] * 4
    dll = np.array([struct.unpack_from("<ff", data, s0 + k * nbs + 88) for k in range(nmax)])
    t = struct.unpack_from("<II", data, off + 12)
    return {
        "counter": counter,
        "time": t[0] + t[1] * 1e-9,
        "nvalid": nvalid,
        "nmax": nmax,
        "lat": lat + dll[:, 0],
        "lon": lon + dll[:, 1],
        "heading": heading,
        "txd": txd,
        "zwl": zwl,
    }


@pytest.fixture(scope="module", params=ALL_FILES)
def kmall_file(request):
    path = real_file(request.param)
    reader = KongsbergKmallReader()
    data = path.read_bytes()
    facts = [mrz_facts(data, o) for o, t in datagrams(data) if t == b"MRZ"]
    facts.sort(key=lambda f: f["time"])
    return request.param, path, reader.info(path), *read_all(reader, path), facts


@pytest.mark.realdata
def test_kmall_sniff_info(kmall_file):
    name, path, info, xyz, _nav, t, _b, facts = kmall_file
    pings, version, epsg = EXPECTED[name]
    assert detect_format(path) == "kmall"
    assert info.epsg == epsg
    assert info.extra["pings"] == pings
    assert info.extra["mrz_versions"] == [version]
    assert xyz.shape == (pings, info.n_beams, 3)
    assert info.n_beams == (512 if name in OSTEND else 400)
    assert info.sonar == ("Kongsberg EM2042" if name in OSTEND else "Kongsberg EM2040")
    # pings in time order, one MRZ each in these files
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, [f["time"] for f in facts], atol=1e-6)


@pytest.mark.realdata
def test_kmall_valid_soundings_match_the_sonar_count(kmall_file):
    *_, xyz, _nav, _t, _b, facts = kmall_file
    valid = np.isfinite(xyz).all(axis=-1)
    assert (np.isnan(xyz[~valid])).all()
    np.testing.assert_array_equal(valid.sum(axis=1), [f["nvalid"] for f in facts])


@pytest.mark.realdata
def test_kmall_georeferencing_matches_the_sonars_lat_lon(kmall_file):
    _name, _path, info, xyz, *_rest, facts = kmall_file
    worst = 0.0
    for i, f in enumerate(facts):
        x, y = lonlat_to_grid(f["lon"], f["lat"], info.epsg)
        ok = np.isfinite(xyz[i, : f["nmax"], 0])
        d = np.hypot(x - xyz[i, : f["nmax"], 0], y - xyz[i, : f["nmax"], 1])[ok]
        worst = max(worst, float(d.max(initial=0.0)))
    assert worst < GEOREF_TOL_M


@pytest.mark.realdata
def test_kmall_nav_and_elevation(kmall_file):
    name, _path, _info, xyz, nav, _t, _b, facts = kmall_file
    np.testing.assert_allclose(nav[:, 2], [-f["txd"] for f in facts], atol=1e-6)
    np.testing.assert_allclose(nav[:, 5], [f["heading"] for f in facts], atol=1e-4)
    assert np.isfinite(nav[:, :3]).all()
    z = xyz[..., 2]
    assert np.nanmax(z) < 0  # every sounding under the water line
    if name in OSTEND:
        assert -9.5 < np.nanmin(z) < -6.0
        assert np.isfinite(nav[:, 3:5]).all()  # roll / pitch from SKM
        assert np.nanmax(np.abs(nav[:, 3])) < 5


@pytest.mark.realdata
def test_kmall_installation_and_water_level():
    path = real_file(OSTEND[0])
    info = KongsbergKmallReader().info(path)
    inst = info.extra["installation"]
    assert info.extra["kmall_revision"] == "Rev J 2023-09-15"
    assert info.extra["heads_serial"] == [5001, 5003]
    assert info.extra["pu_serial"] == "25002"
    assert inst["TRAI_TX1"]["Z"] == "1.714"
    assert inst["POSI_1"]["U"] == "ACTIVE"
    # the water level lies z_waterLevelReRefPoint below the reference point: tx array
    # depth below water = its installation Z minus that (to heave, a few cm)
    data = path.read_bytes()
    for off, typ in datagrams(data):
        if typ == b"MRZ":
            f = mrz_facts(data, off)
            assert f["txd"] == pytest.approx(1.714 - f["zwl"], abs=0.05)


def test_parse_installation():
    text = "OSCV:Empty,EMXV:EM2042,\nPU_0,\nSN=25002,\nVERSIONS:,\nCPU:6.3.0,\nVERSIONS-END,\n"
    text += "TRAI_TX1:N=5001;X=-0.512;Z=1.714,POSI_2:U=NOT_SET,"
    d = parse_installation(text)
    assert d["SN"] == "25002"
    assert d["VERSIONS.CPU"] == "6.3.0"
    assert d["TRAI_TX1"] == {"N": "5001", "X": "-0.512", "Z": "1.714"}
    assert d["POSI_2"] == {"U": "NOT_SET"}
    assert d["EMXV"] == "EM2042"


# -- pings of several datagrams (fans, swaths, partitions) --------------------------------


def _mrz_offsets(data: bytes) -> list[int]:
    return [o for o, t in datagrams(data) if t == b"MRZ"]


def _set_fan(dg: bytearray, fans: int, fan: int, swaths: int = 1, swath: int = 0) -> bytearray:
    dg[28], dg[29], dg[30], dg[31] = fans, fan, swaths, swath
    return dg


@pytest.mark.realdata
@pytest.mark.parametrize("kind", ["fan", "swath"])
def test_kmall_two_datagrams_make_one_ping(tmp_path, kind):
    data = real_file(OSTEND[1]).read_bytes()
    offs = _mrz_offsets(data)
    o = offs[0]
    n = struct.unpack_from("<I", data, o)[0]
    first = bytearray(data[o : o + n])
    second = bytearray(first)
    if kind == "fan":
        _set_fan(first, 2, 0)
        _set_fan(second, 2, 1)
    else:
        _set_fan(first, 1, 0, 2, 0)
        _set_fan(second, 1, 0, 2, 1)
    # make the second datagram's soundings recognisable: 10 m deeper
    f = mrz_facts(data, o)
    (ncmn,) = struct.unpack_from("<H", data, o + 24)
    pi = 24 + ncmn
    (npi,) = struct.unpack_from("<H", data, o + pi)
    ntx, nbtx = struct.unpack_from("<HH", data, o + pi + 92)
    s0 = pi + npi + ntx * nbtx + 32
    for k in range(f["nmax"]):
        (z,) = struct.unpack_from("<f", second, s0 + k * 120 + 96)
        struct.pack_into("<f", second, s0 + k * 120 + 96, z + 10.0)
    # the second part first in the file: beams are ordered by swath / fan, not file order
    cut = data[:o] + bytes(second) + bytes(first) + data[o + n :]
    path = tmp_path / f"two_{kind}.kmall"
    path.write_bytes(cut)
    reader = KongsbergKmallReader()
    xyz, _nav, _t, _b = read_all(reader, path)
    ref, *_ = read_all(KongsbergKmallReader(), real_file(OSTEND[1]))
    info = reader.info(path)
    assert info.n_beams == 1024
    assert xyz.shape == (5, 1024, 3)
    np.testing.assert_allclose(xyz[0, :512], ref[0], atol=1e-9)
    np.testing.assert_allclose(xyz[0, 512:, :2], ref[0, :, :2], atol=1e-9)
    np.testing.assert_allclose(xyz[0, 512:, 2], ref[0, :, 2] - 10.0, atol=1e-4)
    assert np.isnan(xyz[1:, 512:]).all()


@pytest.mark.realdata
def test_kmall_partitioned_datagram_is_joined(tmp_path):
    src = real_file(OSTEND[2])
    data = src.read_bytes()
    o = _mrz_offsets(data)[1]
    n = struct.unpack_from("<I", data, o)[0]
    body = data[o + 24 : o + n - 4]
    half = len(body) // 2
    parts = []
    for k, chunk in enumerate((body[:half], body[half:])):
        m = 24 + len(chunk) + 4
        head = bytearray(data[o : o + 24])
        struct.pack_into("<I", head, 0, m)
        struct.pack_into("<HH", head, 20, 2, k + 1)
        parts.append(bytes(head) + chunk + struct.pack("<I", m))
    path = tmp_path / "parts.kmall"
    path.write_bytes(data[:o] + b"".join(parts) + data[o + n :])
    a, *_ = read_all(KongsbergKmallReader(), path)
    b, *_ = read_all(KongsbergKmallReader(), src)
    np.testing.assert_array_equal(a, b)


# -- bad input ----------------------------------------------------------------------------


@pytest.mark.realdata
def test_kmall_truncated_reads_complete_pings(tmp_path):
    data = real_file(OSTEND[0]).read_bytes()
    last = _mrz_offsets(data)[-1]
    path = tmp_path / "cut.kmall"
    path.write_bytes(data[: last + 1000])
    reader = KongsbergKmallReader()
    with pytest.warns(UserWarning, match=r"truncated \.kmall file.*dropped the last 1000 bytes"):
        xyz, *_ = read_all(reader, path)
    assert xyz.shape[0] == 5


@pytest.mark.realdata
def test_kmall_unknown_mrz_version(tmp_path):
    data = bytearray(real_file(OSTEND[0]).read_bytes())
    o = _mrz_offsets(bytes(data))[2]
    data[o + 8] = 4
    path = tmp_path / "v4.kmall"
    path.write_bytes(bytes(data))
    with pytest.raises(ReaderError, match=rf"MRZ datagram at byte {o} has version 4") as err:
        KongsbergKmallReader().info(path)
    assert "\n" not in str(err.value) and str(err.value).startswith(str(path))


@pytest.mark.realdata
def test_kmall_water_column_file_is_refused(tmp_path):
    data = real_file(OSTEND[0]).read_bytes()
    out = bytearray()
    for o, t in datagrams(data):
        n = struct.unpack_from("<I", data, o)[0]
        dg = bytearray(data[o : o + n])
        if t == b"MRZ":
            dg[4:8] = b"#MWC"
        out += dg
    path = tmp_path / "wc.kmall"
    path.write_bytes(bytes(out))
    assert detect_format(path) == "kmall"
    for call in (lambda r: r.info(path), lambda r: list(r.read(path))):
        with pytest.raises(ReaderError, match=r"holds no MRZ soundings.*'#MWC'.*\.kmwcd"):
            call(KongsbergKmallReader())


@pytest.mark.realdata
def test_kmall_corrupt_length(tmp_path):
    data = bytearray(real_file(OSTEND[0]).read_bytes())
    o = _mrz_offsets(bytes(data))[1]
    data[o + 4] = ord("X")  # the '#' of a datagram in the middle
    path = tmp_path / "broken.kmall"
    path.write_bytes(bytes(data))
    with pytest.raises(ReaderError, match=rf"corrupt datagram at byte {o}"):
        KongsbergKmallReader().info(path)


@pytest.mark.realdata
def test_kmall_cli_ingest_and_errors(tmp_path, capsys):
    src = real_file(OSTEND[1])
    out_cube = tmp_path / "ostend.zarr"
    rc = main(["ingest", "--no-progress", "-o", str(out_cube), str(src)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "5 pings x 512 beams from 1 kmall file(s), EPSG:32631" in out
    bad = tmp_path / "v9.kmall"
    data = bytearray(src.read_bytes())
    data[_mrz_offsets(bytes(data))[0] + 8] = 9
    bad.write_bytes(bytes(data))
    rc = main(["ingest", "--format", "kmall", "-o", str(tmp_path / "bad.zarr"), str(bad)])
    _out, err = capsys.readouterr()
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "has version 9" in err
    assert not (tmp_path / "bad.zarr").exists()


@pytest.mark.realdata
def test_kmall_round_trip_through_cube(tmp_path):
    paths = [real_file(f) for f in OSTEND]
    reader = get_reader("kmall")
    write_cube(
        tmp_path / "o.zarr", paths, reader, survey="ostend",
        split_of_file=lambda _f: "test", progress=False,
    )  # fmt: skip
    cube = open_cube(tmp_path / "o.zarr")
    assert (cube.n_pings, cube.n_beams) == (16, 512)
    assert cube.attrs["crs"] == "EPSG:32631"
    src = cube.attrs["source_files"][0]
    assert src["sonar"] == "Kongsberg EM2042"
    assert src["extra"]["installation"]["TRAI_RX1"]["N"] == "5003"


@pytest.mark.realdata
def test_kmall_ping_without_position_falls_back_on_spo(tmp_path):
    src = real_file(OSTEND[1])
    data = bytearray(src.read_bytes())
    o = _mrz_offsets(bytes(data))[2]
    (ncmn,) = struct.unpack_from("<H", data, o + 24)
    struct.pack_into("<dd", data, o + 24 + ncmn + 124, 200.0, 200.0)  # "unavailable"
    path = tmp_path / "nopos.kmall"
    path.write_bytes(bytes(data))
    a, nav_a, t, _b = read_all(KongsbergKmallReader(), path)
    b, nav_b, *_ = read_all(KongsbergKmallReader(), src)
    k = int(np.argmin(np.abs(t - mrz_facts(bytes(data), o)["time"])))
    # SPO holds the reference point's position: interpolated at ping time (inside the SPO
    # span) it gives the ping's own position to < 1 mm
    assert np.isfinite(nav_a[k]).all()
    assert np.hypot(*(nav_a[k, :2] - nav_b[k, :2])) < 1e-3
    np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-3)
    np.testing.assert_allclose(np.delete(a, k, 0), np.delete(b, k, 0), rtol=0, atol=1e-6)


@pytest.mark.realdata
def test_kmall_too_short_datagram(tmp_path):
    data = real_file(OSTEND[0]).read_bytes()
    o = _mrz_offsets(data)[0]
    tiny = struct.pack("<I4sBBHII", 24, b"#SKM", 1, 0, 2042, 0, 0) + struct.pack("<I", 24)
    path = tmp_path / "tiny.kmall"
    path.write_bytes(data[:o] + tiny + data[o:])
    with pytest.raises(ReaderError, match=rf"datagram '#SKM' at byte {o} is too short"):
        KongsbergKmallReader().info(path)
