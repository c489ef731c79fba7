"""A results page in Markdown, generated from a run's summary table (``mbesreg results-md``).

:func:`results_markdown` reads ``<results>/tables/summary.csv`` (written by
:func:`mbesreg.tables.write_summary`) and renders the headline tables of one split: recall
over all pairs and over the successful pairs, mean RRE and RTE over the recalled pairs, the
consistency error, the feature methods' inlier ratio and feature match recall, and the
median and mean runtime per pair, each as a row per method and a column per effective
overlap (50 -> 10 %), then one row per method over all levels, then links to the run's
figures. Nothing is typed by hand: rerunning the command on the same table gives the same
bytes.

Two optional parts of the summary are used where present:

* **intervals**: for a column ``c``, the columns ``c_ci_low`` and ``c_ci_high`` make each
  cell ``value [low, high]`` (the value alone where both bounds are missing);
* **terrain**: a ``terrain`` key column splits the page into one section per terrain, in
  the order of the table's rows; with several terrains the page opens with each method's
  recall over all levels per terrain and pooled (:mod:`mbesreg.terrain_recall`, from the
  run's per-pair metrics and pairs tables).

Where the run folder holds Snakemake's benchmark files (``<results>/benchmarks``), the page
ends with what the run cost: CPU seconds per stage and per method (:mod:`mbesreg.run_cost`).

Without them the page has one section and plain values.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ._atomic import atomic_file
from .run_cost import RunCostError, method_cost, read_job_costs, stage_cost
from .tables import read_summary
from .terrain_recall import ALL, TerrainRecallError, terrain_recall

__all__ = [
    "FIGURES",
    "HEADLINE",
    "Headline",
    "ResultsPageError",
    "level_table",
    "overall_table",
    "results_markdown",
    "write_results_markdown",
]

#: The run's figures linked from the page, in order: (file stem, caption).
FIGURES: tuple[tuple[str, str], ...] = (
    ("transformation", "Recall, RRE and RTE against effective overlap"),
    ("recall", "Recall of every method per level and terrain, with its 95 % interval"),
    ("consistency", "Consistency error, predicted overlap and success rate"),
    ("correspondence", "Feature match recall of the feature-based methods"),
    ("registrability", "Recall against the registrability of the pairs"),
    ("significance", "Paired tests: which method recalls significantly more pairs than which"),
    ("example_pair", "One pair: each method's prediction and consistency-error map"),
    ("trajectory", "The survey track"),
)

_MISSING = "–"


class ResultsPageError(ValueError):
    """The summary table cannot give a results page (names the file and the problem)."""


@dataclass(frozen=True)
class Headline:
    """One per-level table of the page: a summary column, its title and its cell format."""

    column: str
    title: str
    note: str
    scale: float
    fmt: str
    #: Show only the methods with a value (IR, FMR: the feature-based methods).
    only_with_values: bool = False


#: The per-level tables of the page, in order.
HEADLINE: tuple[Headline, ...] = (
    Headline("recall_all", "Registration recall over all pairs (%)",
             "RRE < 5 deg and RTE < 10 m; a failed pair counts as a miss.", 100.0, "{:.1f}"),
    Headline("recall", "Registration recall over the successful pairs (%)",
             "The authors' number: the pairs where the method returned no transform are "
             "left out.", 100.0, "{:.1f}"),
    Headline("rre_deg_mean", "Mean RRE over the recalled pairs (deg)",
             "– where no pair is recalled.", 1.0, "{:.2f}"),
    Headline("rte_m_mean", "Mean RTE over the recalled pairs (m)",
             "– where no pair is recalled.", 1.0, "{:.2f}"),
    Headline("consistency", "Consistency error (m)",
             "Mean over the successful pairs; lower is better, and `gt` marks the floor that "
             "the jitter and the crop leave.", 1.0, "{:.2f}"),
    Headline("ir", "Inlier ratio of the feature matches at 2 m (%)",
             "Mean over all pairs; the feature-based methods.", 100.0, "{:.2f}", True),
    Headline("fmr", "Feature match recall (%)",
             "The pairs whose inlier ratio exceeds 5 %; the feature-based methods.",
             100.0, "{:.1f}", True),
    Headline("runtime_s_median", "Median runtime per pair (s)",
             "The registration call only, over all pairs of the level.", 1.0, "{:.3f}"),
    Headline("runtime_s_mean", "Mean runtime per pair (s)",
             "The registration call only, over all pairs of the level.", 1.0, "{:.3f}"),
)  # fmt: skip

_REQUIRED = ("method", "split", "effective_overlap", "n_pairs", "n_recalled")


def _missing(v) -> bool:
    return v is None or bool(pd.isna(v))


def _fmt(v, scale: float, fmt: str) -> str:
    return _MISSING if _missing(v) else fmt.format(float(v) * scale)


def _cell(row: pd.Series, column: str, scale: float, fmt: str) -> str:
    """``value`` or ``value [low, high]`` where the summary has the column's interval."""
    text = _fmt(row[column], scale, fmt)
    lo, hi = f"{column}_ci_low", f"{column}_ci_high"
    if lo in row.index and hi in row.index and not (_missing(row[lo]) and _missing(row[hi])):
        text += f" [{_fmt(row[lo], scale, fmt)}, {_fmt(row[hi], scale, fmt)}]"
    return text


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|---|" + "---:|" * (len(header) - 1)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _methods(df: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(df["method"]))


