"""gicp_small against Open3D's gicp on the default test pairs: time and recall.

Run as ``.venv/bin/python benchmarks/bench_gicp.py [--pairs N]``: both methods, with the
config's (the authors') parameters, single-threaded, on the same pairs (every level of the
default config's test split, or its first N pairs per level), measured in the same run.
Prints the per-pair mean and median runtimes, the speed-up of the totals (target >= 3x;
the medians' ratio beside it) and the recall over all pairs of each (target: gicp_small
no more than 2 points lower), one line per target; exits non-zero when a target is missed.
:func:`run` returns the results for ``run_all.py``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import default_test_pairs, median, print_targets, timed  # noqa: E402

from mbesreg.methods import get_adapter, protocol_success, resolve_params  # noqa: E402
from mbesreg.metrics import is_recalled, transformation_errors  # noqa: E402

SPEEDUP_TARGET = 3.0
RECALL_GAP_POINTS = 2.0


def run(n_pairs: int | None = None, *, verbose: bool = False) -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        levels, source = default_test_pairs(Path(tmp))
        times = {"gicp": [], "gicp_small": []}
        hits = {"gicp": 0, "gicp_small": 0}
        total = 0
        for data in levels:
            rows = range(len(data)) if n_pairs is None else range(min(n_pairs, len(data)))
            for j in rows:
                src, ref, T_gt = (
                    np.asarray(data.src[j]),
                    np.asarray(data.ref[j]),
                    data.T_ref_src_gt(j),
                )
                total += 1
                for m in times:
                    res, dt = timed(get_adapter(m).register, src, ref, resolve_params(m, {}))
                    times[m].append(dt)
                    e = transformation_errors(res.T_ref_src_pred, T_gt)
                    ok = protocol_success(res.T_ref_src_pred)
                    hits[m] += bool(ok and is_recalled(e["rre_deg"], e["rte_m"]))
                if verbose:
                    print(f"  pair {total}: gicp {times['gicp'][-1]:.2f} s, "
                          f"gicp_small {times['gicp_small'][-1]:.2f} s")  # fmt: skip
    t_o3d, t_small = median(times["gicp"]), median(times["gicp_small"])
    m_o3d, m_small = float(np.mean(times["gicp"])), float(np.mean(times["gicp_small"]))
    speedup = m_o3d / m_small
    recall = {m: hits[m] / total for m in hits}
    gap = 100.0 * (recall["gicp"] - recall["gicp_small"])
    return [
        {
            "target": "gicp_small speed-up over Open3D gicp (totals)",
            "value": speedup,
            "unit": "x",
            "goal": f">= {SPEEDUP_TARGET:g}x",
            "ok": speedup >= SPEEDUP_TARGET,
            "detail": f"mean per pair: gicp {m_o3d:.3f} s, gicp_small {m_small:.3f} s; "
            f"median {t_o3d:.3f} s vs {t_small:.3f} s ({t_o3d / t_small:.1f}x); "
            f"{total} pairs ({source})",
        },
        {
            "target": "gicp_small recall vs gicp (all pairs)",
            "value": 100.0 * recall["gicp_small"],
            "unit": "%",
            "goal": f"no more than {RECALL_GAP_POINTS:g} points below gicp",
            "ok": gap <= RECALL_GAP_POINTS,
            "detail": f"gicp {100 * recall['gicp']:.1f} %, gicp_small "
            f"{100 * recall['gicp_small']:.1f} % ({gap:+.1f} points)",
        },
    ]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--pairs", type=int, default=None, help="pairs per level (all)")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)
    results = run(args.pairs, verbose=args.verbose)
    return print_targets(results)


if __name__ == "__main__":
    sys.exit(main())
