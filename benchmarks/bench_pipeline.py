"""The whole default benchmark: wall time, peak memory, and the paper-scale estimate.

Run as ``.venv/bin/python benchmarks/bench_pipeline.py [--run] [--results DIR] [--rules]``.
With ``--run`` it first runs the default benchmark (``snakemake --cores 2`` on
config/config.yaml) in a temporary working directory and times it; without, it reads the
last run under ``results/dotson-sim`` or ``--results results/<survey>`` (the job times
Snakemake's ``benchmark:`` files recorded; a run's wall time is then the last job's end
minus the first job's start).

Prints one line per target:

* the run's wall time (target < 10 minutes on 2 cores for the default benchmark);
* the paper-scale estimate: per method, the mean registration time per pair (from the
  predictions: the total, not the median, decides a run's length) x 4720 test pairs, plus
  the measured metrics cost per pair, summed over the classical methods and divided by 2
  cores (target < 1 hour);
* the peak RSS of any job (target < 2 GB).

``--rules`` also prints a Markdown table per rule (``predict_shard`` per method): jobs,
summed job wall time (and in core-hours: every job here runs on one core; the records'
``cpu_time`` misses the worker processes), largest job RSS, and per method the mean,
median and total registration time per pair; then the run's wall time projected on N
cores (``--cores-list``) from the same records: the serial chain (simulation, cube,
submaps, the slowest level's pairs) plus the rest of the job time spread over N cores,
but never less than the longest single job (no scheduler overhead counted).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import job_records, print_targets

ROOT = Path(__file__).resolve().parents[1]
PAPER_TEST_PAIRS = 4720
CORES = 2
CLASSICAL = ("icp_p2p", "icp_p2plane", "gicp", "gicp_small", "fpfh", "fpfh_4dof")
WALL_TARGET_S = 600.0
PAPER_TARGET_S = 3600.0
RSS_TARGET_MB = 2048.0


def _wall_from_jobs(jobs: list[dict]) -> float:
    """Elapsed time of a finished run: last job end minus the first job's start."""
    return max(j["end"] for j in jobs) - min(j["end"] - j["s"] for j in jobs)


def run(do_run: bool = False, results_dir: Path | None = None) -> list[dict]:
    if do_run:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", tmp,
                 "--cores", str(CORES), "--configfile", str(ROOT / "config" / "config.yaml")],
                check=True, capture_output=True,
            )  # fmt: skip
            wall = time.perf_counter() - t0
            results = Path(tmp) / "results" / "dotson-sim"
            out = _measure(results, wall, "measured now")
    else:
        results = Path(results_dir) if results_dir else ROOT / "results" / "dotson-sim"
        if not (results / "benchmarks").is_dir():
            raise SystemExit(f"no run under {results}: run `make benchmark` or --run")
        out = _measure(results, None, f"from the job records of {results}")
    return out


def _measure(results: Path, wall: float | None, how: str) -> list[dict]:
    jobs = job_records(results)
    if wall is None:
        wall = _wall_from_jobs(jobs)
    rss = max(jobs, key=lambda j: j["max_rss_mb"])
    metrics_s = sum(j["s"] for j in jobs if j["job"].startswith("metrics/"))
    n_scored = 0
    per_method = {}
    for m in CLASSICAL:
        f = results / "metrics" / f"{m}.parquet"
        if not f.is_file():
            continue
        df = pd.read_parquet(f, columns=["runtime_s"])
        n_scored += len(df)
        per_method[m] = float(df["runtime_s"].mean())
    metrics_per_pair = metrics_s / max(n_scored, 1) if n_scored else 0.0
    paper = {m: PAPER_TEST_PAIRS * (t + metrics_per_pair) for m, t in per_method.items()}
    total = sum(paper.values()) / CORES
    detail = ", ".join(f"{m} {v / 3600:.2f} h" for m, v in paper.items())
    return [
        {
            "target": "run wall time (2 cores; target for the default benchmark)",
            "value": wall / 60.0,
            "unit": "min",
            "goal": f"< {WALL_TARGET_S / 60:g} min",
            "ok": wall < WALL_TARGET_S,
            "detail": how,
        },
        {
            "target": "paper-scale classical methods (4720 test pairs, 2 cores)",
            "value": total / 3600.0,
            "unit": "h",
            "goal": f"< {PAPER_TARGET_S / 3600:g} h",
            "ok": total < PAPER_TARGET_S,
            "detail": f"single core per method, by means: {detail}; metrics "
            f"{1000 * metrics_per_pair:.0f} ms/pair included",
        },
        {
            "target": "peak job memory (RSS)",
            "value": rss["max_rss_mb"],
            "unit": "MB",
            "goal": f"< {RSS_TARGET_MB:g} MB",
            "ok": rss["max_rss_mb"] < RSS_TARGET_MB,
            "detail": f"largest: {rss['job']}",
        },
    ]


