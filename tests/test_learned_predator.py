"""Predator's network, losses, checkpoints and the fork-layout converter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbesreg.learned.data import ground_truth_matches, make_synthetic_pair
from mbesreg.learned.predator import (
    build_predator,
    count_parameters,
    from_fork_state_dict,
    model_from_arch,
    model_from_fork_checkpoint,
    predator_loss,
    to_fork_state_dict,
)
from mbesreg.learned.predator.loss import circle_loss, weighted_bce

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def pair():
    return make_synthetic_pair(0, n_points=1200, size_m=(50.0, 35.0))


@pytest.fixture(scope="module")
def tiny():
    with torch.random.fork_rng():
        torch.manual_seed(0)
        return build_predator("tiny")


def _outputs(model, batch):
    with torch.no_grad():
        return model(batch)


def test_parameter_counts_match_the_fork():
    full = build_predator("full")
    # the fork's "#parameters" line: all parameters, the fixed kernel points included
    assert count_parameters(full) == 22_766_643
    kps = [p for n, p in full.named_parameters() if n.endswith("kernel_points")]
    assert len(kps) == 11 and all(not p.requires_grad and p.shape == (15, 3) for p in kps)
    assert sum(p.numel() for p in full.parameters() if p.requires_grad) == 22_766_643 - 495
    assert "encoder.0.conv.kernel_points" in full.state_dict()
    fork = to_fork_state_dict(full)
    assert fork["bottle.weight"].shape == (256, 2048, 1)
    assert fork["encoder_blocks.10.KPConv.weights"].shape == (15, 512, 512)
    assert fork["decoder_blocks.1.mlp.weight"].shape == (129, 1282)
    assert fork["decoder_blocks.3.mlp.weight"].shape == (64, 641)
    assert fork["decoder_blocks.5.mlp.weight"].shape == (34, 320)
    assert fork["gnn.layers.0.conv3.weight"].shape == (256, 1024, 1, 1)
    assert fork["gnn.layers.1.attn.proj.2.weight"].shape == (256, 256, 1)
    assert count_parameters(build_predator("cpu")) == 1_426_563
    assert count_parameters(build_predator("tiny")) == 358_075


def test_forward_backward_shapes(tiny, pair):
    batch = tiny.collate(pair.points_src, pair.points_ref)
    n0 = len(pair.points_src) + len(pair.points_ref)
    feats, overlap, saliency = tiny(batch)
    assert feats.shape == (n0, 32) and overlap.shape == (n0,) and saliency.shape == (n0,)
    np.testing.assert_allclose(feats.norm(dim=1).detach().numpy(), 1.0, atol=1e-5)
    assert float(overlap.detach().min()) >= 0 and float(overlap.detach().max()) <= 1
    (feats.sum() + overlap.sum() + saliency.sum()).backward()
    grads = {n: p.grad for n, p in tiny.named_parameters() if p.requires_grad}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
    assert float(tiny.epsilon.grad.abs()) > 0  # the matchability prior is in the graph
    tiny.zero_grad(set_to_none=True)


def test_determinism_and_arch_round_trip(pair):
    torch.manual_seed(3)
    a = build_predator("tiny")
    torch.manual_seed(3)
    b = build_predator("tiny")
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    torch.manual_seed(4)
    c = build_predator("tiny")
    # kernel points come from kernel_seed, not torch's RNG; the weights do not
    assert torch.equal(a.encoder[3].conv.kernel_points, c.encoder[3].conv.kernel_points)
    assert not torch.equal(a.encoder[3].conv.weights, c.encoder[3].conv.weights)
    batch = a.collate(pair.points_src, pair.points_ref)
    fa = _outputs(a, batch)
    fb = _outputs(b, batch)
    for x, y in zip(fa, fb, strict=True):
        assert torch.equal(x, y)
    r = model_from_arch(a.arch, "tiny")
    r.load_state_dict(a.state_dict(), strict=True)
    assert r.arch == a.arch and r.method == "predator" and r.profile == "tiny"
    for x, y in zip(fa, _outputs(r, batch), strict=True):
        assert torch.equal(x, y)
    # instance norms only: train and eval modes compute the same
    a.train()
    for x, y in zip(fa, _outputs(a, batch), strict=True):
        assert torch.equal(x, y)


def _circle_by_rows(coords, feats, pos_r, safe_r, m_p, m_n, o_p, o_n, g):
    def one(cd, fd):
        pos, neg = cd < pos_r, cd > safe_r
        if not (pos.any() and neg.any()):
            return None
        # as the fork: masked pairs get weight 0, so each adds exp(0) to its sum
        lp = [g * (f - m_p) * max(0.0, f - o_p) if p else 0.0 for f, p in zip(fd, pos, strict=True)]
        ln = [g * (m_n - f) * max(0.0, o_n - f) if n else 0.0 for f, n in zip(fd, neg, strict=True)]
        z = np.log(np.sum(np.exp(lp))) + np.log(np.sum(np.exp(ln)))
        return np.log1p(np.exp(z)) / g

    rows = [one(coords[i], feats[i]) for i in range(len(coords))]
    cols = [one(coords[:, j], feats[:, j]) for j in range(coords.shape[1])]
    rows = [v for v in rows if v is not None]
    cols = [v for v in cols if v is not None]
    return (np.mean(rows) + np.mean(cols)) / 2


@pytest.mark.parametrize("log_scale", [16.0, 24.0])
def test_circle_loss_matches_its_definition(log_scale):
    rng = np.random.default_rng(0)
    coords = rng.uniform(0, 8, (20, 25))
    feats = rng.uniform(0, 2, (20, 25))
    got = circle_loss(
        torch.from_numpy(coords),
        torch.from_numpy(feats),
        pos_radius_m=1.501,
        safe_radius_m=4.5,
        log_scale=log_scale,
    )
    expect = _circle_by_rows(coords, feats, 1.501, 4.5, 0.1, 1.4, 0.1, 1.4, log_scale)
    np.testing.assert_allclose(float(got), expect, rtol=1e-9)


def test_weighted_bce_balances_the_classes():
    pred = torch.tensor([0.9, 0.2, 0.3, 0.6])
    labels = torch.tensor([1.0, 0.0, 0.0, 0.0])
    bce = -torch.log(torch.tensor([0.9, 0.8, 0.7, 0.4]))
    w = torch.tensor([0.75, 0.25, 0.25, 0.25])  # positives weigh the negatives' share
    torch.testing.assert_close(weighted_bce(pred, labels), (w * bce).mean())


def test_loss_falls_on_a_small_set(pair):
    torch.manual_seed(0)
    model = build_predator("tiny")
    opt = torch.optim.SGD(model.parameters(), lr=0.05, momentum=0.98, weight_decay=1e-6)
    src, ref, T = pair.points_src, pair.points_ref, pair.T_ref_src_gt
    corr = torch.from_numpy(ground_truth_matches(src, ref, T, 1.5))
    batch = model.collate(src, ref)
    rng = np.random.default_rng(0)
    n = len(src)
    losses = []
    for _ in range(8):
        f, o, s = model(batch)
        st = predator_loss(
            torch.from_numpy(src),
            torch.from_numpy(ref),
            f[:n],
            f[n:],
            o,
            s,
            corr,
            torch.from_numpy(T),
            rng=rng,
        )
        assert set(st) == {"circle_loss", "overlap_loss", "saliency_loss", "recall"}
        loss = st["circle_loss"] + st["overlap_loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < losses[0] - 0.2, losses


def test_fork_layout_round_trip(tiny, pair, tmp_path):
    from mbesreg.methods import predator as adapter

    fork = to_fork_state_dict(tiny)
    assert "encoder_blocks.0.KPConv.weights" in fork and "proj_score.bias" in fork
    assert "gnn.layers.1.mlp.3.weight" in fork and "epsilon" in fork
    assert not any(k.startswith(("encoder.", "decoder.")) for k in fork)
    back = from_fork_state_dict(fork, tiny)
    assert all(torch.equal(back[k], v) for k, v in tiny.state_dict().items())
    # a fork snapshot as the fork's trainer writes it, through the adapter's loader
    path = tmp_path / "model_epoch_10.pth"
    torch.save({"epoch": 10, "state_dict": fork, "best_loss": 1.0, "best_recall": 0.5}, path)
    model = adapter.load_model(path, device="cpu")
    assert model.arch == tiny.arch and model.profile == "fork"
    batch = tiny.collate(pair.points_src, pair.points_ref)
    for x, y in zip(_outputs(tiny, batch), _outputs(model, batch), strict=True):
        assert torch.equal(x, y)
    # "module." prefixes (DataParallel) are accepted
    prefixed = {f"module.{k}": v for k, v in fork.items()}
    assert model_from_fork_checkpoint(prefixed, neighbor_limits=tiny.arch["neighbor_limits"])


def test_fork_layout_of_another_architecture_is_rejected(tiny):
    fork = to_fork_state_dict(tiny)
    bad = dict(fork)
    bad["bottle.weight"] = torch.zeros(32, 128, 1)
    with pytest.raises(ValueError, match=r"bottle\.weight"):
        from_fork_state_dict(bad, tiny)
    missing = {k: v for k, v in fork.items() if k != "proj_gnn.bias"}
    with pytest.raises(ValueError, match=r"proj_gnn\.bias"):
        model_from_fork_checkpoint({"state_dict": missing})
    with pytest.raises(ValueError, match="not a Predator"):
        model_from_fork_checkpoint({"state_dict": {"conv1.kernel": torch.zeros(1)}})


def test_checkpoint_round_trip(tiny, pair, tmp_path):
    from mbesreg.learned.checkpoint import save_checkpoint
    from mbesreg.learned.weights import load_model

    tiny.voxel_size_m = 1.0
    path = save_checkpoint(tmp_path / "predator.pt", tiny)
    model = load_model(path, "cpu")
    assert model.method == "predator" and model.profile == "tiny" and model.voxel_size_m == 1.0
    assert model.arch == tiny.arch
    batch = tiny.collate(pair.points_src, pair.points_ref)
    for x, y in zip(_outputs(tiny, batch), _outputs(model, batch), strict=True):
        assert torch.equal(x, y)


def test_zoo_profile_check_ignores_calibrated_caps():
    from mbesreg.zoo import ZooError, check_profile

    model = build_predator("tiny", neighbor_limits=[40, 50, 60, 70])
    check_profile(model, "tiny", "model.pt")  # caps are calibrated, not the profile's
    with pytest.raises(ZooError, match="first_feats_dim"):
        check_profile(model, "cpu", "model.pt")


def test_inference_without_autograd_equals_the_training_forward():
    # no autograd: KPConv in blocks, blocked max pooling, in-place norms; with it: the
    # plain operations whose backward pass training uses; the same values bit for bit
    pair = make_synthetic_pair(5, n_points=4000, size_m=(90.0, 60.0))
    with torch.random.fork_rng():
        torch.manual_seed(1)
        model = build_predator("tiny").eval()
    batch = model.collate(pair.points_src, pair.points_ref)
    fast = _outputs(model, batch)
    with torch.enable_grad():
        plain = model(batch)
    assert plain[0].requires_grad
    for a, b in zip(fast, plain, strict=True):
        assert torch.equal(a, b.detach())
    conv = model.encoder[3].conv  # more queries than one block holds
    q, nb = batch["points"][1], batch["neighbors"][1]
    assert len(q) * nb.shape[1] * len(conv.kernel_points) > 2 * (1 << 18)
