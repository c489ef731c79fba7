"""The summary table's rows: one per (method, split, terrain, overlap level), every rate
and mean with its 95 % interval (the inputs, columns and row order: :mod:`mbesreg.tables`)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..cube import SPLIT_NAMES
from ..metrics import summarize, summary_columns
from ..metrics.intervals import (
    DEFAULT_BLOCK_SUBMAPS,
    DEFAULT_RESAMPLES,
    DEFAULT_SEED,
    cluster_resamples,
    interval_columns,
    pair_blocks,
    summary_intervals,
)

#: Identifying columns of a summary row.
KEY_COLUMNS: tuple[str, ...] = ("method", "split", "terrain", "overlap", "effective_overlap")
#: The terrain of pooled rows, and of pairs without a ``terrain`` column.
ALL_TERRAINS = "all"
#: Columns taken from the prediction files.
RUNTIME_COLUMNS: tuple[str, ...] = (
    "runtime_s_median",
    "runtime_s_mean",
    "runtime_s_max",
    "n_errors",
    "n_timeouts",
)


@dataclass(frozen=True)
class SummaryEntry:
    """One (method, split, overlap level) of the benchmark and its input files.

    Without ``pairs_path`` every pair is its own cluster and the terrain is that of the
    metrics' ``terrain`` column, else ``all``.
    """

    method: str
    split: str
    overlap: float
    metrics_path: str | Path
    predictions_path: str | Path
    pairs_path: str | Path | None = None


def summary_table_columns() -> list[str]:
    """Column order of the summary table: keys, then each aggregate (followed by its
    ``_ci_low`` and ``_ci_high`` where it has an interval), then the runtimes."""
    with_ci = set(interval_columns())
    out = list(KEY_COLUMNS)
    for c in [*summary_columns(), *RUNTIME_COLUMNS]:
        out += [c, f"{c}_ci_low", f"{c}_ci_high"] if c in with_ci else [c]
    return out


def _check_same_pairs(metrics_df: pd.DataFrame, predictions_df: pd.DataFrame) -> None:
    """ValueError unless both tables hold the same pair ids, each once."""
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


def summarize_entry(
    metrics_df: pd.DataFrame,
    predictions_df: pd.DataFrame,
    clusters: np.ndarray | None = None,
    *,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
    strata: np.ndarray | None = None,
    _resamples_cache: dict | None = None,
) -> dict:
    """Aggregates of one (method, split, level): :func:`mbesreg.metrics.summarize`, runtimes
    and intervals.

    Args:
        metrics_df: per-pair metrics rows (``pair_id`` and the columns of
            :func:`mbesreg.metrics.evaluate_pair`).
        predictions_df: the prediction rows of the same pairs (``pair_id``, ``runtime_s`` in
            seconds, ``status``; other columns are ignored).
        clusters: the bootstrap cluster of each row of ``metrics_df`` (:func:`pair_clusters`);
            None: every pair its own.
        resamples, seed: of :func:`mbesreg.metrics.intervals.summary_intervals`.
        strata: a stratum label per row (the terrain of a pooled row) for the stratified
            bootstrap; None: one stratum.

    Returns:
        dict keyed by :func:`mbesreg.metrics.summary_columns` then :data:`RUNTIME_COLUMNS`,
        then the intervals (``<column>_ci_low``, ``<column>_ci_high``); runtimes in seconds
        over all pairs of the group (NaN for an empty group).

    Raises:
        ValueError: when the two tables do not hold the same pair ids, or a pair id repeats.
    """
    _check_same_pairs(metrics_df, predictions_df)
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
    ids = np.arange(len(metrics_df)) if clusters is None else np.asarray(clusters)
    weights = None
    if len(ids):
        codes = None if strata is None else pd.factorize(np.asarray(strata))[0]
        key = (ids.tobytes(), None if codes is None else codes.tobytes())
        cache = {} if _resamples_cache is None else _resamples_cache
        if key not in cache:
            cache[key] = cluster_resamples(ids, resamples, seed, codes)
        weights = cache[key]
    out.update(
        summary_intervals(metrics_df, ids, rt, resamples=resamples, seed=seed, weights=weights)
    )
    return out


def read_pairs_keys(path: str | Path) -> pd.DataFrame:
    """``pair_id``, ``src_submap``, ``terrain`` (``all`` where the file has none) and, where
    the file has it, ``block`` (the survey line) of a ``pairs.parquet``."""
    import pyarrow.parquet as pq

    names = pq.read_schema(path).names
    missing = [c for c in ("pair_id", "src_submap") if c not in names]
    if missing:
        raise ValueError(f"{path}: no column(s) {missing}")
    cols = ["pair_id", "src_submap", *(c for c in ("terrain", "block") if c in names)]
    df = pd.read_parquet(path, columns=cols)
    if "terrain" not in df.columns:
        df["terrain"] = ALL_TERRAINS
    df["terrain"] = df["terrain"].astype(str)
    return df


def pair_clusters(
    metrics_df: pd.DataFrame,
    pairs_df: pd.DataFrame | None,
    block_submaps: int = DEFAULT_BLOCK_SUBMAPS,
) -> tuple[np.ndarray, np.ndarray]:
    """``(terrain, cluster)`` of each row of ``metrics_df``: from ``pairs_df`` (``pair_id``,
    ``src_submap``, ``terrain`` (optional: ``all``) and ``block`` (optional), as
    :func:`read_pairs_keys` reads them) joined on ``pair_id``; the cluster is
    :func:`mbesreg.metrics.intervals.pair_blocks` over all rows, per terrain and block.

    Without ``pairs_df``: the metrics' own ``terrain`` column (else ``all``) and one cluster
    per pair. Raises ValueError for a metrics pair that ``pairs_df`` does not hold.
    """
    n = len(metrics_df)
    if pairs_df is None:
        terrain = (
            metrics_df["terrain"].astype(str).to_numpy()
            if "terrain" in metrics_df.columns
            else np.full(n, ALL_TERRAINS, dtype=object)
        )
        return terrain, np.arange(n, dtype=np.int64)
    ids = metrics_df["pair_id"]
    pos = pd.Index(pairs_df["pair_id"]).get_indexer(ids)
    if (pos < 0).any():
        raise ValueError(f"pairs not in the pairs file: {list(ids[pos < 0])[:3]}")
    terrain = (
        pairs_df["terrain"].astype(str).to_numpy()[pos]
        if "terrain" in pairs_df.columns
        else np.full(n, ALL_TERRAINS, dtype=object)
    )
    src = pairs_df["src_submap"].to_numpy()[pos]
    group = terrain
    if "block" in pairs_df.columns:  # the survey line: its ids follow the previous line's
        lines = pairs_df["block"].astype(str).to_numpy()[pos]
        group = np.array([f"{t}\x00{b}" for t, b in zip(terrain, lines, strict=True)])
    return terrain, pair_blocks(src, block_submaps, group)


def _split_rank(split: str) -> tuple[int, str]:
    return (SPLIT_NAMES.index(split), "") if split in SPLIT_NAMES else (len(SPLIT_NAMES), split)


def sort_summary(df: pd.DataFrame, methods: Sequence[str] | None = None) -> pd.DataFrame:
    """Rows sorted by split, terrain (``all`` first), method (in ``methods`` order, else
    first appearance), overlap descending.

    Methods missing from ``methods`` follow in order of first appearance; a table without a
    ``terrain`` column sorts as one terrain.
    """
    order = list(dict.fromkeys([*(methods or []), *df["method"]]))
    rank_m = {m: k for k, m in enumerate(order)}
    terrain = df["terrain"] if "terrain" in df.columns else [ALL_TERRAINS] * len(df)
    keys = list(
        zip(
            [_split_rank(s) for s in df["split"]],
            [_terrain_rank(str(t)) for t in terrain],
            [rank_m[m] for m in df["method"]],
            -np.asarray(df["overlap"], dtype=np.float64),
            strict=True,
        )
    )
    order_rows = sorted(range(len(df)), key=keys.__getitem__)
    return df.iloc[order_rows].reset_index(drop=True)


def select_terrain(df: pd.DataFrame, terrain: str | None = None) -> pd.DataFrame:
    """The rows of one terrain of a summary (or comparisons) table.

    ``terrain`` None: the pooled rows (``all``) where there are some, else those of the
    only terrain; a table without a ``terrain`` column is returned as it is. Raises
    ValueError for a terrain the table does not hold, or when None cannot choose.
    """
    if "terrain" not in df.columns:
        return df
    names = list(dict.fromkeys(df["terrain"].astype(str)))
    if terrain is None:
        if ALL_TERRAINS in names or not names:
            terrain = ALL_TERRAINS
        elif len(names) == 1:
            terrain = names[0]
        else:
            raise ValueError(f"the table holds several terrains {names} and no pooled rows")
    elif terrain not in names:
        raise ValueError(f"terrain {terrain!r} is not in the table (it has {names})")
    return df[df["terrain"].astype(str) == terrain]


def _terrain_rank(terrain: str) -> tuple[int, str]:
    return (0, "") if terrain == ALL_TERRAINS else (1, terrain)


def summary_table(
    groups: Iterable[tuple],
    methods: Sequence[str] | None = None,
    *,
    block_submaps: int = DEFAULT_BLOCK_SUBMAPS,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> pd.DataFrame:
    """The summary table from in-memory tables (pure; :func:`build_summary` reads the files).

    Args:
        groups: ``(method, split, overlap, metrics_df, predictions_df[, pairs_df])`` per
            group; ``pairs_df`` (``pair_id``, ``src_submap``, ``terrain``:
            :func:`read_pairs_keys`) gives the clusters and terrains (:func:`pair_clusters`).
        methods: method order of the rows (default: order of first appearance).
        block_submaps: source submaps per bootstrap block.
        resamples, seed: of the intervals (:mod:`mbesreg.metrics.intervals`).

    Returns:
        One row per group and terrain (and a pooled ``all`` row per group of several
        terrains), columns :func:`summary_table_columns`, sorted by :func:`sort_summary`.

    Raises:
        ValueError: on a repeated (method, split, overlap), mismatched pair ids, or a
            metrics pair missing from the pairs table.
    """
    rows = []
    seen = set()
    cache: dict = {}
    for method, split, overlap, metrics_df, predictions_df, *rest in groups:
        pairs_df = rest[0] if rest else None
        r = round(float(overlap), 1)
        key = (str(method), str(split), r)
        if key in seen:
            raise ValueError(f"(method, split, overlap) {key} given twice")
        seen.add(key)
        try:
            _check_same_pairs(metrics_df, predictions_df)
            terrain, clusters = pair_clusters(metrics_df, pairs_df, block_submaps)
            names = sorted(set(terrain), key=_terrain_rank)
            subsets = [(t, terrain == t) for t in names]
            if len(names) > 1:
                subsets.insert(0, (ALL_TERRAINS, np.ones(len(terrain), dtype=bool)))
            for t, sel in subsets:
                whole = bool(sel.all())
                agg = summarize_entry(
                    metrics_df if whole else metrics_df[sel].reset_index(drop=True),
                    predictions_df
                    if whole
                    else predictions_df[predictions_df["pair_id"].isin(metrics_df["pair_id"][sel])],
                    clusters[sel],
                    resamples=resamples,
                    seed=seed,
                    strata=terrain if t == ALL_TERRAINS and len(names) > 1 else None,
                    _resamples_cache=cache,
                )
                rows.append(
                    {
                        "method": key[0],
                        "split": key[1],
                        "terrain": t,
                        "overlap": r,
                        "effective_overlap": round(0.5 * r, 2),
                        **agg,
                    }
                )
        except ValueError as e:
            raise ValueError(f"{key}: {e}") from e
    df = pd.DataFrame(rows, columns=summary_table_columns())
    for c in ("n_pairs", "n_success", "n_recalled", "n_errors", "n_timeouts"):
        df[c] = df[c].astype(np.int64)
    return sort_summary(df, methods)


def _as_entry(e) -> SummaryEntry:
    return e if isinstance(e, SummaryEntry) else SummaryEntry(*e)


def build_summary(
    entries: Iterable[SummaryEntry | tuple],
    methods: Sequence[str] | None = None,
    *,
    block_submaps: int = DEFAULT_BLOCK_SUBMAPS,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> pd.DataFrame:
    """The summary table of the given (method, split, overlap, metrics, predictions[, pairs])
    files.

    ``entries`` are :class:`SummaryEntry` objects or tuples in that field order. Reads each
    metrics and prediction parquet file (only ``pair_id``, ``runtime_s`` and ``status`` of the
    latter) and each pairs file once (:func:`read_pairs_keys`), and calls
    :func:`summary_table` with the other arguments.

    Raises:
        ValueError: naming the file, for a metrics file with a pair its pairs file does not
            hold (and as :func:`summary_table`).
    """
    groups = []
    pairs: dict[str, pd.DataFrame] = {}
    for e in map(_as_entry, entries):
        metrics_df = pd.read_parquet(e.metrics_path)
        pred_df = pd.read_parquet(e.predictions_path, columns=["pair_id", "runtime_s", "status"])
        group = (e.method, e.split, e.overlap, metrics_df, pred_df)
        if e.pairs_path is not None:
            path = str(e.pairs_path)
            if path not in pairs:
                pairs[path] = read_pairs_keys(path)
            unknown = ~metrics_df["pair_id"].isin(pairs[path]["pair_id"])
            if unknown.any():
                raise ValueError(
                    f"{e.metrics_path}: pair(s) {list(metrics_df['pair_id'][unknown])[:3]} "
                    f"are not in {path}"
                )
            group = (*group, pairs[path])
        groups.append(group)
    return summary_table(
        groups, methods, block_submaps=block_submaps, resamples=resamples, seed=seed
    )


def read_summary(path: str | Path) -> pd.DataFrame:
    """Read a ``summary.csv`` written by :func:`write_summary`.

    ``method``, ``split`` and ``terrain`` stay strings (a method named ``null`` is not a
    missing value); empty numeric cells are NaN.
    """
    header = pd.read_csv(path, nrows=0).columns
    text = [c for c in ("method", "split", "terrain") if c in header]
    return pd.read_csv(
        path,
        dtype=dict.fromkeys(text, str),
        keep_default_na=False,
        na_values={c: ["", "NaN", "nan"] for c in header if c not in text},
    )
