"""NaviEdit per-beam XYZ export: reader and writer (mbesreg.io.xyz)."""

from __future__ import annotations

import gzip
from datetime import UTC, datetime

import numpy as np
import pandas as pd
import pytest

from mbesreg.io import ReaderError, detect_format
from mbesreg.io.xyz import (
    HEADER,
    NaviEditXYZReader,
    XYZWriter,
    nav_sidecar_path,
    write_nav_sidecar,
    write_xyz,
)

#: 2022-01-20 04:54:51.25 UTC, by hand: 2022-01-01 is 1_640_995_200 s, + 19 days
#: (1_641_600 s) + 4 h 54 min 51.25 s (17_691.25 s).
T0 = 1_642_654_491.25


def make_pings(n_pings=6, n_beams=8, seed=0, ping0=1000, hole=0.2):
    """Writer arguments: DotsonEast-like UTM E/N, depth DOWN 800-900 m, NaN = no sounding.

    Coordinates carry more than 3 decimals so the writer's rounding is exercised; every
    ping keeps at least one sounding (a ping without any has no row in the format).
    """
    rng = np.random.default_rng(seed)
    xyz = np.stack(
        [
            460_000.0 + rng.uniform(0.0, 300.0, (n_pings, n_beams)),
            1_770_000.0 + rng.uniform(0.0, 100.0, (n_pings, n_beams)),
            850.0 + rng.uniform(-50.0, 50.0, (n_pings, n_beams)),
        ],
        axis=-1,
    )
    mask = rng.random((n_pings, n_beams)) < hole
    mask[:, 0] = False
    xyz[mask] = np.nan
    return {
        "time_s": T0 + 0.37 * np.arange(n_pings),
        "ping_no": (ping0 + np.arange(n_pings)) % 65536,
        "xyz_depth": xyz,
        "heading_deg": rng.uniform(0.0, 360.0, n_pings),
        "heave_m": rng.normal(0.0, 0.1, n_pings),
        "pitch_deg": rng.normal(0.0, 1.0, n_pings),
        "roll_deg": rng.normal(0.0, 1.0, n_pings),
    }


def read_all(path, reader=None, chunk_pings=1000):
    """Every block of a file, concatenated: (xyz, time, nav, ping_in_file, block sizes)."""
    reader = reader or NaviEditXYZReader(n_beams=8, epsg=32712)
    blocks = list(reader.read(path, chunk_pings=chunk_pings))
    cat = [np.concatenate([getattr(b, k) for b in blocks]) for k in ("xyz", "time", "nav")]
    return (*cat, np.concatenate([b.ping_in_file for b in blocks]), [b.n_pings for b in blocks])


def expected_elevation(xyz_depth):
    """What the reader must give: the writer's 3-decimal values, z = -depth."""
    return np.round(xyz_depth, 3) * [1.0, 1.0, -1.0]


def write_rows(path, rows, *, header=HEADER, end="\n"):
    """A hand-made export: rows of 13 fields (strings or numbers)."""
    text = "\t".join(header) + "\n" + "\n".join("\t".join(map(str, r)) for r in rows) + end
    path.write_text(text)
    return path


def row(ping, beam, x=460_000.5, y=1_770_000.25, z=850.75, t=("2022", "01200454", "51.25")):
    return (*t, ping, beam, x, y, z, 0.0, 90.0, 0.0, 1.0, -1.0)


