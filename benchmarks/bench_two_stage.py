"""Two-stage registration against its stages alone, on the default test pairs.

Run as ``nice -n 10 .venv/bin/python benchmarks/bench_two_stage.py [--pairs DIR]
[--combos fpfh_4dof,fcgf_4dof] [--limit N]`` after the default benchmark has built its
pairs (``results/dotson-sim/pairs/test/overlap~*/``). For each coarse method (the default
config's settings; learned ones with the model zoo's ``cpu`` weights, loaded once) it runs
``two_stage`` with ``gicp_small`` as the fine stage on every pair, as a prediction worker
would (one thread, the per-pair seed of the workflow's method ``<coarse>_gicp``), and
``gicp_small`` alone once. *Coarse alone* is read from the same call: the two-stage adapter
runs the coarse stage from identity with the seed the coarse method gets on its own and
records its transform, status and runtime (``diagnostics.coarse``, ``T_coarse``), which is
that method's own prediction (so it is not run twice on a shared machine).

Prints per effective-overlap level (0.5 r) and over all pairs: recall over all pairs
(RRE < 5 deg and RTE < 10 m, strict; a protocol failure counts as a miss), median RRE / RTE
over the recalled pairs, and the mean and median runtime per pair (the ``register`` call;
coarse alone: its stage's time inside that call).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import yaml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from mbesreg.methods import MethodContext, adapter_info, get_adapter, resolve_params  # noqa: E402
from mbesreg.methods.base import protocol_success  # noqa: E402
from mbesreg.metrics import is_recalled, transformation_errors  # noqa: E402
from mbesreg.pairs import open_pairs  # noqa: E402
from mbesreg.predict import pair_seed  # noqa: E402

LEVELS = ("1.0", "0.8", "0.6", "0.4", "0.2")
FINE = "gicp_small"


def _stage(methods: dict, name: str) -> dict:
    spec = methods[name]
    learned = adapter_info(spec["adapter"]).learned
    return {
        "method": name,
        "adapter": spec["adapter"],
        "params": resolve_params(spec["adapter"], spec.get("params")),
        "model": str(ROOT / spec["weights"]) if learned else None,
    }


def _score(T, T_gt, runtime_s: float) -> dict:
    ok = protocol_success(T)
    e = transformation_errors(T, T_gt)
    rre, rte = float(e["rre_deg"]), float(e["rte_m"])
    return {"recalled": ok and bool(is_recalled(rre, rte)), "rre": rre, "rte": rte,
            "runtime_s": runtime_s}  # fmt: skip


def run(pairs_dir: Path, combos: list[str], limit: int | None = None) -> dict:
    """``{variant: [row per pair]}``, each row ``{level, recalled, rre, rte, runtime_s}``."""
    methods = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())["methods"]
    two_stage, fine = get_adapter("two_stage"), get_adapter(FINE)
    fine_params = resolve_params(FINE, methods[FINE].get("params"))
    setups = {}
    for coarse in combos:
        params = resolve_params("two_stage", {"coarse": _stage(methods, coarse),
                                              "fine": _stage(methods, FINE)})  # fmt: skip
        two_stage.check_params(params)
        setups[coarse] = (params, two_stage.load_model(params, "cpu"))
    out: dict[str, list] = {}
    for level in LEVELS:
        base = pairs_dir / f"overlap~{level}"
        data = open_pairs(base / "pairs.parquet", base / "clouds.zarr")
        n = len(data.table) if limit is None else min(limit, len(data.table))
        for j in range(n):
            pid = str(data.table["pair_id"].iloc[j])
            src, ref, T_gt = np.asarray(data.src[j]), np.asarray(data.ref[j]), data.T_ref_src_gt(j)
            t0 = time.perf_counter()
            res = fine.register(src, ref, fine_params, threads=1, context=MethodContext())
            row = _score(res.T_ref_src_pred, T_gt, time.perf_counter() - t0)
            out.setdefault(FINE, []).append({"level": level, **row})
            for coarse, (params, models) in setups.items():
                name = f"{coarse}_gicp"
                ctx = MethodContext(model=models, seed=pair_seed(pid, name), pair_id=pid)
                t0 = time.perf_counter()
                res = two_stage.register(src, ref, params, threads=1, context=ctx)
                dt = time.perf_counter() - t0
                d = res.diagnostics
                T_c = np.asarray(d["T_coarse"]).reshape(4, 4)
                row = _score(T_c, T_gt, d["coarse"]["runtime_s"])
                out.setdefault(coarse, []).append({"level": level, **row})
                row = _score(res.T_ref_src_pred, T_gt, dt)
                out.setdefault(f"{coarse} + {FINE}", []).append({"level": level, **row})
            print(f"{pid} done", file=sys.stderr, flush=True)
    return out


def _cell(rows: list[dict]) -> str:
    rec = [r for r in rows if r["recalled"]]
    t = [r["runtime_s"] for r in rows]
    rre = f"{statistics.median(r['rre'] for r in rec):.3f}" if rec else "-"
    rte = f"{statistics.median(r['rte'] for r in rec):.3f}" if rec else "-"
    return (f"{100 * len(rec) / len(rows):.0f} | {rre} | {rte} | {statistics.mean(t):.3f} | "
            f"{statistics.median(t):.3f}")  # fmt: skip


def table(results: dict) -> str:
    """A Markdown table: one row per (variant, effective overlap), then all pairs."""
    head = ("| method | eff. overlap | pairs | recall (%) | median RRE (deg) | median RTE (m) "
            "| mean runtime (s) | median runtime (s) |")  # fmt: skip
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for variant, rows in results.items():
        for level in LEVELS:
            sel = [r for r in rows if r["level"] == level]
            if sel:
                eff = f"{50 * float(level):.0f} %"
                lines.append(f"| `{variant}` | {eff} | {len(sel)} | {_cell(sel)} |")
        lines.append(f"| `{variant}` | all | {len(rows)} | {_cell(rows)} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--pairs", type=Path, default=ROOT / "results" / "dotson-sim" / "pairs" / "test"
    )
    ap.add_argument("--combos", default="fpfh_4dof,fcgf_4dof",
                    help="coarse methods of config/config.yaml, comma-separated")  # fmt: skip
    ap.add_argument("--limit", type=int, default=None, help="pairs per level (default: all)")
    args = ap.parse_args(argv)
    results = run(args.pairs, args.combos.split(","), args.limit)
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
