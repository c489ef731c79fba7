"""Training: outputs, determinism, resuming after an interruption, the pair-file reader."""

from __future__ import annotations

import csv
import json

import numpy as np
import pandas as pd
import pytest
import torch

import mbesreg.learned.trainer as trainer_mod
from mbesreg.learned.checkpoint import load_checkpoint
from mbesreg.learned.data import ArrayPairs, ZarrPairs, as_pair_set, make_synthetic_pair
from mbesreg.learned.train import default_params, resolve_device, resolve_params, train

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _pairs(n, seed0=10):
    return [
        make_synthetic_pair(seed0 + i, size_m=(30.0, 20.0), n_points=600, overlap_shift_m=5.0)
        for i in range(n)
    ]


SMALL = {"epochs": 2, "batch_size": 2, "max_pairs_per_epoch": None, "max_points": 400}


class _Interrupted(RuntimeError):
    pass


def _interrupt_after_epoch_1(epoch):
    if epoch == 1:
        raise _Interrupted("simulated interruption")


def _same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_default_parameters_and_paper_differences():
    tiny, full = default_params("fcgf", "tiny"), default_params("fcgf", "full")
    assert (tiny["batch_size"], full["batch_size"]) == (2, 4)  # MBES data config vs paper
    assert full["epochs"] == 100
    assert full["lr"] == 0.01
    assert full["scheduler"] == "onecycle"
    assert (full["pos_margin"], full["neg_margin"], full["pos_radius_m"]) == (0.4, 3.0, 1.5)
    dgr = default_params("dgr", "full")
    assert (dgr["batch_size"], dgr["epochs"], dgr["lr"], dgr["exp_gamma"]) == (8, 20, 1e-3, 0.9)
    assert tiny["max_points"] == 2000
    with pytest.raises(ValueError, match="unknown fcgf training parameters"):
        resolve_params("fcgf", {"epoch": 3})
    with pytest.raises(ValueError, match="profile"):
        resolve_params("dgr", {"profile": "medium"})
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected


