"""One short CUDA check of the learned methods: run it when a GPU is lent.

    python benchmarks/gpu_check_learned.py [--out results.json]

Steps (a few minutes on one GPU; each prints its timing):

1. full FCGF (8.75 M parameters) on one synthetic 7000-point pair: forward and
   forward + backward on CUDA (after a warm-up), peak memory;
2. CPU/CUDA parity: the same weights give the same features on both devices;
3. a few training steps (hardest-contrastive loss, Adam) on CUDA, loss per step;
4. :func:`mbesreg.learned.train.train` for one short epoch of the full FCGF profile on CUDA
   (4 pairs, deterministic mode in warn-only form), then the FCGF adapter on the CUDA model;
5. DGR: tiny inlier net training steps on CUDA, and one forward of the full 6-D hypercube
   inlier net (236 M parameters) on the pair's putative correspondences;
6. Predator and BathyNN: CPU/CUDA parity of a tiny model's descriptors (the adapters'
   ``features``), :func:`~mbesreg.learned.train.train` for one short epoch of the
   ``--profile`` network (``full`` by default: 22.8 M and 39.5 k parameters) on CUDA, and
   the adapter on the trained CUDA model.

Exits 0 with a message when no CUDA device is present. Writes a JSON summary (``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def _sync():
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def _reset_peak(dev):
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)


def _peak_gib(dev) -> float:
    return torch.cuda.max_memory_allocated(dev) / 2**30 if dev.type == "cuda" else float("nan")


def _timed(fn, reps=3):
    fn()
    _sync()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        _sync()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _check_point_method(method: str, dev, profile: str) -> dict:
    """Step 6 for ``predator`` / ``bathynn``: descriptor parity, one epoch, the adapter."""
    from importlib import import_module

    from mbesreg.learned import load_model
    from mbesreg.learned.data import ArrayPairs, make_synthetic_pair
    from mbesreg.learned.train import train
    from mbesreg.methods import get_adapter
    from mbesreg.methods.base import MethodContext

    package = import_module(f"mbesreg.learned.{method}")
    adapter = get_adapter(method)
    pair = make_synthetic_pair(0)
    torch.manual_seed(0)
    tiny = getattr(package, f"build_{method}")("tiny").eval()
    f_cpu = adapter.features(pair.points_src, None, MethodContext(model=tiny))
    f_dev = adapter.features(pair.points_src, None, MethodContext(model=tiny.to(dev)))
    res = {"parity_max_abs_diff": float(np.abs(np.asarray(f_cpu) - np.asarray(f_dev)).max())}
    with tempfile.TemporaryDirectory() as tmp:
        pairs = [make_synthetic_pair(s) for s in range(2)]
        t0 = time.perf_counter()
        summary = train(method, [ArrayPairs.from_pairs(pairs)], pairs[:1], Path(tmp) / method,
                        {"profile": profile, "epochs": 1, "batch_size": 1, "max_val_pairs": 1},
                        device=dev, progress=False)  # fmt: skip
        res["train_epoch_s"] = time.perf_counter() - t0
        res["train_loss"] = float(summary["log"][-1]["train_loss"])
        model = load_model(summary["checkpoint"], dev)
        t0 = time.perf_counter()
        reg = adapter.register(
            pair.points_src, pair.points_ref, {}, context=MethodContext(model=model)
        )
        res["register_s"] = time.perf_counter() - t0
        res["status"] = reg.status
    print(f"6. {method}: parity {res['parity_max_abs_diff']:.2e}, {profile} epoch "
          f"{res['train_epoch_s']:.1f} s (loss {res['train_loss']:.3f}), adapter "
          f"{res['register_s']:.2f} s, {res['status']}")  # fmt: skip
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="write the JSON summary here")
    ap.add_argument(
        "--device", default="cuda", help="cuda (default); 'cpu' dry-runs the same steps slowly"
    )
    ap.add_argument(
        "--profile", default="full", help="step 6's Predator / BathyNN training profile"
    )
    args = ap.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu_check_learned: no CUDA device available - nothing to check (exit 0).")
        return 0

    from mbesreg.learned.data import (
        ArrayPairs,
        ground_truth_matches,
        make_synthetic_pair,
        voxelize,
    )
    from mbesreg.learned.dgr import build_dgr, correspondence_input, putative_correspondences
    from mbesreg.learned.fcgf import (
        ResUNet,
        batched_input,
        build_fcgf,
        count_parameters,
        hardest_contrastive_loss,
    )
    from mbesreg.learned.train import train
    from mbesreg.methods import fcgf as fcgf_method
    from mbesreg.methods.base import MethodContext

    dev = torch.device(args.device)
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu"
    out: dict = {"device": name, "torch": torch.__version__}
    print(f"device: {out['device']}, torch {torch.__version__}")
    pair = make_synthetic_pair(0)  # 100 x 60 m, 7000 points per cloud
    vs, vr = voxelize(pair.points_src), voxelize(pair.points_ref)
    out["voxels"] = [len(vs), len(vr)]

    # 1. full FCGF forward / backward
    torch.manual_seed(0)
    model = build_fcgf("full").to(dev)
    out["fcgf_full_parameters"] = count_parameters(model)
    model.train()

    def fwd():
        with torch.no_grad():
            model(batched_input([vs.coords], dev))

    def fwd_bwd():
        model.zero_grad()
        model(batched_input([vs.coords], dev)).feats.sum().backward()

    _reset_peak(dev)
    out["fcgf_full_forward_s"] = _timed(fwd)
    out["fcgf_full_forward_backward_s"] = _timed(fwd_bwd)
    out["fcgf_full_peak_mem_gib"] = _peak_gib(dev)
    print(
        f"1. FCGF full ({out['fcgf_full_parameters']} params, {len(vs)} voxels): forward "
        f"{out['fcgf_full_forward_s']:.3f} s, forward+backward "
        f"{out['fcgf_full_forward_backward_s']:.3f} s, peak {out['fcgf_full_peak_mem_gib']:.2f} GiB"
    )

    # 2. CPU / CUDA parity
    model.eval()
    cpu_model = ResUNet(**model.arch)
    cpu_model.load_state_dict({k: v.cpu() for k, v in model.state_dict().items()})
    cpu_model.eval()
    with torch.no_grad():
        f_gpu = model(batched_input([vs.coords], dev)).feats.cpu()
        f_cpu = cpu_model(batched_input([vs.coords], "cpu")).feats
    out["cpu_cuda_max_abs_diff"] = float((f_gpu - f_cpu).abs().max())
    print(f"2. CPU vs {dev.type} features: max |diff| = {out['cpu_cuda_max_abs_diff']:.2e}")

    # 3. training steps on CUDA
    model.train()
    pos = torch.from_numpy(ground_truth_matches(vs.points, vr.points, pair.T_ref_src_gt, 1.5))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(0)
    losses, step_times = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        f0 = model(batched_input([vs.coords], dev)).feats
        f1 = model(batched_input([vr.coords], dev)).feats
        loss, _, _ = hardest_contrastive_loss(f0, f1, pos, generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        _sync()
        step_times.append(time.perf_counter() - t0)
        losses.append(float(loss.item()))
    out["fcgf_train_step_s"] = float(np.median(step_times[1:]))
    out["fcgf_train_losses"] = losses
    print(f"3. FCGF training steps: {out['fcgf_train_step_s']:.3f} s/step, losses {losses}")

    # 4. train() on CUDA (full profile, one short epoch) and the adapter
    with tempfile.TemporaryDirectory() as tmp:
        pairs = [make_synthetic_pair(s) for s in range(4)]
        t0 = time.perf_counter()
        summary = train(
            "fcgf",
            [ArrayPairs.from_pairs(pairs)],
            pairs[:1],
            Path(tmp) / "fcgf",
            {"profile": "full", "epochs": 1, "max_val_pairs": 1},
            device=dev,
            progress=False,
        )
        out["train_full_fcgf_epoch_s"] = time.perf_counter() - t0
        out["train_log"] = summary["log"]
        print(
            f"4. train() full FCGF, 4 pairs, 1 epoch on {dev.type}: "
            f"{out['train_full_fcgf_epoch_s']:.1f} s"
        )
        from mbesreg.learned import load_model

        m = load_model(summary["checkpoint"], dev)
        t0 = time.perf_counter()
        res = fcgf_method.register(
            pair.points_src, pair.points_ref, {}, context=MethodContext(model=m, seed=0)
        )
        out["fcgf_adapter_s"] = time.perf_counter() - t0
        out["fcgf_adapter_status"] = res.status
        print(
            f"   FCGF adapter on the {dev.type} model: {out['fcgf_adapter_s']:.2f} s, {res.status}"
        )

        # 5. DGR: tiny inlier training steps, full hypercube forward
        dgr = build_dgr("tiny", m).to(dev)
        put = putative_correspondences(dgr.fcgf, pair.points_src, pair.points_ref)
        items = [(put.vox_src.coords[put.idx_src], put.vox_ref.coords[put.idx_ref])]
        opt = torch.optim.Adam(dgr.inlier.parameters(), lr=1e-3)
        dgr.train()
        times = []
        for _ in range(4):
            t0 = time.perf_counter()
            logits = dgr.inlier(correspondence_input(items, dev)).feats
            loss = torch.nn.functional.binary_cross_entropy_with_logits(
                logits.squeeze(1), torch.zeros(len(logits), device=dev)
            )
            opt.zero_grad()
            loss.backward()
            opt.step()
            _sync()
            times.append(time.perf_counter() - t0)
        out["dgr_tiny_train_step_s"] = float(np.median(times[1:]))
        print(
            f"5. DGR tiny inlier step ({len(put.idx_src)} corr.): "
            f"{out['dgr_tiny_train_step_s']:.3f} s"
        )
        if dev.type == "cuda":
            torch.cuda.empty_cache()
        from mbesreg.learned.dgr import DGR_INLIER_PROFILES

        full = ResUNet(**DGR_INLIER_PROFILES["full"]).to(dev).eval()
        _reset_peak(dev)
        t0 = time.perf_counter()
        with torch.no_grad():
            full(correspondence_input(items, dev))
        _sync()
        out["dgr_full_forward_s"] = time.perf_counter() - t0
        out["dgr_full_peak_mem_gib"] = _peak_gib(dev)
        print(
            f"   DGR full hypercube inlier forward: {out['dgr_full_forward_s']:.2f} s "
            f"(incl. kernel maps), peak {out['dgr_full_peak_mem_gib']:.2f} GiB"
        )
    for method in ("predator", "bathynn"):
        out[method] = _check_point_method(method, dev, args.profile)
    ok = out["cpu_cuda_max_abs_diff"] < 1e-3 and all(np.isfinite(out["fcgf_train_losses"]))
    ok = ok and all(out[m]["parity_max_abs_diff"] < 1e-3 for m in ("predator", "bathynn"))
    ok = ok and all(np.isfinite(out[m]["train_loss"]) for m in ("predator", "bathynn"))
    out["ok"] = bool(ok)
    print("gpu_check_learned:", "OK" if ok else "FAILED")
    if args.out is not None:
        args.out.write_text(json.dumps(out, indent=2, default=float) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
