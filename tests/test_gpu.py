"""The learned methods on a CUDA device: CPU/CUDA parity, training and inference.

Every test here needs a CUDA device and skips, saying so, where torch sees none (a skip by
environment, as the ``realdata`` tests skip without their files). On a GPU machine the
module takes a few minutes; select it with ``pytest -m gpu``.

* FCGF, ``full`` profile (8.75 M parameters), on one synthetic 7000-point pair: the same
  weights give the same features on the CPU and on CUDA; hardest-contrastive training steps
  on CUDA give finite losses and move the weights; ``train()`` runs one short epoch of the
  full profile on CUDA and the FCGF adapter registers with the CUDA model;
* DGR: the tiny inlier network trains on CUDA on FCGF's putative correspondences, and the
  full 6-D hypercube inlier network (236 M parameters) runs forward on them;
* Predator and BathyNN: CPU/CUDA parity of a tiny model's descriptors (the adapters'
  ``features``), one short training epoch of the ``full`` network on CUDA, and the adapter
  on the trained CUDA model.
"""

from __future__ import annotations

from importlib import import_module

import numpy as np
import pytest
import torch

from mbesreg.learned.data import ArrayPairs, ground_truth_matches, make_synthetic_pair, voxelize
from mbesreg.learned.train import train
from mbesreg.learned.weights import load_model
from mbesreg.methods import get_adapter
from mbesreg.methods.base import MethodContext

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(
        not torch.cuda.is_available(), reason="needs a CUDA device (torch sees none here)"
    ),
]

#: Largest absolute difference allowed between CPU and CUDA features of the same weights.
PARITY_ATOL = 1e-3
#: The statuses the learned adapters report on a pair they ran on (an exception or an
#: "error: ..." is none of them); an untrained detector may find no keypoints.
STATUSES = {"ok", "no_correspondences", "no_keypoints", "sampling_failed"}


@pytest.fixture(scope="module")
def dev() -> torch.device:
    return torch.device("cuda")


@pytest.fixture(scope="module")
def pair():
    return make_synthetic_pair(0)  # 100 x 60 m, 7000 points per cloud


@pytest.fixture(scope="module")
def fcgf_full(dev, pair):
    from mbesreg.learned.fcgf import build_fcgf, count_parameters

    torch.manual_seed(0)
    model = build_fcgf("full").to(dev)
    assert count_parameters(model) == 8_753_408
    return model


def test_fcgf_full_features_agree_on_cpu_and_cuda(fcgf_full, dev, pair):
    from mbesreg.learned.fcgf import ResUNet, batched_input

    vs = voxelize(pair.points_src)
    cpu_model = ResUNet(**fcgf_full.arch)
    cpu_model.load_state_dict({k: v.cpu() for k, v in fcgf_full.state_dict().items()})
    fcgf_full.eval()
    cpu_model.eval()
    with torch.no_grad():
        f_cuda = fcgf_full(batched_input([vs.coords], dev)).feats.cpu()
        f_cpu = cpu_model(batched_input([vs.coords], "cpu")).feats
    assert f_cuda.shape == f_cpu.shape == (len(vs), 32)
    assert float((f_cuda - f_cpu).abs().max()) < PARITY_ATOL


def test_fcgf_full_training_steps_on_cuda(fcgf_full, dev, pair):
    from mbesreg.learned.fcgf import batched_input, hardest_contrastive_loss

    vs, vr = voxelize(pair.points_src), voxelize(pair.points_ref)
    pos = torch.from_numpy(ground_truth_matches(vs.points, vr.points, pair.T_ref_src_gt, 1.5))
    assert len(pos) > 100
    fcgf_full.train()
    before = [p.detach().clone() for p in fcgf_full.parameters()]
    opt = torch.optim.Adam(fcgf_full.parameters(), lr=1e-3, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(5):
        f0 = fcgf_full(batched_input([vs.coords], dev)).feats
        f1 = fcgf_full(batched_input([vr.coords], dev)).feats
        loss, _, _ = hardest_contrastive_loss(f0, f1, pos, generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.item()))
    torch.cuda.synchronize(dev)
    assert all(np.isfinite(losses)), losses
    params = list(fcgf_full.parameters())
    moved = [float((p.detach() - b).abs().max()) for p, b in zip(params, before, strict=True)]
    assert max(moved) > 0


