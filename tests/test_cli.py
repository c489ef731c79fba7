"""The ``mbesreg`` command line (mbesreg.cli)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support import real_file, write_npy_pings

from mbesreg.cli import COMMANDS, build_parser, main
from mbesreg.cube import SPLIT_NAMES, open_cube

XTF = "R2Sonic2026_150708_0001.xtf"
ALL = "Investigator_EM710_0000_20200107_035504.all"
GSF = "EX1604_EM302_0029_20160323_185603.gsf"


@pytest.fixture
def npy_files(tmp_path):
    """Two authors'-style arrays: 6 + 4 pings x 8 beams, depth down, zeros for no sounding."""
    return write_npy_pings(tmp_path)


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("mbesreg: error: ")
    for needle in needles:
        assert needle in lines[0]
    assert "Traceback" not in err


def test_parser_has_a_subcommand_registry():
    assert list(COMMANDS) == [
        "ingest",
        "info",
        "zoo",
        "evaluate",
        "import-results",
        "export-pairs",
        "results-md",
    ]
    parser = build_parser()
    args = parser.parse_args(["ingest", "--output", "c.zarr", "a.npy", "b.npy"])
    assert args.format == "auto"
    assert args.chunk_pings == 1000
    assert args.files == [Path("a.npy"), Path("b.npy")]


def test_help_and_usage_errors(capsys):
    rc, out, _ = run(capsys, "--help")
    assert rc == 0
    assert "ingest" in out
    assert "info" in out
    rc, _, err = run(capsys, "ingest", "x.gsf")  # --output missing
    assert rc == 2
    assert "--output" in err
    rc, _, err = run(capsys, "ingest", "--format", "s7k", "--output", "c.zarr", "x")
    assert rc == 2
    assert "invalid choice" in err


def test_ingest_npy_and_info(capsys, tmp_path, npy_files):
    out_cube = tmp_path / "dotson.zarr"
    rc, out, err = run(
        capsys, "ingest", "--format", "npy", "--epsg", 32712, "--split", "test",
        "--chunk-pings", 3, "--no-progress", "--output", out_cube, *npy_files,
    )  # fmt: skip
    assert rc == 0, err
    assert "10 pings x 8 beams from 2 npy file(s), EPSG:32712" in out
    cube = open_cube(out_cube)
    assert cube.attrs["survey"] == "dotson"
    assert cube.attrs["crs"] == "EPSG:32712"
    assert cube.xyz.chunks[0] == 3
    assert (cube.array("split") == SPLIT_NAMES.index("test")).all()
    assert [s["file_id"] for s in cube.attrs["source_files"]] == [85, 86]
    assert np.isnan(cube.xyz[:, 6:]).all()

    rc, out, err = run(capsys, "info", out_cube)
    assert rc == 0, err
    assert "pings       10\n" in out
    assert "beams       8\n" in out
    assert "valid       75.00 % (60 of 80 beams)" in out
    assert "x (m)       445000.000 .. 445015.000" in out
    assert "y (m)       1770000.000 .. 1770005.000" in out
    assert "z (m)       -601.000 .. -600.000" in out
    assert "crs         EPSG:32712" in out
    assert "time        unknown" in out
    assert "EM2040-0085-L0.npy  6 pings  split=test" in out
    # each ping's 6 valid beams span 5 m across: 5 / 350 = 0.0143 -> 0.014; no sonar height
    assert (
        "scale       protocol.length_scale: 0.014  (median swath 5.0 m / the paper's 350 m)\n"
        in out
    )

    rc, out, _ = run(capsys, "info", "--json", out_cube)
    assert rc == 0
    summary = json.loads(out)
    assert summary["pings"] == 10
    assert summary["valid_fraction"] == pytest.approx(0.75)
    assert summary["extent"]["z"] == [-601.0, -600.0]
    assert summary["swath_m_median"] == 5.0 and summary["altitude_m_median"] is None
    assert summary["length_scale"] == {"length_scale": 0.014, "from_swath": 0.014,
                                       "from_altitude": None}  # fmt: skip
    assert [f["pings"] for f in summary["source_files"]] == [6, 4]


def test_ingest_auto_detects_npy(capsys, tmp_path, npy_files):
    rc, _out, err = run(
        capsys, "ingest", "--no-progress", "--survey", "s", "-o", tmp_path / "c.zarr", *npy_files
    )
    assert rc == 0, err
    cube = open_cube(tmp_path / "c.zarr")
    assert cube.attrs["survey"] == "s"
    assert cube.attrs["crs"] is None  # npy does not record it and none was given


