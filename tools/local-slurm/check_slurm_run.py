#!/usr/bin/env python3
"""Check that every job of a Snakemake run went through SLURM (tools/local-slurm/test).

    check_slurm_run.py WORKDIR MAIN_LOG [--since 2026-12-16T16:30:00] [--account mbesreg]

WORKDIR is the run's working directory (``snakemake -d``), MAIN_LOG the output of the
``snakemake --workflow-profile profiles/slurm`` process (with --slurm-keep-successful-logs,
so that the SLURM jobs' logs under WORKDIR/.snakemake/slurm_logs/ are kept). Checked:

1. The main process ran no job itself: its only ``localrule`` is the target rule ``all``
   (checkpoints count as rules).
2. Every job it scheduled (each ``rule`` block of its log, bundled or not) was executed
   inside a SLURM job: the job's rule log file appears in a ``localrule`` block (the
   job step's own Snakemake) of the log of a SLURM job, and that log ends with all of its
   steps done.
3. ``sacct`` lists exactly the SLURM jobs the main process submitted (job name = the
   run's "SLURM run ID"), each COMPLETED with exit code 0:0 under the given account.

Exit status 0 when all hold, 1 otherwise (with what failed).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

SUBMITTED = re.compile(r"Job (\S+) has been submitted with SLURM jobid (\d+) \(log: (.+)\)\.")
RUN_ID = re.compile(r"SLURM run ID: (\S+)")
BLOCK = re.compile(r"^\s*(rule|localrule|checkpoint|localcheckpoint) (\w+):\s*$")
FIELD = re.compile(r"^\s+(\w+): (.*)$")


def rule_blocks(text: str) -> list[dict]:
    """Snakemake's job blocks (``rule X:`` / ``localrule X:`` and their fields)."""
    blocks, cur = [], None
    for line in text.splitlines():
        m = BLOCK.match(line)
        if m:
            # a checkpoint is a rule here
            cur = {"kind": m.group(1).replace("checkpoint", "rule"), "rule": m.group(2)}
            blocks.append(cur)
            continue
        f = FIELD.match(line) if cur is not None else None
        if f and f.group(1) in ("input", "output", "log", "jobid", "wildcards"):
            cur.setdefault(f.group(1), f.group(2))
        elif cur is not None and not f:
            cur = None
    return blocks


def _mb(text: str) -> float:
    """sacct's memory fields (e.g. 123456K, 1000M, 2G) in MB."""
    m = re.fullmatch(r"([\d.]+)([KMGT]?)[nc]?", text.strip())
    if not m:
        return 0.0
    scale = {"": 1 / 1024**2, "K": 1 / 1024, "M": 1.0, "G": 1024.0, "T": 1024.0**2}
    return float(m.group(1)) * scale[m.group(2)]


