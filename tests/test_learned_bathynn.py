"""BathyNN: the fork's architecture (39,489 parameters), forward/backward, the triplet loss,
determinism, checkpoints (ours and the upstream format) and bad input."""

import numpy as np
import pytest
import torch

from mbesreg.learned import checkpoint as ckpt
from mbesreg.learned import weights
from mbesreg.learned.bathynn import BATHYNN_PROFILES, build_bathynn, count_parameters
from mbesreg.learned.bathynn import model_from_arch as bathynn_from_arch
from mbesreg.learned.bathynn.convert import (
    from_upstream_state_dict,
    load_any,
    load_upstream_checkpoint,
    model_from_upstream,
    to_upstream_state_dict,
)
from mbesreg.learned.bathynn.infer import extract
from mbesreg.learned.bathynn.loss import sample_triplets, training_loss, weighted_triplet_loss
from mbesreg.learned.data import make_synthetic_pair

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tensors(pairs):
    def t(a):
        return torch.from_numpy(np.stack(a).astype(np.float32))

    return (
        t([p.points_src for p in pairs]),
        t([p.points_ref for p in pairs]),
        t([p.T_ref_src_gt for p in pairs]),
    )


@pytest.fixture(scope="module")
def pairs():
    return [make_synthetic_pair(i, n_points=2000) for i in range(2)]


def test_parameter_count_is_the_forks():
    model = build_bathynn("full")
    assert count_parameters(model) == 39_489
    parts = {
        name: sum(p.numel() for p in mod.parameters())
        for name, mod in [
            ("sa1", model.backbone.sa1),
            ("sa2", model.backbone.sa2),
            ("sa3", model.backbone.sa3),
            ("fp3", model.backbone.fp3),
            ("fp2", model.backbone.fp2),
            ("fp1", model.backbone.fp1),
            ("head", model.backbone.head),
            ("detector", model.detector),
            ("descriptor", model.descriptor),
        ]
    }
    assert parts == {
        "sa1": 1280,
        "sa2": 3328,
        "sa3": 8640,
        "fp3": 12544,
        "fp2": 4224,
        "fp1": 3328,
        "head": 3168,
        "detector": 705,
        "descriptor": 2272,
    }
    # the same network in every profile (tiny and cpu differ in cloud / keypoint counts)
    for profile in ("tiny", "cpu"):
        assert count_parameters(build_bathynn(profile)) == 39_489
    assert model.method == "bathynn" and model.profile == "full" and model.voxel_size_m is None
    assert model.num_candidates == 5110
    assert build_bathynn("tiny").num_candidates == 1460


def test_arch_rebuilds_an_identical_module():
    torch.manual_seed(0)
    model = build_bathynn("tiny")
    back = bathynn_from_arch(model.arch, profile="tiny")
    back.load_state_dict(model.state_dict(), strict=True)
    assert back.arch == model.arch == BATHYNN_PROFILES["tiny"] | model.arch
    with pytest.raises(ValueError, match="unknown BathyNN architecture keys"):
        build_bathynn("tiny", width=3)
    with pytest.raises(ValueError, match="unknown BathyNN profile"):
        build_bathynn("huge")


def test_forward_backward_shapes(pairs):
    torch.manual_seed(0)
    model = build_bathynn("tiny")
    src, ref, T = _tensors(pairs)
    pos = src - src.mean(1, keepdim=True)
    g = torch.Generator().manual_seed(0)
    dense = model.dense_features(pos, g)
    assert dense.shape == (2, 2000, 32)
    scores = model.scores(dense)
    assert scores.shape == (2, 2000) and bool((scores > 0).all())
    key = model.training_keypoints(pos, g)
    assert key.shape == (2, 128)
    cand = model.candidates(pos)
    assert cand.shape == (2, 1460) and bool(torch.isin(key, cand).all())
    desc = model.describe(dense, pos, pos[:, :50])
    assert desc.shape == (2, 50, 32)
    assert torch.allclose(desc.norm(dim=-1), torch.ones(2, 50), atol=1e-5)
    loss, stats = training_loss(model, src, ref, T, generator=g)
    assert stats["n_anchors"] > 20 and stats["n_triplets"] == 5 * stats["n_anchors"]
    loss.backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
    assert grads["detector.score.weight"].abs().sum() > 0  # the scores weight the loss


