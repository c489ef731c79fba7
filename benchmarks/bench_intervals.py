"""How many bootstrap resamples the summary's intervals need, and what they cost.

For synthetic groups like the benchmark's (6 to 200 pairs, blocks of 5 neighbouring source
submaps, recall and success correlated within a block, errors per pair), the bounds of
every aggregate of :func:`mbesreg.metrics.intervals.summary_intervals` are computed with
two seeds; printed per resample count: the largest difference of a rate's bound between
the seeds (the published bound: bootstrap and Wilson together; and the bootstrap alone:
both 0, rates use the exact bootstrap distribution), of the bound of a mean of fractions
(IR, predicted overlap), of any other mean's bound relative to its interval's width, and
the CPU time per group (the summary job computes one group per method, split, terrain and
level).

    python benchmarks/bench_intervals.py [--resamples 1000 2000 4000 10000] [--groups 54]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import pandas as pd

from mbesreg.metrics import metric_columns
from mbesreg.metrics.intervals import (
    DEFAULT_RESAMPLES,
    pair_blocks,
    ratio_terms,
    summary_intervals,
)

SIZES = (6, 10, 30, 45, 60, 100, 150, 200, 400)


def synthetic_group(rng: np.random.Generator, n: int) -> tuple[pd.DataFrame, np.ndarray]:
    """One group's per-pair metrics and block ids (5 source submaps per block)."""
    blocks = pair_blocks(np.arange(n), 5)
    g = int(blocks.max()) + 1
    base = rng.uniform(-3, 3)
    effect = rng.normal(0.0, rng.uniform(0.0, 2.0), g)[blocks]
    p_recall = 1 / (1 + np.exp(-(base + effect + rng.normal(0, 0.5, n))))
    df = pd.DataFrame({c: np.zeros(n) for c in metric_columns(True)})
    df["success"] = rng.uniform(size=n) < rng.uniform(0.6, 1.0)
    df["recalled"] = rng.uniform(size=n) < p_recall
    df["rre_deg"] = rng.gamma(2.0, 0.5, n) + 0.3 * np.abs(effect)
    df["rte_m"] = rng.gamma(2.0, 1.0, n) + np.abs(effect)
    for c in ("consistency", "std_of_mean", "std_of_points", "registration_mse"):
        df[c] = rng.gamma(3.0, 0.5, n) + np.abs(effect)
    df["hit_by_one"] = rng.uniform(0.5, 1.0, n)
    df["hit_by_both"] = df["hit_by_one"] * rng.uniform(0.1, 0.9, n)
    df["fmr"] = (rng.uniform(size=n) < p_recall).astype(float)
    df["ir"] = rng.uniform(0, 0.3, n)
    return df, blocks


#: Means whose values are fractions (their bounds are compared in absolute terms, as rates).
FRACTIONS = ("ir", "predicted_overlap", "hit_by_one", "predicted_overlap_ratio")


def measure(resamples: list[int], n_groups: int, seed: int = 1) -> list[dict]:
    rng = np.random.default_rng(seed)
    groups = [synthetic_group(rng, SIZES[k % len(SIZES)]) for k in range(n_groups)]
    names, *_, rate = ratio_terms(groups[0][0], np.ones(len(groups[0][0])))
    rates = [c for c, r in zip(names, rate, strict=True) if r]
    fractions = [c for c in names if c.startswith(FRACTIONS)]
    means = [c for c, r in zip(names, rate, strict=True) if not r and c not in fractions]
    out = []
    for n_res in resamples:
        d_rate = d_boot = d_frac = d_mean = 0.0
        seconds = 0.0
        for df, blocks in groups:
            rt = np.ones(len(df))
            t0 = time.process_time()
            a = summary_intervals(df, blocks, rt, resamples=n_res, seed=0)
            seconds += time.process_time() - t0
            b = summary_intervals(df, blocks, rt, resamples=n_res, seed=1)
            ab = summary_intervals(df, blocks, rt, resamples=n_res, seed=0, wilson_floor=False)
            bb = summary_intervals(df, blocks, rt, resamples=n_res, seed=1, wilson_floor=False)
            for s in ("_ci_low", "_ci_high"):
                for c in rates:
                    d_rate = np.nanmax([d_rate, abs(a[c + s] - b[c + s])])
                    d_boot = np.nanmax([d_boot, abs(ab[c + s] - bb[c + s])])
                for c in fractions:
                    d_frac = np.nanmax([d_frac, abs(a[c + s] - b[c + s])])
                for c in means:
                    width = a[c + "_ci_high"] - a[c + "_ci_low"]
                    if np.isfinite(width) and width > 0:
                        d_mean = np.nanmax([d_mean, abs(a[c + s] - b[c + s]) / width])
        out.append(
            {
                "resamples": n_res,
                "rate_max_diff": round(float(d_rate), 4),
                "bootstrap_rate_max_diff": round(float(d_boot), 4),
                "fraction_mean_max_diff": round(float(d_frac), 4),
                "other_mean_max_diff_per_width": round(float(d_mean), 4),
                "cpu_ms_per_group": round(1000 * seconds / n_groups, 1),
            }
        )
    return out


#: The target: at the summary's resample count, the bounds of rates and of means of
#: fractions move by less than this between two seeds (half a percentage point).
STABLE_TO = 0.005


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--resamples", type=int, nargs="+", default=[1000, 2000, 4000, 10000])
    ap.add_argument("--groups", type=int, default=54)
    args = ap.parse_args(argv)
    counts = sorted({*args.resamples, DEFAULT_RESAMPLES})
    rows = measure(counts, args.groups)
    print(pd.DataFrame(rows).to_string(index=False))
    row = next(r for r in rows if r["resamples"] == DEFAULT_RESAMPLES)
    worst = max(row["rate_max_diff"], row["fraction_mean_max_diff"])
    ok = worst < STABLE_TO
    print(f"target: interval bounds stable to < {STABLE_TO} between seeds at "
          f"{DEFAULT_RESAMPLES} resamples: {worst:.4f} ({'met' if ok else 'MISSED'})")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
