"""Shared helpers of the benchmark scripts: realistic pairs and timing.

Pairs come from the project's own pipeline functions (simulator -> cube -> submaps ->
pairs), so the benchmarks measure the methods on the clouds the workflow gives them.
"""

from __future__ import annotations

import csv
import statistics
import time
from pathlib import Path

import yaml

from mbesreg.config import validate_schema
from mbesreg.cube import write_cube
from mbesreg.io import get_reader
from mbesreg.pairs import build_pairs, open_pairs, pair_config
from mbesreg.simulate.survey import simulate_survey
from mbesreg.submaps import build_submaps
from mbesreg.survey_files import resolve_files

ROOT = Path(__file__).resolve().parents[1]
LEVELS = ("0.2", "0.4", "0.6", "0.8", "1.0")


def _survey_to_pairs(directory: Path, simulator: dict, pairs_cfg: dict, levels) -> list:
    raw = directory / "raw"
    simulate_survey(simulator, raw, progress=False)
    sf = resolve_files({"source": "simulator"}, raw)
    cube = directory / "cube.zarr"
    write_cube(
        cube,
        sf.files,
        get_reader("xyz", n_beams=sf.n_beams, epsg=sf.epsg),
        survey="bench",
        split_of_file=lambda f: sf.split_of[str(f)],
        progress=False,
    )
    build_submaps(cube, directory / "manifest.parquet", directory / "submaps.zarr", progress=False)
    out = []
    for r in levels:
        p, c = directory / f"pairs-{r}.parquet", directory / f"clouds-{r}.zarr"
        build_pairs(directory, "test", float(r), p, c, pair_config(pairs_cfg), progress=False)
        out.append(open_pairs(p, c))
    return out


def make_pairs(directory: Path, n_pairs: int, overlap: float = 0.8, seed: int = 1):
    """A simulated test line giving ``n_pairs`` pairs at one level (at least 10); opened.

    ``100 + 20 n`` pings make ``n + 1`` submaps (100 pings, step 20): n pairs at step 1.
    """
    n_pings = max(300, 100 + 20 * n_pairs)
    sim = {"seed": seed, "blocks": {"test": {"n_pings": n_pings, "origin_m": [0, 0],
                                             "line_length_m": 1000}}}  # fmt: skip
    return _survey_to_pairs(Path(directory), sim, {}, [f"{overlap:.1f}"])[0]


def default_test_pairs(directory: Path) -> tuple[list, str]:
    """The default config's test pairs of every level, and where they came from.

    Uses ``results/dotson-sim`` when a default run exists; otherwise builds the same pairs
    (the default config's test block, pairs settings and seeds) in ``directory``.
    """
    res = ROOT / "results" / "dotson-sim" / "pairs" / "test"
    if all((res / f"overlap~{r}" / "pairs.parquet").is_file() for r in LEVELS):
        return [
            open_pairs(res / f"overlap~{r}" / "pairs.parquet", res / f"overlap~{r}" / "clouds.zarr")
            for r in LEVELS
        ], str(res)
    cfg = validate_schema(yaml.safe_load((ROOT / "config" / "config.yaml").read_text()))
    sim = dict(cfg["simulator"])
    sim["blocks"] = {"test": sim["blocks"]["test"]}
    return _survey_to_pairs(Path(directory), sim, cfg["pairs"], LEVELS), "rebuilt from config"


def timed(fn, *args, **kwargs):
    """``(result, seconds)`` of one call."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def median(values) -> float:
    return float(statistics.median(values)) if values else float("nan")


def print_targets(results: list[dict]) -> int:
    """Print one line per target dict (``target``, ``value``, ``unit``, ``goal``, ``ok``,
    ``detail``); the exit status: 0 when every target is met, else 1."""
    for r in results:
        print(f"{r['target']}: {r['value']:.2f} {r['unit']} (target {r['goal']}) "
              f"{'PASS' if r['ok'] else 'MISS'} - {r['detail']}")  # fmt: skip
    return 0 if all(r["ok"] for r in results) else 1


def job_records(results: Path) -> list[dict]:
    """The last record of every Snakemake ``benchmark:`` file of a run's ``results/<survey>``:
    ``job`` (its path under ``benchmarks/``, no suffix), ``s``, ``max_rss_mb`` (0 when not
    recorded: empty, ``-`` or ``NA``) and ``end`` (the file's mtime)."""
    rows = []
    for f in sorted((results / "benchmarks").rglob("*.tsv")):
        with open(f) as fh:
            rec = list(csv.DictReader(fh, delimiter="\t"))
        if rec:
            r = rec[-1]
            rss = r["max_rss"]
            rows.append(
                {
                    "job": str(f.relative_to(results / "benchmarks").with_suffix("")),
                    "s": float(r["s"]),
                    "max_rss_mb": float(rss) if rss not in ("", "-", "NA") else 0.0,
                    "end": f.stat().st_mtime,
                }
            )
    return rows
