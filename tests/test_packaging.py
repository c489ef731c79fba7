"""The package as ``pip install .`` makes it: a wheel of what a clone holds, and the command
line run from that wheel alone, from another folder."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support import ROOT, write_npy_pings

#: What the build reads (pyproject's readme is README.md; the package lives in src/).
BUILD_INPUTS = ("pyproject.toml", "README.md", "src/")


def _clone_files() -> list[str]:
    """The build inputs a clone of this checkout holds (tracked and new, not ignored)."""
    git = ["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"]
    p = subprocess.run(git, capture_output=True, text=True, check=False)
    if p.returncode == 0:
        files = [f for f in p.stdout.split("\0") if f and (ROOT / f).is_file()]
    else:  # not a git checkout: every file but caches
        files = [f.relative_to(ROOT).as_posix() for f in ROOT.rglob("*") if f.is_file()
                 and "__pycache__" not in f.parts and ".egg-info" not in str(f)]  # fmt: skip
    return sorted(f for f in files if f in BUILD_INPUTS or f.startswith(BUILD_INPUTS[2]))


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> tuple[Path, list[str]]:
    """The wheel built (offline, no build isolation) from a copy of the clone's files, and
    the package files of that copy (paths under src/)."""
    clone = tmp_path_factory.mktemp("clone")
    files = _clone_files()
    for f in files:
        (clone / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, clone / f)
    out = tmp_path_factory.mktemp("dist")
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "--no-index", "--quiet", "-w", str(out), str(clone)],
                       capture_output=True, text=True, check=False)  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    (whl,) = out.glob("mbesreg-*.whl")
    package = [f.removeprefix("src/") for f in files if f.startswith("src/mbesreg/")]
    return whl, package


def test_the_wheel_holds_the_package_and_its_data(wheel):
    whl, package = wheel
    with zipfile.ZipFile(whl) as z:
        names = set(z.namelist())
        schema = z.read("mbesreg/config.schema.yaml")
        entry_points = z.read("mbesreg-0.1.0.dist-info/entry_points.txt").decode()
    # every file of the package: the modules, py.typed and the config schema, which
    # mbesreg.config reads at run time (the one file it reads from the package)
    assert "mbesreg/config.schema.yaml" in package and "mbesreg/learned/fcgf/network.py" in package
    assert sorted(set(package) - names) == []
    assert schema == (ROOT / "src" / "mbesreg" / "config.schema.yaml").read_bytes()
    # nothing else: no tests, workflow, configs or models
    others = {n for n in names if not n.startswith("mbesreg-0.1.0.dist-info/")} - set(package)
    assert sorted(others) == []
    assert "mbesreg = mbesreg.cli:main" in entry_points


@pytest.mark.slow
def test_the_installed_wheel_runs_the_command_line(wheel, small_survey, tmp_path):
    whl, _ = wheel
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet",
                    "--target", str(site), str(whl)], check=True, capture_output=True)  # fmt: skip
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    mbesreg = site / "bin" / "mbesreg"  # the console script pip wrote

    def run(*argv) -> str:
        p = subprocess.run([str(a) for a in argv], cwd=elsewhere, env=env, capture_output=True,
                           text=True, check=False, timeout=300)  # fmt: skip
        assert p.returncode == 0, f"{argv}: {p.stdout}{p.stderr}"
        return p.stdout

    probe = (
        "import json, mbesreg; from mbesreg.config import SCHEMA_PATH; "
        "from mbesreg.learned.train import source_commit; "
        "print(json.dumps([mbesreg.__file__, str(SCHEMA_PATH), source_commit()]))"
    )
    file, schema, commit = json.loads(run(sys.executable, "-c", probe))
    assert Path(file).is_relative_to(site) and Path(schema).is_relative_to(site)
    assert commit == {"commit": None, "dirty": None}  # no checkout around an installed package
    assert "ingest" in run(mbesreg, "--help") and "import-results" in run(mbesreg, "--help")
    # the config schema is read from the package
    tiny = ROOT / "config" / "tiny.yaml"
    load = f"from mbesreg.config import load_config; print(load_config({str(tiny)!r})['survey'])"
    assert "'name': 'tiny-sim'" in run(sys.executable, "-c", load)

    cube = elsewhere / "dotson.zarr"
    out = run(mbesreg, "ingest", "--format", "npy", "--epsg", 32712, "--split", "test",
              "--no-progress", "--output", cube, *write_npy_pings(tmp_path))  # fmt: skip
    assert "10 pings x 8 beams from 2 npy file(s), EPSG:32712" in out
    info = json.loads(run(mbesreg, "info", "--json", cube))
    assert info["pings"] == 10 and info["valid_fraction"] == pytest.approx(0.75)
    assert info["extent"]["z"] == [-601.0, -600.0]
    assert "valid       75.00 % (60 of 80 beams)" in run(mbesreg, "info", cube)

    # the ground truth as a CSV of predictions, scored on the session's pairs
    pairs_path, _ = small_survey.pairs("test", 0.6)
    pairs = pd.read_parquet(pairs_path)
    T = np.stack([np.asarray(t, dtype=float).reshape(4, 4) for t in pairs["T_ref_src_gt"]])
    cols = {f"t{i}{j}": T[:, i, j] for i in range(4) for j in range(4)}
    preds = elsewhere / "gt.csv"
    pd.DataFrame({"pair_id": pairs["pair_id"], **cols}).to_csv(preds, index=False)
    row = json.loads(run(mbesreg, "evaluate", preds, "--pairs", pairs_path.parent, "--json"))
    assert row["method"] == "gt" and row["n_pairs"] == len(pairs) > 0
    assert row["recall_all"] == 1.0
