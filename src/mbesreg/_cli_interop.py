"""The command-line side of the interoperability tools (registered in :mod:`mbesreg.cli`).

``mbesreg import-results`` (:mod:`mbesreg.authors`) and ``mbesreg export-pairs``
(:mod:`mbesreg.export`). The heavy modules are imported when a command runs, so that
``mbesreg --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._cli_errors import CommandError

__all__ = ["add_export_pairs", "add_import_results", "run_export_pairs", "run_import_results"]


def add_import_results(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mbesreg import-results``."""
    p.add_argument("results", type=Path, metavar="RESULTS_FOLDER",
                   help="the authors' results folder (pairs_*_res.npz; files whose name "
                   "contains 'metrics' are skipped) or one result file")  # fmt: skip
    p.add_argument("--pairs", type=Path, required=True, metavar="PAIRS_FOLDER",
                   help="our pairs folder (or its pairs.parquet), e.g. "
                   "results/dotson/pairs/test/overlap~0.6")  # fmt: skip
    p.add_argument("--submaps", type=Path, required=True, metavar="MANIFEST",
                   help="the submaps manifest of the same survey (or its folder), e.g. "
                   "results/dotson/submaps/manifest.parquet")  # fmt: skip
    p.add_argument("--method", required=True, metavar="NAME", help="method name in the rows")
    p.add_argument("--out", type=Path, required=True, metavar="PREDICTIONS.parquet",
                   help="our predictions file to write (replaced atomically)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the match report as JSON")
    p.epilog = (
        "Their pairs are matched to ours by (split, source patch, reference patch); their "
        "transform_pred is re-expressed on our pair so that it places the raw source where "
        "theirs does: the rotation error equals theirs, the translation error does not. "
        "Result files are pickles: only numpy arrays and plain values load; a file naming "
        "any other global is refused (exit 2) before it runs."
    )


def run_import_results(args: argparse.Namespace) -> int:
    """Run ``mbesreg import-results``; print the match report."""
    from .authors import AuthorsResultsError, import_authors_results

    try:
        df, report = import_authors_results(
            args.results, args.pairs, args.submaps, args.out, method=args.method
        )
    except AuthorsResultsError as e:
        raise CommandError(str(e)) from e
    if args.json:
        out = {"out": str(args.out), "method": args.method, "rows": len(df), **report.as_dict()}
        print(json.dumps(out))
    else:
        print(report.summary())
        print(f"{args.out}: {len(df)} prediction rows ({args.method})")
    return 0


def add_export_pairs(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mbesreg export-pairs``."""
    p.add_argument("pairs", type=Path, metavar="PAIRS_FOLDER",
                   help="pairs folder (pairs.parquet + clouds.zarr)")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder (must not exist, or be empty)")  # fmt: skip
    p.add_argument("--format", default="npz", choices=["npz", "authors"],
                   help="npz: one file per pair with exactly our clouds (default); "
                   "authors: the authors' dataset tree of the pairs' submaps, which their "
                   "dataloader re-crops and re-transforms with its own random draws, so it "
                   "does not give our clouds")  # fmt: skip
    p.add_argument("--submaps", type=Path, default=None, metavar="MANIFEST",
                   help="authors: the submaps manifest (or its folder)")  # fmt: skip
    p.add_argument("--store", type=Path, default=None, metavar="SUBMAPS_ZARR",
                   help="authors: the submaps store (default: submaps.zarr next to the "
                   "manifest)")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_export_pairs(args: argparse.Namespace) -> int:
    """Run ``mbesreg export-pairs``; print what was written."""
    from .export import ExportError, export_pairs

    if args.format != "authors" and (args.submaps is not None or args.store is not None):
        raise CommandError("--submaps and --store are for --format authors only")
    try:
        table = export_pairs(
            args.pairs,
            args.out,
            format=args.format,
            manifest=args.submaps,
            store=args.store,
            progress=not args.no_progress and sys.stderr.isatty(),
        )
    except ExportError as e:
        raise CommandError(str(e)) from e
    if args.format == "npz":
        print(f"{args.out}: {len(table)} pair files (npz) and index.csv")
    else:
        n = sum(1 for _ in args.out.glob("*/*/*.npz"))
        print(
            f"{args.out}: {n} patch files (authors' layout) and pairs.csv for {len(table)} "
            "pairs; their dataloader re-crops and re-transforms (not our clouds)"
        )
    return 0
