"""What the stall stop saves Open3D's GICP and ICP, and its window test ``gicp_small``
(information for performance target 4; no target of its own).

Run as ``.venv/bin/python benchmarks/bench_open3d_stall.py [--pairs N] [--results DIR]``:
on the default config's test pairs (every level, or N pairs of each, evenly spaced along
the level), or on those of another run (``--results results/<survey>``, e.g. the
paper-scale ``results/dotson-sim-paper-classical``), single-threaded, in the same run, each
of ``gicp``, ``icp`` point-to-plane and ``icp`` point-to-point twice: as the authors ran
them (one call of 2000 iterations, Open3D's own convergence test) and with
``stall_iterations: 25`` (chunks of 25 iterations, stop when a chunk moved the estimate by
less than 1 cm and 0.02 deg, and with ``--window 4`` (the default) also when the last 4
chunks together moved it by less than 5 cm and 0.05 deg: ``config/paper-classical-fast.yaml``;
``--window 0`` is the per-chunk test alone, as ``config/config.yaml``); and ``gicp_small``
with its per-chunk stall test alone (``stall_window_chunks: 0``) and with its defaults
(the window test added). Prints
per method (``--methods`` picks some) the mean and median runtime of both, the speed-up
of the totals, the recall over all pairs of both (RRE < 5 deg, RTE < 10 m, a protocol
failure counts as a miss), the number of pairs whose recall differs, the largest
difference between the two runs' translations, and the paper-scale single-core hours of
both (mean x 4720 pairs). :func:`run` returns one dict per method.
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

from _common import LEVELS, default_test_pairs, median, timed  # noqa: E402

from mbesreg.methods import get_adapter, protocol_success, resolve_params  # noqa: E402
from mbesreg.metrics import is_recalled, transformation_errors  # noqa: E402
from mbesreg.pairs import open_pairs  # noqa: E402

PAPER_TEST_PAIRS = 4720
STALL = {"stall_iterations": 25}
#: method: (adapter, its params, the reference run's and the stall run's further params,
#: what the reference run is)
METHODS = {
    "gicp": ("gicp", {}, {}, STALL, "the authors' 2000-iteration run"),
    "icp_p2plane": (
        "icp",
        {"estimation": "point_to_plane"},
        {},
        STALL,
        "the authors' 2000-iteration run",
    ),
    "icp_p2p": (
        "icp",
        {"estimation": "point_to_point"},
        {},
        STALL,
        "the authors' 2000-iteration run",
    ),
    "gicp_small": (
        "gicp_small",
        {},
        {"stall_window_chunks": 0},
        {},
        "the per-chunk stall test alone (stall_window_chunks 0)",
    ),
}


def _levels(results: Path | None, tmp: Path):
    if results is None:
        return default_test_pairs(tmp)
    base = Path(results) / "pairs" / "test"
    found = [r for r in LEVELS if (base / f"overlap~{r}" / "pairs.parquet").is_file()]
    if not found:
        raise SystemExit(f"{base}: no test pairs (run the workflow's pairs rule first)")
    opened = [
        open_pairs(base / f"overlap~{r}" / "pairs.parquet", base / f"overlap~{r}" / "clouds.zarr")
        for r in found
    ]
    return opened, f"{base}, levels {', '.join(found)}"


def _rows(n: int, n_pairs: int | None):
    if n_pairs is None or n_pairs >= n:
        return range(n)
    return sorted({round(float(x)) for x in np.linspace(0, n - 1, n_pairs)})


def run(
    n_pairs: int | None = None,
    *,
    results: Path | None = None,
    methods: list[str] | None = None,
    window: int = 4,
    verbose: bool = False,
) -> list[dict]:
    """Both variants of every method on the same pairs; one summary dict per method
    (``window``: the Open3D stall runs' ``stall_window_chunks``)."""
    chosen = {m: METHODS[m] for m in (methods or METHODS)}
    for m, (adapter, extra, ref_more, stall_more, what) in chosen.items():
        if stall_more is STALL:
            chosen[m] = (adapter, extra, ref_more, {**STALL, "stall_window_chunks": window}, what)
    times = {m: {"authors": [], "stall": []} for m in chosen}
    hits = {m: {"authors": 0, "stall": 0} for m in chosen}
    flips = {m: 0 for m in chosen}
    shift = {m: 0.0 for m in chosen}
    iterations = {m: [] for m in chosen}
    total = 0
    with tempfile.TemporaryDirectory() as tmp:
        levels, source = _levels(results, Path(tmp))
        for data in levels:
            for j in _rows(len(data), n_pairs):
                src, ref = np.asarray(data.src[j]), np.asarray(data.ref[j])
                T_gt = data.T_ref_src_gt(j)
                total += 1
                for m, (adapter, extra, ref_more, stall_more, _) in chosen.items():
                    T, rec = {}, {}
                    for variant, more in (("authors", ref_more), ("stall", stall_more)):
                        params = resolve_params(adapter, {**extra, **more})
                        res, dt = timed(get_adapter(adapter).register, src, ref, params)
                        times[m][variant].append(dt)
                        e = transformation_errors(res.T_ref_src_pred, T_gt)
                        ok = protocol_success(res.T_ref_src_pred)
                        rec[variant] = bool(ok and is_recalled(e["rre_deg"], e["rte_m"]))
                        hits[m][variant] += rec[variant]
                        T[variant] = res.T_ref_src_pred
                        if variant == "stall":
                            iterations[m].append(res.iterations)
                    flips[m] += rec["authors"] != rec["stall"]
                    d = float(np.linalg.norm(T["authors"][:3, 3] - T["stall"][:3, 3]))
                    shift[m] = max(shift[m], d)
                    if verbose:
                        a_s, s_s = times[m]["authors"][-1], times[m]["stall"][-1]
                        print(f"  pair {total} {m}: {a_s:.2f} s vs {s_s:.2f} s "
                              f"({iterations[m][-1]} iterations), translation difference "
                              f"{d:.3f} m", flush=True)  # fmt: skip
    out = []
    for m in chosen:
        a, s = (float(np.mean(times[m][v])) for v in ("authors", "stall"))
        out.append(
            {
                "method": m,
                "reference": chosen[m][4],
                "pairs": total,
                "source": source,
                "mean_s": {"authors": a, "stall": s},
                "median_s": {v: median(times[m][v]) for v in ("authors", "stall")},
                "speedup": a / s,
                "recall": {v: hits[m][v] / total for v in ("authors", "stall")},
                "recall_changed_pairs": flips[m],
                "max_translation_difference_m": shift[m],
                "median_iterations_stall": median(iterations[m]),
                "paper_core_hours": {
                    "authors": a * PAPER_TEST_PAIRS / 3600,
                    "stall": s * PAPER_TEST_PAIRS / 3600,
                },
            }
        )
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument(
        "--pairs", type=int, default=None, help="pairs per level, evenly spaced (all)"
    )
    parser.add_argument(
        "--results", type=Path, default=None, help="results/<survey> whose test pairs to use"
    )
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=None, help="(all)")
    parser.add_argument(
        "--window", type=int, default=4, help="gicp/icp stall runs' stall_window_chunks (4)"
    )
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)
    rows = run(
        args.pairs,
        results=args.results,
        methods=args.methods,
        window=args.window,
        verbose=args.verbose,
    )
    for r in rows:
        print(
            f"{r['method']} with the stall stop vs {r['reference']}: "
            f"{r['speedup']:.1f}x faster in total (mean {r['mean_s']['stall']:.3f} s vs "
            f"{r['mean_s']['authors']:.3f} s per pair; median {r['median_s']['stall']:.3f} s vs "
            f"{r['median_s']['authors']:.3f} s, median {r['median_iterations_stall']:.0f}"
            f" iterations); recall {100 * r['recall']['stall']:.1f} % vs "
            f"{100 * r['recall']['authors']:.1f} % ({r['recall_changed_pairs']} pairs differ);"
            f" translations differ by at most "
            f"{r['max_translation_difference_m']:.3f} m; paper scale "
            f"{r['paper_core_hours']['stall']:.2f} vs {r['paper_core_hours']['authors']:.2f} "
            f"core-hours ({r['pairs']} pairs, {r['source']})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
