"""Speed benchmark of the metrics: vectorised consistency vs the per-cell baseline, and one pair.

Run as ``.venv/bin/python benchmarks/bench_metrics.py``. It builds realistic pairs (7000 + 7000
points on a smooth random seafloor of about 320 x 90 m, irregularly sampled; the source a
noisy, shifted and rotated copy), then, single-threaded:

* times :func:`baselines.consistency_percell.consistency_metrics_percell` (the authors' shape,
  one ball query per cell centre) against :func:`mbesreg.metrics.consistency_metrics` in the
  same run (median of a few repeats), checks that the values agree to 1e-9, and reports the
  speed-up (target >= 25x);
* times :func:`mbesreg.metrics.evaluate_pair` with feature correspondences, i.e. every metric
  of one pair (target < 50 ms on one core).

Prints one line per target and exits non-zero when a target is missed or the values disagree.
:func:`run` returns the results as a list of dicts for a driver script.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from baselines.consistency_percell import consistency_metrics_percell  # noqa: E402

from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z  # noqa: E402
from mbesreg.metrics import consistency_metrics, evaluate_pair  # noqa: E402

SPEEDUP_TARGET = 25.0
PAIR_MS_TARGET = 50.0
N_POINTS = 7000
AREA_M = (320.0, 90.0)
TOLERANCE = 1e-9
KEYS = ("consistency", "std_of_mean", "std_of_points", "hit_by_both", "hit_by_one", "hit_ratio")


def seafloor(rng: np.random.Generator, n_modes: int = 24):
    """A smooth random depth function z(x, y) (metres): a sum of random plane waves."""
    k = rng.uniform(0.01, 0.15, n_modes)  # rad/m: wavelengths of about 40 to 600 m
    phi = rng.uniform(0.0, 2.0 * np.pi, n_modes)
    direction = rng.uniform(0.0, 2.0 * np.pi, n_modes)
    amp = 6.0 / (1.0 + 10.0 * k) * rng.uniform(0.5, 1.0, n_modes)
    kx, ky = k * np.cos(direction), k * np.sin(direction)

    def z(xy: np.ndarray) -> np.ndarray:
        arg = xy[:, :1] * kx + xy[:, 1:2] * ky + phi
        return -60.0 + 0.02 * xy[:, 0] + (amp * np.sin(arg)).sum(axis=1)

    return z


def make_pair(seed: int) -> dict:
    """A 7000 + 7000-point pair, its ground truth, a near-miss prediction and correspondences."""
    rng = np.random.default_rng(seed)
    z = seafloor(rng)
    half = np.asarray(AREA_M) / 2.0

    def sample(offset_x: float) -> np.ndarray:
        # Irregular sampling: uniform positions plus denser along-track stripes (ping lines).
        n_stripe = N_POINTS // 3
        xy = rng.uniform(-half, half, (N_POINTS, 2))
        xy[:n_stripe, 1] = rng.choice(np.linspace(-half[1], half[1], 60), n_stripe)
        xy[:, 0] += offset_x
        return np.c_[xy, z(xy)]

    ref = sample(0.0)
    src_in_ref = sample(15.0)  # 15 m along-track shift: partial overlap
    src_in_ref += rng.normal(0.0, (0.5, 0.5, 0.2), src_in_ref.shape)
    T_ref_src_gt = make_transform(rot_z(np.radians(-4.0)), [12.0, -7.0, 0.5])
    points_src = apply_transform(invert_transform(T_ref_src_gt), src_in_ref)
    T_err = make_transform(rot_z(np.radians(0.7)), [1.2, -0.8, 0.1])
    T_ref_src_pred = T_err @ T_ref_src_gt
    n_corr = 1500
    corr_src = rng.integers(0, N_POINTS, n_corr).astype(np.int32)
    corr_ref = rng.integers(0, N_POINTS, n_corr).astype(np.int32)
    return {
        "points_src": points_src.astype(np.float32),
        "points_ref": ref.astype(np.float32),
        "T_ref_src_gt": T_ref_src_gt,
        "T_ref_src_pred": T_ref_src_pred,
        "corr_src": corr_src,
        "corr_ref": corr_ref,
    }


def _median_time_s(fn, repeats: int) -> tuple[float, object]:
    times = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def run(n_pairs: int = 2, repeats_baseline: int = 3, repeats_fast: int = 9) -> list[dict]:
    """Run the benchmark; one dict per target with ``name``, ``value``, ``unit``, ``target``,
    ``passed`` and details (timings in seconds or milliseconds as named)."""
    pairs = [make_pair(seed) for seed in range(n_pairs)]
    base_s, fast_s, pair_ms = [], [], []
    max_abs_diff = 0.0
    for p in pairs:
        args = (p["points_src"], p["points_ref"], p["T_ref_src_pred"])
        fast_fn = lambda args=args: consistency_metrics(*args, resolution=2.0)  # noqa: E731
        base_fn = lambda args=args: consistency_metrics_percell(*args, resolution=2.0)  # noqa: E731
        fast_fn()  # warm-up
        tb, ref_values = _median_time_s(base_fn, repeats_baseline)
        tf, values = _median_time_s(fast_fn, repeats_fast)
        base_s.append(tb)
        fast_s.append(tf)
        for k in KEYS:
            a, b = ref_values[k], values[k]
            if not (np.isnan(a) and np.isnan(b)):
                max_abs_diff = max(max_abs_diff, abs(a - b))

        def pair_fn(p=p):
            return evaluate_pair(
                p["points_src"],
                p["points_ref"],
                p["T_ref_src_gt"],
                p["T_ref_src_pred"],
                success=True,
                corr_src=p["corr_src"],
                corr_ref=p["corr_ref"],
            )

        pair_fn()
        tp, _ = _median_time_s(pair_fn, repeats_fast)
        pair_ms.append(1e3 * tp)

    speedup = float(np.median(base_s) / np.median(fast_s))
    per_pair_ms = float(np.median(pair_ms))
    return [
        {
            "name": "consistency_speedup",
            "value": speedup,
            "unit": "x",
            "target": f">= {SPEEDUP_TARGET:g}x",
            "passed": bool(speedup >= SPEEDUP_TARGET and max_abs_diff <= TOLERANCE),
            "baseline_s": float(np.median(base_s)),
            "vectorised_s": float(np.median(fast_s)),
            "max_abs_diff": max_abs_diff,
            "n_points": N_POINTS,
            "n_pairs": n_pairs,
        },
        {
            "name": "evaluate_pair_ms",
            "value": per_pair_ms,
            "unit": "ms",
            "target": f"< {PAIR_MS_TARGET:g} ms",
            "passed": bool(per_pair_ms < PAIR_MS_TARGET),
            "n_points": N_POINTS,
            "n_pairs": n_pairs,
        },
    ]


def main() -> int:
    results = run()
    speed, pair = results
    print(
        f"consistency speed-up: {speed['value']:.1f}x (target >= {SPEEDUP_TARGET:g}x)"
        f"  [baseline {1e3 * speed['baseline_s']:.0f} ms, vectorised "
        f"{1e3 * speed['vectorised_s']:.1f} ms, max |diff| {speed['max_abs_diff']:.1e}]"
    )
    print(
        f"all metrics of one pair (evaluate_pair): {pair['value']:.1f} ms "
        f"(target < {PAIR_MS_TARGET:g} ms)"
    )
    if speed["max_abs_diff"] > TOLERANCE:
        print(f"FAILED: vectorised and per-cell values differ by {speed['max_abs_diff']:.3e}")
    return 0 if all(r["passed"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
