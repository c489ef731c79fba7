"""The workflow on the released DotsonEast patch format (survey.source: dotson).

A release-like folder is written from the session's simulated cube (100-ping patches every
20 pings, valid beams only, float32 absolute UTM with depth down, the authors' npz keys);
the workflow must read it as submaps (no cube) and run the benchmark from the pairs on.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import yaml
from support import ROOT

from mbesreg.cube import open_cube
from mbesreg.io.dotson import PATCH_FOLDER


def _write_release(cube_path, root):
    cube = open_cube(cube_path)
    a, b = cube.split_ranges()["test"]
    xyz = cube.xyz[a:b]
    d = root / "test" / PATCH_FOLDER
    d.mkdir(parents=True)
    for i, p0 in enumerate(range(0, xyz.shape[0] - 100 + 1, 20)):
        block = xyz[p0 : p0 + 100].reshape(-1, 3)
        block = block[np.all(np.isfinite(block), axis=1)].copy()
        block[:, 2] *= -1.0  # the release stores depth positive down
        np.savez(d / f"{i}.npz", submap=block.astype(np.float32), idx=i, ping_id_start=p0,
                 ping_id_end=p0 + 100, beam_id_start=0, beam_id_end=400, start_filename=77,
                 start_id_in_file=p0, end_filename=77, end_id_in_file=p0 + 100)  # fmt: skip
    return i + 1


def test_dotson_release_through_the_workflow(small_survey, tmp_path):
    n_patches = _write_release(small_survey.cube, tmp_path / "release")
    cfg = {
        "survey": {"name": "dotson-release", "source": "dotson",
                   "dotson_root": str(tmp_path / "release")},
        "pairs": {"overlaps": [0.6, 1.0]},
        "benchmark": {"shard_size": 20},
        "figures": {"example_pair": {"split": "test", "overlap": 1.0, "index": 0},
                    "tsne_points": 100},
        "methods": {"null": {"adapter": "null"}, "gt": {"adapter": "gt"},
                    "icp_p2p": {"adapter": "icp", "params": {"max_iterations": 30}}},
    }  # fmt: skip
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    p = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
         "--cores", "2", "--configfile", str(tmp_path / "c.yaml")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    res = tmp_path / "results" / "dotson-release"
    assert not (res / "cube").exists()  # the patches are the submaps: no cube stage
    man = pd.read_parquet(res / "submaps" / "manifest.parquet")
    assert len(man) == n_patches
    assert (man["split"] == "test").all()
    assert (man["origin_z"] < -700).all()  # depth down in the release -> elevation up
    summary = pd.read_csv(res / "tables" / "summary.csv", keep_default_na=False)
    assert len(summary) == 3 * 2
    gt = summary[summary["method"] == "gt"]
    assert np.allclose(gt["recall"].astype(float), 1.0)
    for f in ("trajectory", "example_pair", "consistency"):
        assert (res / "figures" / f"{f}.png").stat().st_size > 10_000
