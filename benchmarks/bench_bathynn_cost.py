"""CPU cost of BathyNN: one training step and one registration, 7000 + 7000 points.

Run as ``.venv/bin/python benchmarks/bench_bathynn_cost.py [--profile full] [--rounds N]
[--threads T] [--batch B] [--ransac-iterations K] [--ransac-n 3|4]``. On synthetic pairs of
7000 + 7000 points (:func:`mbesreg.learned.data.make_synthetic_pair`, the fork's ``SIZE_SUBMAP``) on
``--threads`` torch threads (1 by default), deterministic mode, it times:

* ``train step``: what ``train("bathynn", ...)`` does per batch of ``--batch`` pairs: dense
  features of both clouds, detector scores, 512 keypoints by FPS over the 5110 candidates,
  triplet sampling, descriptors, the weighted triplet loss, backward and an Adam step
  (the per-pair time is the step time over the batch size);
* its parts: the PointNet++ forward of one cloud (train mode) and its farthest-point
  samplings (1400 + 350 points) and radius searches alone;
* ``inference``: :func:`mbesreg.learned.bathynn.infer.extract` of both clouds (eval mode:
  dense features, scores, keypoints, the 15 m descriptor of every point);
* ``RANSAC``: Open3D feature RANSAC on the keypoints (score threshold 0 so that all 5110
  candidates take part: an upper bound, a trained detector keeps fewer; ``--ransac-n``,
  3 by default, ``--ransac-iterations``, 50,000 by default).

Prints a table of the median and min of ``--rounds`` timed repetitions (after one untimed
warm-up each). :func:`measure` returns the numbers.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from mbesreg.learned.bathynn import build_bathynn
from mbesreg.learned.bathynn.infer import extract
from mbesreg.learned.bathynn.loss import training_loss
from mbesreg.learned.bathynn.ops import farthest_point_sampling, fps_count, radius_neighbours
from mbesreg.learned.data import make_synthetic_pair
from mbesreg.learned.ransac import ransac_on_feature_matching, seed_open3d


def _timed(fn, rounds: int) -> list[float]:
    fn()  # warm-up
    out = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def measure(
    profile: str = "full",
    *,
    n_points: int = 7000,
    batch: int = 1,
    rounds: int = 3,
    threads: int = 1,
    ransac_iterations: int = 50_000,
    ransac_n: int = 3,
) -> dict[str, list[float]]:
    """Timings (seconds per repetition) of the pieces listed in the module docstring."""
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(True)
    try:
        torch.manual_seed(0)
        model = build_bathynn(profile, size_submap=n_points)
        size = (100.0 * np.sqrt(n_points / 2000), 60.0 * np.sqrt(n_points / 2000))
        pairs = [make_synthetic_pair(i, n_points=n_points, size_m=size) for i in range(batch)]

        def t(a):
            return torch.from_numpy(np.stack(a).astype(np.float32))

        src = t([p.points_src for p in pairs])
        ref = t([p.points_ref for p in pairs])
        T = t([p.T_ref_src_gt for p in pairs])
        opt = torch.optim.Adam(model.parameters(), lr=1e-5)
        gen = torch.Generator().manual_seed(0)
        n_trip = []

        def step():
            model.train()
            loss, stats = training_loss(model, src, ref, T, generator=gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            n_trip.append(stats["n_triplets"])

        pos = src[:1] - src[:1].mean(1, keepdim=True)

        def forward():
            model.train()
            model.dense_features(pos, gen)

        def sampling():
            n1 = fps_count(n_points, model.arch["sa1_ratio"])
            i1 = farthest_point_sampling(pos, n1, random_start=True, generator=gen)
            q1 = pos[:, i1[0]]
            radius_neighbours(pos, q1, model.arch["sa1_radius_m"], 64)
            i2 = farthest_point_sampling(q1, fps_count(n1, 0.25), random_start=True, generator=gen)
            radius_neighbours(q1, q1[:, i2[0]], model.arch["sa2_radius_m"], 64)

        res = {}

        def infer():
            res["src"] = extract(model, pairs[0].points_src, seed=0, keypoint_threshold=0.0)
            res["ref"] = extract(model, pairs[0].points_ref, seed=1, keypoint_threshold=0.0)

        def ransac():
            s, r = res["src"], res["ref"]
            seed_open3d(0)
            ransac_on_feature_matching(
                pairs[0].points_src[s.keypoints],
                pairs[0].points_ref[r.keypoints],
                s.features[s.keypoints],
                r.features[r.keypoints],
                ransac_n=ransac_n,
                iterations=ransac_iterations,
            )

        out = {
            "train step": _timed(step, rounds),
            "  dense forward, one cloud": _timed(forward, rounds),
            "  FPS + radius search, one cloud": _timed(sampling, rounds),
            "inference, both clouds": _timed(infer, rounds),
            f"RANSAC {ransac_iterations}, n={ransac_n}, 5110 keypoints": _timed(ransac, rounds),
        }
        out["train step per pair"] = [x / batch for x in out["train step"]]
        out["_triplets_per_step"] = [float(np.mean(n_trip))]
        return out
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)


def table(times: dict[str, list[float]]) -> str:
    """The timings as a plain-text table (median and min, seconds)."""
    lines = [f"{'piece':44s} {'median s':>9s} {'min s':>9s}"]
    for k, v in times.items():
        if k.startswith("_"):
            continue
        lines.append(f"{k:44s} {statistics.median(v):9.3f} {min(v):9.3f}")
    lines.append(f"(triplets per training step: {times['_triplets_per_step'][0]:.0f})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="full")
    ap.add_argument("--points", type=int, default=7000)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--ransac-iterations", type=int, default=50_000)
    ap.add_argument("--ransac-n", type=int, default=3)
    a = ap.parse_args(argv)
    times = measure(
        a.profile,
        n_points=a.points,
        batch=a.batch,
        rounds=a.rounds,
        threads=a.threads,
        ransac_iterations=a.ransac_iterations,
        ransac_n=a.ransac_n,
    )
    print(
        f"BathyNN {a.profile}, {a.points} + {a.points} points, batch {a.batch}, "
        f"{a.threads} torch thread(s), torch {torch.__version__}"
    )
    print(table(times))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
