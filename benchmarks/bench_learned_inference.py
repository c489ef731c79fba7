"""Predator's and BathyNN's inference on one core, and the shared descriptors, against the
code before them, in one run.

Run as ``nice -n 10 .venv/bin/python benchmarks/bench_learned_inference.py
[--baseline-rev REV] [--pairs N] [--trio-pairs N] [--models predator bathynn]``.

The baseline is the ``src/`` of ``--baseline-rev`` (default :data:`BASELINE_REV`, the last
commit before the descriptor cache and the faster inference), taken with ``git archive``
into a temporary folder and imported by worker processes (``PYTHONPATH``): nothing of it is
reimplemented here. The pairs are the default config's test pairs
(:func:`_common.default_test_pairs`: ``results/dotson-sim`` or rebuilt), the models the
zoo's ``cpu`` weights. Every worker runs on one thread (``torch.set_num_threads(1)``,
``OMP_NUM_THREADS=1``). ``--pairs-dir`` takes another run's test pairs instead (e.g. the
tiny config's ``results/tiny-sim/pairs/test``).

1. **Inference per pair.** Two workers, the baseline and this checkout, take the pairs in
   turn (pair i: baseline, then new, so both see the same load): Predator's ``infer``
   (collate and forward of the stacked pair) and BathyNN's ``extract`` of both clouds (the
   ``bathynn`` method's descriptor seeds), timed in wall and CPU seconds. The parent compares
   their arrays (pairs bit-identical, the largest difference). Printed per model and code:
   mean, median and total seconds, wall and CPU, and the ratio baseline / new.
2. **The trio** (the first ``--trio-pairs`` pairs of each level, default 4: 20 pairs, one
   prediction shard of the default config; 0: all, -1: skip): the
   method, its 4-DoF variant and the two-stage method on it (``predator``,
   ``predator_4dof``, ``predator_4dof_gicp``; the same for ``bathynn``), with the default
   config's parameters, through the pipeline's own functions (each method's
   ``run_pairs`` as its prediction jobs run it, in its worker process): the baseline code
   (each method runs the network; the two-stage method reuses the 4-DoF predictions), this
   code without the cache (the faster network, run by both methods) and this code with it
   (``compute_descriptors`` once, then both methods read the cache). Printed: the wall
   seconds of the whole trio and of each part, the runtime charged to the methods (the sum
   of ``runtime_s``, the same honest charge with or without the cache), and the ratios; and
   whether the predictions agree (timers left out; ``bathynn_4dof`` and its two-stage
   method see other descriptor seeds than before, ``pair_seed(pair_id, "bathynn")``, so
   against the baseline they are compared by recall only).

Targets: this code's mean inference per pair on one core at most 1 s for each model (CPU
seconds: on the shared machine the wall time also counts other processes' turns; both are
printed), its arrays bit-identical to the baseline's, and the shared descriptors making the
trio faster than this code without them. Exit status 0 when every target is met.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: The code before the descriptor cache and the faster inference.
BASELINE_REV = "8c14bfd"
TARGET_S = 1.0
LEVELS = ("0.2", "0.4", "0.6", "0.8", "1.0")
MODELS = ("predator", "bathynn")
#: The trio's runs: the baseline, this code without the cache, this code with it.
VARIANTS = ("baseline", "new", "new shared")


# --- the workers (run under the baseline's or this checkout's PYTHONPATH) ------------------
def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def _pairs(pairs_dir: str):
    """``[(pair_id, src, ref)]`` of every level, in level order (float64 clouds)."""
    import numpy as np

    from mbesreg.pairs import open_pairs

    out = []
    for r in _levels(pairs_dir):
        d = open_pairs(*_level_files(pairs_dir, r))
        for j in range(len(d.table)):
            out.append((str(d.table["pair_id"].iloc[j]), np.asarray(d.src[j], dtype=np.float64),
                        np.asarray(d.ref[j], dtype=np.float64)))  # fmt: skip
    return out


def _levels(pairs_dir: str) -> list[str]:
    """The levels whose pairs ``pairs_dir`` holds."""
    return [r for r in LEVELS if Path(_level_files(pairs_dir, r)[0]).is_file()]


def _level_files(pairs_dir: str, r: str) -> tuple[str, str]:
    d = Path(pairs_dir)
    if (d / f"overlap~{r}").is_dir():
        return str(d / f"overlap~{r}" / "pairs.parquet"), str(d / f"overlap~{r}" / "clouds.zarr")
    return str(d / f"pairs-{r}.parquet"), str(d / f"clouds-{r}.zarr")


def infer_worker(pairs_dir: str, out_dir: str) -> None:
    """Serve ``<model> <i>`` lines from stdin: run the model on pair i, save its arrays to
    ``out_dir/<model>-<i>.npz`` and answer ``{"wall": s, "cpu": s}``."""
    import numpy as np

    _one_thread()
    from mbesreg.learned.bathynn.infer import extract
    from mbesreg.methods import bathynn, predator
    from mbesreg.predict import pair_seed

    pairs = _pairs(pairs_dir)
    models = {m: mod.load_model(str(ROOT / "models" / f"{m}-cpu.pt"), None, "cpu")
              for m, mod in (("predator", predator), ("bathynn", bathynn))}  # fmt: skip
    print(json.dumps({"ready": len(pairs)}), flush=True)
    for line in sys.stdin:
        name, i = line.split()
        pid, src, ref = pairs[int(i)]
        t0, c0 = time.perf_counter(), time.process_time()
        if name == "predator":
            f, o, s = predator.infer(models[name], src, ref)
            arrays = {"features": f, "overlap": o, "saliency": s}
        else:
            seed = pair_seed(pid, "bathynn")
            a = extract(models[name], src, seed=seed, keypoint_threshold=None)
            b = extract(models[name], ref, seed=seed + 1, keypoint_threshold=None)
            arrays = {"features_src": a.features, "candidates_src": a.candidates,
                      "scores_src": a.candidate_scores, "features_ref": b.features,
                      "candidates_ref": b.candidates, "scores_ref": b.candidate_scores}  # fmt: skip
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        np.savez(Path(out_dir) / f"{name}-{i}.npz", **arrays)
        print(json.dumps({"wall": wall, "cpu": cpu}), flush=True)


def _trio_methods(model: str) -> dict:
    import yaml

    methods = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())["methods"]
    names = (model, f"{model}_4dof", f"{model}_4dof_gicp", "gicp_small")
    return {m: methods[m] for m in names}


def trio_worker(variant: str, model: str, pairs_dir: str, per_level: int, out_dir: str) -> None:
    """Run the trio of ``model`` (``variant``: ``plain`` or ``shared``) on the first
    ``per_level`` pairs of each level (0: all) and print the seconds as JSON."""
    import pandas as pd

    from mbesreg.methods import resolve_params
    from mbesreg.pairs import open_pairs
    from mbesreg.predict import run_pairs

    methods = _trio_methods(model)
    weights = str(ROOT / methods[model]["weights"])
    blocks = []
    for r in _levels(pairs_dir):
        p, c = _level_files(pairs_dir, r)
        n = len(open_pairs(p, c).table)
        blocks.append((p, c, 0, n if per_level <= 0 else min(per_level, n)))
    out, parts = Path(out_dir), {}
    t_all = time.perf_counter()
    cache = None
    if variant == "shared":
        from mbesreg.descriptors import compute_descriptors

        t0 = time.perf_counter()
        cache = [str(out / "descriptors.parquet")]
        compute_descriptors(blocks, cache[0], set_name=model, adapter=model,
                            params=methods[model].get("params"), model_path=weights,
                            progress=False)  # fmt: skip
        parts["descriptors"] = time.perf_counter() - t0
    runtime = {}
    for m in (model, f"{model}_4dof"):
        t0 = time.perf_counter()
        kw = {"stored_descriptors": cache} if cache else {}
        df = run_pairs(blocks, out / f"{m}.parquet", method=m, adapter=model,
                       params=methods[m].get("params"), model_path=weights, progress=False,
                       **kw)  # fmt: skip
        parts[m], runtime[m] = time.perf_counter() - t0, float(df["runtime_s"].sum())

    def stage(name):
        spec = methods[name]
        learned = spec["adapter"] == model
        return {"method": name, "adapter": spec["adapter"],
                "params": resolve_params(spec["adapter"], spec.get("params")),
                "model": weights if learned else None}  # fmt: skip

    two = f"{model}_4dof_gicp"
    params = {"coarse": stage(f"{model}_4dof"), "fine": stage("gicp_small")}
    t0 = time.perf_counter()
    df = run_pairs(blocks, out / f"{two}.parquet", method=two, adapter="two_stage",
                   params=params, progress=False,
                   stored_coarse=[str(out / f"{model}_4dof.parquet")])  # fmt: skip
    parts[two], runtime[two] = time.perf_counter() - t0, float(df["runtime_s"].sum())
    n = len(pd.read_parquet(out / f"{two}.parquet"))
    print(json.dumps({"wall": time.perf_counter() - t_all, "parts": parts, "runtime": runtime,
                      "n_pairs": n}), flush=True)  # fmt: skip


# --- the parent ---------------------------------------------------------------------------
def baseline_src(rev: str, into: Path) -> Path:
    """The ``src/`` folder of ``rev`` (``git archive``) under ``into``."""
    archive = into / "src.tar"
    with open(archive, "wb") as f:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src"], stdout=f, check=True)
    with tarfile.open(archive) as t:
        t.extractall(into, filter="data")
    return into / "src"


def _env(src: Path) -> dict:
    env = dict(os.environ)
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[k] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(src), str(HERE)])
    return env


def _spawn(src: Path, *args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(Path(__file__).resolve()), *args],
                            env=_env(src), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)  # fmt: skip


def _ask(proc: subprocess.Popen, line: str | None = None) -> dict:
    if line is not None:
        proc.stdin.write(line + "\n")
        proc.stdin.flush()
    answer = proc.stdout.readline()
    if not answer:
        raise RuntimeError(f"a benchmark worker died (exit code {proc.wait()})")
    return json.loads(answer)


def summarize(times: list[dict]) -> dict:
    """``{wall, cpu}`` -> ``{mean, median, total}`` of the per-pair seconds."""
    out = {}
    for key in ("wall", "cpu"):
        v = [t[key] for t in times]
        out[key] = {"mean": statistics.fmean(v), "median": statistics.median(v),
                    "total": float(sum(v))}  # fmt: skip
    return out


def compare_arrays(a: dict, b: dict) -> tuple[bool, float]:
    """``(bit-identical, largest |difference|)`` of two dicts of arrays."""
    import numpy as np

    same, diff = a.keys() == b.keys(), 0.0
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b.get(k))
        if x.shape != y.shape:
            return False, float("inf")
        same &= bool(np.array_equal(x, y))
        if x.size:
            diff = max(diff, float(np.abs(x.astype(np.float64) - y.astype(np.float64)).max()))
    return same, diff


def inference(models, pairs_dir: str, base_src: Path, tmp: Path, limit: int | None) -> dict:
    """Part 1: per model, ``{"baseline": [times], "new": [times], "identical": n,
    "max_diff": x}``."""
    import numpy as np

    out_dirs = {"baseline": tmp / "infer-baseline", "new": tmp / "infer-new"}
    procs = {}
    for code, src in (("baseline", base_src), ("new", ROOT / "src")):
        out_dirs[code].mkdir()
        procs[code] = _spawn(src, "--_infer", pairs_dir, str(out_dirs[code]))
    try:
        n = min(_ask(p)["ready"] for p in procs.values())
        n = n if limit is None else min(n, limit)
        res = {m: {"baseline": [], "new": [], "identical": 0, "max_diff": 0.0, "n": n}
               for m in models}  # fmt: skip
        for i in range(n):
            for m in models:
                for code in ("baseline", "new"):
                    res[m][code].append(_ask(procs[code], f"{m} {i}"))
                a, b = (np.load(out_dirs[c] / f"{m}-{i}.npz") for c in ("baseline", "new"))
                same, diff = compare_arrays(dict(a), dict(b))
                res[m]["identical"] += same
                res[m]["max_diff"] = max(res[m]["max_diff"], diff)
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait()
    return res


def _same_rows(a, b) -> bool:
    """Predictions equal but for the runtime and the diagnostics' timers."""

    def untimed(d):
        if isinstance(d, dict):
            return {k: untimed(v) for k, v in d.items()
                    if not (k.startswith("seconds") or k == "runtime_s")}  # fmt: skip
        return d

    for col in a.columns:
        if col == "runtime_s":
            continue
        if col == "diagnostics":
            if [untimed(json.loads(x)) for x in a[col]] != [untimed(json.loads(x)) for x in b[col]]:
                return False
        elif a[col].astype(str).tolist() != b[col].astype(str).tolist():
            return False
    return True


