"""The ``mbesreg`` command line.

Subcommands live in :data:`COMMANDS`: name -> :class:`Command` (help text, a function that adds
the arguments to its sub-parser, and a function that runs it and returns the exit code). Add a
subcommand by adding an entry.

Errors that come from the input (unreadable sonar files, a path that is not a cube, bad
options) print one line, ``mbesreg: error: <file>: <problem>``, on stderr and exit with code
2; nothing is left behind (the cube writer writes to a temporary folder and renames it).

Examples::

    mbesreg ingest --format auto --output cube.zarr --survey bay R2Sonic2026_150708_0001.xtf
    mbesreg ingest --format npy --epsg 32712 --split test --output test.zarr pings/*.npy
    mbesreg info cube.zarr
    mbesreg zoo update --from results/train-cpu/models --zoo models
    mbesreg zoo check
    mbesreg evaluate my_method.parquet --pairs results/dotson-sim/pairs/test/overlap~0.6 --json
    mbesreg import-results fpfh/ --pairs $PAIRS --submaps $SUBMAPS --method fpfh --out fpfh.parquet
    mbesreg export-pairs results/dotson-sim/pairs/test/overlap~0.6 --out export/test-0.6
    mbesreg results-md --results results/dotson-sim --figures docs/figures --out docs/results.md
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from . import __version__
from ._cli_errors import CommandError
from ._cli_interop import add_export_pairs, add_import_results, run_export_pairs, run_import_results
from .io import FORMATS, FileInfo, PingBlock, Reader, ReaderError, detect_format

__all__ = ["COMMANDS", "Command", "CommandError", "build_parser", "main"]

EXIT_ERROR = 2


@dataclass(frozen=True)
class Command:
    """One subcommand: its help line, how to add its arguments, and what it runs."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# -- ingest ---------------------------------------------------------------------------------


def _reader_class(fmt: str) -> type[Reader]:
    module, cls = FORMATS[fmt].split(":")
    return getattr(import_module(module), cls)


def _make_reader(fmt: str, epsg: int | None) -> Reader:
    cls = _reader_class(fmt)
    if epsg is not None and "epsg" in inspect.signature(cls).parameters:
        return cls(epsg=epsg)
    return cls()


class _ProgressReader(Reader):
    """Wraps a reader: shows one tqdm bar per file, counting pings (or blocks)."""

    def __init__(self, inner: Reader, disable: bool | None):
        self.inner = inner
        self.name = inner.name
        self.disable = disable  # None: tqdm decides (a bar only on a terminal)
        self._pings: dict[Path, int | None] = {}

    def sniff(self, path: Path) -> bool:
        return self.inner.sniff(path)

    def info(self, path: Path) -> FileInfo:
        info = self.inner.info(path)
        pings = info.extra.get("pings") if isinstance(info.extra, dict) else None
        self._pings[Path(path)] = int(pings) if isinstance(pings, int) else None
        return info

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        path = Path(path)
        bar = tqdm(
            total=self._pings.get(path),
            desc=path.name,
            unit="ping",
            disable=self.disable,
            leave=False,
        )
        try:
            for block in self.inner.read(path, chunk_pings=chunk_pings):
                bar.update(block.n_pings)
                yield block
        finally:
            bar.close()


def _looks_like(path: Path) -> str:
    try:
        return f"its content looks like {detect_format(path)}"
    except ReaderError:
        return "its content matches no known format"


