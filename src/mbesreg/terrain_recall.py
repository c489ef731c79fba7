"""Recall over all levels, per terrain and pooled, with 95 % intervals, from a run's files.

The summary table holds one row per (method, split, terrain, level). Pooling a method's
pairs over the levels needs the pairs themselves: :func:`terrain_recall` reads each
method's per-pair metrics (``<results>/metrics/<method>.parquet``: ``pair_id``,
``success``, ``recalled``, ``terrain``) and the split's pairs tables
(``<results>/pairs/<split>/overlap~<r>/pairs.parquet``: ``src_submap``, ``block``), and
gives, per terrain and over all terrains (``all``), the pairs recalled over all pairs
(a failed pair counts as a miss: the summary's ``recall_all``) with the interval of
:mod:`mbesreg.metrics.intervals`: the exact cluster bootstrap over blocks of neighbouring
source submaps (per survey block; the same block at every level is one cluster, since the
pairs of all levels that start in it share its pings), never narrower than Wilson's; the
pooled rows' bootstrap is stratified by terrain (each terrain resamples its own blocks).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from .metrics.intervals import (
    CONFIDENCE,
    DEFAULT_BLOCK_SUBMAPS,
    cluster_strata,
    exact_rate_bounds,
    pair_blocks,
    wilson_interval,
)

__all__ = ["ALL", "TerrainRecallError", "rate_interval", "terrain_recall"]

#: The label of the rows pooled over every terrain.
ALL = "all"


class TerrainRecallError(ValueError):
    """A file of the run is missing or lacks a column (names the file)."""


def rate_interval(
    hit: np.ndarray,
    clusters: np.ndarray,
    confidence: float = CONFIDENCE,
    strata: np.ndarray | None = None,
) -> tuple[float, float]:
    """95 % interval of ``mean(hit)`` (0/1 per pair): the exact cluster bootstrap over
    ``clusters`` (one id per pair; stratified by ``strata``, a label per pair, when given),
    widened to at least the Wilson interval of the count; with no stratum of two clusters,
    the Wilson interval alone. Raises ValueError when a cluster lies in two strata."""
    hit = np.asarray(hit, dtype=np.int64)
    k, n = int(hit.sum()), len(hit)
    if n == 0:
        return float("nan"), float("nan")
    w_lo, w_hi = wilson_interval(k, n, confidence)
    ids, inverse = np.unique(np.asarray(clusters), return_inverse=True)
    inverse = inverse.ravel()
    cs = cluster_strata(inverse, strata, len(ids))
    if np.bincount(cs).max() < 2:
        return w_lo, w_hi
    xc = np.bincount(inverse, weights=hit, minlength=len(ids))
    dc = np.bincount(inverse, minlength=len(ids))
    q = ((1 - confidence) / 2, (1 + confidence) / 2)
    st = tuple(int(v) for v in cs) if cs.any() else None
    lo, hi = exact_rate_bounds(tuple(int(v) for v in xc), tuple(int(v) for v in dc), q, st)
    return min(lo, w_lo), max(hi, w_hi)


def _read(path: Path, columns: Sequence[str]) -> pd.DataFrame:
    if not path.is_file():
        raise TerrainRecallError(f"{path}: no such file")
    df = pd.read_parquet(path)
    lacking = [c for c in columns if c not in df.columns]
    if lacking:
        raise TerrainRecallError(f"{path}: columns missing: {', '.join(lacking)}")
    return df


def _pairs(results: Path, split: str) -> pd.DataFrame:
    files = sorted((results / "pairs" / split).glob("overlap~*/pairs.parquet"))
    if not files:
        raise TerrainRecallError(f"{results / 'pairs' / split}: no pairs tables here")
    need = ("pair_id", "src_submap")
    tables = [_read(f, need) for f in files]
    out = pd.concat(
        [t.reindex(columns=["pair_id", "src_submap", "block"]) for t in tables],
        ignore_index=True,
    )
    out["block"] = out["block"].fillna(split)
    return out


def terrain_recall(
    results: str | Path,
    methods: Sequence[str],
    *,
    split: str = "test",
    block_submaps: int = DEFAULT_BLOCK_SUBMAPS,
) -> pd.DataFrame:
    """One row per (method, terrain): ``method``, ``terrain`` (each terrain of the split in
    the order of the first method's metrics, then :data:`ALL`), ``n_pairs``,
    ``n_recalled``, ``recall_all``, ``recall_all_ci_low``, ``recall_all_ci_high``.

    Raises:
        TerrainRecallError: a metrics or pairs file missing or lacking a column, or a
            metrics pair of the split that no pairs table holds.
    """
    results = Path(results)
    pairs = _pairs(results, split).set_index("pair_id")
    rows = []
    for method in methods:
        path = results / "metrics" / f"{method}.parquet"
        m = _read(path, ("pair_id", "split", "success", "recalled", "terrain"))
        m = m[m["split"] == split]
        unknown = m.loc[~m["pair_id"].isin(pairs.index), "pair_id"]
        if len(unknown):
            raise TerrainRecallError(
                f"{path}: pair {unknown.iloc[0]} is in no pairs table of split {split}"
            )
        src = pairs.loc[m["pair_id"], "src_submap"].to_numpy()
        block = pairs.loc[m["pair_id"], "block"].astype(str).to_numpy()
        hit = (m["success"].to_numpy(bool) & m["recalled"].to_numpy(bool)).astype(np.int64)
        clusters = pair_blocks(src, block_submaps, group=block)
        terrain = m["terrain"].astype(str).to_numpy()
        for t in [*dict.fromkeys(terrain), ALL]:
            sel = np.ones(len(m), bool) if t == ALL else terrain == t
            strata = terrain if t == ALL and len(set(terrain)) > 1 else None
            lo, hi = rate_interval(hit[sel], clusters[sel], strata=strata)
            n, k = int(sel.sum()), int(hit[sel].sum())
            rows.append(
                {"method": method, "terrain": t, "n_pairs": n, "n_recalled": k,
                 "recall_all": k / n if n else np.nan, "recall_all_ci_low": lo,
                 "recall_all_ci_high": hi}
            )  # fmt: skip
    return pd.DataFrame(rows)
