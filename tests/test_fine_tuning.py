"""Fine-tuning and training at another length scale: scaled pairs, the initial weights as
epoch 0, the time budget, the config keys."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
import yaml
from support import ROOT

import mbesreg.learned.trainer as trainer_mod
from mbesreg.config import ConfigError, apply_length_scale, check_config, validate_schema
from mbesreg.learned.checkpoint import load_checkpoint, sha256_file
from mbesreg.learned.data import ArrayPairs, ScaledPairs, make_synthetic_pair
from mbesreg.learned.train import train
from mbesreg.pipeline import train_model

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = {"profile": "tiny", "epochs": 1, "batch_size": 2, "max_pairs_per_epoch": None,
        "max_points": 1500, "max_val_pairs": 1, "n_positives": 32}  # fmt: skip


def _pairs(n, seed0=0, scale=1.0):
    out = []
    for s in range(n):
        p = make_synthetic_pair(seed0 + s, n_points=1500)
        p.points_src = p.points_src * scale
        p.points_ref = p.points_ref * scale
        p.T_ref_src_gt = p.T_ref_src_gt.copy()
        p.T_ref_src_gt[:3, 3] *= scale
        out.append(p)
    return out


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_scaled_pairs_divide_clouds_and_translation():
    pair = _pairs(1)[0]
    scaled = ScaledPairs(ArrayPairs.from_pairs([pair]), 0.1)
    got = scaled[0]
    np.testing.assert_allclose(got.points_src, pair.points_src / 0.1)
    np.testing.assert_allclose(got.points_ref, pair.points_ref / 0.1)
    np.testing.assert_array_equal(got.T_ref_src_gt[:3, :3], pair.T_ref_src_gt[:3, :3])
    np.testing.assert_allclose(got.T_ref_src_gt[:3, 3], pair.T_ref_src_gt[:3, 3] / 0.1)
    assert np.array_equal(pair.T_ref_src_gt, _pairs(1)[0].T_ref_src_gt)  # source untouched
    assert len(scaled) == 1 and scaled.describe().endswith("|length scale 0.1")
    with pytest.raises(ValueError, match="length_scale"):
        ScaledPairs(ArrayPairs.from_pairs([pair]), 0.0)


def test_training_at_half_scale_learns_the_same_weights(tmp_path):
    # a survey half the size, trained at length_scale 0.5, is the same training as the
    # full-size pairs at 1 (x * 0.5 / 0.5 is exact in binary floating point)
    full = train_model("heightnet", [ArrayPairs.from_pairs(_pairs(3))],
                       _pairs(1, seed0=50), tmp_path / "full" / "checkpoint.pt", TINY,
                       device="cpu")  # fmt: skip
    half = train_model("heightnet", [ArrayPairs.from_pairs(_pairs(3, scale=0.5))],
                       _pairs(1, seed0=50, scale=0.5), tmp_path / "half" / "checkpoint.pt",
                       TINY, device="cpu", length_scale=0.5)  # fmt: skip
    a, b = load_checkpoint(full["checkpoint"]), load_checkpoint(half["checkpoint"])
    assert _same(a["model_state"], b["model_state"])
    assert [r["val_ir"] for r in a["log"]] == [r["val_ir"] for r in b["log"]]
    # unscaled, the half-size pairs train another model
    other = train_model("heightnet", [ArrayPairs.from_pairs(_pairs(3, scale=0.5))],
                        _pairs(1, seed0=50, scale=0.5), tmp_path / "other" / "checkpoint.pt",
                        TINY, device="cpu")  # fmt: skip
    assert not _same(a["model_state"], load_checkpoint(other["checkpoint"])["model_state"])


def test_fine_tuning_starts_from_the_weights_and_keeps_them_unless_beaten(tmp_path):
    train_pairs, val = [ArrayPairs.from_pairs(_pairs(3))], _pairs(1, seed0=50)
    start = train("heightnet", train_pairs, val, tmp_path / "start", TINY, device="cpu",
                  progress=False)  # fmt: skip
    init = start["checkpoint"]
    # a learning rate of 0: no epoch can beat the initial weights, which stay the model
    still = {**TINY, "epochs": 2, "lr": 0.0}
    s = train_model("heightnet", train_pairs, val, tmp_path / "ft0" / "checkpoint.pt", still,
                    device="cpu", init_checkpoint=init,
                    init_sha256=sha256_file(init))  # fmt: skip
    log = s["log"]
    assert [r["epoch"] for r in log] == [0, 1, 2] and np.isnan(log[0]["train_loss"])
    # epoch 0 validates the starting weights: the start's own validation of them
    assert log[0]["val_ir"] == start["log"][-1]["val_ir"]
    assert s["best_epoch"] == 0
    ck = load_checkpoint(s["checkpoint"])
    assert _same(ck["model_state"], load_checkpoint(init)["model_state"])
    assert ck["config"]["init_checkpoint"] == f"{init}|sha256:{sha256_file(init)}"
    # with a learning rate the weights move away from the start
    moving = train_model("heightnet", train_pairs, val, tmp_path / "ft1" / "checkpoint.pt",
                         {**TINY, "epochs": 1, "lr": 1e-2}, device="cpu",
                         init_checkpoint=init)  # fmt: skip
    last = load_checkpoint(moving["checkpoint"])["last_model_state"]
    assert not _same(last, load_checkpoint(init)["model_state"])
    with pytest.raises(
        ValueError,
        match=r"sha256 mismatch for weights file \S*start/checkpoint"
        r"\.pt: expected 0{64}, got [0-9a-f]{64}",
    ):
        train_model("heightnet", train_pairs, val, tmp_path / "bad" / "checkpoint.pt", TINY,
                    device="cpu", init_checkpoint=init, init_sha256="0" * 64)  # fmt: skip
    assert not (tmp_path / "bad").exists()  # refused before anything was written


def test_time_budget_stops_before_an_epoch_that_would_not_fit(tmp_path, monkeypatch):
    # a clock on which every epoch takes 10 s: with 25 s, epoch 2 ends at 20 s and a third
    # would end at 30 s, so training stops after epoch 2 (the best of the two is kept)
    clock = {"t": 0.0}
    monkeypatch.setattr(trainer_mod.time, "perf_counter", lambda: clock["t"])

    def tick(epoch):
        clock["t"] += 10.0

    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", tick)
    params = {**TINY, "epochs": 5}
    s = train("heightnet", [ArrayPairs.from_pairs(_pairs(2))], _pairs(1, seed0=50),
              tmp_path / "run", params, device="cpu", progress=False,
              time_limit_s=25.0)  # fmt: skip
    assert s["epochs"] == 2 and [r["epoch"] for r in s["log"]] == [1, 2]
    s = train("heightnet", [ArrayPairs.from_pairs(_pairs(2))], _pairs(1, seed0=50),
              tmp_path / "run30", params, device="cpu", progress=False,
              time_limit_s=30.0)  # fmt: skip
    assert s["epochs"] == 3


def validate_config(raw: dict) -> dict:
    return check_config(validate_schema(apply_length_scale(raw)))


def _config(**heightnet_ft) -> dict:
    cfg = yaml.safe_load((ROOT / "config" / "tiny.yaml").read_text())
    cfg["methods"]["heightnet_ft"] = {"adapter": "heightnet", "train": {"profile": "cpu"},
                                      **heightnet_ft}  # fmt: skip
    return cfg


def test_config_keys_of_fine_tuning(tmp_path):
    zoo = str(ROOT / "models" / "heightnet-cpu.pt")
    cfg = validate_config(_config(init_weights=zoo, max_minutes=15))
    assert cfg["methods"]["heightnet_ft"]["max_minutes"] == 15
    assert cfg["methods"]["heightnet"]["init_weights"] is None  # the schema's default
    cases = [
        (_config(init_weights=str(tmp_path / "none.pt")), r"init_weights: .*none\.pt not found"),
        (_config(init_weights_sha256="a" * 64), r"heightnet_ft\.init_weights_sha256: no init"),
        (_config(max_minutes=0), r"max_minutes"),
    ]  # fmt: skip
    gicp = _config()
    gicp["methods"]["gicp_small"]["max_minutes"] = 5
    cases.append((gicp, r"gicp_small\.max_minutes: only for a learned method trained"))
    given = _config()
    given["methods"]["heightnet_ft"] = {"adapter": "heightnet", "weights": zoo,
                                        "init_weights": zoo}  # fmt: skip
    cases.append((given, r"heightnet_ft\.init_weights: only for a learned method trained"))
    dgr = _config()
    dgr["methods"]["dgr"]["init_weights"] = zoo
    cases.append((dgr, r"dgr\.init_weights: DGR starts from the FCGF"))
    for raw, match in cases:
        with pytest.raises(ConfigError, match=match):
            validate_config(copy.deepcopy(raw))
