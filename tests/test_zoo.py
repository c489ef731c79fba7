"""The model zoo: the shipped files, and updating / checking a zoo from a training run."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
import yaml
from support import ROOT

from mbesreg.cli import main as cli
from mbesreg.learned.checkpoint import ChecksumError, sha256_file
from mbesreg.learned.data import ArrayPairs, make_synthetic_pair
from mbesreg.learned.train import train
from mbesreg.learned.weights import load_model
from mbesreg.methods import MethodContext, get_adapter
from mbesreg.pipeline import import_weights
from mbesreg.zoo import ZooError, check_profile, check_zoo, read_index, update_zoo

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ZOO = ROOT / "models"


@pytest.mark.slow
def test_shipped_models_match_their_index_and_load_into_the_cpu_profiles():
    index = read_index(ZOO)
    assert {"fcgf-cpu", "dgr-cpu"} <= set(index)
    total = 0
    for name, e in index.items():
        path = ZOO / e["file"]
        total += path.stat().st_size
        assert sha256_file(path) == e["sha256"], f"{path} does not match models/zoo.json"
        model = load_model(path, "cpu", sha256=e["sha256"])
        assert e["profile"] == "cpu"
        check_profile(model, "cpu", path)
        assert model.voxel_size_m == e["voxel_size_m"]
        prov = json.loads((ZOO / f"{name}.json").read_text())
        assert prov["zoo_sha256"] == e["sha256"] and prov["seed"] == 0
        assert prov["train_log"] and prov["commit"]
        assert "train-cpu/submaps" in prov["train_pairs"][0]  # the training survey's train split
        pair = make_synthetic_pair(1, n_points=7000)
        f = np.asarray(
            get_adapter(e["method"]).features(pair.points_src, None, MethodContext(model=model))
        )
        assert np.isfinite(f).all() and f.shape == (7000, 32)
        assert np.allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-4)
    assert total <= 30 * 2**20
    assert len(check_zoo(ZOO)) == len(index)
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    learned = ("fcgf", "dgr", "predator", "bathynn", "heightnet")
    assert {e["method"] for e in index.values()} == set(learned)
    for m in learned:  # the default benchmark uses the zoo
        spec = cfg["methods"][m]
        e = index[f"{m}-cpu"]
        assert spec["weights"] == f"models/{e['file']}"
        assert spec["weights_sha256"] == e["sha256"] and spec["profile"] == "cpu"
    readme = (ZOO / "README.md").read_text()
    for e in index.values():
        assert e["sha256"][:16] in readme


def _tiny_run(tmp_path):
    pairs = [make_synthetic_pair(s, size_m=(30.0, 20.0), n_points=600, overlap_shift_m=5.0)
             for s in range(3)]  # fmt: skip
    params = {"profile": "tiny", "epochs": 1, "batch_size": 2, "max_pairs_per_epoch": None,
              "max_points": 400}  # fmt: skip
    out = tmp_path / "run" / "models" / "fcgf"
    train("fcgf", [ArrayPairs.from_pairs(pairs[:2])], [pairs[2]], out, params, progress=False)
    return out.parent


def test_update_and_check_a_zoo(tmp_path, capsys):
    models = _tiny_run(tmp_path)
    zoo = tmp_path / "zoo"
    zoo.mkdir()
    (zoo / "README.md").write_text("# zoo\n<!-- zoo-table:begin -->\nold\n<!-- zoo-table:end -->\n")
    assert update_zoo(models, zoo) == ["fcgf-tiny: new"]
    e = read_index(zoo)["fcgf-tiny"]
    assert e["parameters"] == 549_080 and e["epochs"] == 1 and e["voxel_size_m"] == 1.0
    slim = zoo / "fcgf-tiny.pt"
    assert slim.stat().st_size < (models / "fcgf" / "checkpoint.pt").stat().st_size
    a = load_model(slim).state_dict()
    b = load_model(models / "fcgf" / "checkpoint.pt").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert "fcgf-tiny.pt" in (zoo / "README.md").read_text()
    assert "old" not in (zoo / "README.md").read_text()
    # the same run again: the exported file is byte-identical
    assert update_zoo(models, zoo) == ["fcgf-tiny: identical to the shipped file"]
    assert cli(["zoo", "check", "--zoo", str(zoo)]) == 0
    assert "fcgf-tiny: sha256 ok" in capsys.readouterr().out
    # a retrained model with other weights: the largest weight difference is reported
    state = torch.load(models / "fcgf" / "checkpoint.pt", weights_only=True)
    state["model_state"]["final.bias"] += 0.25
    torch.save(state, models / "fcgf" / "checkpoint.pt")
    (line,) = update_zoo(models, zoo)
    assert re.fullmatch(
        r"fcgf-tiny: differs from the shipped file; largest weight difference 0\.25", line
    )
    # a zoo file that no longer matches its index
    slim.write_bytes(slim.read_bytes() + b"x")
    with pytest.raises(ChecksumError, match=re.escape(str(slim))):
        check_zoo(zoo)
    assert cli(["zoo", "check", "--zoo", str(zoo)]) == 2
    assert "sha256 mismatch" in capsys.readouterr().err
    with pytest.raises(ZooError, match="no trained models"):
        update_zoo(tmp_path / "nothing", zoo)


def test_weights_of_another_profile_fail_naming_the_file(tmp_path):
    models = _tiny_run(tmp_path)
    ckpt = models / "fcgf" / "checkpoint.pt"
    out = tmp_path / "installed.pt"
    import_weights(ckpt, out, sha256_file(ckpt), profile="tiny")
    assert out.is_file()
    bad = tmp_path / "bad.pt"
    with pytest.raises(
        ZooError, match=re.escape(str(ckpt)) + r".*do not fit the fcgf profile 'full'"
    ):
        import_weights(ckpt, bad, sha256_file(ckpt), profile="full")
    assert not bad.exists()
