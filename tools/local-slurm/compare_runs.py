#!/usr/bin/env python3
"""Compare the results of two runs of the workflow (e.g. one through SLURM, one local).

    compare_runs.py RUN_A RUN_B [--survey NAME] [--json REPORT.json]

RUN_A and RUN_B are working directories (``snakemake -d``) holding ``results/<survey>/``.
Compared, file by file:

* pairs: every ``pairs/<split>/overlap~<r>/pairs.parquet`` and every file inside
  ``clouds.zarr``: byte for byte (a parquet file that is not byte-identical is then
  compared by content, and reported as such).
* predictions: every ``predictions/<method>/<split>/overlap~<r>.parquet``: every column
  and every diagnostics field, except the wall-clock measurements, which no two runs share:
  the column ``runtime_s`` (time of the registration call) and, at any depth of the
  ``diagnostics`` JSON, every field whose key is a timer by :func:`is_time_key`
  (``seconds_*`` such as ``seconds_features`` and ``seconds_ransac``, ``runtime_s`` and
  ``*_time_s``): the adapters' own timers, and those of the stages that a two-stage
  method's diagnostics nest (``coarse.diagnostics.seconds_ransac``, ``fine.runtime_s``).
* metrics: every ``metrics/<method>/<split>/overlap~<r>.parquet`` and
  ``metrics/<method>.parquet``: every column except ``runtime_s`` (joined from the
  predictions into the per-method file).

* models: every ``models/<method>/checkpoint.pt`` (with torch): every tensor (weights,
  optimizer and scheduler state, RNG state) exactly, and every other field except the
  training log's wall-clock fields (``*_time_s``, ``seconds*``) and
  ``config.init_checkpoint`` (DGR's: it names the FCGF checkpoint by its sha256, and those
  bytes hold FCGF's training log, so its timings).

Values are compared exactly (NaN equals NaN) first. Floating-point values that are not
bit-identical may still pass "within tolerance": |a - b| <= max(ATOL, RTOL * max(|a|, |b|))
with RTOL = ATOL = 1e-9 by default (--rtol/--atol; --exact for none); every other type
(strings, booleans, integers, correspondence indices) must be equal exactly. Each file is
reported as byte-identical, equal (exactly, apart from the excluded fields), equal within
tolerance (with the largest difference), or different.

Exit status 0 when everything compared is equal, 1 with a summary of the differences
otherwise, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

# the wall-clock measurements: different in every run, excluded from the comparison
TIME_COLUMNS = ("runtime_s",)


def is_time_key(key) -> bool:
    """Whether a diagnostics or training-log key names a wall-clock measurement: ``runtime_s``,
    ``seconds`` / ``seconds_*`` or ``*_time_s``."""
    return isinstance(key, str) and (
        key in TIME_COLUMNS or key.startswith("seconds") or key.endswith("_time_s")
    )


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def same_value(x, y) -> bool:
    """Exact equality, NaN equal to NaN, lists and dicts elementwise."""
    if isinstance(x, float) and isinstance(y, float):
        return (math.isnan(x) and math.isnan(y)) or x == y
    if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        return len(x) == len(y) and all(same_value(a, b) for a, b in zip(x, y, strict=True))
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(same_value(x[k], y[k]) for k in x)
    return type(x) is type(y) and x == y


def max_abs_diff(x, y) -> float | None:
    """The largest |a - b| over matching numbers of two values (None if not numeric)."""
    if isinstance(x, (int, float)) and isinstance(y, (int, float)):
        if isinstance(x, bool) or isinstance(y, bool):
            return None
        if math.isnan(x) or math.isnan(y):
            return None if (math.isnan(x) and math.isnan(y)) else math.inf
        return abs(x - y)
    if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)) and len(x) == len(y):
        ds = [max_abs_diff(a, b) for a, b in zip(x, y, strict=True)]
        ds = [d for d in ds if d is not None]
        return max(ds) if ds else None
    return None


RTOL = ATOL = 1e-9


def close_value(x, y, rtol: float, atol: float) -> bool:
    """Equal, or floats within max(atol, rtol * max(|x|, |y|)); other types exactly."""
    if same_value(x, y):
        return True
    if isinstance(x, float) and isinstance(y, float):
        if math.isnan(x) or math.isnan(y) or math.isinf(x) or math.isinf(y):
            return False
        return abs(x - y) <= max(atol, rtol * max(abs(x), abs(y)))
    if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        return len(x) == len(y) and all(
            close_value(a, b, rtol, atol) for a, b in zip(x, y, strict=True)
        )
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(close_value(x[k], y[k], rtol, atol) for k in x)
    return False


def _split_timers(value, path: str, timers: dict):
    """``value`` without its timer fields at any depth (dicts inside dicts and lists); the
    timers go to ``timers`` keyed by their dotted path (list items by index)."""
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            p = f"{path}.{k}" if path else str(k)
            if is_time_key(k):
                timers[p] = v
            else:
                out[k] = _split_timers(v, p, timers)
        return out
    if isinstance(value, list):
        return [_split_timers(v, f"{path}.{i}", timers) for i, v in enumerate(value)]
    return value


def strip_timers(diagnostics):
    """A diagnostics JSON string parsed, split into (the fields that are not timers, the
    timers by dotted path, e.g. ``coarse.diagnostics.seconds_ransac``)."""
    if diagnostics is None:
        return None, {}
    timers: dict = {}
    return _split_timers(json.loads(diagnostics), "", timers), timers


class Report:
    def __init__(self):
        self.sections: dict[str, dict] = {}
        self.differences: list[str] = []

    def section(self, name):
        return self.sections.setdefault(
            name, {"files": 0, "byte_identical": 0, "equal_by_content": 0,
                   "within_tolerance": 0, "different": 0, "missing": 0,
                   "excluded_fields_that_differed": set(), "notes": []}
        )  # fmt: skip

    def differ(self, section, msg):
        self.section(section)["different"] += 1
        self.differences.append(f"{section}: {msg}")


def compare_tables(path_a: Path, path_b: Path, exclude_columns=(), strip_diagnostics=False,
                   rtol: float = RTOL, atol: float = ATOL):  # fmt: skip
    """(differences, excluded fields that differed, columns equal only within tolerance
    with their largest difference) between two parquet files' contents."""
    import pyarrow.parquet as pq

    ta, tb = pq.read_table(path_a), pq.read_table(path_b)
    diffs, excluded_differed, tolerated = [], set(), {}
    if ta.schema.names != tb.schema.names:
        return (
            [f"columns differ: {ta.schema.names} vs {tb.schema.names}"],
            excluded_differed,
            tolerated,
        )
    if ta.num_rows != tb.num_rows:
        return [f"{ta.num_rows} vs {tb.num_rows} rows"], excluded_differed, tolerated
    if not ta.schema.equals(tb.schema, check_metadata=False):
        diffs.append(f"schemas differ: {ta.schema} vs {tb.schema}")
    key = "pair_id" if "pair_id" in ta.schema.names else None
    keys = ta.column(key).to_pylist() if key else list(range(ta.num_rows))
    for col in ta.schema.names:
        a, b = ta.column(col).to_pylist(), tb.column(col).to_pylist()
        if col in exclude_columns:
            if not same_value(a, b):
                excluded_differed.add(col)
            continue
        if col == "diagnostics" and strip_diagnostics:
            sa, sb = [strip_timers(x) for x in a], [strip_timers(x) for x in b]
            for (_, ka), (_, kb) in zip(sa, sb, strict=True):
                for k in ka.keys() | kb.keys():
                    if k not in ka or k not in kb or not same_value(ka[k], kb[k]):
                        excluded_differed.add(f"diagnostics.{k}")
            a, b = [x for x, _ in sa], [x for x, _ in sb]
        bad = [i for i, (x, y) in enumerate(zip(a, b, strict=True)) if not same_value(x, y)]
        if bad and all(close_value(a[i], b[i], rtol, atol) for i in bad):
            tolerated[col] = max((max_abs_diff(a[j], b[j]) or 0.0) for j in bad)
            continue
        if bad:
            i = bad[0]
            d = max((max_abs_diff(a[j], b[j]) or 0.0) for j in bad)
            shown_a, shown_b = repr(a[i])[:160], repr(b[i])[:160]
            diffs.append(
                f"column {col}: {len(bad)}/{len(a)} rows differ (max |diff| {d:.3g}); "
                f"first at {key or 'row'} {keys[i]}: {shown_a} vs {shown_b}"
            )
    return diffs, excluded_differed, tolerated