@pytest.mark.parametrize("name", ["EM2040-0070-L12-20220120-045451.xyz", "EM2040-0070.xyz.gz"])
def test_round_trip(tmp_path, name):
    kw = make_pings()
    path = tmp_path / name
    write_xyz(path, **kw)
    assert path.read_bytes()[:2] == (b"\x1f\x8b" if name.endswith(".gz") else b"yy")
    reader = NaviEditXYZReader(n_beams=8, epsg=32712, sonar="EM2040")
    assert reader.sniff(path)
    assert detect_format(path) == "xyz"
    info = reader.info(path)
    assert (info.epsg, info.n_beams, info.sonar) == (32712, 8, "EM2040")
    xyz, time, nav, ping_in_file, _ = read_all(path, reader)
    assert xyz.shape == (6, 8, 3)  # six Ping No values -> six pings
    assert xyz.dtype == np.float64
    src = kw["xyz_depth"]
    np.testing.assert_array_equal(np.isnan(xyz), np.isnan(src))  # NaN beams skipped
    np.testing.assert_array_equal(xyz, expected_elevation(src))
    assert np.nanmax(xyz[..., 2]) < -799.0  # depth 800-900 m down is elevation below 0
    np.testing.assert_array_equal(ping_in_file, np.arange(6))
    # time: centiseconds, from yyyy / mmddhhmm / ss.ss
    np.testing.assert_allclose(time, np.round(kw["time_s"] * 100.0) / 100.0, rtol=0, atol=1e-6)
    assert time[0] == T0
    # nav: attitude from the export's first row of each ping, no vehicle position
    assert np.isnan(nav[:, :3]).all()
    np.testing.assert_allclose(nav[:, 3], np.round(kw["roll_deg"], 3), rtol=0, atol=1e-9)
    np.testing.assert_allclose(nav[:, 4], np.round(kw["pitch_deg"], 3), rtol=0, atol=1e-9)
    np.testing.assert_allclose(nav[:, 5], np.round(kw["heading_deg"], 3), rtol=0, atol=1e-9)


def test_time_columns_and_hand_computed_epoch(tmp_path):
    kw = make_pings(n_pings=3, n_beams=2, hole=0.0)
    # the last one rounds up across a leap day and a month: 2024-03-01 00:00:00.00
    kw["time_s"] = np.array(
        [
            T0,
            datetime(2023, 12, 31, 23, 59, 59, 994_000, tzinfo=UTC).timestamp(),
            datetime(2024, 2, 29, 23, 59, 59, 996_000, tzinfo=UTC).timestamp(),
        ]
    )
    path = tmp_path / "t.xyz"
    write_xyz(path, **kw)
    lines = path.read_text().splitlines()
    assert lines[0].split("\t") == list(HEADER)
    assert [ln.split("\t")[:3] for ln in lines[1::2]] == [
        ["2022", "01200454", "51.25"],
        ["2023", "12312359", "59.99"],
        ["2024", "03010000", "00.00"],
    ]
    _, time, *_ = read_all(path, NaviEditXYZReader(n_beams=2))
    assert time[0] == datetime(2022, 1, 20, 4, 54, 51, 250_000, tzinfo=UTC).timestamp()
    assert time[1] == pytest.approx(
        datetime(2023, 12, 31, 23, 59, 59, 990_000, tzinfo=UTC).timestamp(), abs=1e-6
    )
    assert time[2] == datetime(2024, 3, 1, tzinfo=UTC).timestamp() == 1_709_251_200.0


@pytest.mark.parametrize("name", ["w.xyz", "w.xyz.gz"])
def test_chunked_writer_matches_one_call_and_is_deterministic(tmp_path, name):
    kw = make_pings(n_pings=9)
    write_xyz(tmp_path / f"one-{name}", **kw)
    for k in (1, 2):
        with XYZWriter(tmp_path / f"{k}-{name}") as w:
            for a in range(0, 9, 4):
                w.write(**{key: v[a : a + 4] for key, v in kw.items()})
    one = (tmp_path / f"one-{name}").read_bytes()
    assert (tmp_path / f"1-{name}").read_bytes() == (tmp_path / f"2-{name}").read_bytes()
    if name.endswith(".gz"):
        assert gzip.decompress((tmp_path / f"1-{name}").read_bytes()) == gzip.decompress(one)
    else:
        assert (tmp_path / f"1-{name}").read_bytes() == one
    xyz, *_ = read_all(tmp_path / f"1-{name}")
    np.testing.assert_array_equal(xyz, expected_elevation(kw["xyz_depth"]))