def level_table(
    df: pd.DataFrame,
    column: str,
    *,
    scale: float = 1.0,
    fmt: str = "{:.2f}",
    only_with_values: bool = False,
) -> str:
    """One summary column as a Markdown table: a row per method (in the table's order), a
    column per effective overlap (50 % -> 10 %), values times ``scale``, ``–`` where missing;
    ``value [low, high]`` where ``column_ci_low`` and ``column_ci_high`` exist.

    ``df`` holds the rows of one split (and one terrain): one row per (method, level).
    ``only_with_values`` leaves out the methods without any value; the result is then ``""``
    when no method has one.
    """
    levels = sorted({round(100 * float(e)) for e in df["effective_overlap"]}, reverse=True)
    cells: dict[tuple[str, int], str] = {}
    for _, row in df.iterrows():
        cells[(row["method"], round(100 * float(row["effective_overlap"])))] = _cell(
            row, column, scale, fmt
        )
    rows = [[f"`{m}`", *(cells.get((m, lv), _MISSING) for lv in levels)] for m in _methods(df)]
    if only_with_values:
        rows = [r for r in rows if any(c != _MISSING for c in r[1:])]
        if not rows:
            return ""
    return _markdown_table(["method", *(f"{lv} %" for lv in levels)], rows)


def _weighted(values: pd.Series, weights: pd.Series) -> float:
    ok = weights.gt(0) & values.notna()
    w = weights[ok].astype(float)
    return float((values[ok] * w).sum() / w.sum()) if w.sum() > 0 else math.nan


def overall_table(df: pd.DataFrame) -> str:
    """A row per method over all levels of ``df``: pairs, recall over all pairs (%), mean
    RRE (deg) and RTE (m) over the recalled pairs, mean runtime per pair (s).

    Each is exact from the per-level rows: recall is recalled / all pairs, the means are the
    level means weighted by their recalled pairs (RRE, RTE) or pairs (runtime).
    """
    rows = []
    for m in _methods(df):
        g = df[df["method"] == m]
        n, hit = int(g["n_pairs"].sum()), int(g["n_recalled"].sum())
        rows.append(
            [
                f"`{m}`",
                str(n),
                _fmt(hit / n if n else math.nan, 100.0, "{:.1f}"),
                _fmt(_weighted(g["rre_deg_mean"], g["n_recalled"]), 1.0, "{:.2f}"),
                _fmt(_weighted(g["rte_m_mean"], g["n_recalled"]), 1.0, "{:.2f}"),
                _fmt(_weighted(g["runtime_s_mean"], g["n_pairs"]), 1.0, "{:.3f}"),
            ]
        )
    header = ["method", "pairs", "recall, all pairs (%)", "mean RRE (deg)", "mean RTE (m)",
              "mean runtime (s)"]  # fmt: skip
    return _markdown_table(header, rows)


def _read(summary_path: Path, split: str) -> pd.DataFrame:
    if not summary_path.is_file():
        raise ResultsPageError(
            f"{summary_path}: no summary table here (the run's tables stage writes it: "
            "snakemake --cores 2 results/<survey>/tables/summary.csv)"
        )
    try:
        df = read_summary(summary_path)
    except (ValueError, pd.errors.ParserError) as e:
        raise ResultsPageError(f"{summary_path}: not a summary table ({e})") from e
    need = [*_REQUIRED, *(h.column for h in HEADLINE)]
    lacking = [c for c in dict.fromkeys(need) if c not in df.columns]
    if lacking:
        raise ResultsPageError(f"{summary_path}: columns missing: {', '.join(lacking)}")
    if df.empty:
        raise ResultsPageError(f"{summary_path}: the table has no rows")
    rows = df[df["split"] == split]
    if rows.empty:
        found = ", ".join(dict.fromkeys(df["split"]))
        raise ResultsPageError(f"{summary_path}: no rows of split {split!r} (it holds: {found})")
    return rows.reset_index(drop=True)