def compare_parquet(report: Report, section: str, rel: str, a: Path, b: Path, **kw):
    s = report.section(section)
    s["files"] += 1
    if not b.exists():
        s["missing"] += 1
        report.differences.append(f"{section}: {rel} missing in the second run")
        return
    if sha256(a) == sha256(b):
        s["byte_identical"] += 1
        return
    diffs, excluded, tolerated = compare_tables(a, b, **kw)
    s["excluded_fields_that_differed"] |= excluded
    if diffs:
        report.differ(section, f"{rel}: " + "; ".join(diffs))
    elif tolerated:
        s["within_tolerance"] += 1
        s["notes"].append(
            f"{rel}: within tolerance: "
            + ", ".join(f"{c} (max |diff| {d:.2g})" for c, d in sorted(tolerated.items()))
        )
    else:
        s["equal_by_content"] += 1


def compare_tree(report: Report, section: str, rel: str, a: Path, b: Path):
    """Every file under a folder, byte for byte."""
    s = report.section(section)
    s["files"] += 1
    if not b.is_dir():
        s["missing"] += 1
        report.differences.append(f"{section}: {rel} missing in the second run")
        return
    fa = {p.relative_to(a).as_posix() for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file()}
    problems = []
    if fa != fb:
        problems.append(
            f"files only in the first run: {sorted(fa - fb)[:5]}, "
            f"only in the second: {sorted(fb - fa)[:5]}"
        )
    changed = sorted(f for f in fa & fb if sha256(a / f) != sha256(b / f))
    if changed:
        problems.append(f"{len(changed)}/{len(fa & fb)} files differ, e.g. {changed[:5]}")
    if problems:
        report.differ(section, f"{rel}: " + "; ".join(problems))
    else:
        s["byte_identical"] += 1
        s["notes"].append(f"{rel}: {len(fa)} files")


