"""FCGF: architecture, loss, voxelisation, a short overfit and the adapter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbesreg.learned.data import ArrayPairs, make_synthetic_pair, voxelize
from mbesreg.learned.fcgf import (
    batched_input,
    build_fcgf,
    count_parameters,
    extract_features,
    hardest_contrastive_loss,
)
from mbesreg.learned.train import train
from mbesreg.methods import fcgf as fcgf_method
from mbesreg.methods.base import MethodContext, MethodResult

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _errors(T_pred, T_gt):
    E = np.linalg.inv(T_gt) @ T_pred
    rre = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    return float(rre), float(np.linalg.norm(T_pred[:3, 3] - T_gt[:3, 3]))


def _test_pair():
    # 40 x 30 m of synthetic seafloor, 1200 points (~1 per m^2), yaw 8 deg, shift 8.6 m:
    # far outside what ICP from identity fixes (see test_learned_dgr).
    return make_synthetic_pair(
        1,
        size_m=(40.0, 30.0),
        n_points=1200,
        overlap_shift_m=6.7,
        yaw_deg=8.0,
        shift_m=(7.0, -5.0, 0.5),
    )


@pytest.fixture(scope="module")
def overfit(tmp_path_factory):
    """Tiny FCGF overfit on one pair: 40 steps (one epoch of the pair repeated), lr 0.01."""
    torch.set_num_threads(1)
    pair = _test_pair()
    out_dir = tmp_path_factory.mktemp("fcgf_overfit")
    summary = train(
        "fcgf",
        [ArrayPairs.from_pairs([pair] * 40)],
        [pair],
        out_dir,
        {"epochs": 1, "batch_size": 1, "max_pairs_per_epoch": None, "max_points": None},
        device="cpu",
        seed=0,
        progress=False,
    )
    from mbesreg.learned import load_model

    return pair, summary, load_model(summary["checkpoint"], "cpu")


def test_full_profile_has_the_authors_parameter_count():
    assert count_parameters(build_fcgf("full")) == 8_753_408


def test_tiny_profile_is_a_quarter_width():
    tiny = build_fcgf("tiny")
    assert tiny.arch["channels"] == [8, 16, 32, 64]
    assert tiny.arch["tr_channels"] == [16, 16, 16, 32]
    assert count_parameters(tiny) == 549_080  # ~1/16 of full: conv params scale with width^2
    assert tiny.conv1.kernel.shape == (125, 1, 8)
    assert tiny.conv3_tr.kernel.shape == (27, 32 + 32, 16)  # cat(decoder t4, encoder c3)
    assert tiny.final.bias.shape == (32,)
    assert tiny.norm1.bn.momentum == 0.05
    with pytest.raises(ValueError, match="profile"):
        build_fcgf("huge")


def test_voxelize_floor_first_point_and_inverse():
    pts = np.array([[0.2, 0.3, -0.1], [1.5, 0.0, 0.0], [0.9, 0.1, -0.9], [-0.1, 0.0, 0.0]])
    v = voxelize(pts, 1.0)
    assert v.coords.tolist() == [[0, 0, -1], [1, 0, 0], [-1, 0, 0]]
    assert v.index.tolist() == [0, 1, 3]  # first point of each voxel, in order of appearance
    assert v.inverse.tolist() == [0, 1, 0, 2]
    assert np.array_equal(v.points, pts[[0, 1, 3]])
    v2 = voxelize(pts, 0.5)
    assert v2.coords[0].tolist() == [0, 0, -1]
    assert len(v2) == 4


def test_features_shape_normalisation_and_point_mapping():
    pair = _test_pair()
    model = build_fcgf("tiny")
    vox, feats = extract_features(model, pair.points_src)
    assert feats.shape == (len(vox), 32)
    assert 850 < len(vox) < 1200
    assert torch.allclose(torch.linalg.vector_norm(feats, dim=1), torch.ones(len(vox)), atol=1e-5)
    per_point = feats[torch.from_numpy(vox.inverse)]
    assert per_point.shape == (1200, 32)
    assert torch.equal(per_point[vox.index], feats)
    assert model.training  # mode restored


def test_hardest_contrastive_loss_matches_hand_computation():
    f0 = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
    f1 = torch.tensor([[0.8, 0.6], [0.0, 1.0], [1.0, 0.0]])
    pos = torch.tensor([[0, 0], [1, 1], [2, 2]])
    loss, pos_loss, neg_loss = hardest_contrastive_loss(f0, f1, pos, num_hn_samples=10)
    a, b = f0.numpy().astype(np.float64), f1.numpy().astype(np.float64)
    exp_pos = np.mean(np.maximum(((a - b) ** 2).sum(1) - 0.4, 0))
    d = np.sqrt(np.maximum(((a[:, None] - b[None]) ** 2).sum(2), 1e-7))  # FCGF clamp
    pos_set = {(0, 0), (1, 1), (2, 2)}
    n0 = [(3 - d[i].min()) ** 2 for i in range(3) if (i, int(d[i].argmin())) not in pos_set]
    n1 = [(3 - d[:, j].min()) ** 2 for j in range(3) if (int(d[:, j].argmin()), j) not in pos_set]
    exp_neg = (np.mean(n0) + np.mean(n1)) / 2
    assert pos_loss.item() == pytest.approx(exp_pos, abs=1e-6)
    assert neg_loss.item() == pytest.approx(exp_neg, abs=1e-5)
    assert loss.item() == pytest.approx(exp_pos + exp_neg, abs=1e-5)
    assert exp_pos == pytest.approx(0.4 / 3)  # squared distances 0.4, 0, 0.8; margin 0.4


def test_loss_decreases_over_a_few_steps():
    torch.manual_seed(0)
    pair = _test_pair()
    from mbesreg.learned.data import ground_truth_matches

    vs, vr = voxelize(pair.points_src), voxelize(pair.points_ref)
    pos = torch.from_numpy(ground_truth_matches(vs.points, vr.points, pair.T_ref_src_gt, 1.5))
    model = build_fcgf("tiny")
    opt = torch.optim.Adam(model.parameters(), lr=0.01)
    losses = []
    for _ in range(8):
        g = torch.Generator().manual_seed(0)  # same samples each step: a clean comparison
        f0 = model(batched_input([vs.coords], "cpu")).feats
        f1 = model(batched_input([vr.coords], "cpu")).feats
        loss, _, _ = hardest_contrastive_loss(f0, f1, pos, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] - 0.3
    assert all(np.isfinite(losses))


def test_overfit_on_one_pair_reaches_fmr_one(overfit):
    _, summary, _ = overfit
    row = summary["log"][-1]
    assert row["val_fmr"] == 1.0  # inlier ratio of mutual-NN matches at 2 m above 5 %
    assert row["val_ir"] > 0.1
    assert row["train_loss"] < 6.5


def test_adapter_recovers_known_transform(overfit):
    pair, _, model = overfit
    assert _errors(np.eye(4), pair.T_ref_src_gt) == pytest.approx((8.0, 8.617), abs=1e-3)
    res = fcgf_method.register(
        pair.points_src, pair.points_ref, {}, threads=1, context=MethodContext(model=model, seed=0)
    )
    assert isinstance(res, MethodResult)
    assert res.status == "ok"
    rre, rte = _errors(res.T_ref_src_pred, pair.T_ref_src_gt)
    # 4-point RANSAC hypotheses without refinement (as the paper) on 1 m voxels: measured
    # over 3 training seeds x 3 RANSAC seeds, RRE 1.4-3.1 deg and RTE 0.45-0.85 m
    assert rre < 4.0
    assert rte < 1.5
    assert res.iterations == 50_000
    assert res.diagnostics["n_ransac_correspondences"] > 50
    # correspondences (the runner's mutual NN of the returned per-point features) index the
    # input clouds and are mostly right (IR > 5 % = FMR hit)
    assert res.features_src.shape == (len(pair.points_src), 32)
    res = res.with_correspondences()
    assert res.corr_src.dtype == np.int32
    assert res.corr_src.max() < len(pair.points_src)
    assert res.corr_ref.max() < len(pair.points_ref)
    T = pair.T_ref_src_gt
    d = np.linalg.norm(
        pair.points_src[res.corr_src] @ T[:3, :3].T + T[:3, 3] - pair.points_ref[res.corr_ref],
        axis=1,
    )
    assert np.mean(d < 2.0) > 0.1
    again = fcgf_method.register(
        pair.points_src, pair.points_ref, {}, context=MethodContext(model=model, seed=0)
    )
    assert np.array_equal(again.T_ref_src_pred, res.T_ref_src_pred)  # seeded RANSAC


def test_adapter_4dof_ransac_option(overfit):
    """The 4-DoF RANSAC (:mod:`mbesreg.registration4dof`) on the learned features (2-point
    samples)."""
    pair, _, model = overfit
    res = fcgf_method.register(
        pair.points_src,
        pair.points_ref,
        {"ransac_method": "4dof"},
        threads=1,
        context=MethodContext(model=model, seed=0),
    )
    assert res.status == "ok"
    assert res.diagnostics["ransac_method"] == "4dof"
    rre, rte = _errors(res.T_ref_src_pred, pair.T_ref_src_gt)
    assert rre < 1.0  # refined on its inliers: tighter than the unrefined 4-point RANSAC
    assert rte < 0.75
    assert res.iterations < 50_000  # adaptive stop
    assert res.features_src.shape == (len(pair.points_src), 32)
    with pytest.raises(ValueError, match="unknown fcgf ransac_method"):
        fcgf_method.register(pair.points_src, pair.points_ref, {"ransac_method": "teaser"},
                             context=MethodContext(model=model, seed=0))  # fmt: skip


def test_adapter_no_correspondences_status_and_errors(overfit):
    pair, _, model = overfit
    res = fcgf_method.register(
        pair.points_src,
        pair.points_ref,
        {"ransac_iterations": 1, "checker_edge_length": 0.999, "checker_distance_m": 0.01},
        context=MethodContext(model=model, seed=0),
    )
    assert res.status == "no_correspondences"
    assert np.array_equal(res.T_ref_src_pred, np.eye(4))
    with pytest.raises(ValueError, match="unknown"):
        fcgf_method.register(pair.points_src, pair.points_ref, {"ransac_m": 3}, context=None)
    with pytest.raises(TypeError, match=r"context\.model"):
        fcgf_method.register(pair.points_src, pair.points_ref, {}, context=MethodContext())
