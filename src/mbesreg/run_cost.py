"""What a run cost: CPU and wall seconds per stage and per method, from the benchmark files
Snakemake writes beside the results (``<results>/benchmarks/**/*.tsv``, one per job).

Each file has one row per repetition (the workflow runs each job once) with, among others,
``s`` (the job's wall-clock seconds), ``max_rss`` (MB) and ``cpu_time`` (user + system
seconds of the job's process tree, the registration worker included). Snakemake samples the
tree every second for the first 30 samples, then every 30 s, and keeps what the last sample
saw: ``cpu_time`` misses up to 30 s at the end of each job, a lower bound (a 20-pair job of
a minute may show half its CPU). The wall seconds are exact; a job runs one thread, so on
an otherwise idle core they are its CPU seconds. A job's stage is the first
folder under ``benchmarks/`` (``predict_shard``, ``descriptors``, ``metrics``, ...) or the
file's stem for the stages with one job (``build_cube``, ``submaps``, ...); its ``unit`` is
the method (``predict_shard/{method}/``, ``metrics/{method}.tsv``, ``train_model``), the
descriptor set (``descriptors/{set}/``) or the split (``pairs/{split}/``), else ``""``.

Seconds summed over jobs are not the run's elapsed time: with several cores, jobs run side
by side, and the scheduler's own time is in no file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["COST_COLUMNS", "RunCostError", "method_cost", "read_job_costs", "stage_cost"]

#: Columns of :func:`read_job_costs`.
COST_COLUMNS: tuple[str, ...] = ("stage", "unit", "job", "wall_s", "cpu_s", "max_rss_mb")

#: Stages with one folder level per unit (the unit is that folder, or the file's stem).
_UNIT_STAGES = ("predict_shard", "descriptors", "metrics", "pairs", "train_model")


class RunCostError(ValueError):
    """A benchmark file that cannot be read (the message names it)."""


def _number(v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return x if np.isfinite(x) else float("nan")


def read_job_costs(results: str | Path) -> pd.DataFrame:
    """One row per benchmark file under ``<results>/benchmarks`` (columns
    :data:`COST_COLUMNS`; seconds and MB as floats, NaN where Snakemake wrote ``NA``),
    sorted by path. An empty table where there is no such folder.

    Raises:
        RunCostError: a file without the ``s`` column, or not a tab-separated table.
    """
    root = Path(results) / "benchmarks"
    rows = []
    for path in sorted(root.rglob("*.tsv")) if root.is_dir() else []:
        rel = path.relative_to(root)
        try:
            df = pd.read_csv(path, sep="\t")
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
            raise RunCostError(f"{path}: not a Snakemake benchmark file ({e})") from e
        if "s" not in df.columns or df.empty:
            raise RunCostError(f"{path}: not a Snakemake benchmark file (no 's' column or no row)")
        parts = rel.with_suffix("").parts
        stage = parts[0]
        unit = ""
        if stage in _UNIT_STAGES and len(parts) >= 2:
            unit = parts[1]
        row = df.iloc[0]
        rows.append({
            "stage": stage,
            "unit": unit,
            "job": rel.as_posix(),
            "wall_s": _number(row.get("s")),
            "cpu_s": _number(row.get("cpu_time")),
            "max_rss_mb": _number(row.get("max_rss")),
        })  # fmt: skip
    return pd.DataFrame(rows, columns=list(COST_COLUMNS))


def _aggregate(jobs: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    if jobs.empty:
        return pd.DataFrame(columns=[*keys, "jobs", "cpu_s", "wall_s", "max_rss_mb"])
    g = jobs.groupby(keys, sort=False, dropna=False)
    out = g.agg(
        jobs=("job", "size"),
        cpu_s=("cpu_s", lambda s: float(s.sum(min_count=1))),
        wall_s=("wall_s", lambda s: float(s.sum(min_count=1))),
        max_rss_mb=("max_rss_mb", "max"),
    ).reset_index()
    return out.sort_values(["wall_s", *keys], ascending=[False, *([True] * len(keys))],
                           na_position="last", kind="stable").reset_index(drop=True)  # fmt: skip


def stage_cost(jobs: pd.DataFrame) -> pd.DataFrame:
    """Per stage: ``jobs``, ``cpu_s`` and ``wall_s`` (sums over its jobs) and ``max_rss_mb``
    (the largest job), most wall seconds first."""
    return _aggregate(jobs, ["stage"])


def method_cost(jobs: pd.DataFrame) -> pd.DataFrame:
    """Per method, its prediction jobs (``predict_shard``) and, as separate rows, the shared
    descriptor jobs (``descriptors``, unit = the descriptor set): ``stage``, ``unit``,
    ``jobs``, ``cpu_s``, ``wall_s``, ``max_rss_mb``, most wall seconds first."""
    sel = jobs[jobs["stage"].isin(["predict_shard", "descriptors"])]
    return _aggregate(sel, ["stage", "unit"])
