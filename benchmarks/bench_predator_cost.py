"""CPU cost of Predator: one training step and one registration, per profile.

Run as ``.venv/bin/python benchmarks/bench_predator_cost.py [--profiles tiny cpu full]
[--rounds N] [--threads T] [--points N]``. On one synthetic pair of 7000 + 7000 points
(:func:`mbesreg.learned.data.make_synthetic_pair`, seed 0; ground-truth correspondences
within 1.5 m) and ``--threads`` torch threads (1 by default), for each profile:

* ``collate_s``: the per-layer inputs (grid subsampling, capped radius neighbours);
* ``train_step_s``: what ``train("predator", ...)`` does per pair: collate, forward of the
  stacked pair, the loss (circle + overlap + saliency), backward and an SGD step;
* ``forward_s``: the inference forward pass (no gradients, collate included);
* ``register_s``: the whole adapter call (forward, probabilistic sampling of 5000 points
  per cloud, Open3D feature RANSAC with 50,000 iterations); ``ransac_s`` its RANSAC part.

Each number is the median of ``--rounds`` runs after one untimed warm-up. Prints a table
(tab-separated) and returns the rows from :func:`measure`.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from mbesreg.learned.data import ground_truth_matches, make_synthetic_pair
from mbesreg.learned.predator import build_predator, count_parameters, predator_loss
from mbesreg.methods import predator as adapter
from mbesreg.methods.base import MethodContext

COLUMNS = (
    "profile",
    "params",
    "collate_s",
    "train_step_s",
    "forward_s",
    "register_s",
    "ransac_s",
)


def _train_step(model, opt, pair, corr, rng):
    src, ref = pair.points_src, pair.points_ref
    t0 = time.perf_counter()
    batch = model.collate(src, ref)
    t1 = time.perf_counter()
    feats, overlap, saliency = model(batch)
    n = len(src)
    st = predator_loss(
        torch.from_numpy(src),
        torch.from_numpy(ref),
        feats[:n],
        feats[n:],
        overlap,
        saliency,
        corr,
        torch.from_numpy(pair.T_ref_src_gt),
        rng=rng,
    )
    loss = st["circle_loss"] + st["overlap_loss"] + st["saliency_loss"]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return t1 - t0, time.perf_counter() - t0


def measure(profile: str, pair, rounds: int = 2) -> dict:
    """The cost row of one profile (seconds, medians of ``rounds`` after a warm-up)."""
    torch.manual_seed(0)
    model = build_predator(profile)
    model.voxel_size_m = 1.0
    opt = torch.optim.SGD(model.parameters(), lr=0.005, momentum=0.98, weight_decay=1e-6)
    corr = torch.from_numpy(
        ground_truth_matches(pair.points_src, pair.points_ref, pair.T_ref_src_gt, 1.5)
    )
    rng = np.random.default_rng(0)
    collate, step = [], []
    for i in range(rounds + 1):
        c, s = _train_step(model, opt, pair, corr, rng)
        if i:
            collate.append(c)
            step.append(s)
    model.eval()
    fwd, reg, ransac = [], [], []
    ctx = MethodContext(model=model, seed=0)
    for i in range(rounds + 1):
        t0 = time.perf_counter()
        adapter.infer(model, pair.points_src, pair.points_ref)
        t1 = time.perf_counter()
        res = adapter.register(pair.points_src, pair.points_ref, {}, context=ctx)
        t2 = time.perf_counter()
        if i:
            fwd.append(t1 - t0)
            reg.append(t2 - t1)
            ransac.append(res.diagnostics.get("seconds_ransac", float("nan")))
    med = statistics.median
    return {
        "profile": profile,
        "params": count_parameters(model),
        "collate_s": round(med(collate), 3),
        "train_step_s": round(med(step), 3),
        "forward_s": round(med(fwd), 3),
        "register_s": round(med(reg), 3),
        "ransac_s": round(med(ransac), 3),
    }


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", nargs="+", default=["tiny", "cpu", "full"])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--points", type=int, default=7000)
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    pair = make_synthetic_pair(0, n_points=args.points)
    print(f"# {args.points} + {args.points} points, torch threads {args.threads}, "
          f"median of {args.rounds} after a warm-up")  # fmt: skip
    print("\t".join(COLUMNS))
    rows = []
    for profile in args.profiles:
        row = measure(profile, pair, args.rounds)
        rows.append(row)
        print("\t".join(str(row[c]) for c in COLUMNS), flush=True)
    return rows


if __name__ == "__main__":
    main()