def _recall(path: Path, pairs_dir: str) -> float:
    import numpy as np
    import pandas as pd

    from mbesreg.metrics import is_recalled, transformation_errors
    from mbesreg.pairs import open_pairs

    df = pd.read_parquet(path)
    gt = {}
    for r in _levels(pairs_dir):
        d = open_pairs(*_level_files(pairs_dir, r))
        for j in range(len(d.table)):
            gt[str(d.table["pair_id"].iloc[j])] = d.T_ref_src_gt(j)
    hits = []
    for pid, T, ok in zip(df["pair_id"], df["T_ref_src_pred"], df["success"], strict=True):
        e = transformation_errors(np.asarray(T).reshape(4, 4), gt[pid])
        hits.append(bool(ok) and bool(is_recalled(float(e["rre_deg"]), float(e["rte_m"]))))
    return float(np.mean(hits)) if hits else float("nan")


def trio(models, pairs_dir: str, base_src: Path, tmp: Path, per_level: int) -> dict:
    """Part 2: per model and variant, the worker's seconds, plus agreement and recalls."""
    import pandas as pd

    res = {}
    srcs = {"baseline": (base_src, "plain"), "new": (ROOT / "src", "plain"),
            "new shared": (ROOT / "src", "shared")}  # fmt: skip
    for m in models:
        res[m] = {}
        for name in VARIANTS:
            src, variant = srcs[name]
            d = tmp / f"trio-{m}-{name.replace(' ', '-')}"
            d.mkdir()
            p = _spawn(src, "--_trio", variant, m, pairs_dir, str(per_level), str(d))
            res[m][name] = {**_ask(p), "dir": d}
            p.wait()
        names = (m, f"{m}_4dof", f"{m}_4dof_gicp")
        d_plain, d_shared = res[m]["new"]["dir"], res[m]["new shared"]["dir"]
        d_base = res[m]["baseline"]["dir"]
        res[m]["shared_equals_plain"] = all(
            _same_rows(pd.read_parquet(d_plain / f"{n}.parquet"),
                       pd.read_parquet(d_shared / f"{n}.parquet")) for n in names)  # fmt: skip
        res[m]["equals_baseline"] = {
            n: _same_rows(pd.read_parquet(d_base / f"{n}.parquet"),
                          pd.read_parquet(d_shared / f"{n}.parquet")) for n in names}  # fmt: skip
        res[m]["recall"] = {
            n: (_recall(d_base / f"{n}.parquet", pairs_dir),
                _recall(d_shared / f"{n}.parquet", pairs_dir)) for n in names}  # fmt: skip
    return res


