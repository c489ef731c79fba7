"""Every performance benchmark, one line per target (``make bench``).

Runs each benchmark script in its own process, one after the other (each measures its
baseline in the same run, single-threaded where it compares methods): the metrics
(bench_metrics), GICP (bench_gicp), the 4-DoF RANSAC (bench_fpfh_4dof), the whole pipeline
(bench_pipeline, from the last default run; ``--run`` to run it first), the full-profile
learned models' memory (bench_memory) and one FCGF training step against the
pre-optimisation sparse convolution (bench_fcgf_step, 2 threads), Predator's and BathyNN's
inference on one core and the shared descriptors against the code before them
(bench_learned_inference), the learned methods' targets on the last default run
(bench_learning --targets: the model zoo's models; its training runs are separate), and the
stability of the summary's intervals between bootstrap seeds (bench_intervals). Every
``bench_*.py`` script here has a target and is listed in :data:`BENCHES`. Prints their
target lines and a closing count; exits non-zero when any target is missed.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = (
    "bench_metrics",
    "bench_gicp",
    "bench_fpfh_4dof",
    "bench_pipeline",
    "bench_memory",
    "bench_fcgf_step",
    "bench_learned_inference",
    "bench_learning",
    "bench_intervals",
)
#: Extra arguments per script.
ARGS = {"bench_learning": ["--targets"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--run", action="store_true", help="bench_pipeline: run the default")
    parser.add_argument("--only", nargs="*", choices=BENCHES, help="a subset")
    args = parser.parse_args(argv)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")  # fmt: skip
    failed = []
    for name in args.only or BENCHES:
        extra = ["--run"] if name == "bench_pipeline" and args.run else list(ARGS.get(name, []))
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, str(HERE / f"{name}.py"), *extra],
                           capture_output=True, text=True, check=False)  # fmt: skip
        lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
        print(f"== {name} ({time.perf_counter() - t0:.0f} s)")
        for ln in lines:
            print(f"   {ln}")
        if p.returncode != 0:
            failed.append(name)
            if not lines:
                print(
                    f"   failed: {p.stderr.strip().splitlines()[-1] if p.stderr else p.returncode}"
                )
    print(f"{len(BENCHES if not args.only else args.only) - len(failed)} passed, "
          f"{len(failed)} missed a target: {', '.join(failed) or 'none'}")  # fmt: skip
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