def find_survey(run: Path) -> str:
    surveys = sorted(p.name for p in (run / "results").iterdir() if p.is_dir())
    if len(surveys) != 1:
        raise SystemExit(f"compare_runs: {run}/results holds {surveys}: pass --survey")
    return surveys[0]


def compare_checkpoints(a: Path, b: Path) -> list[str]:
    """Differences between two checkpoints, tensors exactly, timings left out (loaded with
    mbesreg's restricted unpickler, as every checkpoint is)."""
    import torch

    from mbesreg.safe_pickle import torch_load

    ca, cb = torch_load(a), torch_load(b)
    out = []

    def walk(x, y, path):
        if len(out) >= 5:
            return
        if path in ("config/init_checkpoint",) or is_time_key(path.rsplit("/", 1)[-1]):
            return
        if isinstance(x, torch.Tensor) or isinstance(y, torch.Tensor):
            ok = (isinstance(x, torch.Tensor) and isinstance(y, torch.Tensor)
                  and x.dtype == y.dtype and x.shape == y.shape
                  and torch.equal(x, y))  # fmt: skip
            if not ok:
                out.append(f"tensor {path} differs")
        elif isinstance(x, dict) and isinstance(y, dict):
            if x.keys() != y.keys():
                out.append(f"{path or '/'}: keys differ")
            for k in x.keys() & y.keys():
                walk(x[k], y[k], f"{path}/{k}" if path else str(k))
        elif isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
            if len(x) != len(y):
                out.append(f"{path}: {len(x)} vs {len(y)} items")
            for i, (u, v) in enumerate(zip(x, y, strict=False)):
                walk(u, v, f"{path}/{i}")
        elif not same_value(x, y):
            out.append(f"{path}: {str(x)[:80]} vs {str(y)[:80]}")

    walk(ca, cb, "")
    return out