def memory_peaks(run_id: str, since: str | None) -> dict[str, tuple[float, float]]:
    """SLURM job id -> (largest MaxRSS of its steps, its ReqMem), in MB."""
    cmd = ["sacct", "-n", "-P", "--name", run_id, "-o", "JobID,MaxRSS,ReqMem"]
    if since:
        cmd += ["-S", since]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=60).stdout
    except (subprocess.CalledProcessError, OSError, subprocess.TimeoutExpired):
        return {}
    peaks: dict[str, tuple[float, float]] = {}
    for line in out.splitlines():
        parts = line.split("|")
        if len(parts) != 3:
            continue
        job = parts[0].split(".")[0]
        rss, req = peaks.get(job, (0.0, 0.0))
        peaks[job] = (max(rss, _mb(parts[1])), max(req, _mb(parts[2])))
    return peaks


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("workdir", type=Path)
    ap.add_argument("main_log", type=Path)
    ap.add_argument("--since", help="sacct --starttime (default: its own, today 00:00)")
    ap.add_argument("--account", default="mbesreg")
    args = ap.parse_args(argv)
    problems: list[str] = []
    main_text = args.main_log.read_text(errors="replace")

    m = RUN_ID.search(main_text)
    if not m:
        print("check_slurm_run: no 'SLURM run ID' in the main log: did it use the slurm executor?")
        return 1
    run_id = m.group(1)
    submitted = {sid: Path(log) for _, sid, log in SUBMITTED.findall(main_text)}
    bundles = sum(1 for snake_id, _, _ in SUBMITTED.findall(main_text) if not snake_id.isdigit())

    # 1. nothing ran in the main process
    blocks = rule_blocks(main_text)
    local = sorted({b["rule"] for b in blocks if b["kind"] == "localrule"} - {"all"})
    if local:
        problems.append(f"the main process ran jobs itself (localrule): {local}")
    jobs = [b for b in blocks if b["kind"] == "rule"]
    if not jobs:
        problems.append("no jobs in the main log")

    # 2. each scheduled job ran inside a SLURM job
    executed: dict[str, str] = {}  # rule log file -> SLURM job id
    incomplete = []
    for sid, log in submitted.items():
        if not log.exists():
            problems.append(f"SLURM job {sid}: its log {log} is missing")
            continue
        text = log.read_text(errors="replace")
        steps = re.findall(r"(\d+) of (\d+) steps \(\d+%\) done", text)
        if not steps or steps[-1][0] != steps[-1][1]:
            incomplete.append(sid)
        for b in rule_blocks(text):
            if b["kind"] == "localrule" and "log" in b:
                executed[b["log"]] = sid
    if incomplete:
        problems.append(f"SLURM jobs whose log does not end with all steps done: {incomplete}")
    not_run = [f"{b['rule']} ({b.get('log', b.get('output', '?'))})" for b in jobs
               if b.get("log") not in executed]  # fmt: skip
    if not_run:
        problems.append(f"{len(not_run)} jobs not found in any SLURM job's log, e.g. {not_run[:5]}")

    # 3. sacct agrees
    cmd = ["sacct", "-n", "-P", "-X", "--name", run_id,
           "-o", "JobID,State,ExitCode,Account,Partition,AllocCPUS,Elapsed,Comment"]  # fmt: skip
    if args.since:
        cmd += ["-S", args.since]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=60).stdout
    except (subprocess.CalledProcessError, OSError, subprocess.TimeoutExpired) as e:
        print(f"check_slurm_run: sacct failed: {getattr(e, 'stderr', '') or e}")
        return 1
    rows = [line.split("|") for line in out.splitlines() if line.strip()]
    acct = {r[0]: r for r in rows}
    if set(acct) != set(submitted):
        problems.append(
            f"sacct lists {len(acct)} jobs named {run_id}, the main log submitted {len(submitted)}:"
            f" only in sacct {sorted(set(acct) - set(submitted))[:5]},"
            f" only submitted {sorted(set(submitted) - set(acct))[:5]}"
        )
    bad = [f"{r[0]} {r[1]} {r[2]} account {r[3]}" for r in rows
           if r[1] != "COMPLETED" or r[2] != "0:0" or r[3] != args.account]  # fmt: skip
    if bad:
        problems.append(
            f"SLURM jobs not COMPLETED with 0:0 under account {args.account}: {bad[:5]}"
        )

    # peak memory per SLURM job (its steps' largest MaxRSS) against its request
    peaks = memory_peaks(run_id, args.since)
    if peaks:
        worst = sorted(peaks.items(), key=lambda kv: kv[1][0] / max(kv[1][1], 1), reverse=True)
        print("check_slurm_run: largest MaxRSS / ReqMem (sacct): " + ", ".join(
            f"{acct.get(j, [j] * 8)[7] or j} {rss:.0f}/{req:.0f} MB" for j, (rss, req) in worst[:4]
        ))  # fmt: skip

    by_rule = Counter(b["rule"] for b in jobs)
    print(f"check_slurm_run: run {run_id}: {len(jobs)} Snakemake jobs "
          f"({', '.join(f'{r} {n}' for r, n in sorted(by_rule.items()))}) in {len(submitted)} "
          f"SLURM jobs ({bundles} of them bundles of grouped jobs); sacct: "
          f"{Counter(r[1] for r in rows)}, partitions {sorted({r[4] for r in rows})}")  # fmt: skip
    if problems:
        print("check_slurm_run: FAILED:")
        for p in problems:
            print(f"  - {p}")
        return 1
    print(
        "check_slurm_run: every job ran as a SLURM job of this run, all COMPLETED "
        f"(account {args.account})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