def rule_table(results: Path) -> str:
    """The per-rule Markdown table of ``--rules`` (module docstring)."""
    groups: dict[str, list[dict]] = {}
    for j in job_records(results):
        parts = j["job"].split("/")
        key = "/".join(parts[:2]) if parts[0] == "predict_shard" else parts[0]
        groups.setdefault(key, []).append(j)
    lines = [
        "| rule | jobs | job wall time (s) | core-hours | largest RSS (MB) "
        "| per pair: mean / median / total (s) |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for key, jobs in sorted(groups.items(), key=lambda kv: -sum(j["s"] for j in kv[1])):
        per_pair = ""
        if key.startswith("predict_shard/"):
            f = results / "metrics" / f"{key.split('/', 1)[1]}.parquet"
            if f.is_file():
                t = pd.read_parquet(f, columns=["runtime_s"])["runtime_s"]
                per_pair = f"{t.mean():.3f} / {t.median():.3f} / {t.sum():.0f} ({len(t)} pairs)"
        lines.append(
            f"| `{key}` | {len(jobs)} | {sum(j['s'] for j in jobs):.0f} "
            f"| {sum(j['s'] for j in jobs) / 3600:.2f} "
            f"| {max(j['max_rss_mb'] for j in jobs):.0f} | {per_pair} |"
        )
    return "\n".join(lines)


SERIAL_RULES = ("simulate_survey", "build_cube", "submaps")


def projected_wall_s(results: Path, cores: int) -> float:
    """Wall time of the recorded jobs on ``cores`` cores (module docstring, ``--rules``)."""
    jobs = job_records(results)
    serial = [j for j in jobs if j["job"].split("/")[0] in SERIAL_RULES]
    pairs = [j for j in jobs if j["job"].split("/")[0] == "pairs"]
    rest = [j for j in jobs if j not in serial and j not in pairs]
    chain = sum(j["s"] for j in serial) + max((j["s"] for j in pairs), default=0.0)
    pairs_left = sum(j["s"] for j in pairs) - max((j["s"] for j in pairs), default=0.0)
    spread = (pairs_left + sum(j["s"] for j in rest)) / cores
    return chain + max(spread, max((j["s"] for j in rest), default=0.0))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--run", action="store_true", help="run the default benchmark first")
    parser.add_argument("--results", type=Path, default=None, help="a run's results/<survey>")
    parser.add_argument("--rules", action="store_true", help="also the per-rule table")
    parser.add_argument(
        "--cores-list", type=int, nargs="+", default=[2, 16, 64, 256], help="for --rules"
    )
    args = parser.parse_args(argv)
    results = run(args.run, args.results)
    if args.rules:
        where = args.results or ROOT / "results" / "dotson-sim"
        print(rule_table(where))
        for n in args.cores_list:
            print(f"projected wall time on {n} cores: {projected_wall_s(where, n) / 60:.1f} min")
    return print_targets(results)


if __name__ == "__main__":
    sys.exit(main())
