"""Paired tests between methods on the same pairs: ``tables/comparisons.csv``.

Every method of a (split, level) is run on the same pairs, so two methods are compared pair
by pair (joined on ``pair_id``), for every level and pooled over the levels, per terrain and
(when the pairs hold several terrains) pooled over terrains (``terrain`` ``all``):

* ``metric`` ``recall``: the **exact McNemar test**. A pair counts as recalled when the
  prediction succeeded and is within 5 deg / 10 m (a failure is a miss, as in
  ``recall_all``); ``a_only`` / ``b_only`` are the pairs recalled by one method and not the
  other, and ``p_value`` is the two-sided binomial test of ``a_only`` successes in
  ``a_only + b_only`` trials at 0.5 (``scipy.stats.binomtest``); 1 without discordant pairs.
* ``metric`` ``rte`` / ``rre``: the **Wilcoxon signed-rank test** (``scipy.stats.wilcoxon``,
  two-sided, zero differences dropped) of the RTE (m) / RRE (deg) over the pairs recalled
  by both; ``n_pairs`` is then the number of those pairs, ``a_only`` / ``b_only`` the pairs
  where a's / b's error is the smaller; ``p_value`` 1 without a nonzero difference. The
  direction is that of the larger signed-rank sum: ``a better`` means a's errors are
  smaller.

``p_adjusted``: Holm's step-down adjustment (:func:`holm`) over a **family** of rows: by
default every row of the table with the same ``metric``, i.e. every level, the pooled
levels, every terrain and every pair of methods at once, so the verdicts of one metric
hold together at a family-wise error of 5 %. Holm is valid under any dependence between the
tests (the pooled rows repeat the per-level pairs). ``verdict``: ``a better`` / ``b better``
where ``p_adjusted < 0.05``, else ``no detectable difference``.

The pooled-over-levels rows have ``effective_overlap`` NaN (an empty cell in the CSV): the
column stays numeric. They treat each (level, pair) as one unit, although the pairs of
different levels share submaps and perturbations, so their p-values are optimistic; the
per-level rows carry no such caveat beyond the shared submaps of neighbouring pairs.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from ._atomic import atomic_file

__all__ = [
    "ALPHA",
    "COMPARISON_COLUMNS",
    "COMPARISON_METRICS",
    "VERDICTS",
    "build_comparisons",
    "comparison_table",
    "holm",
    "mcnemar_exact",
    "read_comparisons",
    "wilcoxon_paired",
    "write_comparisons",
]

#: Columns of ``comparisons.csv``.
COMPARISON_COLUMNS: tuple[str, ...] = (
    "split",
    "terrain",
    "effective_overlap",
    "metric",
    "method_a",
    "method_b",
    "n_pairs",
    "a_only",
    "b_only",
    "p_value",
    "p_adjusted",
    "verdict",
)
#: The compared metrics, in table order, and the per-pair error column of each error metric.
COMPARISON_METRICS: tuple[str, ...] = ("recall", "rte", "rre")
_ERROR_COLUMN = {"rte": "rte_m", "rre": "rre_deg"}
#: The verdicts: a significantly better, b significantly better, neither.
VERDICTS: tuple[str, ...] = ("a better", "b better", "no detectable difference")
#: Family-wise error rate of the verdicts.
ALPHA = 0.05
_ALL = "all"


@lru_cache(maxsize=65536)
def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value: ``binomtest(a_only, a_only + b_only, 0.5)``; 1 if
    there is no discordant pair."""
    from scipy.stats import binomtest

    n = int(a_only) + int(b_only)
    return 1.0 if n == 0 else float(binomtest(int(a_only), n, 0.5).pvalue)


def _signed_rank_tests(diffs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided Wilcoxon signed-rank p-value and direction of each vector of nonzero
    differences ``a - b`` (1 and 0 for an empty one).

    ``scipy.stats.wilcoxon`` runs once per batch of vectors of the same length and with or
    without tied magnitudes (so its choice between the exact and the normal distribution is
    the one it makes for each vector alone). The direction is +1 where the ranks of the
    negative differences (a smaller) outweigh those of the positive ones, -1 the other way.
    """
    from scipy.stats import rankdata, wilcoxon

    p = np.ones(len(diffs))
    direction = np.zeros(len(diffs), dtype=np.int64)
    batches: dict[tuple[int, bool], list[int]] = {}
    for k, d in enumerate(diffs):
        if len(d):
            tied = len(np.unique(np.abs(d))) < len(d)
            batches.setdefault((len(d), tied), []).append(k)
    for idx in batches.values():
        d = np.stack([diffs[k] for k in idx])
        ranks = rankdata(np.abs(d), axis=1)
        r_a = np.where(d < 0, ranks, 0.0).sum(axis=1)
        r_b = np.where(d > 0, ranks, 0.0).sum(axis=1)
        direction[idx] = np.sign(r_a - r_b).astype(np.int64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # scipy's small-sample notes
            res = wilcoxon(d, zero_method="wilcox", alternative="two-sided", axis=1)
        pv = np.atleast_1d(np.asarray(res.pvalue, dtype=np.float64))
        p[idx] = np.where(np.isfinite(pv), pv, 1.0)
    return p, direction


def wilcoxon_paired(err_a: np.ndarray, err_b: np.ndarray) -> tuple[int, int, float, int]:
    """Wilcoxon signed-rank test of two methods' errors on the same pairs.

    Returns ``(a_smaller, b_smaller, p_value, direction)``: the pairs where a's (b's) error
    is the smaller, the two-sided p-value (``scipy.stats.wilcoxon``, zero differences
    dropped; 1 without a nonzero difference) and ``direction`` +1 when the signed ranks
    favour a (smaller errors), -1 when they favour b, 0 on a tie.
    """
    d = np.asarray(err_a, dtype=np.float64) - np.asarray(err_b, dtype=np.float64)
    d = d[np.isfinite(d)]
    p, direction = _signed_rank_tests([d[d != 0]])
    return int((d < 0).sum()), int((d > 0).sum()), float(p[0]), int(direction[0])


def holm(p_values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error control under any dependence).

    With the m p-values sorted ascending, ``p_adj(k) = max_{j <= k} min(1, (m - j) p(j))``
    (j counted from 0), returned in the input order.
    """
    p = np.asarray(p_values, dtype=np.float64)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adjusted
    return out


