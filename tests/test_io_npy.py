"""Reader of the authors' (pings, beams, 3) .npy arrays (mbesreg.io.npy)."""

from __future__ import annotations

import numpy as np
import pytest

from mbesreg.cube import open_cube, write_cube
from mbesreg.io import ReaderError, detect_format, get_reader
from mbesreg.io.npy import NpyPingsReader


def authors_array(n_pings=25, n_beams=400, seed=0):
    """An array like the authors': UTM 12S E/N, depth positive down, zeros for no sounding."""
    rng = np.random.default_rng(seed)
    a = np.zeros((n_pings, n_beams, 3))
    e = 445_000.0 + rng.uniform(0, 200, (n_pings, n_beams))
    n = 1_770_000.0 + rng.uniform(0, 200, (n_pings, n_beams))
    d = 600.0 + rng.uniform(0, 50, (n_pings, n_beams))
    a[..., 0], a[..., 1], a[..., 2] = e, n, d
    hole = rng.random((n_pings, n_beams)) < 0.12
    a[hole] = 0.0
    return a, hole


def read_all(reader, path, chunk_pings=1000):
    blocks = list(reader.read(path, chunk_pings=chunk_pings))
    return np.concatenate([b.xyz for b in blocks]), blocks


def test_npy_zero_beams_to_nan_and_depth_to_elevation(tmp_path):
    a, hole = authors_array()
    path = tmp_path / "EM2040-0070-L12-20190101-045451.npy"
    np.save(path, a)
    reader = NpyPingsReader(epsg=32712)
    assert reader.sniff(path)
    assert detect_format(path) == "npy"
    info = reader.info(path)
    assert info.epsg == 32712
    assert info.n_beams == 400
    assert info.extra["pings"] == 25
    xyz, blocks = read_all(reader, path, chunk_pings=10)
    assert [b.n_pings for b in blocks] == [10, 10, 5]
    np.testing.assert_array_equal(np.concatenate([b.ping_in_file for b in blocks]), np.arange(25))
    assert xyz.dtype == np.float64
    assert xyz.shape == (25, 400, 3)
    assert np.isnan(xyz[hole]).all()
    np.testing.assert_array_equal(xyz[~hole][:, :2], a[~hole][:, :2])  # float64, untouched
    np.testing.assert_array_equal(xyz[~hole][:, 2], -a[~hole][:, 2])
    assert np.isnan(np.concatenate([b.time for b in blocks])).all()
    assert np.isnan(np.concatenate([b.nav for b in blocks])).all()


def test_npy_partial_zero_beam_is_kept_and_nonfinite_dropped(tmp_path):
    a = np.zeros((2, 4, 3))
    a[0, 0] = (445_000.0, 0.0, 12.5)  # northing 0 but a real beam: not all-zero
    a[0, 1] = (np.nan, 1.0, 2.0)
    a[1, 3] = (1.0, 2.0, 3.0)
    path = tmp_path / "p.npy"
    np.save(path, a)
    xyz, _ = read_all(NpyPingsReader(), path)
    np.testing.assert_array_equal(xyz[0, 0], [445_000.0, 0.0, -12.5])
    np.testing.assert_array_equal(xyz[1, 3], [1.0, 2.0, -3.0])
    assert np.isnan(xyz[0, 1:]).all()
    assert np.isnan(xyz[1, :3]).all()


def test_npy_float32_and_elevation_option(tmp_path):
    a, hole = authors_array(n_pings=3, n_beams=5, seed=1)
    path = tmp_path / "f32.npy"
    np.save(path, a.astype(np.float32))
    xyz, _ = read_all(NpyPingsReader(depth_positive_down=False), path)
    assert xyz.dtype == np.float64
    np.testing.assert_array_equal(xyz[~hole][:, 2], a.astype(np.float32)[~hole][:, 2])
    assert NpyPingsReader().info(path).epsg is None


def test_npy_truncated_file_reads_complete_pings(tmp_path):
    a, _hole = authors_array(n_pings=30, n_beams=50)
    full = tmp_path / "full.npy"
    np.save(full, a)
    data = full.read_bytes()
    ping_bytes = 50 * 3 * 8
    short = tmp_path / "cut.npy"
    short.write_bytes(data[: len(data) - 7 * ping_bytes - 100])  # 22 pings, most of the 23rd
    assert NpyPingsReader().info(short).extra["pings"] == 22
    with pytest.warns(
        UserWarning, match=r"truncated \.npy.*30 pings.*22 complete.*dropped 8 pings \(1100 bytes"
    ):
        xyz, _ = read_all(NpyPingsReader(), short)
    expected, _ = read_all(NpyPingsReader(), full)
    np.testing.assert_array_equal(xyz, expected[:22])


@pytest.mark.parametrize(
    ("array", "problem"),
    [
        (np.zeros((4, 5)), r"expected a \(pings, beams, 3\) array, found shape \(4, 5\)"),
        (np.zeros((4, 5, 2)), r"found shape \(4, 5, 2\)"),
        (np.zeros((4, 5, 3), dtype=np.int32), "expected a float array, found dtype int32"),
    ],
)
def test_npy_wrong_array_is_a_reader_error(tmp_path, array, problem):
    path = tmp_path / "wrong.npy"
    np.save(path, array)
    with pytest.raises(ReaderError, match=problem) as err:
        NpyPingsReader().info(path)
    assert str(err.value).startswith(str(path))


def test_npy_object_array_is_refused_without_unpickling(tmp_path):
    path = tmp_path / "objects.npy"
    np.save(path, np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(ReaderError, match="found shape"):
        list(NpyPingsReader().read(path))


def test_npy_round_trip_through_cube(tmp_path):
    files = []
    arrays = []
    for k in range(2):
        a, _ = authors_array(n_pings=12 + k, n_beams=400, seed=k)
        files.append(tmp_path / f"EM2040-{77 + k:04d}-L01.npy")
        np.save(files[-1], a)
        arrays.append(a)
    reader = get_reader("npy", epsg=32712, sonar="Kongsberg EM2040")
    write_cube(
        tmp_path / "test.zarr", files, reader, survey="dotson", split_of_file=lambda _f: "test",
        chunk_pings=5, progress=False,
    )  # fmt: skip
    cube = open_cube(tmp_path / "test.zarr")
    assert (cube.n_pings, cube.n_beams) == (25, 400)
    assert cube.attrs["crs"] == "EPSG:32712"
    assert cube.attrs["sonar"] == "Kongsberg EM2040"
    assert [s["file_id"] for s in cube.attrs["source_files"]] == [77, 78]
    assert [s["pings"] for s in cube.attrs["source_files"]] == [12, 13]
    np.testing.assert_array_equal(cube.array("file_index"), [0] * 12 + [1] * 13)
    np.testing.assert_array_equal(cube.array("ping_in_file"), [*range(12), *range(13)])
    xyz = cube.xyz[...]
    both = np.concatenate(arrays)
    empty = (both == 0).all(axis=-1)
    assert np.isnan(xyz[empty]).all()
    np.testing.assert_array_equal(xyz[~empty][:, 2], -both[~empty][:, 2])
