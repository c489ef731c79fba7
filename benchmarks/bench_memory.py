"""Peak memory (RSS) at paper scale of the jobs whose memory does not follow from the
default run (target: under 2 GB each).

Run as ``.venv/bin/python benchmarks/bench_memory.py [--results DIR]``.

A job's memory at paper scale depends on two things the default run does not show: the size
of the learned models (the default run trains the CPU-sized ``tiny`` profile; the paper's
``full`` profile is 16x larger for FCGF, and DGR's full inlier network has 235.9 M
parameters) and the size of a level (the per-method metrics job gathers one level's 946
pairs). This script measures the first directly, each case in a fresh interpreter (one torch
thread) on paper-like pairs (the project's own pipeline: 7000 + 7000-point clouds at overlap
0.8), on the CPU, the worst case for host memory (on a GPU the weights and activations sit in
device memory). The child's peak RSS is read from ``/proc`` while it runs; a case still
running after ``--timeout`` seconds is stopped and its line gives the peak reached so far
("at least"; ``INCOMPLETE``, not a pass, when that is still below the target):

* ``fcgf train``: one full-profile FCGF training step (batch 4, all points) and a one-pair
  validation, i.e. ``train("fcgf", ..., profile full, epochs 1)``;
* ``dgr train``: one full-profile DGR step (batch 8) on an untrained full FCGF;
* ``fcgf predict`` / ``dgr predict``: one pair through each adapter's ``register`` with
  untrained full models (a forward pass's memory does not depend on the weights; the
  prediction shards run pairs one at a time).

With ``--results DIR`` (a finished run's ``results/<survey>``, e.g. of a paper-scale
config) it first prints the largest peak RSS per rule from that run's Snakemake
``benchmark:`` records. One line per case; exit status 1 when any is at or above 2 GB.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
RSS_TARGET_MB = 2048.0
CASES = ("fcgf_train", "dgr_train", "fcgf_predict", "dgr_predict")
LABELS = {
    "fcgf_train": "fcgf train (full profile, batch 4, 7000-point clouds)",
    "dgr_train": "dgr train (full profile, batch 8, 7000-point clouds)",
    "fcgf_predict": "fcgf predict (full profile, one pair)",
    "dgr_predict": "dgr predict (full profile, one pair)",
}


def _child(case: str, directory: Path) -> dict:
    """Run one case in this (fresh) interpreter; returns its facts incl. peak RSS (MB)."""
    import numpy as np
    import torch

    from mbesreg.learned.dgr import build_dgr
    from mbesreg.learned.fcgf import build_fcgf
    from mbesreg.learned.train import train
    from mbesreg.methods import MethodContext, dgr, fcgf
    from mbesreg.pairs import open_pairs

    torch.set_num_threads(1)
    pairs_file = (directory / "pairs-0.8.parquet", directory / "clouds-0.8.zarr")
    method, what = case.split("_")
    facts = {}
    if what == "train":
        batch = 4 if method == "fcgf" else 8
        params = {"profile": "full", "epochs": 1, "max_pairs_per_epoch": batch, "max_val_pairs": 1}
        out = directory / case
        kwargs = {}
        if method == "dgr":  # an untrained full FCGF: memory does not depend on its weights
            from mbesreg.learned.checkpoint import save_checkpoint

            save_checkpoint(out / "fcgf.pt", build_fcgf("full"))
            kwargs["fcgf_checkpoint"] = out / "fcgf.pt"
        summary = train(
            method, [pairs_file], [pairs_file], out, params, device="cpu", progress=False,
            **kwargs,
        )  # fmt: skip
        facts["seconds"] = round(float(summary["seconds"]), 1)
    else:  # untrained full models: the memory of a forward pass does not depend on weights
        model = build_fcgf("full") if method == "fcgf" else build_dgr("full")
        model.eval()
        pairs = open_pairs(*pairs_file)
        src = np.asarray(pairs.src[0], dtype=np.float64)
        ref = np.asarray(pairs.ref[0], dtype=np.float64)
        mod = {"fcgf": fcgf, "dgr": dgr}[method]
        res = mod.register(src, ref, None, threads=1, context=MethodContext(model=model, seed=0))
        facts["status"] = res.status
    facts["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return facts


def _peak_rss_mb(pid: int) -> float:
    """A live process's peak RSS so far (Linux ``VmHWM``), 0 when unreadable."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def measure(directory: Path, timeout_s: float) -> list[dict]:
    """Build the pairs in ``directory`` and run every case in its own interpreter.

    A case still running after ``timeout_s`` is stopped; its row then holds the peak RSS
    reached so far (a lower bound) and ``stopped_after_s``.
    """
    from _common import make_pairs

    make_pairs(directory, 10, 0.8)
    rows = []
    for case in CASES:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", case, str(directory)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t0, peak = time.monotonic(), 0.0
        while proc.poll() is None and time.monotonic() - t0 < timeout_s:
            peak = max(peak, _peak_rss_mb(proc.pid))
            time.sleep(0.5)
        if proc.poll() is None:
            peak = max(peak, _peak_rss_mb(proc.pid))
            proc.kill()
            proc.communicate()
            rows.append({"case": LABELS[case], "max_rss_mb": peak,
                         "stopped_after_s": round(timeout_s)})  # fmt: skip
            continue
        stdout, stderr = proc.communicate()
        if proc.returncode != 0:
            tail = stderr.strip().splitlines()[-1] if stderr.strip() else proc.returncode
            raise SystemExit(f"{case} failed: {tail}")
        facts = json.loads(stdout.strip().splitlines()[-1])
        rows.append({"case": LABELS[case], **facts})
    return rows


def from_results(results: Path) -> list[dict]:
    """Largest peak RSS per rule in a finished run's ``benchmarks/`` records."""
    from _common import job_records

    best: dict[str, tuple[float, str]] = defaultdict(lambda: (0.0, ""))
    for job in job_records(results):
        rule = job["job"].split("/")[0]
        if job["max_rss_mb"] > best[rule][0]:
            best[rule] = (job["max_rss_mb"], job["job"])
    return [{"case": f"{rule} (largest: {job})", "max_rss_mb": rss} for rule, (rss, job) in
            sorted(best.items())]  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--results", type=Path, help="a finished run's results/<survey> folder")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="seconds per case before it is stopped (default 300)")  # fmt: skip
    parser.add_argument("--child", nargs=2, metavar=("CASE", "DIR"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child[0], Path(args.child[1]))))
        return 0
    rows = []
    if args.results is not None:
        if not (args.results / "benchmarks").is_dir():
            raise SystemExit(f"{args.results}: no benchmarks/ folder (not a finished run)")
        rows += from_results(args.results)
    with tempfile.TemporaryDirectory(prefix="bench_memory_") as tmp:
        rows += measure(Path(tmp), args.timeout)
    ok = True
    for r in rows:
        stopped = "stopped_after_s" in r
        below = r["max_rss_mb"] < RSS_TARGET_MB
        # a stopped case gives a lower bound: above the target it is a miss, below unknown
        verdict = "INCOMPLETE" if stopped and below else ("PASS" if below else "MISS")
        ok &= verdict == "PASS"
        extra = {k: v for k, v in r.items() if k not in ("case", "max_rss_mb")}
        at_least = ">= " if stopped else ""
        print(f"peak RSS {r['case']}: {at_least}{r['max_rss_mb']:.0f} MB (target < "
              f"{RSS_TARGET_MB:g} MB) {verdict}"
              f"{' ' + str(extra) if extra else ''}", flush=True)  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