def _verdict(p_adjusted: float, direction: int, alpha: float) -> str:
    if p_adjusted < alpha and direction > 0:
        return VERDICTS[0]
    if p_adjusted < alpha and direction < 0:
        return VERDICTS[1]
    return VERDICTS[2]


def _compare(units: pd.DataFrame, methods: Sequence[str], key: dict) -> list[dict]:
    """Rows of every metric and method pair over ``units`` (one row per method and unit)."""
    hit = units.pivot(index="unit", columns="method", values="hit")
    present = [m for m in methods if m in hit.columns]
    h = hit[present].to_numpy(dtype=np.float64)  # NaN: the method has no row for the unit
    valid = ~np.isnan(h)
    hb = np.nan_to_num(h).astype(bool)
    pairs = [(i, j) for i in range(len(present)) for j in range(i + 1, len(present))]
    rows = []

    def row(metric, i, j, n, a_only, b_only, p, direction):
        rows.append({**key, "metric": metric, "method_a": present[i], "method_b": present[j],
                     "n_pairs": n, "a_only": a_only, "b_only": b_only, "p_value": p,
                     "_direction": direction})  # fmt: skip

    for i, j in pairs:
        both = valid[:, i] & valid[:, j]
        a_only = int((hb[:, i] & ~hb[:, j] & both).sum())
        b_only = int((hb[:, j] & ~hb[:, i] & both).sum())
        row("recall", i, j, int(both.sum()), a_only, b_only, mcnemar_exact(a_only, b_only),
            int(np.sign(a_only - b_only)))  # fmt: skip
    for metric in COMPARISON_METRICS[1:]:
        err = units.pivot(index="unit", columns="method", values=_ERROR_COLUMN[metric])
        e = err[present].to_numpy(dtype=np.float64)
        diffs, counts = [], []
        for i, j in pairs:
            sel = valid[:, i] & valid[:, j] & hb[:, i] & hb[:, j]
            d = e[sel, i] - e[sel, j]
            d = d[np.isfinite(d)]
            diffs.append(d[d != 0])
            counts.append((int(sel.sum()), int((d < 0).sum()), int((d > 0).sum())))
        p, direction = _signed_rank_tests(diffs)
        for k, (i, j) in enumerate(pairs):
            row(metric, i, j, *counts[k], float(p[k]), int(direction[k]))
    return rows


