"""The benchmark's summary table (protocol section 6): one row per (method, split, terrain,
overlap level), every rate and mean with its 95 % interval.

Inputs per (method, split, level ``r``): the per-pair metrics file
(``results/{survey}/metrics/{method}/{split}/overlap~{r}.parquet``, ``pair_id`` then the
columns of :func:`mbesreg.metrics.evaluate_pair`), the prediction file of the same
(method, split, r), which gives each pair's ``runtime_s`` and ``status``, and the level's
``pairs.parquet``, which gives each pair's ``src_submap`` (the clusters of the intervals)
and ``terrain`` (all joined on ``pair_id``).

Columns of the summary (:func:`summary_table_columns`):

* ``method``, ``split``, ``terrain``, ``overlap`` (the level r), ``effective_overlap``
  (``0.5 r``, the fraction the paper labels its levels by: 0.1 .. 0.5);
* every aggregate of :func:`mbesreg.metrics.summarize` (rates are fractions, lengths in m,
  angles in deg; see there which pairs each one covers: ``recall`` over the successful
  pairs, the authors' number, ``recall_all`` over all pairs, RRE/RTE over the recalled ones);
* ``runtime_s_median``, ``runtime_s_mean``, ``runtime_s_max`` (s): the registration call
  over all pairs of the group; ``n_errors`` (status ``error: ...``) and ``n_timeouts``;
* after each rate and mean (every aggregate but the counts, the median and the maximum
  runtime), ``<column>_ci_low`` and ``<column>_ci_high``: its 95 % interval, a cluster
  bootstrap over blocks of neighbouring source submaps, for a rate never narrower than
  Wilson's (:mod:`mbesreg.metrics.intervals`); NaN where the aggregate is NaN or, for a
  mean, where the group's pairs fall in a single block.

**Terrain.** ``terrain`` is the ``terrain`` column of ``pairs.parquet``; pairs files without
it are one terrain named ``all``. A (split, level) whose pairs hold several terrains gives a
row per terrain and a pooled row, terrain ``all`` (the name is reserved for the pool);
with one terrain there is only its row. The pooled row's bootstrap is stratified by terrain
(each terrain resamples its own blocks: the design fixes how many pairs each contributes).
:func:`select_terrain` picks the pooled rows (or those of the only terrain) for tables and
figures that show one terrain.

Rows are sorted by split (train, val, test, then any other name alphabetically), terrain
(``all`` first, then alphabetically), method in the order given, overlap descending (50 ->
10 % effective overlap, as the paper's figures).

Outputs of :func:`write_summary`: ``summary.csv`` (all columns, full float precision),
``summary.md`` (:func:`summary_table_markdown`) and ``summary.tex``
(:func:`summary_table_latex`, a booktabs tabular), whose cells read ``value [low, high]``.
All three are byte-stable on rerun.
"""

from __future__ import annotations

from .render import (
    MAIN_COLUMNS,
    pivot_markdown,
    summary_table_latex,
    summary_table_markdown,
    write_summary,
)
from .summary import (
    ALL_TERRAINS,
    KEY_COLUMNS,
    RUNTIME_COLUMNS,
    SummaryEntry,
    build_summary,
    pair_clusters,
    read_pairs_keys,
    read_summary,
    select_terrain,
    sort_summary,
    summarize_entry,
    summary_table,
    summary_table_columns,
)

__all__ = [
    "ALL_TERRAINS",
    "KEY_COLUMNS",
    "MAIN_COLUMNS",
    "RUNTIME_COLUMNS",
    "SummaryEntry",
    "build_summary",
    "pair_clusters",
    "pivot_markdown",
    "read_pairs_keys",
    "read_summary",
    "select_terrain",
    "sort_summary",
    "summarize_entry",
    "summary_table",
    "summary_table_columns",
    "summary_table_latex",
    "summary_table_markdown",
    "write_summary",
]
