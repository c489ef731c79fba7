"""Runtime and recall of ``fpfh_4dof`` against ``fpfh`` (the authors' Open3D RANSAC).

Run as ``.venv/bin/python benchmarks/bench_fpfh_4dof.py [--pairs N]``. It builds realistic
pairs with the project's own pipeline in a temporary folder (simulated survey -> NaviEdit XYZ
files -> ping cube -> submaps -> the test split's pairs at overlap 0.8: 7000-point clouds,
jitter sigma (0.5, 0.5, 0.2) m, yaw < 10 deg, shifts up to 40 m), then registers every pair
in the same run with both adapters at their ``DEFAULTS``:

* ``fpfh``: FPFH + Open3D RANSAC, 3-point samples, 50,000 iterations, no early stop;
* ``fpfh_4dof``: the same FPFH + :func:`mbesreg.registration4dof.ransac_4dof` (2-point
  samples through the 4-DoF checker, adaptive stop at 0.999).

Timing is around each ``register`` call, as the runner times it: features and estimation
included; the mutual nearest neighbours recorded for IR/FMR are derived from the returned
descriptors outside the timed call (``MethodResult.with_correspondences``), for both. Single
threaded unless ``OMP_NUM_THREADS`` is set before the run (Open3D's FPFH and RANSAC use
OpenMP). Both methods compute the same FPFH features; the script also times, in separate
calls, the features and each method's matching + estimation stage on them, and reports the
medians of those (information, no target), and the bound those shared features put on any
speed-up: fpfh's median time over the features' alone (a free estimator).

Targets, one line each, exit status 1 when one is missed: median runtime speed-up of
``fpfh_4dof`` over ``fpfh`` >= 10x; recall of ``fpfh_4dof`` >= recall of ``fpfh`` (RRE < 5 deg
and RTE < 10 m, strict, over all pairs: a protocol failure, i.e. identity returned, counts as
a miss). :func:`run` returns one dict per (pair, method) for a driver script.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import make_pairs  # noqa: E402

from mbesreg.methods import MethodContext, fpfh, fpfh_4dof, protocol_success  # noqa: E402
from mbesreg.metrics import is_recalled, transformation_errors  # noqa: E402

SPEEDUP_TARGET = 10.0
OVERLAP = 0.8
METHODS = {"fpfh": fpfh, "fpfh_4dof": fpfh_4dof}


def _stage_times_s(src: np.ndarray, ref: np.ndarray, seed: int) -> dict:
    """Seconds of the stages, timed apart: the FPFH features (both methods compute the same),
    then each method's matching + estimation on them (``fpfh``: Open3D's RANSAC, which does
    its own feature matching; ``fpfh_4dof``: :func:`mbesreg.methods.fpfh_4dof.register_features`,
    the k-nearest-descriptor query + :func:`mbesreg.registration4dof.ransac_4dof`)."""
    t0 = time.perf_counter()
    pcd_src, feat_src = fpfh.compute_features(src, fpfh.DEFAULTS)
    pcd_ref, feat_ref = fpfh.compute_features(ref, fpfh.DEFAULTS)
    t1 = time.perf_counter()
    fpfh.ransac_feature_matching(pcd_src, pcd_ref, feat_src, feat_ref, fpfh.DEFAULTS, seed)
    t2 = time.perf_counter()
    f_src, f_ref = np.asarray(feat_src.data).T, np.asarray(feat_ref.data).T
    fpfh_4dof.register_features(src, ref, f_src, f_ref, dict(fpfh_4dof.DEFAULTS), seed=seed)
    t3 = time.perf_counter()
    return {"features_s": t1 - t0, "fpfh": t2 - t1, "fpfh_4dof": t3 - t2}


def run(n_pairs: int = 10, *, verbose: bool = False) -> list[dict]:
    """Register ``n_pairs`` pairs with both methods; one dict per (pair, method).

    Keys: ``pair_id``, ``method``, ``runtime_s`` (the ``register`` call), ``features_s`` (the
    FPFH features of both clouds, which both methods compute alike) and ``stage_s`` (the
    method's matching + estimation on them), timed in separate calls, ``rre_deg``, ``rte_m``,
    ``success``
    (protocol rule), ``recalled`` (success and RRE < 5 deg and RTE < 10 m), ``status``,
    ``iterations``, ``n_inliers``.
    """
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_fpfh_4dof_") as tmp:
        pairs = make_pairs(Path(tmp), n_pairs, OVERLAP)
        n = min(n_pairs, len(pairs))
        for j in range(n):
            src = np.asarray(pairs.src[j], dtype=np.float64)
            ref = np.asarray(pairs.ref[j], dtype=np.float64)
            T_gt = pairs.T_ref_src_gt(j)
            pair_id = str(pairs.table["pair_id"].iloc[j])
            context = MethodContext(seed=j, pair_id=pair_id)
            stages = _stage_times_s(src, ref, j)
            for name, mod in METHODS.items():
                t0 = time.perf_counter()
                res = mod.register(src, ref, dict(mod.DEFAULTS), threads=1, context=context)
                runtime = time.perf_counter() - t0
                err = transformation_errors(res.T_ref_src_pred, T_gt)
                success = protocol_success(res.T_ref_src_pred)
                row = {
                    "pair_id": pair_id,
                    "method": name,
                    "runtime_s": runtime,
                    "features_s": stages["features_s"],
                    "stage_s": stages[name],
                    "rre_deg": float(err["rre_deg"]),
                    "rte_m": float(err["rte_m"]),
                    "success": success,
                    "recalled": bool(success and is_recalled(err["rre_deg"], err["rte_m"])),
                    "status": res.status,
                    "iterations": res.iterations,
                    "n_inliers": int(res.diagnostics.get("n_inliers", 0)),
                }
                rows.append(row)
                if verbose:
                    print(
                        f"  {pair_id} {name:10s} {runtime:6.2f} s  RRE {row['rre_deg']:7.2f} deg"
                        f"  RTE {row['rte_m']:6.2f} m  recalled {row['recalled']!s:5s}"
                        f"  iterations {row['iterations']}  inliers {row['n_inliers']}",
                        flush=True,
                    )
    return rows


def summarize(rows: list[dict]) -> dict:
    """Median runtimes, speed-ups and recalls of the two methods."""
    out = {}
    for name in METHODS:
        r = [x for x in rows if x["method"] == name]
        out[name] = {
            "n_pairs": len(r),
            "median_runtime_s": float(np.median([x["runtime_s"] for x in r])),
            "recall": float(np.mean([x["recalled"] for x in r])),
            "n_recalled": int(sum(x["recalled"] for x in r)),
            "median_iterations": float(np.median([x["iterations"] for x in r])),
        }
    a, b = out["fpfh"], out["fpfh_4dof"]
    out["features_s"] = float(np.median([x["features_s"] for x in rows]))
    out["speedup"] = a["median_runtime_s"] / b["median_runtime_s"]
    for name in METHODS:
        out[name]["median_stage_s"] = float(
            np.median([x["stage_s"] for x in rows if x["method"] == name])
        )
    out["stage_speedup"] = a["median_stage_s"] / b["median_stage_s"]
    # What any estimator on these features could reach: fpfh's time over the features alone
    out["speedup_bound"] = a["median_runtime_s"] / out["features_s"]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--pairs", type=int, default=10, help="number of pairs (default 10)")
    args = parser.parse_args(argv)
    print(f"threads: OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}; pairs: {args.pairs}")
    rows = run(args.pairs, verbose=True)
    s = summarize(rows)
    a, b = s["fpfh"], s["fpfh_4dof"]
    n = a["n_pairs"]
    print(
        f"median runtime per pair over {n} pairs: fpfh {a['median_runtime_s']:.3f} s, "
        f"fpfh_4dof {b['median_runtime_s']:.3f} s (median iterations "
        f"{a['median_iterations']:.0f} vs {b['median_iterations']:.0f})"
    )
    print(
        f"stages, timed apart (medians): FPFH features of both clouds {s['features_s']:.3f} s "
        f"(the same for both); matching + estimation fpfh {a['median_stage_s']:.3f} s, "
        f"fpfh_4dof {b['median_stage_s']:.3f} s (stage speed-up {s['stage_speedup']:.2f}x)"
    )
    print(
        f"bound: with the shared features, even a free estimator is at most "
        f"{s['speedup_bound']:.2f}x faster than fpfh (fpfh {a['median_runtime_s']:.3f} s / "
        f"features {s['features_s']:.3f} s)"
    )
    speed_ok = s["speedup"] >= SPEEDUP_TARGET
    recall_ok = b["recall"] >= a["recall"]
    print(
        f"speed-up fpfh_4dof over fpfh: {s['speedup']:.2f}x (target >= {SPEEDUP_TARGET:g}x) "
        f"{'PASS' if speed_ok else 'MISS'}"
    )
    print(
        f"recall (RRE < 5 deg, RTE < 10 m, over all pairs): fpfh_4dof {b['recall']:.2f} "
        f"({b['n_recalled']}/{n}) vs fpfh {a['recall']:.2f} ({a['n_recalled']}/{n}) "
        f"(target fpfh_4dof >= fpfh) {'PASS' if recall_ok else 'MISS'}"
    )
    return 0 if speed_ok and recall_ok else 1


if __name__ == "__main__":
    sys.exit(main())