def _section(df: pd.DataFrame, level: str, columns: Sequence[str] | None = None) -> list[str]:
    out = []
    for h in HEADLINE:
        if columns is not None and h.column not in columns:
            continue
        table = level_table(
            df, h.column, scale=h.scale, fmt=h.fmt, only_with_values=h.only_with_values
        )
        if table:
            out += [f"{level} {h.title}", "", h.note, "", table]
    if columns is not None:
        return out
    note = "Recall over all pairs; RRE and RTE over the recalled pairs; runtime over all pairs."
    return [*out, f"{level} Per method over all levels", "", note, "", overall_table(df)]


def _terrain_section(results: Path, split: str, df: pd.DataFrame) -> list[str]:
    """Recall over all levels per terrain and pooled (:mod:`mbesreg.terrain_recall`), where
    the summary holds several terrains; nothing for one terrain."""
    if "terrain" not in df.columns or len({t for t in df["terrain"] if t != ALL}) < 2:
        return []
    head = "## Recall over all levels, per terrain (%)"
    if not (results / "metrics").is_dir():
        return [head, "", f"Needs the run's per-pair metrics: no folder {results / 'metrics'}.", ""]
    try:
        tr = terrain_recall(results, _methods(df), split=split)
    except TerrainRecallError as e:
        raise ResultsPageError(str(e)) from e
    terrains = list(dict.fromkeys(tr["terrain"]))
    n_of = tr.drop_duplicates("terrain").set_index("terrain")["n_pairs"]
    header = ["method", *(f"{t} ({n_of[t]})" for t in terrains)]
    body = []
    for method, rows in tr.groupby("method", sort=False):
        by = rows.set_index("terrain")
        body.append(
            [f"`{method}`", *(_cell(by.loc[t], "recall_all", 100.0, "{:.1f}") for t in terrains)]
        )
    note = (
        "Pairs recalled over all levels, over all pairs (a failed pair counts as a miss), "
        "with the 95 % interval of a cluster bootstrap over blocks of neighbouring source "
        "submaps (never narrower than Wilson's; for `all`, stratified: each terrain resamples "
        "its own blocks); in brackets in the header, the pairs."
    )
    return [head, "", note, "", _markdown_table(header, body)]


def _cost_section(results: Path, df: pd.DataFrame) -> list[str]:
    """CPU and summed wall seconds per stage and per method (:mod:`mbesreg.run_cost`), where
    the run has benchmark files; nothing otherwise."""
    try:
        jobs = read_job_costs(results)
    except RunCostError as e:
        raise ResultsPageError(str(e)) from e
    if jobs.empty:
        return []
    wall = float(jobs["wall_s"].sum(min_count=1))
    cpu = float(jobs["cpu_s"].sum(min_count=1))
    pooled = (
        df[df["terrain"] == ALL] if "terrain" in df.columns and (df["terrain"] == ALL).any() else df
    )
    n_pairs = pooled.groupby("method")["n_pairs"].sum()
    out = [
        "## What this run cost",
        "",
        f"Seconds of every job, from Snakemake's benchmark files "
        f"(`{(results / 'benchmarks').as_posix()}`): {len(jobs)} jobs, {wall:,.0f} job-seconds "
        f"of wall time in all ({wall / 3600:.2f} core-hours: every job runs one thread; jobs "
        f"run side by side, so this is not the run's elapsed time), {cpu:,.0f} s of CPU as "
        "Snakemake sampled it (a lower bound: it misses up to 30 s at the end of each job; "
        "where the wall seconds exceed the CPU by far on long jobs, the jobs shared a core).",
        "",
    ]
    rows = [
        [f"`{r.stage}`", str(r.jobs), f"{r.wall_s:,.0f}", f"{r.cpu_s:,.0f}", f"{r.max_rss_mb:,.0f}"]
        for r in stage_cost(jobs).itertuples()
    ]
    out += [_markdown_table(["stage", "jobs", "wall (s)", "CPU sampled (s)", "max RSS (MB)"], rows)]
    rows = []
    for r in method_cost(jobs).itertuples():
        n = int(n_pairs.get(r.unit, 0)) if r.stage == "predict_shard" else 0
        per = f"{r.wall_s / n:.2f}" if n and math.isfinite(r.wall_s) else "–"
        what = f"`{r.unit}`" if r.stage == "predict_shard" else f"descriptors `{r.unit}`"
        rows.append([what, str(r.jobs), f"{r.wall_s:,.0f}", per, f"{r.cpu_s:,.0f}"])
    if rows:
        out += [
            "Per method: its prediction jobs (the worker, its start and the registrations), and "
            "the descriptor jobs a model's methods share (computed once per pair; each method's "
            "runtime column still charges it the descriptor seconds of its pairs).",
            "",
            _markdown_table(
                ["prediction jobs of", "jobs", "wall (s)", "wall per pair (s)", "CPU sampled (s)"],
                rows,
            ),
        ]
    return out