def _fmt(s: dict) -> str:
    return f"{s['mean']:8.3f} {s['median']:8.3f} {s['total']:8.1f}"


def report_inference(inf: dict) -> list[dict]:
    """Print part 1's table; its target dicts (:func:`_common.print_targets`)."""
    print(f"{'inference':10s} {'code':9s} {'mean':>8s} {'median':>8s} {'total':>8s} "
          f"{'cpu mean':>8s} {'median':>8s} {'total':>8s}")  # fmt: skip
    targets = []
    for m, r in inf.items():
        s = {c: summarize(r[c]) for c in ("baseline", "new")}
        for c in ("baseline", "new"):
            print(f"{m:10s} {c:9s} {_fmt(s[c]['wall'])} {_fmt(s[c]['cpu'])}")
        ratio = {k: s["baseline"][k]["mean"] / s["new"][k]["mean"] for k in ("wall", "cpu")}
        print(f"{m:10s} {'ratio':9s} {ratio['wall']:8.2f} {'':17s} {ratio['cpu']:8.2f}  "
              f"(baseline / new); arrays bit-identical on {r['identical']}/{r['n']} pairs, "
              f"largest difference {r['max_diff']:.3g}")  # fmt: skip
        new, base = s["new"], s["baseline"]
        targets.append({
            "target": f"{m} inference per pair, one core (mean CPU)",
            "value": new["cpu"]["mean"], "unit": "s", "goal": f"<= {TARGET_S}",
            "ok": new["cpu"]["mean"] <= TARGET_S,
            "detail": f"wall mean {new['wall']['mean']:.2f} s; baseline CPU "
                      f"{base['cpu']['mean']:.2f} s, ratio {ratio['cpu']:.2f}",
        })  # fmt: skip
        targets.append({
            "target": f"{m} outputs identical to the baseline", "value": float(r["identical"]),
            "unit": "pairs", "goal": f"{r['n']} of {r['n']}", "ok": r["identical"] == r["n"],
            "detail": f"largest difference {r['max_diff']:.3g}",
        })  # fmt: skip
    return targets


