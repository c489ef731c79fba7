"""Shared start of every workflow script: import path, log file, clean failures.

Snakemake appends this folder to ``sys.path`` before running a ``script:``, so each shim
does ``from _bootstrap import run`` and hands its one call to :func:`run`, which

* puts the repository's ``src/`` first on ``sys.path`` (the workflow runs from a checkout
  even where the package is not installed, e.g. in a conda env of dependencies only);
* sends stdout, stderr (progress bars included) and ``logging`` to the rule's log file;
* turns an exception into a one-line ``error: ...`` in the log (with the traceback below
  it) and a non-zero exit, so Snakemake marks the job failed and removes its outputs.
"""

from __future__ import annotations

import logging
import sys
import traceback
from pathlib import Path

_SRC = Path(__file__).resolve().parents[2] / "src"
if str(_SRC) not in sys.path:
    sys.path.insert(0, str(_SRC))


def run(snakemake, fn) -> None:
    """Run ``fn()`` with the log set up; exit 1 with a clear message on failure."""
    log_path = Path(snakemake.log[0]) if snakemake.log else None
    stream = open(log_path, "w", buffering=1) if log_path else sys.stderr
    sys.stdout = stream
    sys.stderr = stream
    logging.basicConfig(
        stream=stream, level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s"
    )
    try:
        fn()
    except Exception as e:
        print(f"error: {e}", file=stream)
        traceback.print_exc(file=stream)
        stream.flush()
        sys.exit(1)
    finally:
        stream.flush()
