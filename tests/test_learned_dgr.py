"""DGR: inlier network sizes, Procrustes and refinement, a short overfit and the adapter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mbesreg.learned.data import ArrayPairs, make_synthetic_pair
from mbesreg.learned.dgr import (
    DGR_INLIER_PROFILES,
    build_dgr,
    inlier_bce_loss,
    procrustes_loss,
    register_dgr,
    robust_refinement,
    rotation_from_6d,
)
from mbesreg.learned.fcgf import ResUNet, count_parameters
from mbesreg.learned.losses import weighted_procrustes
from mbesreg.learned.sparse import HYPERCROSS
from mbesreg.learned.train import train
from mbesreg.methods import dgr as dgr_method
from mbesreg.methods.base import MethodContext
from mbesreg.registration_open3d import icp_point_to_point

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _rot(axis, angle_rad):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K


def _errors(T_pred, T_gt):
    E = np.linalg.inv(T_gt) @ T_pred
    rre = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    return float(rre), float(np.linalg.norm(T_pred[:3, 3] - T_gt[:3, 3]))


def test_inlier_network_parameter_counts():
    with torch.device("meta"):  # 236 M parameters: count without allocating them
        full = ResUNet(**DGR_INLIER_PROFILES["full"])
        cross_full_width = ResUNet(**{**DGR_INLIER_PROFILES["full"], "region": HYPERCROSS})
    assert count_parameters(full) == 235_926_689
    assert full.conv1.kernel.shape == (729, 1, 32)
    assert count_parameters(cross_full_width) == 4_217_633
    tiny = build_dgr("tiny").inlier
    assert tiny.arch["region"] == HYPERCROSS
    assert tiny.conv1.kernel.shape == (13, 1, 8)
    assert count_parameters(tiny) == 264_521
    assert tiny.final.kernel.shape == (1, 16, 1)


def test_weighted_procrustes_recovers_transform_and_ignores_zero_weights():
    rng = np.random.default_rng(0)
    R = _rot([0.2, -0.3, 1.0], 0.4)
    t = np.array([3.0, -2.0, 0.5])
    x = rng.normal(0, 10, (60, 3))
    y = x @ R.T + t
    y[40:] = rng.normal(0, 10, (20, 3))  # outliers
    w = torch.ones(60, dtype=torch.float64, requires_grad=True)
    mask = torch.cat([torch.ones(40), torch.zeros(20)]).double()
    R_est, t_est, wsum = weighted_procrustes(torch.from_numpy(x), torch.from_numpy(y), w * mask)
    assert np.allclose(R_est.detach().numpy(), R, atol=1e-9)
    assert np.allclose(t_est.detach().numpy(), t, atol=1e-9)
    assert wsum.item() == pytest.approx(40.0)
    assert np.linalg.det(R_est.detach().numpy()) == pytest.approx(1.0)
    (R_est.sum() + t_est.sum()).backward()
    assert torch.isfinite(w.grad).all()
    assert float(w.grad[40:].abs().sum()) == 0.0


def test_procrustes_and_bce_losses():
    R_gt = torch.eye(3).repeat(3, 1, 1)
    t_gt = torch.zeros(3, 3)
    R_pred = torch.from_numpy(np.stack([_rot([0, 0, 1], 0.1)] * 3)).float()
    t_pred = torch.tensor([[3.0, 4.0, 0.0]] * 3)
    loss, valid = procrustes_loss(R_pred, t_pred, R_gt, t_gt, torch.tensor([50.0, 5.0, 11.0]))
    assert valid.tolist() == [True, False, True]
    assert loss.item() == pytest.approx(0.1 + 5.0, abs=1e-5)
    none, _ = procrustes_loss(R_pred, t_pred, R_gt, t_gt, torch.tensor([1.0, 2.0, 3.0]))
    assert none is None
    logits = torch.tensor([2.0, -1.0, 0.0])
    labels = torch.tensor([True, False, True])
    expected = -(
        math.log(1 / (1 + math.exp(-2))) + math.log(1 - 1 / (1 + math.exp(1))) + math.log(0.5)
    )
    assert inlier_bce_loss(logits, labels).item() == pytest.approx(expected / 3, abs=1e-6)


def test_rotation_from_6d_and_robust_refinement():
    R = _rot([1.0, 2.0, 3.0], 0.7)
    r6 = torch.from_numpy(np.r_[R[:, 0], R[:, 1]] * np.r_[[2.0] * 3, [0.5] * 3])
    assert np.allclose(rotation_from_6d(r6).numpy(), R, atol=1e-12)
    rng = np.random.default_rng(1)
    x = rng.uniform(-20, 20, (300, 3))
    R_gt, t_gt = _rot([0, 0, 1], np.deg2rad(6.0)), np.array([2.0, -1.0, 0.3])
    y = x @ R_gt.T + t_gt + rng.normal(0, 0.05, x.shape)
    R0 = torch.from_numpy(_rot([0, 0, 1], np.deg2rad(4.0))).float()
    R_est, t_est, info = robust_refinement(
        torch.from_numpy(x), torch.from_numpy(y), torch.ones(300), R0, torch.tensor([1.0, 0, 0])
    )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_est, t_est
    T_gt = np.eye(4)
    T_gt[:3, :3], T_gt[:3, 3] = R_gt, t_gt
    rre, rte = _errors(T, T_gt)
    assert rre < 0.05
    assert rte < 0.05
    assert 1 <= info["iterations"] <= 1000


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny FCGF (30 steps) and a tiny DGR inlier net on top (45 steps) on one pair."""
    torch.set_num_threads(1)
    pair = make_synthetic_pair(
        1,
        size_m=(40.0, 30.0),
        n_points=1200,
        overlap_shift_m=6.7,
        yaw_deg=8.0,
        shift_m=(7.0, -5.0, 0.5),
    )
    common = {"epochs": 1, "batch_size": 1, "max_pairs_per_epoch": None, "max_points": None}
    fcgf_dir = tmp_path_factory.mktemp("fcgf")
    fcgf = train(
        "fcgf",
        [ArrayPairs.from_pairs([pair] * 30)],
        [pair],
        fcgf_dir,
        common,
        device="cpu",
        progress=False,
    )
    dgr_dir = tmp_path_factory.mktemp("dgr")
    summary = train(
        "dgr",
        [ArrayPairs.from_pairs([pair] * 45)],
        [pair],
        dgr_dir,
        {**common, "lr": 0.003},
        device="cpu",
        progress=False,
        fcgf_checkpoint=fcgf["checkpoint"],
    )
    from mbesreg.learned import load_model

    return pair, summary, load_model(summary["checkpoint"], "cpu")