def compare_runs(run_a: Path, run_b: Path, survey: str, rtol: float = RTOL,
                 atol: float = ATOL, models: bool = True) -> Report:  # fmt: skip
    ra, rb = run_a / "results" / survey, run_b / "results" / survey
    report = Report()
    for r in (ra, rb):
        if not r.is_dir():
            raise SystemExit(f"compare_runs: no {r}")

    # the second run may not have files the first lacks
    for sub in ("pairs", "predictions", "metrics"):
        only_b = sorted(
            p.relative_to(rb).as_posix()
            for p in (rb / sub).rglob("*.parquet")
            if not (ra / p.relative_to(rb)).exists()
        ) if (rb / sub).is_dir() else []  # fmt: skip
        for rel in only_b:
            report.section(sub)["missing"] += 1
            report.differences.append(f"{sub}: {rel} missing in the first run")

    # pairs: exactly (no tolerance)
    level_dirs = sorted(ra.glob("pairs/*/overlap~*"))
    if not level_dirs:
        report.differences.append("pairs: none found in the first run")
    for d in level_dirs:
        rel = d.relative_to(ra).as_posix()
        compare_parquet(report, "pairs", f"{rel}/pairs.parquet", d / "pairs.parquet",
                        rb / rel / "pairs.parquet", rtol=0.0, atol=0.0)  # fmt: skip
        compare_tree(report, "pairs", f"{rel}/clouds.zarr", d / "clouds.zarr",
                     rb / rel / "clouds.zarr")  # fmt: skip

    preds = sorted(ra.glob("predictions/*/*/overlap~*.parquet"))
    if not preds:
        report.differences.append("predictions: none found in the first run")
    for p in preds:
        rel = p.relative_to(ra).as_posix()
        compare_parquet(report, "predictions", rel, p, rb / rel, exclude_columns=TIME_COLUMNS,
                        strip_diagnostics=True, rtol=rtol, atol=atol)  # fmt: skip

    metrics = sorted(ra.glob("metrics/*/*/overlap~*.parquet")) + sorted(
        ra.glob("metrics/*.parquet")
    )
    if not metrics:
        report.differences.append("metrics: none found in the first run")
    for p in metrics:
        rel = p.relative_to(ra).as_posix()
        compare_parquet(report, "metrics", rel, p, rb / rel, exclude_columns=TIME_COLUMNS,
                        rtol=rtol, atol=atol)  # fmt: skip

    if models:
        for p in sorted(ra.glob("models/*/checkpoint.pt")):
            rel = p.relative_to(ra).as_posix()
            s = report.section("models")
            s["files"] += 1
            q = rb / rel
            if not q.exists():
                s["missing"] += 1
                report.differences.append(f"models: {rel} missing in the second run")
            elif sha256(p) == sha256(q):
                s["byte_identical"] += 1
            else:
                diffs = compare_checkpoints(p, q)
                if diffs:
                    report.differ("models", f"{rel}: " + "; ".join(diffs))
                else:
                    s["equal_by_content"] += 1
                    s["excluded_fields_that_differed"].add("training log timings")
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="What is compared and what is left out: --help-fields.",
    )
    ap.add_argument("run_a", type=Path, help="working directory of the first run")
    ap.add_argument("run_b", type=Path, help="working directory of the second run")
    ap.add_argument("--survey", help="survey name (default: the only one under results/)")
    ap.add_argument("--rtol", type=float, default=RTOL, help="relative tolerance for floats")
    ap.add_argument("--atol", type=float, default=ATOL, help="absolute tolerance for floats")
    ap.add_argument("--exact", action="store_true", help="no tolerance (same as 0 and 0)")
    ap.add_argument("--no-models", action="store_true", help="skip the checkpoints")
    ap.add_argument("--json", type=Path, help="also write the report as JSON here")
    ap.add_argument("--help-fields", action="store_true", help="print what is compared")
    if argv is None:
        argv = sys.argv[1:]
    if "--help-fields" in argv:
        print(__doc__)
        return 0
    args = ap.parse_args(argv)
    for run in (args.run_a, args.run_b):
        if not (run / "results").is_dir():
            ap.error(f"{run} has no results/ folder")
    if args.exact:
        args.rtol = args.atol = 0.0
    survey = args.survey or find_survey(args.run_a)
    report = compare_runs(args.run_a, args.run_b, survey, args.rtol, args.atol,
                          models=not args.no_models)  # fmt: skip

    print(f"compare_runs: {args.run_a} vs {args.run_b} (survey {survey}; "
          f"floats: rtol {args.rtol:g}, atol {args.atol:g})")  # fmt: skip
    for name, s in report.sections.items():
        line = (f"  {name}: {s['files']} files: {s['byte_identical']} byte-identical, "
                f"{s['equal_by_content']} equal (not byte-identical), "
                f"{s['within_tolerance']} equal within tolerance, "
                f"{s['different']} different, {s['missing']} missing")  # fmt: skip
        if s["excluded_fields_that_differed"]:
            line += ("; left out and different (expected): "
                     + ", ".join(sorted(s["excluded_fields_that_differed"])))  # fmt: skip
        print(line)
        for note in s["notes"]:
            if "within tolerance" in note:
                print(f"    {note}")
    if report.differences:
        print(f"compare_runs: {len(report.differences)} DIFFERENCES:")
        for d in report.differences[:50]:
            print(f"  - {d}")
        if len(report.differences) > 50:
            print(f"  ... and {len(report.differences) - 50} more")
    else:
        print(
            "compare_runs: equal (pairs byte for byte; predictions and metrics every column "
            "but runtime_s and the diagnostics' timers at any depth; checkpoints every tensor)"
        )
    if args.json:
        out = {
            "survey": survey,
            "rtol": args.rtol,
            "atol": args.atol,
            "sections": {
                k: {kk: sorted(vv) if isinstance(vv, set) else vv for kk, vv in v.items()}
                for k, v in report.sections.items()
            },
            "differences": report.differences,
        }
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 1 if report.differences else 0


if __name__ == "__main__":
    sys.exit(main())