def comparison_table(
    per_pair: pd.DataFrame,
    methods: Sequence[str] | None = None,
    *,
    alpha: float = ALPHA,
    family: Sequence[str] = ("metric",),
) -> pd.DataFrame:
    """The paired comparisons of every pair of methods (see the module docstring).

    Args:
        per_pair: one row per (method, pair): ``method``, ``split``, ``overlap``,
            ``pair_id``, ``success``, ``recalled``, ``rte_m``, ``rre_deg`` and ``terrain``
            (optional: one terrain ``all``).
        methods: order of the methods (``method_a`` comes before ``method_b``); default:
            order of first appearance.
        alpha: family-wise error of the verdicts.
        family: the columns whose equal values make one Holm family (default: ``metric``).

    Returns:
        columns :data:`COMPARISON_COLUMNS`, rows by split, terrain (``all`` first), metric,
        level (50 -> 10 %, then pooled), method pair.
    """
    df = per_pair.copy()
    if "terrain" not in df.columns:
        df["terrain"] = _ALL
    df["terrain"] = df["terrain"].astype(str)
    df["hit"] = df["success"].astype(bool) & df["recalled"].astype(bool)
    order = list(dict.fromkeys([*(methods or []), *df["method"]]))
    from .cube import SPLIT_NAMES

    splits = sorted(
        dict.fromkeys(df["split"]),
        key=lambda s: (SPLIT_NAMES.index(s), "") if s in SPLIT_NAMES else (9, s),
    )
    rows: list[dict] = []
    for split in splits:
        d_split = df[df["split"] == split]
        terrains = sorted(set(d_split["terrain"]), key=lambda t: (t != _ALL, t))
        subsets = [(t, d_split[d_split["terrain"] == t]) for t in terrains]
        if len(terrains) > 1:
            subsets.insert(0, (_ALL, d_split))
        for terrain, d in subsets:
            levels = sorted(set(np.round(d["overlap"].astype(float), 1)), reverse=True)
            d = d.assign(unit=d["overlap"].map(lambda r: f"{float(r):.1f}") + "/" + d["pair_id"])
            parts = [(round(0.5 * r, 2), d[np.round(d["overlap"].astype(float), 1) == r])
                     for r in levels]  # fmt: skip
            parts.append((math.nan, d))
            for eff, units in parts:
                key = {"split": split, "terrain": terrain, "effective_overlap": eff}
                rows += _compare(units, order, key)
    out = pd.DataFrame(rows, columns=[*COMPARISON_COLUMNS[:-2], "_direction"])
    if out.empty:
        return pd.DataFrame(columns=list(COMPARISON_COLUMNS))
    out = _sort_rows(out, splits)
    out["p_adjusted"] = np.nan
    codes = out.groupby(list(family), sort=False).ngroup().to_numpy()
    for code in np.unique(codes):
        sel = codes == code
        out.loc[sel, "p_adjusted"] = holm(out.loc[sel, "p_value"].to_numpy())
    out["verdict"] = [
        _verdict(p, d, alpha) for p, d in zip(out["p_adjusted"], out["_direction"], strict=True)
    ]
    for c in ("n_pairs", "a_only", "b_only"):
        out[c] = out[c].astype(np.int64)
    return out[list(COMPARISON_COLUMNS)]


def _sort_rows(out: pd.DataFrame, splits: list[str]) -> pd.DataFrame:
    """Stable order: split, terrain (``all`` first), metric, level descending then pooled."""
    rank = pd.DataFrame(
        {
            "s": out["split"].map({s: k for k, s in enumerate(splits)}),
            "t": (out["terrain"] != _ALL).astype(int),
            "tn": out["terrain"],
            "m": out["metric"].map({m: k for k, m in enumerate(COMPARISON_METRICS)}),
            "o": -out["effective_overlap"].fillna(-1.0),
        }
    )
    idx = rank.sort_values(["s", "t", "tn", "m", "o"], kind="stable").index
    return out.loc[idx].reset_index(drop=True)


def build_comparisons(
    entries: Iterable[Sequence], methods: Sequence[str] | None = None
) -> pd.DataFrame:
    """:func:`comparison_table` of metrics files.

    ``entries``: ``(method, split, overlap, metrics_path, predictions_path[, pairs_path])``
    (:class:`mbesreg.tables.SummaryEntry` fields; the predictions are not read); the
    ``terrain`` of each pair comes from its pairs file (none: ``all``). Raises ValueError
    naming the metrics file when one of its pairs is not in its pairs file.
    """
    from .tables import SummaryEntry, read_pairs_keys

    frames = []
    pairs: dict[str, pd.DataFrame] = {}
    cols = ["pair_id", "success", "recalled", "rte_m", "rre_deg"]
    for e in entries:
        e = e if isinstance(e, SummaryEntry) else SummaryEntry(*e)
        m = pd.read_parquet(e.metrics_path, columns=cols)
        terrain = "all"
        if e.pairs_path is not None:
            path = str(e.pairs_path)
            if path not in pairs:
                pairs[path] = read_pairs_keys(path).set_index("pair_id")["terrain"]
            unknown = ~m["pair_id"].isin(pairs[path].index)
            if unknown.any():
                raise ValueError(
                    f"{e.metrics_path}: pair(s) {list(m['pair_id'][unknown])[:3]} are not in {path}"
                )
            terrain = pairs[path].loc[list(m["pair_id"])].to_numpy()
        frames.append(
            m.assign(method=e.method, split=e.split, overlap=float(e.overlap), terrain=terrain)
        )
    if not frames:
        return pd.DataFrame(columns=list(COMPARISON_COLUMNS))
    return comparison_table(pd.concat(frames, ignore_index=True), methods)


def write_comparisons(
    entries: Iterable[Sequence], csv_path: str | Path, methods: Sequence[str] | None = None
) -> pd.DataFrame:
    """:func:`build_comparisons`, written to ``csv_path`` (atomically, full precision)."""
    df = build_comparisons(entries, methods)
    with atomic_file(csv_path) as tmp:
        Path(tmp).write_text(df.to_csv(index=False, lineterminator="\n"), encoding="utf-8")
    return df


def read_comparisons(path: str | Path) -> pd.DataFrame:
    """Read a ``comparisons.csv``: text columns stay strings, ``effective_overlap`` NaN on the
    pooled rows."""
    text = ["split", "terrain", "metric", "method_a", "method_b", "verdict"]
    return pd.read_csv(
        path,
        dtype=dict.fromkeys(text, str),
        keep_default_na=False,
        na_values={c: ["", "NaN", "nan"] for c in COMPARISON_COLUMNS if c not in text},
    )