def test_dgr_training_learns_inliers(trained):
    _, summary, model = trained
    row = summary["log"][-1]
    base = row["val_putative_inlier_ratio"]
    assert 0.05 < base < 0.6
    assert row["val_inlier_precision"] > 1.5 * base  # better than the putative matches
    assert model.method == "dgr"
    assert all(not p.requires_grad for p in model.fcgf.parameters())


def test_adapter_weighted_procrustes_path_recovers_transform(trained):
    pair, _, model = trained
    ctx = MethodContext(model=model, seed=0)
    # The pair is too far off for ICP alone (2 m, from identity) ...
    res_icp = icp_point_to_point(pair.points_src, pair.points_ref, np.eye(4), distance_m=2.0)
    rre_icp, rte_icp = _errors(res_icp.T_ref_src, pair.T_ref_src_gt)
    assert rre_icp > 3.0 or rte_icp > 3.0
    # ... DGR fixes it. The small cloud (~900 putative matches instead of ~6.5k) needs a
    # lower weight-sum threshold than the fork's 500 for the Procrustes branch.
    res = dgr_method.register(
        pair.points_src, pair.points_ref, {"wsum_threshold": 50.0}, threads=1, context=ctx
    )
    assert res.status == "ok"
    assert res.diagnostics["wsum"] >= 50.0
    assert "refine" in res.diagnostics
    rre, rte = _errors(res.T_ref_src_pred, pair.T_ref_src_gt)
    assert rre < 1.0
    assert rte < 0.75
    res = res.with_correspondences()
    assert res.corr_src.max() < len(pair.points_src)
    assert len(res.corr_src) == len(res.corr_ref) > 50


def test_adapter_safeguard_path(trained):
    pair, _, model = trained
    ctx = MethodContext(model=model, seed=0)
    res = dgr_method.register(
        pair.points_src, pair.points_ref, {"wsum_threshold": 1e9}, context=ctx
    )
    assert res.status == "safeguard"
    assert res.diagnostics["safeguard_checkers"] is True  # tiny profile default
    assert res.iterations == 80_000
    rre, rte = _errors(res.T_ref_src_pred, pair.T_ref_src_gt)
    assert rre < 1.0
    assert rte < 0.75
    default = dgr_method.register(pair.points_src, pair.points_ref, {}, context=ctx)
    expected = "ok" if default.diagnostics["wsum"] >= 500 else "safeguard"
    assert default.status == expected
    assert default.diagnostics["wsum_threshold"] == 500.0


def test_adapter_safeguard_4dof_option(trained):
    """``safeguard_method: 4dof``: the yaw + translation RANSAC recovers the pure-yaw pair,
    draws fewer samples than the cap, and is deterministic for a seed."""
    pair, _, model = trained
    params = {"wsum_threshold": 1e9, "safeguard_method": "4dof"}
    ctx = MethodContext(model=model, seed=3)
    res = dgr_method.register(pair.points_src, pair.points_ref, params, context=ctx)
    assert res.status == "safeguard"
    assert res.diagnostics["safeguard_method"] == "4dof"
    assert 0 < res.iterations < 80_000
    rre, rte = _errors(res.T_ref_src_pred, pair.T_ref_src_gt)
    assert rre < 1.0
    assert rte < 0.75
    again = dgr_method.register(pair.points_src, pair.points_ref, params, context=ctx)
    np.testing.assert_array_equal(again.T_ref_src_pred, res.T_ref_src_pred)
    with pytest.raises(ValueError, match="safeguard_method"):
        register_dgr(model, pair.points_src, pair.points_ref, {"safeguard_method": "5dof"})


def test_register_dgr_rejects_unknown_parameters_and_models(trained):
    pair, _, model = trained
    with pytest.raises(ValueError, match="unknown"):
        register_dgr(model, pair.points_src, pair.points_ref, {"wsum": 3})
    with pytest.raises(TypeError, match="DGR"):
        dgr_method.register(pair.points_src, pair.points_ref, {}, context=MethodContext())