@pytest.mark.realdata
def test_ingest_real_xtf_auto_and_info(capsys, tmp_path):
    src = real_file(XTF)
    out_cube = tmp_path / "bay.zarr"
    rc, out, err = run(capsys, "ingest", "--no-progress", "-o", out_cube, src)
    assert rc == 0, err
    assert "923 pings x 256 beams from 1 xtf file(s), EPSG:32610" in out
    rc, out, err = run(capsys, "info", out_cube)
    assert rc == 0, err
    assert "sonar       R2Sonic 2026" in out
    assert "valid       100.00 % (236288 of 236288 beams)" in out
    assert "time        2015-07-08T23:52:15.920+00:00 .. 2015-07-08T23:53:04.021+00:00" in out
    assert "(48.101 s)" in out
    # the line's median swath, 38.6 m, over the paper's 350 m (config/real-r2sonic.yaml: 0.1)
    assert "protocol.length_scale: 0.11  (median swath 38.6 m" in out
    z_line = next(line for line in out.splitlines() if line.startswith("z (m)"))
    z_lo, z_hi = (float(v) for v in z_line.split()[2:5:2])
    assert -11.5 < z_lo < -11.3
    assert -8.3 < z_hi < -8.2
    assert "sha256=c23b1398e11df03ec31e73bf9e4114418b6277ce5b8ae669315b221342b1974b" in out


@pytest.mark.realdata
def test_ingest_epsg_option_reprojects(capsys, tmp_path):
    src = real_file(ALL)
    out_cube = tmp_path / "c.zarr"
    rc, out, err = run(capsys, "ingest", "--no-progress", "--epsg", 32751, "-o", out_cube, src)
    assert rc == 0, err
    assert "EPSG:32751" in out
    cube = open_cube(out_cube)
    x = cube.xyz[..., 0]
    assert np.nanmax(x) < 0  # zone 51's central meridian (123 E) lies 700 km east
    assert cube.attrs["sonar"] == "Kongsberg EM710"


def test_error_missing_file_leaves_nothing(capsys, tmp_path, npy_files):
    out_cube = tmp_path / "c.zarr"
    missing = tmp_path / "nope.npy"
    rc, _out, err = run(capsys, "ingest", "--no-progress", "-o", out_cube, npy_files[0], missing)
    assert_error(rc, err, str(missing), "file not found")
    assert not out_cube.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in npy_files)


def test_error_garbage_and_empty(capsys, tmp_path):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 8)
    rc, _out, err = run(capsys, "ingest", "-o", tmp_path / "c.zarr", junk)
    assert_error(rc, err, f"{junk}: not a recognised sonar file")
    empty = tmp_path / "empty.gsf"
    empty.write_bytes(b"")
    rc, _out, err = run(capsys, "ingest", "--format", "gsf", "-o", tmp_path / "c.zarr", empty)
    assert_error(rc, err, f"{empty}: file is empty")
    assert not (tmp_path / "c.zarr").exists()


@pytest.mark.realdata
def test_error_wrong_explicit_format(capsys, tmp_path):
    src = real_file(ALL)
    rc, _out, err = run(capsys, "ingest", "--format", "gsf", "-o", tmp_path / "c.zarr", src)
    assert_error(rc, err, f"{src}: is not in format 'gsf' (its content looks like all)")
    assert not (tmp_path / "c.zarr").exists()


@pytest.mark.realdata
def test_error_mixed_formats_with_auto(capsys, tmp_path):
    a, b = real_file(GSF), real_file(ALL)
    rc, _out, err = run(capsys, "ingest", "-o", tmp_path / "c.zarr", a, b)
    assert_error(rc, err, "different formats", f"{a.name} is gsf", f"{b.name} is all")
    assert not (tmp_path / "c.zarr").exists()


def test_error_bad_epsg_and_chunks(capsys, tmp_path, npy_files):
    rc, _out, err = run(capsys, "ingest", "--epsg", 4326, "-o", tmp_path / "c.zarr", *npy_files)
    assert_error(rc, err, "--epsg 4326", "not a projected CRS")
    rc, _out, err = run(capsys, "ingest", "--chunk-pings", 0, "-o", tmp_path / "c.zarr", *npy_files)
    assert_error(rc, err, "--chunk-pings must be >= 1")
    assert not (tmp_path / "c.zarr").exists()


def test_error_info_on_a_non_cube(capsys, tmp_path):
    rc, _out, err = run(capsys, "info", tmp_path / "missing.zarr")
    assert_error(rc, err, "missing.zarr: no ping cube here")
    (tmp_path / "folder.zarr").mkdir()
    rc, _out, err = run(capsys, "info", tmp_path / "folder.zarr")
    assert_error(rc, err, "folder.zarr: not a ping cube")


def test_console_script_reports_errors_without_traceback(tmp_path):
    """The installed entry point: exit code 2, one line on stderr."""
    proc = subprocess.run(
        [sys.executable, "-m", "mbesreg.cli", "info", str(tmp_path / "none.zarr")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        f"mbesreg: error: {tmp_path / 'none.zarr'}: no ping cube here (path not found)"
    ]
