"""User-supplied weights: checked by sha256, installed instead of training (DAG and code)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import yaml
from support import ROOT

from mbesreg.learned.checkpoint import ChecksumError, save_checkpoint, sha256_file
from mbesreg.learned.fcgf import build_fcgf
from mbesreg.methods.fcgf import load_model
from mbesreg.pipeline import import_weights


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("weights") / "fcgf-user.pt"
    model = build_fcgf("tiny")
    model.method = "fcgf"
    model.profile = "tiny"
    save_checkpoint(path, model)
    return path


def test_import_checks_the_digest_and_installs(weights, tmp_path):
    out = tmp_path / "models" / "fcgf" / "checkpoint.pt"
    import_weights(weights, out, sha256_file(weights))
    assert out.read_bytes() == weights.read_bytes()
    model = load_model(out, {}, "cpu")
    assert sum(p.numel() for p in model.parameters()) == 549_080  # the tiny FCGF
    bad = tmp_path / "bad.pt"
    with pytest.raises(ChecksumError, match=re.escape(str(weights))):
        import_weights(weights, bad, "0" * 64)
    assert not bad.exists()


@pytest.mark.slow
def test_dag_uses_the_weights_instead_of_training(weights, tmp_path):
    cfg = yaml.safe_load((ROOT / "config" / "tiny.yaml").read_text())
    cfg["methods"]["fcgf"] = {"adapter": "fcgf", "weights": str(weights),
                              "weights_sha256": sha256_file(weights)}  # fmt: skip
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    p = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
         "-n", "--cores", "1", "--configfile", str(path)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    out = p.stdout
    assert re.search(r"rule import_weights:\n.*\n\s+output: results/tiny-sim/models/fcgf/", out)
    trained = re.findall(r"rule train_model:.*?wildcards: survey=tiny-sim, method=(\w+)", out,
                         re.S)  # fmt: skip
    # DGR still trains, on the imported FCGF's features (and the other learned methods)
    assert sorted(trained) == ["bathynn", "dgr", "heightnet", "predator"]
