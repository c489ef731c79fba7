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
import pytest
import yaml
from support import ROOT, authors_pair, save_results, write_dotson_release

from mbesreg.tables import read_summary


@pytest.mark.slow
def test_dotson_release_through_the_workflow(small_survey, tmp_path):
    n_patches = write_dotson_release(small_survey.cube, tmp_path / "release")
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
    _authors_results_join_the_tables(tmp_path, cfg, res, man)


def _authors_results_join_the_tables(work, cfg, res, man):
    """adapter external with format authors: a folder of the authors' result files per
    level, matched to our pairs by patch index (one pair of ours left without a result,
    one result of theirs for a pair we do not have)."""
    rng = np.random.default_rng(5)
    index = man.set_index("submap_id")["index_in_split"]
    for r in ("0.6", "1.0"):
        pairs = pd.read_parquet(res / "pairs" / "test" / f"overlap~{r}" / "pairs.parquet")
        results = {}
        for i, row in enumerate(pairs.itertuples()):
            if r == "1.0" and i == 0:
                continue  # no result of theirs for our first pair at 1.0
            d = authors_pair(i, int(index[row.src_submap]), int(index[row.ref_submap]), True, rng)
            T_gt = np.vstack([d["transform_gt"].astype(np.float64), [0, 0, 0, 1]])
            d["transform_pred"] = T_gt  # their perfect prediction
            results[i] = d
        results[len(pairs)] = authors_pair(len(pairs), 900, 902, True, rng)  # not ours
        folder = work / "authors" / "test" / r
        folder.mkdir(parents=True)
        save_results(folder / f"pairs_0_to_{len(pairs)}_res.npz", results)
    cfg["methods"]["theirs"] = {"adapter": "external", "format": "authors",
                                "predictions": "authors/{split}/{overlap}"}  # fmt: skip
    (work / "c2.yaml").write_text(yaml.safe_dump(cfg))
    args = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(work),
            "--cores", "2", "--configfile", str(work / "c2.yaml")]  # fmt: skip
    p = subprocess.run(args, capture_output=True, text=True, check=False)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    pred = pd.read_parquet(res / "predictions" / "theirs" / "test" / "overlap~1.0.parquet")
    assert pred["status"].tolist()[0] == "authors: no result"
    assert (pred["status"].iloc[1:] == "ok").all() and set(pred["adapter"]) == {"external"}
    summary = read_summary(res / "tables" / "summary.csv").set_index(["method", "overlap"])
    n = summary.loc[("theirs", 1.0), "n_pairs"]
    assert summary.loc[("theirs", 0.6), "recall_all"] == 1.0
    assert summary.loc[("theirs", 1.0), "recall_all"] == pytest.approx((n - 1) / n)
    log = (work / "logs" / "import_predictions" / "dotson-release" / "theirs.log").read_text()
    assert "1 authors' result(s) match no pair" in log
    # a changed result file reruns that method's import and metrics only
    np.savez(folder / "extra.npz", results={})
    p = subprocess.run([*args, "-n"], capture_output=True, text=True, check=False)
    assert "import_predictions" in p.stdout and "metrics" in p.stdout
    assert "predict_shard" not in p.stdout