def test_train_writes_outputs_and_is_deterministic(tmp_path):
    train_pairs, val = _pairs(3), _pairs(1, seed0=50)
    out = tmp_path / "run"
    summary = train(
        "fcgf", [ArrayPairs.from_pairs(train_pairs)], val, out, SMALL, device="cpu", progress=False
    )
    assert summary["epochs"] == 2
    assert summary["resumed_from_epoch"] is None
    assert (out / "checkpoint.pt").is_file()
    assert not (out / "checkpoint.partial.pt").exists()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["method"] == "fcgf"
    assert cfg["params"]["profile"] == "tiny"
    assert cfg["params"]["batch_size"] == 2
    assert cfg["seed"] == 0
    with open(out / "train_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert list(rows[0]) == ["epoch", "train_loss", "val_fmr", "val_ir", "lr", "seconds"]
    assert all(np.isfinite(float(r["train_loss"])) for r in rows)
    assert all(0.0 <= float(r["val_fmr"]) <= 1.0 for r in rows)
    png = (out / "train_log.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"matplotlib" not in png  # saved without the Software tag
    ckpt = load_checkpoint(out / "checkpoint.pt")
    assert ckpt["method"] == "fcgf"
    assert ckpt["profile"] == "tiny"
    assert ckpt["epoch"] == 2
    assert ckpt["best"]["epoch"] in (1, 2)
    assert {"optimizer", "scheduler", "rng_state", "config", "last_model_state"} <= set(ckpt)
    # the same configuration trains the same weights
    again = train(
        "fcgf",
        [ArrayPairs.from_pairs(train_pairs)],
        val,
        tmp_path / "again",
        SMALL,
        device="cpu",
        progress=False,
    )
    ckpt2 = load_checkpoint(again["checkpoint"])
    assert _same_state(ckpt["model_state"], ckpt2["model_state"])
    assert _same_state(ckpt["last_model_state"], ckpt2["last_model_state"])
    other_seed = train(
        "fcgf",
        [ArrayPairs.from_pairs(train_pairs)],
        val,
        tmp_path / "seed1",
        SMALL,
        device="cpu",
        seed=1,
        progress=False,
    )
    ckpt3 = load_checkpoint(other_seed["checkpoint"])
    assert not _same_state(ckpt["last_model_state"], ckpt3["last_model_state"])


@pytest.mark.parametrize("method", ["fcgf", "dgr"])
def test_resume_after_interruption_gives_the_same_weights(tmp_path, monkeypatch, method):
    train_pairs, val = ArrayPairs.from_pairs(_pairs(3)), _pairs(1, seed0=50)
    extra = {}
    if method == "dgr":
        fcgf = train("fcgf", [train_pairs], val, tmp_path / "fcgf", SMALL, progress=False)
        extra["fcgf_checkpoint"] = fcgf["checkpoint"]
    ref = train(method, [train_pairs], val, tmp_path / "ref", SMALL, progress=False, **extra)
    out = tmp_path / "interrupted"
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", _interrupt_after_epoch_1)
    with pytest.raises(_Interrupted):
        train(method, [train_pairs], val, out, SMALL, progress=False, **extra)
    assert (out / "checkpoint.partial.pt").is_file()
    assert not (out / "checkpoint.pt").exists()
    partial = load_checkpoint(out / "checkpoint.partial.pt")
    assert partial["epoch"] == 1
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", lambda epoch: None)
    resumed = train(method, [train_pairs], val, out, SMALL, progress=False, **extra)
    assert resumed["resumed_from_epoch"] == 1
    assert not (out / "checkpoint.partial.pt").exists()
    a, b = load_checkpoint(ref["checkpoint"]), load_checkpoint(resumed["checkpoint"])
    assert _same_state(a["model_state"], b["model_state"])
    assert _same_state(a["last_model_state"], b["last_model_state"])
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert sa.keys() == sb.keys()
    assert all(torch.equal(sa[k]["exp_avg"], sb[k]["exp_avg"]) for k in sa)
    assert a["scheduler"] == b["scheduler"]
    assert [r["train_loss"] for r in a["log"]] == [r["train_loss"] for r in b["log"]]


def test_resume_with_a_different_configuration_raises(tmp_path, monkeypatch):
    pairs, val = ArrayPairs.from_pairs(_pairs(2)), _pairs(1, seed0=50)
    out = tmp_path / "run"
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", _interrupt_after_epoch_1)
    with pytest.raises(_Interrupted):
        train("fcgf", [pairs], val, out, SMALL, progress=False)
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", lambda epoch: None)
    with pytest.raises(ValueError, match="different training configuration"):
        train("fcgf", [pairs], val, out, {**SMALL, "lr": 0.02}, progress=False)


def test_dgr_needs_an_fcgf_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="fcgf_checkpoint"):
        train("dgr", _pairs(1), _pairs(1), tmp_path, SMALL, progress=False)


def _write_pair_files(tmp_path, pairs):
    import zarr

    n = len(pairs)
    table = pd.DataFrame(
        {
            "pair_id": [f"p{i}" for i in range(n)],
            "split": ["train"] * n,
            "overlap": [0.6] * n,
            "index": list(range(n)),
            "src_submap": list(range(n)),
            "ref_submap": [i + 2 for i in range(n)],
            "T_ref_src_gt": [p.T_ref_src_gt.reshape(16).tolist() for p in pairs],
            "centroid": [[0.0, 0.0, -40.0]] * n,
            "seed": [7] * n,
        }
    )
    parquet = tmp_path / "pairs.parquet"
    table.to_parquet(parquet)
    store = tmp_path / "clouds.zarr"
    g = zarr.open_group(str(store), mode="w", zarr_format=3)
    g.create_array("src", data=np.stack([p.points_src for p in pairs]).astype(np.float32))
    g.create_array("ref", data=np.stack([p.points_ref for p in pairs]).astype(np.float32))
    return parquet, store


def test_reads_pairs_parquet_and_clouds_zarr(tmp_path):
    pairs = _pairs(3)
    parquet, store = _write_pair_files(tmp_path, pairs)
    zp = ZarrPairs(parquet, store)
    assert len(zp) == 3
    p1 = zp[1]
    assert p1.pair_id == "p1"
    assert p1.points_src.shape == (600, 3)
    assert p1.points_src.dtype == np.float64
    assert np.array_equal(p1.T_ref_src_gt, pairs[1].T_ref_src_gt)
    assert np.allclose(p1.points_ref, pairs[1].points_ref, atol=1e-5)  # float32 on disk
    combined = as_pair_set([(parquet, store), pairs[0]])
    assert len(combined) == 4
    assert combined[3].pair_id == pairs[0].pair_id
    summary = train(
        "fcgf",
        [(parquet, store)],
        [(parquet, store)],
        tmp_path / "run",
        {**SMALL, "epochs": 1, "max_val_pairs": 1},
        progress=False,
    )
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["train_pairs"] == [f"{parquet}|{store}"]
    assert len(summary["log"]) == 1


def test_submap_pairs_draw_afresh_each_epoch_as_the_protocol(small_survey):
    from mbesreg.geometry import invert_transform
    from mbesreg.learned.data import SubmapPairs
    from mbesreg.pairs import PairConfig, open_pairs

    cfg = PairConfig()
    src = SubmapPairs(small_survey.submaps, "test", [0.6, 1.0], cfg)
    data = open_pairs(*small_survey.pairs("test", 1.0))
    n06 = len(open_pairs(*small_survey.pairs("test", 0.6)))
    assert len(src) == n06 + len(data)  # the pairs stage's pairs of both levels
    src.set_epoch(1)
    a = src[n06]  # level 1.0, pair 0
    again = src[n06]
    assert np.array_equal(a.points_src, again.points_src)  # deterministic per (pair, epoch)
    src.set_epoch(2)
    b = src[n06]
    assert a.points_src.shape == b.points_src.shape == (cfg.n_points, 3)
    assert not np.allclose(a.T_ref_src_gt, b.T_ref_src_gt)  # a new yaw and translation
    assert not np.allclose(a.T_ref_src_gt, data.T_ref_src_gt(0))  # never the benchmark's pair
    for pair in (a, b):
        T_pert = invert_transform(pair.T_ref_src_gt)
        yaw = np.degrees(np.arctan2(T_pert[1, 0], T_pert[0, 0]))
        assert 0.0 <= yaw < cfg.rot_max_z_deg
        assert np.all(np.abs(T_pert[:3, 3]) <= np.asarray(cfg.trans_max_m))
        # the ground truth maps the source onto the reference: most source points have a
        # reference point within 3 jitter sigmas after mapping (the clouds overlap fully)
        from scipy.spatial import cKDTree

        moved = pair.points_src @ pair.T_ref_src_gt[:3, :3].T + pair.T_ref_src_gt[:3, 3]
        d, _ = cKDTree(pair.points_ref).query(moved)
        assert np.median(d) < 1.5
    assert "fresh draw per epoch" in src.describe()


def test_training_on_fresh_pairs_writes_provenance_and_stops_at_a_time_limit(
    small_survey, tmp_path
):
    from mbesreg.learned.checkpoint import sha256_file
    from mbesreg.learned.data import SubmapPairs

    src = SubmapPairs(small_survey.submaps, "test", [1.0])
    val = [small_survey.pairs("test", 1.0)]
    params = {**SMALL, "epochs": 5, "max_pairs_per_epoch": 2, "max_val_pairs": 1}
    s = train("fcgf", [src], val, tmp_path / "run", params, progress=False, time_limit_s=0.0)
    assert s["epochs"] == 1 and len(s["log"]) == 1  # stopped after the first epoch
    prov = json.loads((tmp_path / "run" / "provenance.json").read_text())
    assert prov["sha256"] == sha256_file(tmp_path / "run" / "checkpoint.pt")
    assert prov["seed"] == 0 and prov["params"]["epochs"] == 5 and prov["epochs"] == 1
    assert prov["train_pairs"][0].endswith("fresh draw per epoch")
    assert len(prov["train_log"]) == 1 and prov["epoch_time_s"] > 0
    assert prov["threads"] == 1
    assert "commit" in prov and "dirty" in prov
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["voxel_size_m"] == 1.0


def test_voxel_size_follows_the_model():
    from mbesreg.learned.checkpoint import model_voxel_size
    from mbesreg.learned.fcgf import build_fcgf

    model = build_fcgf("tiny")
    assert model_voxel_size(model, None, method="fcgf") == 1.0  # nothing recorded: 1 m
    model.voxel_size_m = 2.0
    assert model_voxel_size(model, None, method="fcgf") == 2.0
    assert model_voxel_size(model, 2.0, method="fcgf") == 2.0
    with pytest.raises(ValueError, match=r"trained at 2\.0 m voxels"):
        model_voxel_size(model, 1.0, method="fcgf")