def _add_ingest(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help="sonar files, in order")
    p.add_argument(
        "--format",
        default="auto",
        choices=["auto", *FORMATS],
        help="source format; auto = detect from each file's content (all must agree)",
    )
    p.add_argument("--output", "-o", required=True, type=Path, metavar="CUBE.zarr")
    p.add_argument("--survey", help="survey name recorded in the cube (default: output stem)")
    p.add_argument(
        "--epsg",
        type=int,
        metavar="CODE",
        help="projected CRS of the cube; default: the UTM zone of the first file's first "
        "position (GSF, XTF, .all) or unset (npy, xyz, which do not record it)",
    )
    p.add_argument(
        "--split", choices=["train", "val", "test"], help="split of every file (default: none)"
    )
    p.add_argument("--chunk-pings", type=int, default=1000, metavar="N", help="pings per chunk")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _run_ingest(args: argparse.Namespace) -> int:
    from .cube import write_cube  # imported here: zarr is slow to import

    files: list[Path] = args.files
    if args.chunk_pings < 1:
        raise CommandError(f"--chunk-pings must be >= 1, got {args.chunk_pings}")
    for f in files:
        if not f.is_file():
            raise ReaderError(f, "file not found")
    fmt = args.format
    if fmt == "auto":
        found = {f: detect_format(f) for f in files}
        kinds = sorted(set(found.values()))
        if len(kinds) > 1:
            detail = ", ".join(f"{f.name} is {k}" for f, k in found.items())
            raise CommandError(
                f"the files are in different formats ({detail}); "
                "ingest them separately or pass --format"
            )
        fmt = kinds[0]
    else:
        for f in files:
            if f.stat().st_size == 0:
                raise ReaderError(f, "file is empty")
            if not _reader_class(fmt)().sniff(f):
                raise ReaderError(f, f"is not in format {fmt!r} ({_looks_like(f)})")
    epsg = args.epsg
    try:
        reader = _make_reader(fmt, epsg)
    except ValueError as e:
        raise CommandError(f"--epsg {epsg}: {e}") from e
    if epsg is None:
        # One CRS for the whole survey: the first file's zone, applied to every file.
        epsg = reader.info(files[0]).epsg
        if epsg is not None:
            reader = _make_reader(fmt, epsg)
    split = args.split
    survey = args.survey or args.output.name.removesuffix(".zarr")
    progress = not args.no_progress
    cube = write_cube(
        args.output,
        files,
        _ProgressReader(reader, None if progress else True),
        survey=survey,
        split_of_file=lambda _f: split,
        epsg=epsg,
        chunk_pings=args.chunk_pings,
        progress=progress and len(files) > 1 and sys.stderr.isatty(),
    )
    print(
        f"{cube.path}: {cube.n_pings} pings x {cube.n_beams} beams from {len(files)} "
        f"{fmt} file(s), {cube.attrs.get('crs') or 'no CRS'}"
    )
    return 0


# -- info -----------------------------------------------------------------------------------


def _summary(cube, chunk_pings: int | None = None) -> dict:
    """Counts and extents of a cube, read one chunk of pings at a time."""
    n, nb = cube.n_pings, cube.n_beams
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    valid = 0
    for _a, block in cube.iter_chunks(0, n, chunk_pings):
        ok = np.isfinite(block).all(axis=-1)
        valid += int(ok.sum())
        if ok.any():
            pts = block[ok]
            lo = np.minimum(lo, pts.min(axis=0))
            hi = np.maximum(hi, pts.max(axis=0))
    t_lo, t_hi = np.inf, -np.inf
    times = cube.group["time"]
    step = times.chunks[0]
    for a in range(0, n, step):
        t = times[a : min(a + step, n)]
        t = t[np.isfinite(t)]
        if t.size:
            t_lo, t_hi = min(t_lo, float(t.min())), max(t_hi, float(t.max()))
    has = valid > 0
    return {
        "pings": n,
        "beams": nb,
        "valid_beams": valid,
        "valid_fraction": valid / (n * nb) if n * nb else 0.0,
        "extent": {
            axis: [float(lo[i]), float(hi[i])] if has else None
            for i, axis in enumerate(("x", "y", "z"))
        },
        "time": [t_lo, t_hi] if np.isfinite(t_lo) else None,
    }


def _iso(t: float) -> str:
    stamp = datetime.datetime.fromtimestamp(round(t, 3), datetime.UTC)
    return stamp.isoformat(timespec="milliseconds")


