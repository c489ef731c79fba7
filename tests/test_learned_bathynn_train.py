"""BathyNN training through the shared loop, and the registration adapter after a short
overfit (a known transform recovered), its failure status and bad input."""

import json

import numpy as np
import pytest
import torch

from mbesreg.learned import train as train_mod
from mbesreg.learned.bathynn import build_bathynn
from mbesreg.learned.bathynn.convert import load_any, to_upstream_state_dict
from mbesreg.learned.bathynn.loss import training_loss
from mbesreg.learned.bathynn.recipe import DEFAULTS, BathyNNTrainer, resample_exact
from mbesreg.learned.data import ArrayPairs, make_synthetic_pair
from mbesreg.learned.weights import load_model
from mbesreg.methods import bathynn as adapter
from mbesreg.methods.base import MethodContext

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")

FAST = {"ransac_iterations": 5000}


def _errors(T, T_gt):
    c = (np.trace(T[:3, :3].T @ T_gt[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1)))), float(
        np.linalg.norm(T[:3, 3] - T_gt[:3, 3])
    )


@pytest.fixture(scope="module")
def easy_pair():
    return make_synthetic_pair(3, n_points=2000, yaw_deg=8.0, shift_m=(4.0, -3.0, 0.5))


@pytest.fixture(scope="module")
def overfit_model(easy_pair):
    """The tiny network after 12 Adam steps (lr 3e-3) on the easy pair itself."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = build_bathynn("tiny")
    t = [torch.from_numpy(a[None].astype(np.float32)) for a in
         (easy_pair.points_src, easy_pair.points_ref, easy_pair.T_ref_src_gt)]  # fmt: skip
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(12):
        loss, _ = training_loss(model, *t, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    torch.set_num_threads(prev)
    return model.eval()


def test_defaults_have_the_forks_full_recipe():
    full = {**DEFAULTS["common"], **DEFAULTS["full"]}
    assert full["lr"] == 1e-5 and full["step_gamma"] == 0.95 and full["step_size_epochs"] == 1
    assert full["batch_size"] == 16 and full["epochs"] == 10 and full["max_points"] == 7000
    assert full["margin"] == 1.0 and full["pos_radius_m"] == 1.0
    assert full["overlap_radius_m"] == 85.0 and full["n_negatives"] == 5
    assert full["negative_far_fraction"] == 0.85
    assert build_bathynn("full").arch["num_keypoints"] == 512


def test_resample_exact():
    rng = np.random.default_rng(0)
    pts = np.arange(30.0).reshape(10, 3)
    out = resample_exact(pts, 8, 5, rng)
    assert out.shape == (8, 3) and len({tuple(r) for r in out}) == 8
    up = resample_exact(pts, 14, 5, rng)
    assert up.shape == (14, 3) and len({tuple(r) for r in up}) == 10  # all + repeats
    with pytest.raises(ValueError, match="4 points is too small"):
        resample_exact(pts[:4], 8, 5, rng)


def test_train_through_the_shared_loop(tmp_path):
    assert train_mod.recipe("bathynn").TRAINER is BathyNNTrainer
    pairs = [make_synthetic_pair(i, n_points=2000) for i in range(3)]
    train_set, val_set = ArrayPairs.from_pairs(pairs[:2]), ArrayPairs.from_pairs(pairs[2:])
    params = {"profile": "tiny", "epochs": 2, "max_val_pairs": 1}

    def run(out):
        return train_mod.train(
            "bathynn", train_set, val_set, out, params, device="cpu", seed=4, progress=False
        )

    s1 = run(tmp_path / "a")
    log = s1["log"]
    assert [r["epoch"] for r in log] == [1, 2]
    assert all(np.isfinite(r["train_loss"]) and 0.0 <= r["val_ir"] <= 1.0 for r in log)
    assert log[1]["lr"] == pytest.approx(1e-3 * 0.95**2)  # StepLR per epoch
    model = load_any(s1["checkpoint"])
    assert model.arch["size_submap"] == 2000 and model.profile == "tiny"
    cfg = json.loads((tmp_path / "a" / "config.json").read_text())
    assert cfg["params"]["n_negatives"] == 5
    # the same seed trains the same weights
    s2 = run(tmp_path / "b")
    a, b = model.state_dict(), load_any(s2["checkpoint"]).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # fine-tuning starts from the given weights; another method's model is refused
    p = train_mod.resolve_params("bathynn", params)
    t = BathyNNTrainer(train_set, val_set, tmp_path / "c", p, torch.device("cpu"), 0, False)
    t.build(model)
    assert torch.equal(t.model.state_dict()["descriptor.mlp.lins.0.weight"],
                       a["descriptor.mlp.lins.0.weight"])  # fmt: skip
    # ... also from the upstream .pt format (the fork fine-tuned sin0627_19.pt)
    up = tmp_path / "sin0627_19.pt"
    torch.save({"epoch": 19, "model_state_dict": to_upstream_state_dict(model)}, up)
    t.build(load_model(up))
    assert t.model.arch["size_submap"] == 2000  # the profile's sizes, the file's weights
    assert torch.equal(t.model.state_dict()["detector.score.weight"], a["detector.score.weight"])
    from mbesreg.learned.fcgf import build_fcgf

    with pytest.raises(ValueError, match="not a BathyNN one"):
        t.build(build_fcgf("tiny"))


def test_adapter_recovers_a_known_transform(easy_pair, overfit_model):
    """Identity is 8 deg / 5 m off; after the overfit RANSAC on the keypoints (score
    threshold 0: the threshold's own test is below) lands within 2 deg and 1.5 m (the
    RANSAC inlier distance)."""
    ctx = MethodContext(model=overfit_model, seed=0)
    res = adapter.register(
        easy_pair.points_src, easy_pair.points_ref, {**FAST, "keypoint_threshold": 0.0},
        context=ctx,
    )  # fmt: skip
    assert res.status == "ok"
    rre, rte = _errors(res.T_ref_src_pred, easy_pair.T_ref_src_gt)
    assert rre < 2.0 and rte < 1.5, (rre, rte)
    assert res.features_src.shape == (2000, 32) and res.features_ref.shape == (2000, 32)
    assert res.diagnostics["n_keypoints_src"] == 1460
    # the descriptors match across the pair: mutual-NN inlier ratio well above chance
    from mbesreg.learned.train import inlier_ratio
    from mbesreg.learned.trainer import validation_mutual_nn

    i, j = validation_mutual_nn(res.features_src, res.features_ref)
    T = easy_pair.T_ref_src_gt
    assert inlier_ratio(easy_pair.points_src, easy_pair.points_ref, T, i, j, 2.0) > 0.1
    # the same seed gives the same result
    again = adapter.register(
        easy_pair.points_src, easy_pair.points_ref, {**FAST, "keypoint_threshold": 0.0},
        context=ctx,
    )  # fmt: skip
    assert np.array_equal(again.T_ref_src_pred, res.T_ref_src_pred)
    # the 4-DoF RANSAC path on the same keypoint descriptors
    res4 = adapter.register(
        easy_pair.points_src, easy_pair.points_ref,
        {"keypoint_threshold": 0.0, "ransac_method": "4dof"}, context=ctx,
    )  # fmt: skip
    rre4, rte4 = _errors(res4.T_ref_src_pred, T)
    assert rre4 < 2.0 and rte4 < 1.5, (rre4, rte4)
    assert res4.features_src.shape == (2000, 32) and res4.diagnostics["ransac_method"] == "4dof"


def test_no_keypoint_above_threshold_is_identity(easy_pair, overfit_model):
    ctx = MethodContext(model=overfit_model, seed=0)
    res = adapter.register(
        easy_pair.points_src, easy_pair.points_ref, {"keypoint_threshold": 1e9}, context=ctx
    )
    assert res.status == "no_keypoints"
    assert np.array_equal(res.T_ref_src_pred, np.eye(4))
    assert res.features_src.shape == (2000, 32)
    assert adapter.DEFAULTS["keypoint_threshold"] == 0.7 and adapter.DEFAULTS["ransac_n"] == 3
    # upstream's quantile rule keeps about the top 30 % of the candidates of each cloud
    res = adapter.register(
        easy_pair.points_src,
        easy_pair.points_ref,
        {**FAST, "keypoint_threshold": None},
        context=ctx,
    )
    d = res.diagnostics
    assert 0.2 * 1460 < min(d["n_keypoints_src"], d["n_keypoints_ref"]) <= 0.31 * 1460
    assert max(d["n_keypoints_src"], d["n_keypoints_ref"]) < 0.5 * 1460


def test_adapter_bad_input(easy_pair, overfit_model, tmp_path):
    ctx = MethodContext(model=overfit_model, seed=0)
    with pytest.raises(ValueError, match="1000 points is too small"):
        adapter.register(easy_pair.points_src[:1000], easy_pair.points_ref, FAST, context=ctx)
    with pytest.raises(ValueError, match="unknown bathynn parameters"):
        adapter.register(easy_pair.points_src, easy_pair.points_ref, {"nope": 1}, context=ctx)
    with pytest.raises(TypeError, match=r"bathynn needs context\.model"):
        adapter.register(easy_pair.points_src, easy_pair.points_ref, FAST)
    from mbesreg.learned.checkpoint import save_checkpoint
    from mbesreg.learned.fcgf import build_fcgf

    with pytest.raises(ValueError, match="not a BathyNN one"):
        adapter.load_model(save_checkpoint(tmp_path / "f.pt", build_fcgf("tiny")))
    model = adapter.load_model(save_checkpoint(tmp_path / "b.pt", overfit_model), device="cpu")
    f = adapter.features(easy_pair.points_src, {}, MethodContext(model=model, seed=0))
    assert f.shape == (2000, 32)