def test_ping_number_wrap_gives_four_pings(tmp_path):
    kw = make_pings(n_pings=4, n_beams=3, ping0=65534, hole=0.0)
    assert kw["ping_no"].tolist() == [65534, 65535, 0, 1]
    path = tmp_path / "wrap.xyz"
    write_xyz(path, **kw)
    for rows_per_read in (400_000, 5):
        xyz, time, _, ping_in_file, _ = read_all(
            path, NaviEditXYZReader(n_beams=3, rows_per_read=rows_per_read)
        )
        assert xyz.shape == (4, 3, 3)
        np.testing.assert_array_equal(ping_in_file, [0, 1, 2, 3])
        np.testing.assert_array_equal(xyz, expected_elevation(kw["xyz_depth"]))
        assert np.all(np.diff(time) > 0)


def test_nan_and_malformed_rows_are_dropped(tmp_path):
    path = write_rows(
        tmp_path / "nan.xyz",
        [
            row(7, 0, x=460_001.0),
            row(7, 1, x="nan"),  # NaN easting
            row(7, 2, x=460_003.0),
            row(7, 3, z="NaN"),
            row(8, 0, y="abc"),  # unparseable
            row(8, 1, x=460_011.0),
            row(9, 2, t=("2022", "", "51.25")),  # empty time field
            row(9, 3, x=460_023.0),
            ("nan",) * 13,  # the authors' files sometimes end with a NaN row
        ],
    )
    xyz, _, _, ping_in_file, _ = read_all(path, NaviEditXYZReader(n_beams=4))
    assert xyz.shape == (3, 4, 3)  # pings 7, 8, 9
    np.testing.assert_array_equal(ping_in_file, [0, 1, 2])
    good = np.isfinite(xyz[..., 0])
    np.testing.assert_array_equal(good, [[1, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    np.testing.assert_array_equal(xyz[good][:, 0], [460_001.0, 460_003.0, 460_011.0, 460_023.0])
    np.testing.assert_array_equal(xyz[good][:, 1:], [[1_770_000.25, -850.75]] * 4)


def test_file_ending_mid_row_keeps_the_rest(tmp_path):
    kw = make_pings(n_pings=5)
    full = tmp_path / "full.xyz"
    write_xyz(full, **kw)
    text = full.read_text()
    last = text.rstrip("\n").rsplit("\n", 1)[1]
    cut = tmp_path / "cut.xyz"
    cut.write_text(text.rstrip("\n")[: -len(last) + 25])  # 25 characters of the last row
    with pytest.warns(UserWarning, match=r"cut\.xyz: file ends mid-row; dropped .*25 characters"):
        xyz, _, _, ping_in_file, _ = read_all(cut)
    want = expected_elevation(kw["xyz_depth"])
    last_beam = int(last.split("\t")[4])
    assert np.isfinite(want[4, last_beam]).all()
    want[4, last_beam] = np.nan  # only that row is lost
    np.testing.assert_array_equal(xyz, want)
    np.testing.assert_array_equal(ping_in_file, np.arange(5))
    # a complete last row without its newline is not a truncation: kept, no warning
    whole = tmp_path / "no-newline.xyz"
    whole.write_text(text.rstrip("\n"))
    xyz, *_ = read_all(whole)
    np.testing.assert_array_equal(xyz, expected_elevation(kw["xyz_depth"]))


def test_truncated_gzip_keeps_rows_before(tmp_path):
    kw = make_pings(n_pings=300, n_beams=8, hole=0.0)
    full = tmp_path / "full.xyz.gz"
    write_xyz(full, **kw)
    blob = full.read_bytes()
    cut = tmp_path / "cut.xyz.gz"
    cut.write_bytes(blob[: len(blob) // 2])
    with pytest.warns(UserWarning, match=r"cut\.xyz\.gz: compressed stream ends early"):
        xyz, time, _, ping_in_file, _ = read_all(cut)
    n = xyz.shape[0]
    assert 50 < n < 300
    want = expected_elevation(kw["xyz_depth"])
    # every ping before the last is complete; the last may have lost its later beams
    np.testing.assert_array_equal(xyz[:-1], want[: n - 1])
    k = int(np.isfinite(xyz[-1, :, 0]).sum())
    assert k >= 1
    np.testing.assert_array_equal(xyz[-1, :k], want[n - 1, :k])
    assert np.isnan(xyz[-1, k:]).all()
    np.testing.assert_array_equal(ping_in_file, np.arange(n))
    np.testing.assert_allclose(time, np.round(kw["time_s"][:n] * 100) / 100, rtol=0, atol=1e-6)


def _sidecar(kw, **overrides):
    n = len(kw["time_s"])
    table = {
        "ping_no": kw["ping_no"],
        "time": kw["time_s"] + 0.004,  # the sidecar's time is finer than the export's
        "x": 460_100.0 + 2.0 * np.arange(n),
        "y": 1_770_050.0 + 0.5 * np.arange(n),
        "z": -750.0 - 0.1 * np.arange(n),  # vehicle elevation (up)
        "roll": 0.5 + 0.01 * np.arange(n),
        "pitch": -0.25 * np.ones(n),
        "heading": 10.0 + np.arange(n),
    }
    table.update(overrides)
    return pd.DataFrame(table)


@pytest.mark.parametrize("name", ["EM2040-0070.xyz", "EM2040-0070.xyz.gz"])
def test_nav_sidecar_fills_vehicle_position(tmp_path, name):
    kw = make_pings(n_pings=5)
    path = tmp_path / name
    write_xyz(path, **kw)
    assert nav_sidecar_path(path) is None
    side = _sidecar(kw)
    write_nav_sidecar(tmp_path / "EM2040-0070.nav.csv", side)
    assert nav_sidecar_path(path) == tmp_path / "EM2040-0070.nav.csv"
    header = (tmp_path / "EM2040-0070.nav.csv").read_text().splitlines()[0]
    assert header == "ping_no,time,x,y,z,roll,pitch,heading"
    _, time, nav, _, _ = read_all(path)
    np.testing.assert_allclose(
        nav, side[["x", "y", "z", "roll", "pitch", "heading"]].to_numpy(), rtol=0, atol=1e-4
    )
    np.testing.assert_allclose(time, kw["time_s"] + 0.004, rtol=0, atol=1e-4)
    with pytest.raises(ValueError, match="navigation table lacks columns heading"):
        write_nav_sidecar(tmp_path / "x.nav.csv", side.drop(columns="heading"))


def test_nav_sidecar_matched_by_ping_number(tmp_path):
    """A ping without soundings has a sidecar row but no export row: later pings keep theirs."""
    kw = make_pings(n_pings=6, ping0=65533)  # ping numbers wrap inside the file
    kw["xyz_depth"][2] = np.nan  # ping 65535 has no sounding: absent from the export
    path = tmp_path / "gap.xyz"
    write_xyz(path, **kw)
    side = _sidecar(kw)
    write_nav_sidecar(tmp_path / "gap.nav.csv", side)
    xyz, time, nav, ping_in_file, _ = read_all(path, NaviEditXYZReader(n_beams=8, rows_per_read=9))
    assert xyz.shape[0] == 5
    np.testing.assert_array_equal(ping_in_file, np.arange(5))
    kept = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(nav[:, 0], side["x"].to_numpy()[kept], rtol=0, atol=1e-4)
    np.testing.assert_allclose(nav[:, 5], side["heading"].to_numpy()[kept], rtol=0, atol=1e-4)
    np.testing.assert_allclose(time, kw["time_s"][kept] + 0.004, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(xyz, expected_elevation(kw["xyz_depth"])[kept])


def test_nav_sidecar_missing_ping_and_bad_sidecar(tmp_path):
    kw = make_pings(n_pings=4)
    path = tmp_path / "s.xyz"
    write_xyz(path, **kw)
    write_nav_sidecar(tmp_path / "s.nav.csv", _sidecar(kw).drop(index=1))
    with pytest.warns(UserWarning, match=r"1 of 4 pings have no row in the navigation sidecar"):
        _, time, nav, _, _ = read_all(path)
    assert np.isnan(nav[1, :3]).all()
    assert np.isfinite(nav[[0, 2, 3]]).all()
    assert time[1] == pytest.approx(round(kw["time_s"][1], 2), abs=1e-6)  # the export's own
    (tmp_path / "s.nav.csv").write_text("ping_no,time,x\n1000,0,1\n")
    with pytest.raises(ReaderError, match=r"s\.nav\.csv: navigation sidecar lacks columns y, z"):
        read_all(path)


def test_beam_number_outside_the_sonar(tmp_path):
    path = write_rows(tmp_path / "beams.xyz", [row(1, 0), row(1, 399), row(2, 400)])
    with pytest.raises(ReaderError, match=r"beams\.xyz: beam number 400 outside 0\.\.399") as e:
        read_all(path, NaviEditXYZReader(n_beams=400))
    assert e.value.path == path
    path = write_rows(tmp_path / "neg.xyz", [row(1, -1), row(2, 3)])
    with pytest.raises(ReaderError, match=r"neg\.xyz: beam number -1 outside 0\.\.399"):
        read_all(path, NaviEditXYZReader(n_beams=400))


@pytest.mark.parametrize(
    ("content", "problem", "sniffs"),
    [
        (b"", "file is empty", False),
        (gzip.compress(b"", mtime=0), "file is empty", False),
        (("\t".join(HEADER) + "\n").encode(), "no soundings found", True),
        (("\t".join(HEADER) + "\n" + "x\ty\tz\n" * 5).encode(), "no soundings found", True),
        (b"not a sonar file\nat all\n", r"not a NaviEdit XYZ export \(header lacks", False),
        (bytes(range(256)) * 8, r"not a NaviEdit XYZ export \(header lacks Ping No", False),
        (b"\x1f\x8b" + b"not really gzip" * 4, "cannot read the header", False),
    ],
    ids=["empty", "empty-gzip", "header-only", "rows-garbage", "text", "binary", "bad-gzip"],
)
def test_unreadable_files(tmp_path, content, problem, sniffs):
    path = tmp_path / "bad.xyz"
    path.write_bytes(content)
    with pytest.raises(ReaderError, match=r"bad\.xyz: " + problem) as e:
        read_all(path)
    assert e.value.path == path
    assert NaviEditXYZReader().sniff(path) is sniffs


def test_missing_file_and_sniff(tmp_path):
    with pytest.raises(ReaderError, match=r"absent\.xyz: file not found"):
        read_all(tmp_path / "absent.xyz")
    reader = NaviEditXYZReader()
    assert not reader.sniff(tmp_path / "absent.xyz")
    assert reader.sniff(write_rows(tmp_path / "ok.xyz", [row(1, 0)]))
    (tmp_path / "csv.txt").write_text("yyyy,mmddhhmm,ss.ss,Ping No,Beam No,X,Y,Z\n")
    assert not reader.sniff(tmp_path / "csv.txt")  # comma-separated: not the export
    np.save(tmp_path / "a.npy", np.zeros((2, 4, 3)))
    assert not reader.sniff(tmp_path / "a.npy")


def test_chunk_pings_gives_the_same_pings(tmp_path):
    kw = make_pings(n_pings=11)
    path = tmp_path / "c.xyz"
    write_xyz(path, **kw)
    whole = read_all(path, chunk_pings=1000)
    parts = read_all(path, chunk_pings=3)
    assert sum(whole[4]) == 11  # the last ping is held back until the file ends: [10, 1]
    assert max(parts[4]) <= 3
    assert sum(parts[4]) == 11
    for a, b in zip(whole[:4], parts[:4], strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("rows_per_read", [7, 8, 1])
def test_batch_boundary_inside_a_ping(tmp_path, rows_per_read):
    """Text batches of 7 rows cut pings of ~10 rows: no ping may be split or merged."""
    kw = make_pings(n_pings=13, n_beams=12, hole=0.15)
    path = tmp_path / "b.xyz.gz"
    write_xyz(path, **kw)
    rows_per_ping = np.isfinite(kw["xyz_depth"][..., 0]).sum(axis=1)
    assert rows_per_ping.max() > rows_per_read  # the boundaries do fall inside pings
    ref = read_all(path, NaviEditXYZReader(n_beams=12))
    small = read_all(path, NaviEditXYZReader(n_beams=12, rows_per_read=rows_per_read))
    assert small[0].shape == (13, 12, 3)
    np.testing.assert_array_equal(np.isfinite(small[0][..., 0]).sum(axis=1), rows_per_ping)
    for a, b in zip(ref[:4], small[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(small[0], expected_elevation(kw["xyz_depth"]))
