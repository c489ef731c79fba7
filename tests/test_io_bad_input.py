"""Bad input to the binary readers: missing, empty, garbage, wrong format, corrupt files.

Every failure is a one-line :class:`ReaderError` whose message starts with the file's path.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from support import real_file

from mbesreg.io import ReaderError, detect_format, get_reader

REAL = {
    "gsf": "EX1604_EM302_0029_20160323_185603.gsf",
    "xtf": "R2Sonic2026_150708_0001.xtf",
    "all": "Investigator_EM710_0000_20200107_035504.all",
    "kmall": "EM2042_Ostend_20251127_a.kmall",
}
FORMATS = ("gsf", "xtf", "all", "kmall", "npy")
NOT_A = {
    "gsf": "not a GSF file",
    "xtf": "not an XTF file",
    "all": "not a Kongsberg .all file",
    "kmall": "not a Kongsberg .kmall file",
    "npy": "not a .npy file",
}


def assert_one_line_error(err: pytest.ExceptionInfo, path: Path, problem: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert problem in msg
    assert err.value.path == path


def check_both(reader, path: Path, problem: str) -> None:
    """info() and read() both refuse the file with the same kind of message."""
    with pytest.raises(ReaderError) as err:
        reader.info(path)
    assert_one_line_error(err, path, problem)
    with pytest.raises(ReaderError) as err:
        list(reader.read(path))
    assert_one_line_error(err, path, problem)


@pytest.fixture
def garbage(tmp_path) -> Path:
    path = tmp_path / "garbage.bin"
    path.write_bytes(np.random.default_rng(42).integers(0, 256, 8192, dtype=np.uint8).tobytes())
    return path


@pytest.mark.parametrize("fmt", FORMATS)
def test_missing_file(fmt, tmp_path):
    path = tmp_path / "nowhere" / f"missing.{fmt}"
    reader = get_reader(fmt)
    assert not reader.sniff(path)
    check_both(reader, path, "file not found")


@pytest.mark.parametrize("fmt", FORMATS)
def test_empty_file(fmt, tmp_path):
    path = tmp_path / f"empty.{fmt}"
    path.write_bytes(b"")
    reader = get_reader(fmt)
    assert not reader.sniff(path)
    check_both(reader, path, "file is empty")


@pytest.mark.parametrize("fmt", FORMATS)
def test_garbage_file(fmt, garbage):
    reader = get_reader(fmt)
    assert not reader.sniff(garbage)
    check_both(reader, garbage, NOT_A[fmt])


@pytest.mark.parametrize("fmt", FORMATS)
def test_text_file(fmt, tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("yyyy\tmmddhhmm\tss.ss\tPing No\tBeam No\tX\tY\tZ\n" * 200)
    reader = get_reader(fmt)
    assert not reader.sniff(path)
    check_both(reader, path, NOT_A[fmt])


@pytest.mark.realdata
@pytest.mark.parametrize(
    ("fmt", "source"), [(f, s) for s in sorted(REAL) for f in FORMATS if f != s]
)
def test_wrong_explicit_format(fmt, source):
    path = real_file(REAL[source])
    reader = get_reader(fmt)
    assert not reader.sniff(path)
    check_both(reader, path, NOT_A[fmt])


@pytest.mark.realdata
@pytest.mark.parametrize("fmt", sorted(REAL))
def test_detect_format_on_real_files(fmt):
    assert detect_format(real_file(REAL[fmt])) == fmt


def test_npy_file_is_not_taken_by_the_binary_readers(tmp_path):
    path = tmp_path / "pings.npy"
    np.save(path, np.zeros((3, 4, 3)))
    assert detect_format(path) == "npy"
    for fmt in ("gsf", "xtf", "all", "kmall"):
        check_both(get_reader(fmt), path, NOT_A[fmt])


def test_detect_format_errors(tmp_path, garbage):
    with pytest.raises(ReaderError, match="not a recognised sonar file") as err:
        detect_format(garbage)
    assert_one_line_error(err, garbage, "tried gsf, xtf, all, kmall, npy")
    empty = tmp_path / "empty.gsf"
    empty.write_bytes(b"")
    with pytest.raises(ReaderError, match="file is empty"):
        detect_format(empty)
    with pytest.raises(ReaderError, match="file not found"):
        detect_format(tmp_path / "missing.xtf")


@pytest.mark.parametrize("fmt", ["gsf", "xtf", "all", "kmall", "npy"])
def test_geographic_epsg_is_refused(fmt):
    with pytest.raises(ValueError, match=r"EPSG:4326 .* not a projected CRS"):
        get_reader(fmt, epsg=4326)


# -- corrupt and cut files ----------------------------------------------------------------


@pytest.mark.realdata
def test_gsf_corrupt_record_in_the_middle(tmp_path):
    data = bytearray(real_file(REAL["gsf"]).read_bytes())
    pos, k = 0, 0
    while k < 40:  # the 41st record
        n, word = struct.unpack_from(">II", data, pos)
        pos += 8 + n + (4 if word & 0x80000000 else 0)
        k += 1
    data[pos : pos + 8] = b"\xde\xad\xbe\xef\x7f\xff\xff\xff"
    path = tmp_path / "corrupt.gsf"
    path.write_bytes(bytes(data))
    assert get_reader("gsf").sniff(path)  # the header is fine
    check_both(get_reader("gsf"), path, f"corrupt GSF record at byte {pos}")


@pytest.mark.realdata
def test_xtf_corrupt_packet_in_the_middle(tmp_path):
    data = bytearray(real_file(REAL["xtf"]).read_bytes())
    pos = 1024
    for _ in range(100):
        pos += struct.unpack_from("<I", data, pos + 10)[0]
    data[pos : pos + 2] = b"\x00\x00"
    path = tmp_path / "corrupt.xtf"
    path.write_bytes(bytes(data))
    check_both(get_reader("xtf"), path, f"corrupt XTF packet at byte {pos} (magic 0x0000")


@pytest.mark.realdata
@pytest.mark.parametrize(
    ("fmt", "keep", "problem"),
    [
        ("gsf", 64, "holds no swath bathymetry pings"),  # header record only
        ("xtf", 1024, "holds no R2Sonic bathymetry packets"),  # file header only
        ("xtf", 1024 + 64 * 3 + 100, "holds no R2Sonic bathymetry packets"),
    ],
)
def test_file_without_pings(tmp_path, fmt, keep, problem):
    data = real_file(REAL[fmt]).read_bytes()
    if fmt == "gsf":
        n, _word = struct.unpack_from(">II", data, 0)
        keep = 8 + n
    path = tmp_path / f"short.{fmt}"
    path.write_bytes(data[:keep])
    assert get_reader(fmt).sniff(path)
    check_both(get_reader(fmt), path, problem)


@pytest.mark.realdata
def test_all_without_xyz88(tmp_path):
    data = real_file(REAL["all"]).read_bytes()
    kept, pos = b"", 0
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        if data[pos + 5] != 0x58:
            kept += data[pos : pos + 4 + n]
        pos += 4 + n
    path = tmp_path / "no_xyz.all"
    path.write_bytes(kept)
    assert get_reader("all").sniff(path)
    check_both(get_reader("all"), path, "holds no XYZ88 ('X') datagrams")


@pytest.mark.realdata
def test_all_without_positions(tmp_path):
    data = real_file(REAL["all"]).read_bytes()
    kept, pos = b"", 0
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        if data[pos + 5] != 0x50:
            kept += data[pos : pos + 4 + n]
        pos += 4 + n
    path = tmp_path / "no_pos.all"
    path.write_bytes(kept)
    check_both(get_reader("all"), path, "no position datagrams")