def _add_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("cube", type=Path, metavar="CUBE.zarr")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _run_info(args: argparse.Namespace) -> int:
    from .cube import open_cube

    if not args.cube.exists():
        raise CommandError(f"{args.cube}: no ping cube here (path not found)")
    try:
        cube = open_cube(args.cube)
    except ValueError as e:
        raise CommandError(str(e).split("\n", 1)[0]) from e
    attrs = cube.attrs
    s = _summary(cube)
    files = attrs.get("source_files", [])
    if args.json:
        out = {
            "cube": str(cube.path),
            "survey": attrs.get("survey"),
            "sonar": attrs.get("sonar"),
            "crs": attrs.get("crs"),
            "z_convention": attrs.get("z_convention"),
            **s,
            "source_files": files,
        }
        print(json.dumps(out, indent=2))
        return 0
    lines = [
        f"cube        {cube.path}",
        f"survey      {attrs.get('survey')}",
        f"sonar       {attrs.get('sonar')}",
        f"crs         {attrs.get('crs') or 'unset'}   z: {attrs.get('z_convention')}",
        f"pings       {s['pings']}",
        f"beams       {s['beams']}",
        f"valid       {100 * s['valid_fraction']:.2f} % ({s['valid_beams']} of "
        f"{s['pings'] * s['beams']} beams)",
    ]
    for axis, unit in (("x", "easting"), ("y", "northing"), ("z", "elevation")):
        e = s["extent"][axis]
        if e is None:
            lines.append(f"{axis} (m)       no soundings")
        else:
            lines.append(
                f"{axis} (m)       {e[0]:.3f} .. {e[1]:.3f}  ({unit}, span {e[1] - e[0]:.3f})"
            )
    if s["time"] is None:
        lines.append("time        unknown")
    else:
        a, b = s["time"]
        lines.append(f"time        {_iso(a)} .. {_iso(b)}  ({b - a:.3f} s)")
    lines.append(f"files       {len(files)}")
    for f in files:
        lines.append(
            f"  {f.get('name')}  {f.get('pings')} pings  split={f.get('split') or '-'}  "
            f"sonar={f.get('sonar')}  sha256={f.get('sha256')}"
        )
    print("\n".join(lines))
    return 0


# -- zoo ------------------------------------------------------------------------------------


def _add_zoo(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["update", "check"],
                   help="update: export a training run's models into the zoo and compare them "
                   "with the shipped files; check: verify the zoo's files")  # fmt: skip
    p.add_argument("--from", dest="source", type=Path, default=Path("results/train-cpu/models"),
                   help="update: the run's models folder (default: %(default)s)")  # fmt: skip
    p.add_argument("--zoo", type=Path, default=Path("models"),
                   help="the zoo folder (default: %(default)s)")  # fmt: skip


def _run_zoo(args: argparse.Namespace) -> int:
    from .zoo import ZooError, check_zoo, update_zoo

    try:
        if args.action == "update":
            lines = update_zoo(args.source, args.zoo)
        else:
            lines = check_zoo(args.zoo)
    except ZooError as e:
        raise CommandError(str(e)) from e
    for line in lines:
        print(line)
    return 0


# -- evaluate -------------------------------------------------------------------------------


def _add_evaluate(p: argparse.ArgumentParser) -> None:
    p.add_argument("predictions", type=Path,
                   help="predictions file: parquet (our schema; pair_id and T_ref_src_pred "
                   "required), CSV (pair_id, t00 .. t33) or npz")  # fmt: skip
    p.add_argument("--pairs", type=Path, required=True,
                   help="pairs folder (pairs.parquet + clouds.zarr), e.g. "
                   "results/dotson-sim/pairs/test/overlap~0.6")  # fmt: skip
    p.add_argument("--method", default=None, help="name in the row (default: the file's)")
    p.add_argument("--resolution-m", type=float, default=2.0,
                   help="consistency grid cell (default: %(default)s m)")  # fmt: skip
    p.add_argument("--distance-scale", type=float, default=1.0,
                   help="scale of every distance threshold (default: %(default)s)")  # fmt: skip
    p.add_argument("--metrics-out", type=Path, default=None,
                   help="also write the per-pair metrics here (parquet)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the summary row as JSON")


