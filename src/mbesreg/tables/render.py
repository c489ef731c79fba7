"""The summary table as text and files: Markdown and LaTeX tables whose cells read
``value [low, high]``, one column pivoted by level, and :func:`write_summary` (csv, md, tex)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .._atomic import atomic_file
from ..metrics.intervals import DEFAULT_BLOCK_SUBMAPS
from ..plotstyle import method_label
from .summary import ALL_TERRAINS, SummaryEntry, build_summary, select_terrain, sort_summary


@dataclass(frozen=True)
class _Col:
    """How a main column is shown: header (Markdown, LaTeX) and cell format."""

    name: str
    header: str
    latex: str
    kind: str  # "text", "int", "percent", "percent0", "fixed2", "fixed3", "sig3"


#: The columns of the Markdown and LaTeX tables, in order (``split`` and ``terrain`` only if
#: there are several).
MAIN_COLUMNS: tuple[_Col, ...] = (
    _Col("method", "Method", "Method", "text"),
    _Col("split", "Split", "Split", "text"),
    _Col("terrain", "Terrain", "Terrain", "text"),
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
    several = {c: c in df.columns and df[c].nunique() > 1 for c in ("split", "terrain")}
    cols = [c for c in MAIN_COLUMNS if c.name in df.columns]
    return [c for c in cols if several.get(c.name, True)]


def _cell_ci(row: pd.Series, col: _Col, missing: str, tex: bool = False) -> str:
    """The cell of one column: ``value [low, high]`` where the row has the interval."""
    text = _cell(row[col.name], col.kind, missing, tex)
    lo, hi = f"{col.name}_ci_low", f"{col.name}_ci_high"
    if text == missing or lo not in row.index or _is_missing(row[lo]) or _is_missing(row[hi]):
        return text
    low, high = (_cell(row[c], col.kind, missing, tex) for c in (lo, hi))
    return f"{text} [{low}, {high}]"


def summary_table_markdown(df: pd.DataFrame) -> str:
    """A readable Markdown (GitHub pipe) table of the main columns of a summary.

    Rates in percent (one decimal), effective overlap in percent, RRE/RTE with two decimals,
    consistency with three, median runtime with three significant digits (``<0.001`` below a
    millisecond), ``–`` where a value is missing (NaN: no pair to aggregate over, or no
    feature correspondences); a value with an interval reads ``value [low, high]`` (same
    rounding). Rows in :func:`sort_summary` order; a ``Split`` (``Terrain``) column only when
    the table holds several splits (terrains). Columns are padded to equal width. Returns
    the table with a trailing newline.
    """
    df = sort_summary(df)
    cols = _main_columns(df)
    cells = [[_cell_ci(row, c, _MISSING_MD) for c in cols] for _, row in df.iterrows()]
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
    where a value is missing; ``value [low, high]`` where it has an interval;
    ``\\addlinespace`` between methods and ``\\midrule`` between splits and terrains. Needs
    ``\\usepackage{booktabs}``. Returns the text with a trailing newline.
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
        key = (row["split"], row.get("terrain", ALL_TERRAINS), row["method"])
        if prev is not None and key != prev:
            out.append("\\midrule" if key[:2] != prev[:2] else "\\addlinespace")
        prev = key
        values = []
        for c in cols:
            if c.kind == "text":
                v = method_label(str(row[c.name])) if c.name == "method" and labels else row[c.name]
                values.append(_tex_escape(_cell(v, c.kind, _MISSING_TEX, tex=True)))
            else:
                values.append(_cell_ci(row, c, _MISSING_TEX, tex=True))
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
    *,
    block_submaps: int = DEFAULT_BLOCK_SUBMAPS,
) -> pd.DataFrame:
    """Build the summary (:func:`build_summary`) and write it (each file atomically).

    Writes ``csv_path`` (every column of :func:`summary_table_columns`, full float
    precision), and when given ``md_path`` (:func:`summary_table_markdown`) and ``tex_path``
    (:func:`summary_table_latex`). Returns the summary table.
    """
    df = build_summary(entries, methods, block_submaps=block_submaps)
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
    terrain: str | None = None,
) -> str:
    """One summary column as a Markdown table: a row per method, a column per effective
    overlap (50 % -> 10 %, the paper's order), values times ``scale`` (100 for percent);
    the rows of one terrain (:func:`select_terrain`: by default the pooled ones)."""
    d = select_terrain(df, terrain)
    d = d if split is None else d[d["split"] == split]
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