def _link(target: Path, base: Path) -> str:
    return Path(os.path.relpath(target, base)).as_posix()


def results_markdown(
    results: str | Path,
    *,
    split: str = "test",
    figures: str | Path | None = None,
    base: str | Path = ".",
    command: str | None = None,
    columns: Sequence[str] | None = None,
) -> str:
    """The results page of one run, as Markdown text (ends with a newline).

    Args:
        results: the run's folder, ``results/<survey>`` (holds ``tables/summary.csv``).
        split: the split whose rows are shown.
        figures: the folder of the figures to link (default ``<results>/figures``); each
            figure of :data:`FIGURES` found there as ``<stem>.png`` is linked, in that order.
        base: the folder the page will be in; figure links are relative to it.
        command: the command line recorded in the page's first line (default: none).
        columns: only the per-level tables of these :data:`HEADLINE` columns (in that
            table's order), without the per-method table and the figures (default: the
            whole page).

    Raises:
        ResultsPageError: no summary table, a column missing, no row of ``split``, a
            column that is not a headline column.
    """
    known = [h.column for h in HEADLINE]
    unknown = [c for c in columns or () if c not in known]
    if unknown:
        raise ResultsPageError(
            f"no headline table {', '.join(unknown)} (one of: {', '.join(known)})"
        )
    results = Path(results)
    summary_path = results / "tables" / "summary.csv"
    df = _read(summary_path, split)
    fig_dir = results / "figures" if figures is None else Path(figures)
    survey = results.resolve().name
    made = f" by `{command}`" if command else ""
    intervals = any(c.endswith("_ci_low") for c in df.columns)
    out = [
        f"<!-- Generated{made} from {summary_path.as_posix()}; do not edit by hand. -->",
        "",
        f"# Results: survey `{survey}`, split `{split}`",
        "",
        "The headline tables of one run of the benchmark, from its summary table "
        f"(`{summary_path.as_posix()}`, which holds every aggregate). The pairs are this "
        "survey's: where the survey is simulated, the numbers describe the methods on that "
        "simulated seafloor, not on another one. Levels are the effective overlap (the "
        "paper's label, half the pair-overlap ratio).",
        "",
    ]
    if intervals:
        out += [
            "A value in brackets is the interval the summary table gives for it "
            "(its `_ci_low` and `_ci_high` columns).",
            "",
        ]
    if columns is None:
        out += _terrain_section(results, split, df)
    if "terrain" in df.columns:
        for terrain in dict.fromkeys(df["terrain"]):
            out += [f"## Terrain `{terrain}`", ""]
            out += _section(df[df["terrain"] == terrain].reset_index(drop=True), "###", columns)
    else:
        out += _section(df, "##", columns)
    found = [(stem, cap) for stem, cap in FIGURES if (fig_dir / f"{stem}.png").is_file()]
    if columns is not None:
        found = []
    if found:
        out += ["## Figures", ""]
        for stem, caption in found:
            out += [f"![{caption}]({_link(fig_dir / f'{stem}.png', Path(base))})", ""]
    if columns is None:
        out += _cost_section(results, df)
    return "\n".join(out).rstrip("\n") + "\n"


def write_results_markdown(
    results: str | Path,
    out: str | Path,
    *,
    split: str = "test",
    figures: str | Path | None = None,
    command: str | None = None,
    columns: Sequence[str] | None = None,
) -> str:
    """Write :func:`results_markdown` to ``out`` (atomically; links relative to its folder).

    Returns the text. Nothing is written when the page cannot be made.
    """
    out = Path(out)
    text = results_markdown(results, split=split, figures=figures, base=out.parent,
                            command=command, columns=columns)  # fmt: skip
    with atomic_file(out) as tmp:
        Path(tmp).write_text(text, encoding="utf-8", newline="\n")
    return text
