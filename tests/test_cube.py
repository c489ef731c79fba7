"""The ping cube: schema, attributes, splits, xarray compatibility, bad input."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import zarr

from mbesreg.cube import SPLIT_NAMES, file_id_from_name, open_cube, write_cube
from mbesreg.io import get_reader
from mbesreg.io.base import ReaderError
from mbesreg.survey_files import resolve_files, split_by_file_id


def test_cube_schema(small_survey):
    cube = open_cube(small_survey.cube)
    g = zarr.open_group(small_survey.cube, mode="r")
    assert g.metadata.zarr_format == 3
    n = 120 + 260
    expect = {
        "xyz": ((n, 400, 3), np.float64, ("ping", "beam", "xyz")),
        "time": ((n,), np.float64, ("ping",)),
        "nav": ((n, 6), np.float64, ("ping", "nav_field")),
        "file_index": ((n,), np.int32, ("ping",)),
        "ping_in_file": ((n,), np.int64, ("ping",)),
        "split": ((n,), np.int8, ("ping",)),
    }
    for name, (shape, dtype, dims) in expect.items():
        a = g[name]
        assert a.shape == shape, name
        assert a.dtype == dtype, name
        assert tuple(a.metadata.dimension_names) == dims, name
        assert a.compressors, name  # compressed
    assert g["xyz"].chunks[0] < n or n <= 1000  # chunked along pings
    attrs = cube.attrs
    assert attrs["survey"] == "small"
    assert attrs["crs"] == "EPSG:32712"
    assert attrs["z_convention"] == "elevation_up"
    assert attrs["split_names"] == list(SPLIT_NAMES)
    assert attrs["nav_fields"] == ["x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "heading_deg"]
    assert "mbesreg_version" in attrs
    files = attrs["source_files"]
    assert [f["split"] for f in files] == ["train", "test"]
    for f in files:
        digest = hashlib.sha256((small_survey.raw / f["name"]).read_bytes()).hexdigest()
        assert f["sha256"] == digest
    assert sum(f["pings"] for f in files) == n


def test_cube_values(small_survey):
    cube = open_cube(small_survey.cube)
    xyz = cube.xyz[...]
    z = xyz[..., 2]
    assert np.nanmax(z) < -700  # elevation up: negative under the sea surface
    assert cube.split_ranges() == {"train": (0, 120), "test": (120, 380)}
    t = cube.array("time")
    assert np.all(np.diff(t[:120]) == pytest.approx(0.4, abs=0.011))  # 2.5 Hz, 0.01 s text
    assert cube.array("ping_in_file").tolist()[:3] == [0, 1, 2]
    assert cube.array("ping_in_file")[120] == 0
    nav = cube.array("nav")
    assert np.all(np.isfinite(nav))  # the simulator's sidecar fills the vehicle position
    # soundings lie around the vehicle track (within the swath)
    d = np.nanmax(np.linalg.norm(xyz[..., :2] - nav[:, None, :2], axis=2), axis=1)
    assert np.all(d < 260)


def test_xarray_opens_the_cube(small_survey):
    xr = pytest.importorskip("xarray")
    ds = xr.open_zarr(small_survey.cube, consolidated=False)
    assert ds["xyz"].dims == ("ping", "beam", "xyz")
    assert ds.sizes["ping"] == 380


def test_file_ids_and_splits(tmp_path):
    assert file_id_from_name("EM2040-0070-L12S01-20220120-045451.xyz") == 70
    assert file_id_from_name("R2Sonic2026_150708_0001.xtf") is None
    splits = {"train": [[12, 76]], "test": [[77, 84]], "val": [[85, 95]]}
    assert split_by_file_id(tmp_path / "EM2040-0012-a.xyz", splits) == "train"
    assert split_by_file_id(tmp_path / "EM2040-0084-a.xyz", splits) == "test"
    assert split_by_file_id(tmp_path / "EM2040-0096-a.xyz", splits) is None
    assert split_by_file_id(tmp_path / "anything.xtf", {"test": "*"}) == "test"
    with pytest.raises(ValueError, match="several splits"):
        split_by_file_id(tmp_path / "EM2040-0012-a.xyz", {"train": "*", "test": [[12, 12]]})


def test_unreadable_raw_file_leaves_no_cube(tmp_path):
    bad = tmp_path / "EM2040-0001-L01S01-20220120-000000.xyz"
    bad.write_text("this is not a NaviEdit export\n1 2 3\n")
    out = tmp_path / "cube" / "pings.zarr"
    with pytest.raises(ReaderError, match=r"EM2040-0001.*not a NaviEdit XYZ export"):
        write_cube(
            out,
            [bad],
            get_reader("xyz"),
            survey="bad",
            split_of_file=lambda f: "test",
            progress=False,
        )
    assert not out.exists()
    assert list((tmp_path / "cube").iterdir()) == []  # no temporary folder left either


def test_missing_raw_file_is_named(tmp_path):
    with pytest.raises(ReaderError, match=r"nope\.xyz: file not found"):
        write_cube(
            tmp_path / "c.zarr",
            [tmp_path / "nope.xyz"],
            get_reader("xyz"),
            survey="x",
            split_of_file=lambda f: "test",
            progress=False,
        )


def test_user_files_source(small_survey, tmp_path):
    raw = sorted(small_survey.raw.glob("*.xyz.gz"))
    survey = {
        "source": "files",
        "files": [str(small_survey.raw / "*.xyz.gz")],
        "splits": {"test": [[13, 13]]},
    }
    sf = resolve_files(survey)
    assert sf.files == raw
    assert [sf.split_of[str(f)] for f in raw] == [None, "test"]
    with pytest.raises(FileNotFoundError, match="no raw file matches"):
        resolve_files({"source": "files", "files": [str(tmp_path / "*.all")], "splits": {}})
