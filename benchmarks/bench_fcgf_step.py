"""One FCGF training step: the sparse convolution against its pre-optimisation baseline.

Run as ``.venv/bin/python benchmarks/bench_fcgf_step.py [--profiles tiny half]
[--rounds N] [--threads T]``. It builds the same FCGF network twice (same initial weights):
one runs :mod:`mbesreg.learned.sparse` (im2col / grouped per-offset products, dense-grid
kernel maps), the other :mod:`baselines.sparse_conv_v0` (the implementation before, kept for
this benchmark). On one synthetic pair of 7000 + 7000 points
(:func:`mbesreg.learned.data.make_synthetic_pair`, voxelised at 1 m, ground-truth matches
within 1.5 m) each training step is what ``train("fcgf", ...)`` does per batch of one pair:
the input tensors (coordinate manager, kernel maps), the forward pass of both clouds, the
hardest-contrastive loss, the backward pass and an Adam step, in deterministic mode on
``--threads`` torch threads (2 by default). On a loaded machine the timing stops after
``--budget-s`` seconds (at least 2 steps each), so the script stays quick.

First both implementations compute the loss and gradients of one step in float64 from the
same weights: the losses must agree to ``LOSS_RTOL`` and every parameter's gradient to
``GRAD_RTOL`` of its largest entry (the two sum some products in different orders; float64
keeps that rounding, and the hardest-negative choice it could flip, far below the
tolerances). Then, after one untimed step each, the float32 training steps are timed
interleaved (baseline, new, new, baseline, ...). Prints, per profile, the agreement and one
target line with the median and mean step time of each and the ratio of the medians (target
>= 2x for ``tiny``; other profiles are information); exits non-zero when the target is
missed or the two disagree. :func:`compare` returns the numbers for a driver or a test.

Profiles: ``tiny`` (channels 8-16-32-64, the CPU default), ``half`` (16-32-64-128, decoder
32-32-32-64) and ``full`` (32-64-128-256, the authors').
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from baselines.sparse_conv_v0 import batched_input_v0, use_baseline

from mbesreg.learned.data import ground_truth_matches, make_synthetic_pair, voxelize
from mbesreg.learned.fcgf import batched_input, build_fcgf, hardest_contrastive_loss

SPEEDUP_TARGET = 2.0
TARGET_PROFILE = "tiny"
LOSS_RTOL = 1e-10  # float64 agreement of the two implementations
GRAD_RTOL = 1e-8
BUDGET_S = 100.0  # timed steps stop after this (at least 2 each), to stay quick when loaded
WIDTHS = {
    "tiny": None,
    "half": {"channels": (16, 32, 64, 128), "tr_channels": (32, 32, 32, 64)},
    "full": {"channels": (32, 64, 128, 256), "tr_channels": (64, 64, 64, 128)},
}


def _model(profile: str, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    widths = WIDTHS[profile]
    return build_fcgf("tiny") if widths is None else build_fcgf("full", **widths)


def _loss_grads(model, make_input, coords, positives, seed: int) -> tuple:
    """Forward both clouds, loss, backward; returns ``(loss, gradients)``."""
    f0 = model(make_input([coords[0]])).feats
    f1 = model(make_input([coords[1]])).feats
    gen = torch.Generator().manual_seed(seed)
    loss, _, _ = hardest_contrastive_loss(f0, f1, positives, generator=gen)
    model.zero_grad(set_to_none=True)
    loss.backward()
    return float(loss.detach()), [p.grad.detach().clone() for p in model.parameters()]


def _train_step(model, optimizer, make_input, coords, positives, seed: int) -> float:
    """One training step (:func:`_loss_grads` and an Adam step); returns the loss."""
    loss, _ = _loss_grads(model, make_input, coords, positives, seed)
    optimizer.step()
    return loss


def _float64(make_input):
    """``make_input`` with float64 features."""
    return lambda c: (lambda x: x.replace(x.feats.double()))(make_input(c))


def compare(
    profile: str = "tiny",
    *,
    n_points: int = 7000,
    rounds: int = 6,
    threads: int = 2,
    seed: int = 0,
    budget_s: float = BUDGET_S,
) -> dict:
    """Agreement and interleaved step times (seconds) of the baseline and the new code.

    Times ``rounds`` steps of each, or fewer (at least 2) once ``budget_s`` seconds of
    timed steps have passed (on a loaded machine).
    """
    threads_prev, det_prev = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        pair = make_synthetic_pair(seed, n_points=n_points)
        vs, vr = voxelize(pair.points_src, 1.0), voxelize(pair.points_ref, 1.0)
        pos = ground_truth_matches(vs.points, vr.points, pair.T_ref_src_gt, 1.5)
        coords, positives = (vs.coords, vr.coords), torch.from_numpy(np.asarray(pos))
        new = _model(profile, seed)
        old = use_baseline(copy.deepcopy(new))
        runs = {
            "baseline": (old, batched_input_v0),
            "new": (new, lambda c: batched_input(c, "cpu")),
        }
        # agreement: both implementations in float64 from the same weights
        check = {"baseline": use_baseline(copy.deepcopy(new).double()),
                 "new": copy.deepcopy(new).double()}  # fmt: skip
        first = {k: _loss_grads(check[k], _float64(runs[k][1]), coords, positives, 0)
                 for k in runs}  # fmt: skip
        (loss_old, grads_old), (loss_new, grads_new) = first["baseline"], first["new"]
        loss_rel = abs(loss_new - loss_old) / max(abs(loss_old), 1e-300)
        grad_rel = max(
            float((a - b).abs().max()) / max(float(b.abs().max()), 1e-300)
            for a, b in zip(grads_new, grads_old, strict=True)
        )
        opts = {k: torch.optim.Adam(m.parameters(), lr=0.01, weight_decay=1e-4)
                for k, (m, _) in runs.items()}  # fmt: skip
        for k, (model, make_input) in runs.items():  # one untimed step each (warm-up)
            _train_step(model, opts[k], make_input, coords, positives, 0)
        times = {k: [] for k in runs}
        t_start = time.perf_counter()
        for r in range(rounds):
            if r >= 2 and time.perf_counter() - t_start > budget_s:
                break
            order = ("baseline", "new") if r % 2 == 0 else ("new", "baseline")
            for k in order:
                model, make_input = runs[k]
                t0 = time.perf_counter()
                _train_step(model, opts[k], make_input, coords, positives, r + 1)
                times[k].append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(threads_prev)
        torch.use_deterministic_algorithms(det_prev)
    return {
        "profile": profile,
        "voxels": (len(vs), len(vr)),
        "loss": (loss_old, loss_new),
        "loss_rel": loss_rel,
        "grad_rel": grad_rel,
        "agree": loss_rel <= LOSS_RTOL and grad_rel <= GRAD_RTOL,
        "times": times,
        "threads": threads,
    }


def summarize(result: dict) -> dict:
    """Median / mean step time (s) per implementation and the speed-up (ratio of medians)."""
    t = result["times"]
    s = {k: {"median": statistics.median(v), "mean": statistics.fmean(v)} for k, v in t.items()}
    s["ratio"] = s["baseline"]["median"] / s["new"]["median"]
    s["ratio_mean"] = s["baseline"]["mean"] / s["new"]["mean"]
    return s


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--profiles", nargs="+", default=[TARGET_PROFILE], choices=list(WIDTHS))
    parser.add_argument("--rounds", type=int, default=6, help="timed steps per implementation")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--points", type=int, default=7000, help="points per cloud")
    parser.add_argument("--budget-s", type=float, default=BUDGET_S, help="timing budget")
    args = parser.parse_args(argv)
    ok = True
    for profile in args.profiles:
        res = compare(profile, n_points=args.points, rounds=args.rounds, threads=args.threads,
                      budget_s=args.budget_s)  # fmt: skip
        s = summarize(res)
        print(f"fcgf step {profile}: {res['voxels'][0]} + {res['voxels'][1]} voxels, "
              f"{len(res['times']['new'])} interleaved steps each, {res['threads']} threads; "
              f"float64 loss {res['loss'][0]:.12f} vs {res['loss'][1]:.12f} (rel "
              f"{res['loss_rel']:.1e} <= {LOSS_RTOL:g}), gradients rel {res['grad_rel']:.1e} "
              f"(<= {GRAD_RTOL:g}): {'agree' if res['agree'] else 'DISAGREE'}")  # fmt: skip
        passed = res["agree"] and s["ratio"] >= SPEEDUP_TARGET
        name = "fcgf_step_2x" if profile == TARGET_PROFILE else f"fcgf_step_{profile} (info)"
        b, n = s["baseline"], s["new"]
        print(f"target {name}: baseline {b['median']:.3f} s (mean {b['mean']:.3f} s), "
              f"new {n['median']:.3f} s (mean {n['mean']:.3f} s), ratio {s['ratio']:.2f} "
              f"(mean {s['ratio_mean']:.2f}) ({'PASS' if passed else 'FAIL'} >= "
              f"{SPEEDUP_TARGET:g})")  # fmt: skip
        if profile == TARGET_PROFILE:
            ok &= passed
        ok &= res["agree"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