def test_triplets_follow_the_rules(pairs):
    src, ref, T = _tensors(pairs)
    key = torch.arange(0, 2000, 7).repeat(2, 1)
    trip = sample_triplets(src, ref, T, key, {"n_negatives": 4}, torch.Generator().manual_seed(0))
    src_al = src @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    b, a, pidx, neg = trip["batch"], trip["anchor"], trip["positive"], trip["negative"]
    assert neg.shape == (len(a), 4)
    d2 = ((src_al[b, a][:, None] - ref[b]) ** 2).sum(-1)  # (A, N)
    assert torch.equal(pidx, d2.argmin(1))
    assert bool((d2.min(1).values < 1.0).all())
    for c in (
        src_al[b, a, :2] - src_al[b].mean(1)[:, :2],
        src_al[b, a, :2] - ref[b].mean(1)[:, :2],
    ):
        assert bool((c.norm(dim=-1) < 85.0).all())
    # negatives among the farthest 85 % of the reference points
    rank = (d2.unsqueeze(1) > torch.gather(d2, 1, neg).unsqueeze(-1)).sum(-1)
    assert bool((rank < int(2000 * 0.85)).all())  # fewer than 1700 points are farther
    assert bool((rank >= 0).all()) and rank.float().std() > 100  # spread over the far set
    # a 1 cm positive radius on these jittered clouds leaves (almost) nothing
    assert sample_triplets(src, ref, T, key[:, :3], {"pos_radius_m": 1e-6}) is None
    # the fork's unaligned positives: other anchors
    fork = sample_triplets(src, ref, T, key, {"gt_aligned_positives": False})
    assert fork is None or not torch.equal(fork["anchor"], a)


def test_weighted_triplet_loss_value():
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    p = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    n = torch.tensor([[0.0, 1.0], [0.0, 1.0]])
    w = torch.tensor([1.0, 3.0])
    # d(a,p) ~ 0; d(a,n) = sqrt 2 and 0: hinge 0 and 1, weights 1/4 and 3/4
    assert weighted_triplet_loss(a, p, n, w).item() == pytest.approx(0.75, abs=1e-4)


def test_loss_falls_on_a_small_synthetic_set(pairs):
    torch.manual_seed(0)
    model = build_bathynn("tiny")
    src, ref, T = _tensors(pairs[:1])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(10):
        loss, _ = training_loss(model, src, ref, T, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-3:]) < 0.75 * np.mean(losses[:3]), losses


def test_fixed_seed_is_deterministic(pairs):
    def run():
        torch.manual_seed(3)
        model = build_bathynn("tiny")
        src, ref, T = _tensors(pairs)
        g = torch.Generator().manual_seed(5)
        loss, _ = training_loss(model, src, ref, T, generator=g)
        loss.backward()
        return loss.item(), model.backbone.sa1.conv.mlp.lins[0].weight.grad.clone(), model

    l1, g1, m1 = run()
    l2, g2, m2 = run()
    assert l1 == l2 and torch.equal(g1, g2)
    pts = pairs[0].points_src
    f1, f2 = extract(m1, pts, seed=11), extract(m2, pts, seed=11)
    assert np.array_equal(f1.features, f2.features)
    assert np.array_equal(f1.keypoints, f2.keypoints)
    f3 = extract(m1, pts, seed=12)  # another seed: other FPS starts, other point order
    assert not np.array_equal(f1.features, f3.features)