def _run_evaluate(args: argparse.Namespace) -> int:
    import math

    from ._atomic import atomic_file
    from .evaluate import PredictionsError, evaluate_file
    from .tables import summary_table_markdown

    try:
        metrics, row = evaluate_file(
            args.predictions,
            args.pairs,
            method=args.method,
            resolution_m=args.resolution_m,
            distance_scale=args.distance_scale,
        )
    except PredictionsError as e:
        raise CommandError(str(e)) from e
    if args.metrics_out is not None:
        with atomic_file(args.metrics_out) as tmp:
            metrics.to_parquet(tmp, index=False)
    if args.json:
        clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
        print(json.dumps(clean, default=float, sort_keys=False))
    else:
        import pandas as pd

        print(summary_table_markdown(pd.DataFrame([row])), end="")
    return 0


# -- results-md -----------------------------------------------------------------------------


def _add_results_md(p: argparse.ArgumentParser) -> None:
    p.add_argument("--results", type=Path, required=True, metavar="DIR",
                   help="the run's folder, results/<survey> (with tables/summary.csv)")  # fmt: skip
    p.add_argument("--out", type=Path, default=None, metavar="FILE.md",
                   help="write the page here (atomically); default: print it")  # fmt: skip
    p.add_argument("--split", default="test", help="the split shown (default: %(default)s)")
    p.add_argument("--figures", type=Path, default=None, metavar="DIR",
                   help="folder of the figures to link (default: <results>/figures)")  # fmt: skip
    p.add_argument("--tables", default=None, metavar="COLUMNS",
                   help="only these per-level tables, by summary column, comma-separated "
                        "(e.g. recall_all); default: the whole page")  # fmt: skip


def _run_results_md(args: argparse.Namespace) -> int:
    from .results_md import results_markdown, write_results_markdown

    command = f"mbesreg results-md --results {args.results.as_posix()}"
    if args.split != "test":
        command += f" --split {args.split}"
    if args.figures is not None:
        command += f" --figures {args.figures.as_posix()}"
    columns = None if args.tables is None else [c for c in args.tables.split(",") if c]
    if columns is not None:
        command += f" --tables {','.join(columns)}"
    if args.out is None:
        text = results_markdown(args.results, split=args.split, figures=args.figures,
                                command=command, columns=columns)  # fmt: skip
        print(text, end="")
        return 0
    command += f" --out {args.out.as_posix()}"
    write_results_markdown(args.results, args.out, split=args.split, figures=args.figures,
                           command=command, columns=columns)  # fmt: skip
    print(f"{args.out}: results of {args.results} ({args.split} split)")
    return 0


#: Subcommands by name (the order is the order of ``mbesreg --help``).
COMMANDS: dict[str, Command] = {
    "ingest": Command("read sonar files into a ping cube (zarr)", _add_ingest, _run_ingest),
    "info": Command("summarise a ping cube", _add_info, _run_info),
    "zoo": Command("the model zoo: update it from a training run, or check it", _add_zoo, _run_zoo),
    "evaluate": Command(
        "score one predictions file on one pairs folder (no Snakemake)",
        _add_evaluate,
        _run_evaluate,
    ),
    "import-results": Command("import authors' results", add_import_results, run_import_results),
    "export-pairs": Command("export pairs (npz, authors)", add_export_pairs, run_export_pairs),
    "results-md": Command(
        "a Markdown results page from a run's summary table", _add_results_md, _run_results_md
    ),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mbesreg",
        description="MBES point-cloud registration benchmark: data ingest and tools.",
    )
    parser.add_argument("--version", action="version", version=f"mbesreg {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def _error(message: str) -> int:
    message = " ".join(str(message).split())  # one line
    print(f"mbesreg: error: {message}", file=sys.stderr)
    return EXIT_ERROR


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors (argparse printed them)
        return int(e.code) if isinstance(e.code, int) else EXIT_ERROR
    try:
        return int(args._run(args))
    except (ReaderError, CommandError) as e:
        return _error(str(e))
    except OSError as e:
        if e.filename is not None and e.strerror:
            return _error(f"{e.filename}: {e.strerror}")
        return _error(str(e))
    except ValueError as e:
        return _error(str(e))
    except KeyboardInterrupt:
        print("mbesreg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
