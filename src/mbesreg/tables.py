"""The benchmark's summary table (protocol section 6): one row per (method, split, overlap level).

Inputs per (method, split, level ``r``): the per-pair metrics file
(``results/{survey}/metrics/{method}/{split}/overlap~{r}.parquet``, ``pair_id`` then the
columns of :func:`mbesreg.metrics.evaluate_pair`) and the prediction file of the same
(method, split, r), which gives each pair's ``runtime_s`` and ``status`` (joined on
``pair_id``).

Columns of the summary (:func:`summary_table_columns`):

* ``method``, ``split``, ``overlap`` (the level r), ``effective_overlap`` (``0.5 r``, the
  fraction the paper labels its levels by: 0.1 .. 0.5);
* every aggregate of :func:`mbesreg.metrics.summarize` (rates are fractions, lengths in m,
  angles in deg; see there which pairs each one covers: ``recall`` over the successful
  pairs, the authors' number, ``recall_all`` over all pairs, RRE/RTE over the recalled ones);
* ``runtime_s_median``, ``runtime_s_mean``, ``runtime_s_max`` (s): the registration call
  over all pairs of the group; ``n_errors`` (status ``error: ...``) and ``n_timeouts``.

Rows are sorted by split (train, val, test, then any other name alphabetically), method in
the order given, overlap descending (50 -> 10 % effective overlap, as the paper's figures).

Outputs of :func:`write_summary`: ``summary.csv`` (all columns, full float precision),
``summary.md`` (:func:`summary_table_markdown`) and ``summary.tex``
(:func:`summary_table_latex`, a booktabs tabular). All three are byte-stable on rerun.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ._atomic import atomic_file
from .cube import SPLIT_NAMES
from .metrics import summarize, summary_columns
from .plotstyle import method_label

__all__ = [
    "KEY_COLUMNS",
    "MAIN_COLUMNS",
    "RUNTIME_COLUMNS",
    "SummaryEntry",
    "build_summary",
    "read_summary",
    "sort_summary",
    "summarize_entry",
    "summary_table",
    "summary_table_columns",
    "summary_table_latex",
    "summary_table_markdown",
    "write_summary",
]

#: Identifying columns of a summary row.
KEY_COLUMNS: tuple[str, ...] = ("method", "split", "overlap", "effective_overlap")
#: Columns taken from the prediction files.
RUNTIME_COLUMNS: tuple[str, ...] = (
    "runtime_s_median",
    "runtime_s_mean",
    "runtime_s_max",
    "n_errors",
    "n_timeouts",
)


@dataclass(frozen=True)
class _Col:
    """How a main column is shown: header (Markdown, LaTeX) and cell format."""

    name: str
    header: str
    latex: str
    kind: str  # "text", "int", "percent", "percent0", "fixed2", "fixed3", "sig3"


#: The columns of the Markdown and LaTeX tables, in order (``split`` only if there are several).
MAIN_COLUMNS: tuple[_Col, ...] = (
    _Col("method", "Method", "Method", "text"),
    _Col("split", "Split", "Split", "text"),
    _Col("effective_overlap", "Overlap (%)", r"Overlap (\%)", "percent0"),
    _Col("n_pairs", "Pairs", "Pairs", "int"),
    _Col("success_rate", "Success (%)", r"Success (\%)", "percent"),
    _Col("recall", "Recall (%)", r"Recall (\%)", "percent"),
    _Col("recall_all", "Recall all (%)", r"Recall all (\%)", "percent"),
    _Col("rre_deg_mean", "RRE (deg)", r"RRE ($^\circ$)", "fixed2"),
    _Col("rre_deg_rmse", "RRE RMS (deg)", r"RRE RMS ($^\circ$)", "fixed2"),
    _Col("rte_m_mean", "RTE (m)", "RTE (m)", "fixed2"),
    _Col("rte_m_rmse", "RTE RMS (m)", "RTE RMS (m)", "fixed2"),
    _Col("consistency", "Consistency (m)", "Consist. (m)", "fixed3"),
    _Col("predicted_overlap", "Pred. overlap (%)", r"Pred. ovl. (\%)", "percent"),
    _Col("fmr", "FMR (%)", r"FMR (\%)", "percent"),
    _Col("ir", "IR (%)", r"IR (\%)", "percent"),
    _Col("runtime_s_median", "Runtime (s)", "Time (s)", "sig3"),
)

_MISSING_MD = "–"
_MISSING_TEX = "--"


@dataclass(frozen=True)
class SummaryEntry:
    """One (method, split, overlap level) of the benchmark and its two input files."""

    method: str
    split: str
    overlap: float
    metrics_path: str | Path
    predictions_path: str | Path


def summary_table_columns() -> list[str]:
    """Column order of the summary table."""
    return [*KEY_COLUMNS, *summary_columns(), *RUNTIME_COLUMNS]


def summarize_entry(metrics_df: pd.DataFrame, predictions_df: pd.DataFrame) -> dict:
    """Aggregates of one (method, split, level): :func:`mbesreg.metrics.summarize` + runtimes.

    Args:
        metrics_df: per-pair metrics rows (``pair_id`` and the columns of
            :func:`mbesreg.metrics.evaluate_pair`).
        predictions_df: the prediction rows of the same pairs (``pair_id``, ``runtime_s`` in
            seconds, ``status``; other columns are ignored).

    Returns:
        dict keyed by :func:`mbesreg.metrics.summary_columns` then :data:`RUNTIME_COLUMNS`;
        runtimes in seconds over all pairs of the group (NaN for an empty group).

    Raises:
        ValueError: when the two tables do not hold the same pair ids, or a pair id repeats.
    """
    for name, df in (("metrics", metrics_df), ("predictions", predictions_df)):
        dup = df["pair_id"].duplicated()
        if dup.any():
            raise ValueError(f"{name}: pair ids repeat, e.g. {list(df['pair_id'][dup])[:3]}")
    ids_m = set(metrics_df["pair_id"])
    ids_p = set(predictions_df["pair_id"])
    if ids_m != ids_p:
        only_m = sorted(ids_m - ids_p)[:3]
        only_p = sorted(ids_p - ids_m)[:3]
        raise ValueError(
            f"metrics and predictions hold different pairs ({len(ids_m)} vs {len(ids_p)}; "
            f"only in metrics: {only_m}, only in predictions: {only_p})"
        )
    out = summarize(metrics_df)
    runtime = predictions_df.set_index("pair_id").loc[list(metrics_df["pair_id"]), "runtime_s"]
    rt = np.asarray(runtime, dtype=np.float64)
    status = predictions_df["status"].astype("string").fillna("")
    out.update(
        {
            "runtime_s_median": float(np.median(rt)) if len(rt) else math.nan,
            "runtime_s_mean": float(rt.mean()) if len(rt) else math.nan,
            "runtime_s_max": float(rt.max()) if len(rt) else math.nan,
            "n_errors": int(status.str.startswith("error").sum()),
            "n_timeouts": int((status == "timeout").sum()),
        }
    )
    return out


def _split_rank(split: str) -> tuple[int, str]:
    return (SPLIT_NAMES.index(split), "") if split in SPLIT_NAMES else (len(SPLIT_NAMES), split)


def sort_summary(df: pd.DataFrame, methods: Sequence[str] | None = None) -> pd.DataFrame:
    """Rows sorted by split, method (in ``methods`` order, else first appearance), overlap desc.

    Methods missing from ``methods`` follow in order of first appearance.
    """
    order = list(dict.fromkeys([*(methods or []), *df["method"]]))
    rank_m = {m: k for k, m in enumerate(order)}
    keys = pd.DataFrame(
        {
            "s": [_split_rank(s) for s in df["split"]],
            "m": [rank_m[m] for m in df["method"]],
            "o": -np.asarray(df["overlap"], dtype=np.float64),
        },
        index=df.index,
    )
    idx = sorted(df.index, key=lambda i: (keys.at[i, "s"], keys.at[i, "m"], keys.at[i, "o"]))
    return df.loc[idx].reset_index(drop=True)


def summary_table(
    groups: Iterable[tuple[str, str, float, pd.DataFrame, pd.DataFrame]],
    methods: Sequence[str] | None = None,
) -> pd.DataFrame:
    """The summary table from in-memory tables (pure; :func:`build_summary` reads the files).

    Args:
        groups: ``(method, split, overlap, metrics_df, predictions_df)`` per group.
        methods: method order of the rows (default: order of first appearance).

    Returns:
        One row per group, columns :func:`summary_table_columns`, sorted by
        :func:`sort_summary`.

    Raises:
        ValueError: on a repeated (method, split, overlap) or mismatched pair ids.
    """
    rows = []
    seen = set()
    for method, split, overlap, metrics_df, predictions_df in groups:
        r = round(float(overlap), 1)
        key = (str(method), str(split), r)
        if key in seen:
            raise ValueError(f"(method, split, overlap) {key} given twice")
        seen.add(key)
        try:
            agg = summarize_entry(metrics_df, predictions_df)
        except ValueError as e:
            raise ValueError(f"{key}: {e}") from e
        rows.append(
            {
                "method": key[0],
                "split": key[1],
                "overlap": r,
                "effective_overlap": round(0.5 * r, 2),
                **agg,
            }
        )
    df = pd.DataFrame(rows, columns=summary_table_columns())
    for c in ("n_pairs", "n_success", "n_recalled", "n_errors", "n_timeouts"):
        df[c] = df[c].astype(np.int64)
    return sort_summary(df, methods)


def _as_entry(e) -> SummaryEntry:
    return e if isinstance(e, SummaryEntry) else SummaryEntry(*e)


def build_summary(
    entries: Iterable[SummaryEntry | tuple], methods: Sequence[str] | None = None
) -> pd.DataFrame:
    """The summary table of the given (method, split, overlap, metrics, predictions) files.

    ``entries`` are :class:`SummaryEntry` objects or 5-tuples in that field order. Reads each
    metrics and prediction parquet file (only ``pair_id``, ``runtime_s`` and ``status`` of the
    latter) and calls :func:`summary_table`.
    """
    groups = []
    for e in map(_as_entry, entries):
        metrics_df = pd.read_parquet(e.metrics_path)
        pred_df = pd.read_parquet(e.predictions_path, columns=["pair_id", "runtime_s", "status"])
        groups.append((e.method, e.split, e.overlap, metrics_df, pred_df))
    return summary_table(groups, methods)


def read_summary(path: str | Path) -> pd.DataFrame:
    """Read a ``summary.csv`` written by :func:`write_summary`.

    ``method`` and ``split`` stay strings (a method named ``null`` is not a missing value);
    empty numeric cells are NaN.
    """
    header = pd.read_csv(path, nrows=0).columns
    text = ("method", "split")
    return pd.read_csv(
        path,
        dtype=dict.fromkeys(text, str),
        keep_default_na=False,
        na_values={c: ["", "NaN", "nan"] for c in header if c not in text},
    )


# ---------------------------------------------------------------------------------------------
# Formatting


def _is_missing(v) -> bool:
    return v is None or (isinstance(v, float | np.floating) and not math.isfinite(float(v)))


def _sig3(v: float) -> str:
    """Three significant digits without scientific notation (0.0523, 2.31, 123)."""
    if v == 0:
        return "0"
    digits = max(0, 2 - math.floor(math.log10(abs(v))))
    return f"{v:.{digits}f}"


def _cell(v, kind: str, missing: str, tex: bool = False) -> str:
    if kind == "text":
        return str(v)
    if _is_missing(v):
        return missing
    v = float(v)
    if kind == "int":
        return str(round(v))
    if kind == "percent":
        return f"{100 * v:.1f}"
    if kind == "percent0":
        return f"{100 * v:.0f}"
    if kind == "fixed2":
        return f"{v:.2f}"
    if kind == "fixed3":
        return f"{v:.3f}"
    if kind == "sig3":
        if 0 < abs(v) < 1e-3:
            return "$<$0.001" if tex else "<0.001"
        return _sig3(v)
    raise ValueError(f"unknown cell kind {kind!r}")


def _main_columns(df: pd.DataFrame) -> list[_Col]:
    several_splits = df["split"].nunique() > 1
    cols = [c for c in MAIN_COLUMNS if c.name in df.columns]
    return [c for c in cols if c.name != "split" or several_splits]


def summary_table_markdown(df: pd.DataFrame) -> str:
    """A readable Markdown (GitHub pipe) table of the main columns of a summary.

    Rates in percent (one decimal), effective overlap in percent, RRE/RTE with two decimals,
    consistency with three, median runtime with three significant digits (``<0.001`` below a
    millisecond), ``–`` where a value is missing (NaN: no pair to aggregate over, or no
    feature correspondences). Rows in
    :func:`sort_summary` order; a ``Split`` column only when the table holds several splits.
    Columns are padded to equal width. Returns the table with a trailing newline.
    """
    df = sort_summary(df)
    cols = _main_columns(df)
    cells = [[_cell(row[c.name], c.kind, _MISSING_MD) for c in cols] for _, row in df.iterrows()]
    widths = [max([len(c.header), 3, *(len(r[k]) for r in cells)]) for k, c in enumerate(cols)]

    def line(values: Sequence[str]) -> str:
        padded = [
            v.ljust(w) if c.kind == "text" else v.rjust(w)
            for v, w, c in zip(values, widths, cols, strict=True)
        ]
        return "| " + " | ".join(padded) + " |"

    rule = [
        ":" + "-" * (w - 1) if c.kind == "text" else "-" * (w - 1) + ":"
        for w, c in zip(widths, cols, strict=True)
    ]
    lines = [line([c.header for c in cols]), line(rule), *(line(r) for r in cells)]
    return "\n".join(lines) + "\n"


_TEX_ESCAPES = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def _tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


def summary_table_latex(df: pd.DataFrame, *, labels: bool = True) -> str:
    """A LaTeX ``tabular`` (booktabs rules) of the main columns of a summary.

    Same columns, rounding and row order as :func:`summary_table_markdown`; methods by their
    display label (:func:`mbesreg.plotstyle.method_label`) unless ``labels=False``; ``--``
    where a value is missing; ``\\addlinespace`` between methods and ``\\midrule`` between
    splits. Needs ``\\usepackage{booktabs}``. Returns the text with a trailing newline.
    """
    df = sort_summary(df)
    cols = _main_columns(df)
    spec = "".join("l" if c.kind == "text" else "r" for c in cols)
    out = [
        "% Generated by mbesreg.tables.summary_table_latex; needs \\usepackage{booktabs}.",
        f"\\begin{{tabular}}{{{spec}}}",
        "\\toprule",
        " & ".join(c.latex for c in cols) + " \\\\",
        "\\midrule",
    ]
    prev = None
    for _, row in df.iterrows():
        key = (row["split"], row["method"])
        if prev is not None and key != prev:
            out.append("\\midrule" if key[0] != prev[0] else "\\addlinespace")
        prev = key
        values = []
        for c in cols:
            v = row[c.name]
            if c.name == "method" and labels:
                v = method_label(str(v))
            text = _cell(v, c.kind, _MISSING_TEX, tex=True)
            values.append(_tex_escape(text) if c.kind == "text" else text)
        out.append(" & ".join(values) + " \\\\")
    out += ["\\bottomrule", "\\end{tabular}"]
    return "\n".join(out) + "\n"


def _write_text(path: str | Path, text: str) -> None:
    with atomic_file(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8", newline="\n")


def write_summary(
    entries: Iterable[SummaryEntry | tuple],
    csv_path: str | Path,
    md_path: str | Path | None = None,
    tex_path: str | Path | None = None,
    methods: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Build the summary (:func:`build_summary`) and write it (each file atomically).

    Writes ``csv_path`` (every column of :func:`summary_table_columns`, full float
    precision), and when given ``md_path`` (:func:`summary_table_markdown`) and ``tex_path``
    (:func:`summary_table_latex`). Returns the summary table.
    """
    df = build_summary(entries, methods)
    _write_text(csv_path, df.to_csv(index=False, lineterminator="\n"))
    if md_path is not None:
        _write_text(md_path, summary_table_markdown(df))
    if tex_path is not None:
        _write_text(tex_path, summary_table_latex(df))
    return df


def pivot_markdown(
    df: pd.DataFrame,
    column: str,
    *,
    scale: float = 1.0,
    fmt: str = "{:.1f}",
    split: str | None = None,
    methods: Sequence[str] | None = None,
) -> str:
    """One summary column as a Markdown table: a row per method, a column per effective
    overlap (50 % -> 10 %, the paper's order), values times ``scale`` (100 for percent)."""
    d = df if split is None else df[df["split"] == split]
    d = d[["method", "effective_overlap", column]].copy()
    order = list(methods) if methods is not None else list(dict.fromkeys(d["method"]))
    eff = (100 * d["effective_overlap"]).round().astype(int)
    p = d.assign(eff=eff).pivot(index="method", columns="eff", values=column)
    p = p.reindex([m for m in order if m in p.index])[sorted(p.columns, reverse=True)]
    lines = [
        "| method | " + " | ".join(f"{c} %" for c in p.columns) + " |",
        "|---|" + "---:|" * len(p.columns),
    ]
    for m, row in p.iterrows():
        cells = ["–" if _is_missing(v) else fmt.format(v * scale) for v in row]
        lines.append(f"| `{m}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