def test_features_of_every_input_point(pairs):
    torch.manual_seed(0)
    model = build_bathynn("tiny")
    pts = np.r_[pairs[0].points_src, pairs[0].points_src[:500] + 0.1]  # 2500 > size_submap
    out = extract(model, pts, seed=0, keypoint_threshold=0.0)
    assert out.features.shape == (2500, 32) and out.features.dtype == np.float32
    assert out.n_network_points == 2000 and out.n_candidates == 1460
    assert len(out.keypoints) == 1460 and out.keypoints.max() < 2500
    assert len(extract(model, pts, seed=0, keypoint_threshold=1e9).keypoints) == 0


def test_too_few_points_raise():
    model = build_bathynn("tiny")
    pts = make_synthetic_pair(0, n_points=1000).points_src
    with pytest.raises(ValueError, match=r"1000 points is too small.*at least 1460 points"):
        extract(model, pts)
    with pytest.raises(ValueError, match="at least 1460 points"):
        model.dense_features(torch.zeros(1, 1000, 3))


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = build_bathynn("tiny")
    path = ckpt.save_checkpoint(tmp_path / "m.pt", model)
    for load in (load_any, weights.load_model):  # the adapter's loader, the shared dispatch
        back = load(path)
        assert back.method == "bathynn" and back.profile == "tiny" and back.arch == model.arch
        a, b = model.state_dict(), back.state_dict()
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
        assert not back.training


def test_upstream_format_round_trip(tmp_path):
    torch.manual_seed(1)
    model = build_bathynn("full")
    up = to_upstream_state_dict(model)
    assert "dense_feat.sa1_module.conv.local_nn.lins.0.weight" in up
    assert "dense_feat.sa1_module.conv.local_nn.norms.0.running_var" in up
    assert "detector.mlp.1.weight" in up and "descriptor.conv.local_nn.lins.1.bias" in up
    assert up["dense_feat.mlp.lins.2.weight"].shape == (32, 32)
    assert not any("dense_feat.mlp.norms" in k for k in up)  # the head has no BN
    assert set(from_upstream_state_dict(up)) == set(model.state_dict())
    path = tmp_path / "sin0627_19.pt"
    torch.save({"epoch": 19, "model_state_dict": up, "optimizer_state_dict": {}, "loss": 0.1}, path)
    for back in (load_upstream_checkpoint(path), load_any(path), weights.load_model(path)):
        a, b = model.state_dict(), back.state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a)
    # a DataParallel prefix and PyG >= 2.1 BN names load too
    newer = {"module." + k.replace(".norms.0.", ".norms.0.module."): v for k, v in up.items()}
    back = model_from_upstream(newer)
    assert torch.equal(back.state_dict()["backbone.sa2.conv.mlp.norms.0.weight"],
                       model.state_dict()["backbone.sa2.conv.mlp.norms.0.weight"])  # fmt: skip


def test_wrong_architecture_raises(tmp_path):
    up = to_upstream_state_dict(build_bathynn("full"))
    bad = dict(up)
    bad["descriptor.conv.local_nn.lins.0.weight"] = torch.zeros(32, 36)
    with pytest.raises(ValueError, match=r"shape mismatch.*descriptor\.mlp\.lins\.0\.weight"):
        model_from_upstream(bad)
    with pytest.raises(ValueError, match="unexpected keys"):
        model_from_upstream({**up, "extra.weight": torch.zeros(1)})
    missing = {k: v for k, v in up.items() if not k.startswith("detector.")}
    with pytest.raises(ValueError, match=r"missing \['detector"):
        model_from_upstream(missing)
    # our format: another method's checkpoint, and weights of another shape
    from mbesreg.learned.fcgf import build_fcgf

    p = ckpt.save_checkpoint(tmp_path / "fcgf.pt", build_fcgf("tiny"))
    with pytest.raises(ValueError, match=r"holds a 'fcgf' model, not a BathyNN one"):
        load_any(p)
    model = build_bathynn("tiny")
    payload = torch.load(ckpt.save_checkpoint(tmp_path / "b.pt", model), weights_only=True)
    payload["model_state"]["detector.score.weight"] = torch.zeros(1, 9)
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"bad\.pt: weights do not fit the BathyNN"):
        load_any(tmp_path / "bad.pt")