def report_trio(res: dict) -> list[dict]:
    """Print part 2; its target dicts."""
    print("# the trio (method, 4-DoF variant, two-stage): wall seconds of the whole run "
          "(its parts), runtime charged to the methods (sum of runtime_s)")  # fmt: skip
    targets = []
    for m, r in res.items():
        for v in VARIANTS:
            parts = ", ".join(f"{k} {x:.1f}" for k, x in r[v]["parts"].items())
            charged = sum(r[v]["runtime"].values())
            print(f"{m:10s} {v:10s} {r[v]['n_pairs']:3d} pairs: wall {r[v]['wall']:7.1f} s "
                  f"({parts}); charged {charged:7.1f} s")  # fmt: skip
        w = {v: r[v]["wall"] for v in VARIANTS}
        print(f"{m:10s} ratios: baseline / shared {w['baseline'] / w['new shared']:.2f}, "
              f"new without / with the cache {w['new'] / w['new shared']:.2f}; shared "
              f"predictions = unshared: {r['shared_equals_plain']}; = baseline: "
              f"{r['equals_baseline']}")  # fmt: skip
        recall = ", ".join(f"{k} {a:.3f} -> {b:.3f}" for k, (a, b) in r["recall"].items())
        print(f"{m:10s} recall, baseline -> shared: {recall}")
        targets.append({
            "target": f"{m} trio with shared descriptors", "value": w["new"] / w["new shared"],
            "unit": "x", "goal": "> 1 (faster than without)",
            "ok": w["new shared"] < w["new"] and r["shared_equals_plain"],
            "detail": f"wall {w['new shared']:.1f} s vs {w['new']:.1f} s without the cache, "
                      f"{w['baseline']:.1f} s baseline",
        })  # fmt: skip
    return targets


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-rev", default=BASELINE_REV)
    ap.add_argument("--pairs", type=int, default=None, help="first N pairs only (part 1)")
    ap.add_argument("--trio-pairs", type=int, default=4,
                    help="pairs per level in part 2 (0: all, -1: skip part 2)")  # fmt: skip
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    ap.add_argument("--pairs-dir", default=None,
                    help="other pairs (a run's results/<survey>/pairs/test)")  # fmt: skip
    args = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    from _common import default_test_pairs, print_targets

    with tempfile.TemporaryDirectory(prefix="bench-learned-") as t:
        tmp = Path(t)
        (tmp / "baseline").mkdir()
        (tmp / "pairs").mkdir()
        base_src = baseline_src(args.baseline_rev, tmp / "baseline")
        if args.pairs_dir:
            pairs_dir = str(Path(args.pairs_dir).resolve())
        else:
            _, where = default_test_pairs(tmp / "pairs")
            pairs_dir = where if where != "rebuilt from config" else str(tmp / "pairs")
        inf = inference(args.models, pairs_dir, base_src, tmp, args.pairs)
        n = next(iter(inf.values()))["n"]
        print(f"# {n} test pairs ({pairs_dir}); baseline: src of "
              f"{args.baseline_rev}; one thread each; seconds per pair")  # fmt: skip
        targets = report_inference(inf)
        if args.trio_pairs >= 0:
            targets += report_trio(trio(args.models, pairs_dir, base_src, tmp, args.trio_pairs))
        return print_targets(targets)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--_infer":
        infer_worker(*sys.argv[2:4])
    elif len(sys.argv) > 1 and sys.argv[1] == "--_trio":
        v, m, d, n, o = sys.argv[2:7]
        trio_worker(v, m, d, int(n), o)
    else:
        sys.exit(main())
