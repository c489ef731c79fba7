"""The Predator registration adapter: a short overfit recovers a known transform; the
fork's probabilistic sampling; bad input and wrong checkpoints raise ValueError."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbesreg.learned.data import ground_truth_matches, make_synthetic_pair
from mbesreg.learned.predator import build_predator, predator_loss
from mbesreg.methods import predator as adapter
from mbesreg.methods.base import MethodContext

N = 1500

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def pair():
    return make_synthetic_pair(
        0, n_points=N, size_m=(60.0, 40.0), yaw_deg=8.0, shift_m=(2.0, -1.5, 0.2)
    )


@pytest.fixture(scope="module")
def trained(pair):
    """A tiny Predator overfitted on the pair for 30 SGD steps (about 12 s on one core)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _overfit(pair)
    finally:
        torch.set_num_threads(prev)


def _overfit(pair):
    torch.manual_seed(0)
    model = build_predator("tiny")
    model.voxel_size_m = 1.0
    opt = torch.optim.SGD(model.parameters(), lr=0.05, momentum=0.98, weight_decay=1e-6)
    src, ref, T = pair.points_src, pair.points_ref, pair.T_ref_src_gt
    corr = torch.from_numpy(ground_truth_matches(src, ref, T, 1.5))
    batch = model.collate(src, ref)
    rng = np.random.default_rng(0)
    for step in range(30):
        f, o, s = model(batch)
        st = predator_loss(
            torch.from_numpy(src),
            torch.from_numpy(ref),
            f[:N],
            f[N:],
            o,
            s,
            corr,
            torch.from_numpy(T),
            rng=rng,
        )
        loss = st["circle_loss"] + st["overlap_loss"] + (st["saliency_loss"] if step >= 15 else 0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval()


def _errors(T, G):
    c = (np.trace(T[:3, :3].T @ G[:3, :3]) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1))), np.linalg.norm(T[:3, 3] - G[:3, 3])


@pytest.mark.parametrize("method", ["open3d", "4dof"])
def test_overfit_model_recovers_the_transform(trained, pair, method):
    ctx = MethodContext(model=trained, seed=1)
    res = adapter.register(pair.points_src, pair.points_ref, {"ransac_method": method}, context=ctx)
    rre, rte = _errors(res.T_ref_src_pred, pair.T_ref_src_gt)
    # the truth is 8 deg and 2.5 m away; the overfit model lands within 2 deg and 1 m
    assert res.status == "ok" and rre < 2.0 and rte < 1.0, (rre, rte)
    assert res.diagnostics["fork_success"] is True
    assert res.features_src.shape == (N, 32) and res.features_ref.shape == (N, 32)
    assert res.features_src.dtype == np.float32


def test_probabilistic_sampling_is_seeded(trained, pair):
    params = {"n_points": 1000, "ransac_iterations": 2000}
    runs = [
        adapter.register(
            pair.points_src, pair.points_ref, params, context=MethodContext(model=trained, seed=s)
        )
        for s in (5, 5)
    ]
    assert runs[0].diagnostics["n_sampled_src"] == 1000
    np.testing.assert_array_equal(runs[0].T_ref_src_pred, runs[1].T_ref_src_pred)
    # draws follow overlap x saliency: high-score points are picked more often
    _, overlap, saliency = adapter.infer(trained, pair.points_src, pair.points_ref)
    scores = (overlap * saliency)[:N]
    rng = np.random.default_rng(0)
    hits = np.zeros(N)
    for _ in range(20):
        hits[adapter._sample(rng, scores, 1000)] += 1
    top = scores > np.quantile(scores, 0.8)
    low = scores < np.quantile(scores, 0.2)
    assert hits[top].mean() > hits[low].mean()


def test_degenerate_scores_are_the_forks_failure(trained, pair, monkeypatch):
    feats, overlap, saliency = adapter.infer(trained, pair.points_src, pair.points_ref)
    overlap = overlap.copy()
    overlap[10:N] = 0.0  # 10 source points with a non-zero score, 5000 to draw
    monkeypatch.setattr(adapter, "infer", lambda *a: (feats, overlap, saliency))
    res = adapter.register(
        pair.points_src, pair.points_ref, {"n_points": 1000}, context=MethodContext(model=trained)
    )
    # numpy refuses the draw; the fork caught every exception: identity, success False
    assert res.status == "sampling_failed" and res.diagnostics["fork_success"] is False
    np.testing.assert_array_equal(res.T_ref_src_pred, np.eye(4))
    assert res.features_src.shape == (N, 32)


def test_too_few_points_raise(trained):
    rng = np.random.default_rng(0)
    small = rng.uniform(0, 10, (40, 3))  # at most 8 cells of 8 m at the coarsest layer
    big = rng.uniform(0, 80, (2000, 3))
    with pytest.raises(ValueError, match="too few points"):
        adapter.register(small, big, {}, context=MethodContext(model=trained))
    with pytest.raises(ValueError, match="NaN"):
        adapter.register(np.full((100, 3), np.nan), big, {}, context=MethodContext(model=trained))
    with pytest.raises(ValueError, match="voxel_size_m"):
        adapter.register(big, big, {"voxel_size_m": 2.0}, context=MethodContext(model=trained))
    with pytest.raises(TypeError):
        adapter.register(big, big, {}, context=MethodContext(model=None))


def test_wrong_checkpoints_raise(trained, tmp_path):
    from mbesreg.learned.checkpoint import save_checkpoint
    from mbesreg.learned.fcgf import build_fcgf

    fcgf = build_fcgf("tiny")
    path = save_checkpoint(tmp_path / "fcgf.pt", fcgf)
    with pytest.raises(ValueError, match="not a Predator"):
        adapter.load_model(path, device="cpu")
    # a Predator checkpoint whose weights do not fit the architecture it records
    path = save_checkpoint(tmp_path / "bad.pt", trained)
    payload = torch.load(path, weights_only=True)
    payload["arch"]["gnn_feats_dim"] = 64
    torch.save(payload, path)
    with pytest.raises(ValueError, match="predator architecture"):
        adapter.load_model(path, device="cpu")
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"other\.pt: not a checkpoint of ours"):
        adapter.load_model(tmp_path / "other.pt", device="cpu")


def test_features_for_figures(trained, pair):
    f = adapter.features(pair.points_src, {}, MethodContext(model=trained))
    assert f.shape == (N, 32)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-5)
