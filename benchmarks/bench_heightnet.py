"""HeightNet on the default test pairs and two unseen surveys: recall, accuracy, runtime.

For every pair of each level, the whole HeightNet pipeline runs once on one thread
(:func:`mbesreg.learned.heightnet.pose.register_pair`, the adapter's defaults): its coarse
estimate (4-DoF RANSAC on the cell matches) and its final one (coarse + ``gicp_small``, or
``gicp_small`` from the identity where the navigation prior agrees better in height) are
both scored, and the pairs where the prior was chosen counted. Per level it prints the
recall over all pairs at the protocol's thresholds (RRE < 5 deg and RTE < 10 m) for coarse
and fine, a strict recall (RRE < 1 deg, RTE < 2 m),
the median RTE / RRE of the recalled pairs, the mean and median runtime per pair (wall
time of the coarse stage and of the whole pipeline, and the whole pipeline's CPU time,
which a machine shared with other jobs inflates less), and the recall over all pairs of
the other methods from ``results/<survey>/metrics/*.parquet`` when those exist.

Generalisation (``--generalisation``): the same model on the test pairs of the default
survey simulated with ``simulator.seed: 1`` and on the ``terrain: bag`` survey of the
shared NAVO BAG, the surveys of ``benchmarks/bench_learning.py`` (built there, or here
when missing, under ``results/bench_learning/generalisation/``); the other methods'
recall comes from that benchmark's per-method metrics when present.

    python benchmarks/bench_heightnet.py [--model models/heightnet-cpu.pt]
        [--pairs results/dotson-sim/pairs] [--generalisation] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LEVELS = ["0.2", "0.4", "0.6", "0.8", "1.0"]


def errors(T: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(RRE deg, RTE m) of ``T`` against ``T_gt`` (protocol section 5)."""
    E = np.linalg.inv(T_gt) @ T
    c = np.clip((np.trace(E[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


def run_level(model, pairs, params: dict) -> list[dict]:
    """One row per pair: errors of the coarse and final estimate, times (s)."""
    from mbesreg.learned.heightnet.pose import register_pair
    from mbesreg.methods.base import with_defaults
    from mbesreg.methods.heightnet import DEFAULTS

    p = with_defaults("heightnet", DEFAULTS, params)
    rows = []
    for j in range(len(pairs)):
        pr = pairs[j]
        t0, c0 = time.perf_counter(), time.process_time()
        out = register_pair(model, pr.points_src, pr.points_ref, p, seed=j)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        d = out["diagnostics"]
        rre_c, rte_c = errors(out["T_ref_src_coarse"], pr.T_ref_src_gt)
        rre_f, rte_f = errors(out["T_ref_src"], pr.T_ref_src_gt)
        rows.append({
            "pair_id": pr.pair_id, "status": out["status"],
            "rre_coarse": rre_c, "rte_coarse": rte_c, "rre_fine": rre_f, "rte_fine": rte_f,
            "seconds": dt, "cpu_seconds": dc,
            "seconds_coarse": d["seconds_features"] + d["seconds_coarse"],
            "n_matches": d["n_matches"], "n_inliers": d["n_inliers_coarse"],
            "fine_rejected": d.get("fine_rejected"), "prior_chosen": d.get("chosen") == "prior",
        })  # fmt: skip
    return rows


def summarise(rows: list[dict], stage: str) -> dict:
    """Recall over all pairs (protocol and strict), medians on the recalled pairs."""
    rre = np.array([r[f"rre_{stage}"] for r in rows])
    rte = np.array([r[f"rte_{stage}"] for r in rows])
    ok = np.array([r["status"] == "ok" for r in rows])
    rec = ok & (rre < 5.0) & (rte < 10.0)
    strict = ok & (rre < 1.0) & (rte < 2.0)
    return {
        "recall": float(rec.mean()),
        "strict": float(strict.mean()),
        "median_rte_m": float(np.median(rte[rec])) if rec.any() else float("nan"),
        "median_rre_deg": float(np.median(rre[rec])) if rec.any() else float("nan"),
    }


def other_methods(metrics_files: dict[str, Path]) -> dict[str, dict[str, float]]:
    """``level -> {method: recall over all pairs}`` from per-method metrics tables."""
    import pandas as pd

    out: dict[str, dict[str, float]] = {}
    for name, f in sorted(metrics_files.items()):
        df = pd.read_parquet(f, columns=["overlap", "recalled"])
        for r, g in df.groupby("overlap"):
            out.setdefault(f"{float(r):.1f}", {})[name] = float(g["recalled"].mean())
    return out


def report(label: str, results: dict[str, list[dict]], others: dict) -> dict:
    """Print one table for a survey; return its numbers."""
    print(f"\n## {label}\n")
    print("| eff. overlap | pairs | recall coarse | recall fine | strict coarse | strict fine "
          "| prior chosen | med. RTE fine (m) | med. RRE fine (deg) | time coarse mean/median (s) "
          "| time total mean/median (s) | CPU time total mean/median (s) "
          "| others (recall all) |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    table = {}
    for r in sorted(results, key=float, reverse=True):
        rows = results[r]
        c, f = summarise(rows, "coarse"), summarise(rows, "fine")
        t = np.array([x["seconds"] for x in rows])
        tc = np.array([x["seconds_coarse"] for x in rows])
        cpu = np.array([x["cpu_seconds"] for x in rows])
        oth = others.get(r, {})
        best = max(oth.values()) if oth else float("nan")
        o = ", ".join(f"{k} {100 * v:.0f}" for k, v in sorted(oth.items(), key=lambda kv: -kv[1]))
        print(f"| {50 * float(r):.0f} % | {len(rows)} | {100 * c['recall']:.0f} % | "
              f"{100 * f['recall']:.0f} % | {100 * c['strict']:.0f} % | {100 * f['strict']:.0f} % "
              f"| {sum(x['prior_chosen'] for x in rows)} | {f['median_rte_m']:.2f} "
              f"| {f['median_rre_deg']:.2f} | "
              f"{tc.mean():.3f} / {np.median(tc):.3f} | {t.mean():.3f} / {np.median(t):.3f} "
              f"| {cpu.mean():.3f} / {np.median(cpu):.3f} | {o or '-'} |")  # fmt: skip
        table[r] = {"coarse": c, "fine": f, "seconds_mean": float(t.mean()),
                    "seconds_median": float(np.median(t)),
                    "cpu_seconds_mean": float(cpu.mean()),
                    "cpu_seconds_median": float(np.median(cpu)),
                    "seconds_coarse_mean": float(tc.mean()),
                    "seconds_coarse_median": float(np.median(tc)),
                    "best_other_recall": best, "others": oth, "rows": rows}  # fmt: skip
    return table


def generalisation_others(d: Path) -> dict[str, dict[str, float]]:
    """``level -> {method: recall over all pairs}`` from bench_learning's per-method
    ``<method>/metrics-<level>.parquet`` files in a generalisation survey's folder."""
    import pandas as pd

    out: dict[str, dict[str, float]] = {}
    for f in sorted(d.glob("*/metrics-*.parquet")):
        r = f.stem.split("-", 1)[1]
        out.setdefault(r, {})[f.parent.name] = float(
            pd.read_parquet(f, columns=["recalled"])["recalled"].mean()
        )
    return out


def generalisation_pairs() -> dict[str, tuple[Path, dict]]:
    """``label -> (folder, {level: (pairs, clouds)})`` of bench_learning's unseen surveys."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_learning import OUT, generalisation_surveys

    out = {}
    for label, sim in generalisation_surveys().items():
        d = OUT / "generalisation" / label.replace(" ", "-")
        d.mkdir(parents=True, exist_ok=True)
        if not all((d / f"pairs-{r}.parquet").is_file() for r in LEVELS):
            from _common import _survey_to_pairs

            _survey_to_pairs(d, sim, {}, LEVELS)
        out[label] = (d, {r: (d / f"pairs-{r}.parquet", d / f"clouds-{r}.zarr") for r in LEVELS})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "heightnet-cpu.pt"))
    ap.add_argument("--pairs", default=str(ROOT / "results" / "dotson-sim" / "pairs"))
    ap.add_argument("--split", default="test")
    ap.add_argument("--params", default="{}", help="adapter parameters (JSON)")
    ap.add_argument("--generalisation", action="store_true")
    ap.add_argument("--levels", default=",".join(LEVELS))
    ap.add_argument("--json", default=None, help="write the numbers here")
    args = ap.parse_args(argv)

    import torch

    from mbesreg.learned.checkpoint import load_model
    from mbesreg.learned.data import ZarrPairs

    torch.set_num_threads(1)
    model = load_model(args.model, "cpu")
    params = json.loads(args.params)
    levels = args.levels.split(",")
    print(f"model {args.model} (sha256 {model.weights_sha256[:16]}…), params {params}")
    out = {}
    pairs_dir = Path(args.pairs) / args.split
    res = {r: run_level(model, ZarrPairs(pairs_dir / f"overlap~{r}" / "pairs.parquet",
                                         pairs_dir / f"overlap~{r}" / "clouds.zarr"), params)
           for r in levels}  # fmt: skip
    metrics_dir = Path(args.pairs).parent / "metrics"
    files = {f.stem: f for f in metrics_dir.glob("*.parquet")
             if f.stem not in ("gt", "null", "heightnet")}  # fmt: skip
    out["default"] = report(f"test pairs {pairs_dir}", res, other_methods(files))
    if args.generalisation:
        for label, (d, srcs) in generalisation_pairs().items():
            res = {r: run_level(model, ZarrPairs(*srcs[r]), params) for r in levels}
            out[label] = report(f"{label} ({d})", res, generalisation_others(d))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
