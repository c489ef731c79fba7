"""Predator's recipe through ``mbesreg.learned.train.train``: it trains, calibrates the
neighbour caps, switches the saliency loss on, selects, and is deterministic."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbesreg.learned.data import ArrayPairs, make_synthetic_pair
from mbesreg.learned.predator.ops import calibrate_neighbors
from mbesreg.learned.train import default_params, train
from mbesreg.learned.weights import load_model

pytestmark = pytest.mark.usefixtures("one_torch_thread")

PARAMS = {
    "profile": "tiny",
    "epochs": 2,
    "max_pairs_per_epoch": 3,
    "max_points": 900,
    "max_val_pairs": 2,
    "selection": "last",
    "saliency_recall_threshold": -1.0,  # on after the first validation
}


def _pairs(seeds):
    pairs = [make_synthetic_pair(s, n_points=1000, size_m=(45.0, 30.0)) for s in seeds]
    return ArrayPairs.from_pairs(pairs)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train_set, val_set = _pairs([0, 1, 2]), _pairs([7, 8])
        out = []
        for name in ("a", "b"):
            d = tmp_path_factory.mktemp(f"predator_{name}")
            out.append(
                train("predator", train_set, val_set, d, PARAMS, seed=0, progress=False, threads=1)
            )
        return out, train_set
    finally:
        torch.set_num_threads(prev)


def test_defaults_are_the_forks():
    full = default_params("predator", "full")
    assert full["epochs"] == 10 and full["batch_size"] == 1 and full["lr"] == 0.05
    assert (full["momentum"], full["weight_decay"], full["exp_gamma"]) == (0.98, 1e-6, 0.95)
    assert full["log_scale"] == 16.0 and full["max_correspondences"] == 256
    assert (full["w_circle"], full["w_overlap"], full["w_saliency"]) == (1.0, 1.0, 0.0)
    assert full["selection"] == "last"
    for profile in ("tiny", "cpu", "full"):
        p = default_params("predator", profile)
        for key in ("epochs", "batch_size", "max_pairs_per_epoch", "max_points", "max_val_pairs"):
            assert key in p
        assert p["ir_threshold_m"] == 2.0 and p["fmr_threshold"] == 0.05 and p["deterministic"]


def test_training_writes_a_loadable_checkpoint(runs):
    (summary, _), train_set = runs
    log = summary["log"]
    assert [r["epoch"] for r in log] == [1, 2] and summary["best_epoch"] == 2
    for r in log:
        assert np.isfinite(r["train_loss"])
        assert {"val_fmr", "val_ir", "val_recall", "val_circle_loss", "w_saliency"} <= set(r)
    # the saliency weight the epoch trained with: 0, then 1 after the switch
    assert [r["w_saliency"] for r in log] == [0.0, 1.0]
    assert log[1]["lr"] == pytest.approx(0.05 * 0.95**2)
    model = load_model(summary["checkpoint"], "cpu")
    assert model.method == "predator" and model.profile == "tiny" and model.voxel_size_m == 1.0
    # neighbour caps calibrated on the training pairs, as the fork, and kept in the arch
    clouds = [(train_set[i].points_src, train_set[i].points_ref) for i in range(3)]
    assert model.arch["neighbor_limits"] == calibrate_neighbors(clouds)


def test_training_is_deterministic(runs):
    (a, b), _ = runs
    sa = load_model(a["checkpoint"], "cpu").state_dict()
    sb = load_model(b["checkpoint"], "cpu").state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert [r["train_loss"] for r in a["log"]] == [r["train_loss"] for r in b["log"]]


class _Interrupted(RuntimeError):
    pass


def _interrupt_after_epoch_1(epoch):
    if epoch == 1:
        raise _Interrupted("simulated interruption")


def test_resume_restores_the_saliency_switch(runs, tmp_path, monkeypatch):
    import mbesreg.learned.trainer as trainer_mod

    (full_run, _), train_set = runs
    val_set = _pairs([7, 8])
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", _interrupt_after_epoch_1)
    with pytest.raises(_Interrupted):
        train("predator", train_set, val_set, tmp_path, PARAMS, seed=0, progress=False, threads=1)
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", lambda epoch: None)
    resumed = train(
        "predator", train_set, val_set, tmp_path, PARAMS, seed=0, progress=False, threads=1
    )
    assert resumed["resumed_from_epoch"] == 1
    assert [r["w_saliency"] for r in resumed["log"]] == [0.0, 1.0]
    sa = load_model(full_run["checkpoint"], "cpu").state_dict()
    sb = load_model(resumed["checkpoint"], "cpu").state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
