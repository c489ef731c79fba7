"""One survey line cut into train / val / test blocks by ping ranges (survey.ping_splits):
the cube's per-ping splits, the submaps of each block, and the config's checks."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from support import write_npy_pings

from mbesreg.config import ConfigError, check_config, validate_schema
from mbesreg.cube import SPLIT_NAMES, open_cube
from mbesreg.pipeline import build_cube
from mbesreg.submaps import build_submaps

SURVEY = {"name": "line", "source": "files", "format": "npy", "epsg": 32712}


def _config(tmp_path, ping_splits, pings_per_submap=2):
    raw = {
        "survey": {**SURVEY, "files": [str(tmp_path / "*.npy")], "ping_splits": ping_splits},
        "submaps": {"pings_per_submap": pings_per_submap, "ping_step": 1},
        "methods": {"null": {"adapter": "null"}},
    }
    return check_config(validate_schema(raw))


def test_ping_ranges_become_the_splits_and_blocks(tmp_path):
    # two files of 6 + 4 pings, read as one line of 10: train 0-2, test 5-9, pings 3-4 none
    write_npy_pings(tmp_path)
    cfg = _config(tmp_path, {"train": [0, 3], "test": [5, 10]})
    cube = build_cube(cfg["survey"], None, tmp_path / "cube.zarr")
    codes = cube.array("split")
    train, test = SPLIT_NAMES.index("train"), SPLIT_NAMES.index("test")
    assert codes.tolist() == [train] * 3 + [-1, -1] + [test] * 5
    assert cube.split_ranges() == {"train": (0, 3), "test": (5, 10)}
    assert [s["split"] for s in open_cube(tmp_path / "cube.zarr").attrs["source_files"]] == [
        None,
        None,
    ]
    manifest = build_submaps(tmp_path / "cube.zarr", tmp_path / "m.parquet",
                             tmp_path / "s.zarr", pings_per_submap=2, ping_step=1,
                             progress=False)  # fmt: skip
    # 3 pings -> submaps at 0, 1; 5 pings (5-9) -> at 5, 6, 7, 8; the test block spans both
    # files (pings 5 of the first, then the second's 4)
    assert manifest["split"].tolist() == ["train"] * 2 + ["test"] * 4
    assert manifest["block"].tolist() == ["train"] * 2 + ["test"] * 4
    assert manifest["ping_start"].tolist() == [0, 1, 5, 6, 7, 8]
    assert manifest["file_start"].iloc[2] != manifest["file_end"].iloc[-1]


def test_a_range_past_the_last_ping_names_the_files_and_writes_nothing(tmp_path):
    write_npy_pings(tmp_path)
    cfg = _config(tmp_path, {"test": [4, 12]})
    with pytest.raises(ValueError, match=r"ping_splits\.test: pings \[4, 12\) are not within "
                                         r"the 10 pings of EM2040-0085-L0\.npy"):  # fmt: skip
        build_cube(cfg["survey"], None, tmp_path / "cube.zarr")
    assert not (tmp_path / "cube.zarr").exists()


def test_ranges_closer_than_a_submap_or_shorter_than_one_are_config_errors(tmp_path):
    apart = r"ping_splits\.test: starts 1 pings after train ends; keep splits at least one"
    with pytest.raises(ConfigError, match=apart + r" submap \(2 pings\)"):
        _config(tmp_path, {"train": [0, 4], "test": [5, 10]})
    with pytest.raises(ConfigError, match=r"ping_splits\.val: \[3, 4\) holds 1 pings, fewer "):
        _config(tmp_path, {"val": [3, 4]})
    raw = {"survey": {"name": "s", "ping_splits": {"test": [0, 10]}},
           "methods": {"null": {"adapter": "null"}}}  # fmt: skip
    with pytest.raises(ConfigError, match=r"ping_splits: only for survey\.source files"):
        check_config(validate_schema(copy.deepcopy(raw)))


def test_without_ping_splits_the_files_keep_their_splits(tmp_path):
    write_npy_pings(tmp_path)
    raw = {"survey": {**SURVEY, "files": [str(tmp_path / "*.npy")], "splits": {"test": "*"}},
           "methods": {"null": {"adapter": "null"}}}  # fmt: skip
    cfg = check_config(validate_schema(raw))
    cube = build_cube(cfg["survey"], None, tmp_path / "cube.zarr")
    assert (cube.array("split") == SPLIT_NAMES.index("test")).all()
    assert np.unique([s["split"] for s in cube.attrs["source_files"]]).tolist() == ["test"]