@pytest.fixture(scope="module")
def fcgf_trained(dev, tmp_path_factory):
    """``train()``'s summary of one short epoch of the full FCGF profile on CUDA."""
    pairs = [make_synthetic_pair(s) for s in range(4)]
    return train("fcgf", [ArrayPairs.from_pairs(pairs)], pairs[:1],
                 tmp_path_factory.mktemp("gpu") / "fcgf",
                 {"profile": "full", "epochs": 1, "max_val_pairs": 1},
                 device=dev, progress=False)  # fmt: skip


def test_train_full_fcgf_on_cuda_then_the_adapter(fcgf_trained, dev, pair):
    log = fcgf_trained["log"]
    assert [r["epoch"] for r in log] == [1]
    assert np.isfinite(log[0]["train_loss"]) and 0.0 <= log[0]["val_ir"] <= 1.0
    model = load_model(fcgf_trained["checkpoint"], dev)
    assert next(model.parameters()).device.type == dev.type
    res = get_adapter("fcgf").register(
        pair.points_src, pair.points_ref, {}, context=MethodContext(model=model, seed=0)
    )
    assert res.status in STATUSES
    assert np.all(np.isfinite(res.T_ref_src_pred)) and res.T_ref_src_pred.shape == (4, 4)


def test_dgr_inlier_networks_on_cuda(fcgf_trained, dev, pair):
    from mbesreg.learned.dgr import (
        DGR_INLIER_PROFILES,
        build_dgr,
        correspondence_input,
        putative_correspondences,
    )
    from mbesreg.learned.fcgf import ResUNet

    dgr = build_dgr("tiny", load_model(fcgf_trained["checkpoint"], dev)).to(dev)
    put = putative_correspondences(dgr.fcgf, pair.points_src, pair.points_ref)
    assert len(put.idx_src) > 0
    items = [(put.vox_src.coords[put.idx_src], put.vox_ref.coords[put.idx_ref])]
    opt = torch.optim.Adam(dgr.inlier.parameters(), lr=1e-3)
    dgr.train()
    losses = []
    for _ in range(4):
        logits = dgr.inlier(correspondence_input(items, dev)).feats
        loss = torch.nn.functional.binary_cross_entropy_with_logits(
            logits.squeeze(1), torch.zeros(len(logits), device=dev)
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.item()))
    assert all(np.isfinite(losses)) and losses[-1] < losses[0], losses
    torch.cuda.empty_cache()
    full = ResUNet(**DGR_INLIER_PROFILES["full"]).to(dev).eval()
    with torch.no_grad():
        out = full(correspondence_input(items, dev)).feats
    assert out.shape[1] == 1 and bool(torch.isfinite(out).all())


@pytest.mark.parametrize("method", ["predator", "bathynn"])
def test_point_method_on_cuda(method, dev, pair, tmp_path):
    package = import_module(f"mbesreg.learned.{method}")
    adapter = get_adapter(method)
    torch.manual_seed(0)
    tiny = getattr(package, f"build_{method}")("tiny").eval()
    f_cpu = np.asarray(adapter.features(pair.points_src, None, MethodContext(model=tiny)))
    f_cuda = np.asarray(adapter.features(pair.points_src, None, MethodContext(model=tiny.to(dev))))
    assert f_cpu.shape == f_cuda.shape and f_cpu.shape[0] == len(pair.points_src)
    assert float(np.abs(f_cpu - f_cuda).max()) < PARITY_ATOL
    pairs = [make_synthetic_pair(s) for s in range(2)]
    summary = train(method, [ArrayPairs.from_pairs(pairs)], pairs[:1], tmp_path / method,
                    {"profile": "full", "epochs": 1, "batch_size": 1, "max_val_pairs": 1},
                    device=dev, progress=False)  # fmt: skip
    assert np.isfinite(summary["log"][-1]["train_loss"])
    model = load_model(summary["checkpoint"], dev)
    res = adapter.register(pair.points_src, pair.points_ref, {}, context=MethodContext(model=model))
    assert res.status in STATUSES
    assert np.all(np.isfinite(res.T_ref_src_pred))
