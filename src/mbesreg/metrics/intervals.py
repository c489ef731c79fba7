"""95 % intervals of the summary's aggregates: a cluster bootstrap with a Wilson floor.

Every rate and mean of :func:`mbesreg.metrics.summarize` (and the mean runtime) is a ratio
of two sums over the pairs of its group, ``sum(x) / sum(d)`` (:func:`ratio_terms`): a mean
over the successful pairs has ``x = value`` and ``d = 1`` on the successful pairs and 0
elsewhere; a rate has a 0/1 ``x``; a root-mean-square is the square root of such a mean of
squares; the predicted overlap ratio is ``sum(hit_by_both) / sum(hit_by_one)`` over the
successful pairs. A resample of the clusters is a count per cluster, so the resampled
statistics of every aggregate are two matrix products over the clusters' sums.

**Clusters.** The pairs of one level are not independent: pair i is (submap i, submap
i + k), so pairs i and i + k share a submap, and consecutive submaps share most of their
pings (a submap is ``pings_per_submap`` pings, a new one starts every ``ping_step``). A
pair's source submap alone identifies the pair within a level, so resampling source
submaps would be resampling pairs. Instead the resampled unit is a **block of neighbouring
source submaps** (:func:`pair_blocks`): ``(src_submap - first src_submap) //
block_submaps`` per terrain and survey line (a block never spans two), with ``block_submaps =
ceil(pings_per_submap / ping_step)`` (5 by default): the source submaps of one block share
pings with each other, those of non-adjacent blocks share none, so what is most correlated
is drawn together (the block bootstrap's argument: blocks about as long as the dependence).
Through its reference submap a pair reaches up to 4 submaps further, so some dependence
crosses into the next block; treating the blocks as independent is an approximation that
errs on the narrow side, one reason for the Wilson floor below. A resample draws as many
blocks as there are, uniformly with replacement.

**Strata.** An aggregate pooled over several seafloors (the summary's ``all`` rows, the
pooled recall over all levels) comes from a fixed design: each seafloor contributes the
pairs its blocks were cut for, and a resample of the whole pool would let one seafloor's
share of the pairs vary, adding variance the design does not have. There the bootstrap is
**stratified**: each stratum (a terrain) draws as many of its own blocks as it has, with
replacement, independently of the others (``strata`` of :func:`cluster_resamples`,
:func:`exact_rate_bounds`, :func:`summary_intervals`). A stratum of one block is then
drawn whole every time and adds no spread.

**Bootstrap distribution.** For a rate the cluster sums are small integers and the exact
bootstrap distribution is computed (:func:`exact_rate_bounds`, a convolution): no
resampling noise, no seed. For a mean it is the exact list of all resamples with their
probabilities where there are at most :data:`DEFAULT_RESAMPLES` of them (up to 7
clusters; with strata, the product of each stratum's count), else
:data:`DEFAULT_RESAMPLES` random resamples with the fixed seed :data:`DEFAULT_SEED`
(:func:`cluster_resamples`; the methods of one level share them).

**Interval.** The 2.5 and 97.5 % points of the bootstrap distribution, the percentile
interval, read as mid-quantiles (:func:`mid_quantiles`: a statistic with few possible
values does not jump a whole step between resamplings). Resamples whose subset is empty
(e.g. no recalled pair drawn) are left out: the interval is conditional on the aggregate
existing. Where the pairs an aggregate averages over lie in fewer than two blocks there is
nothing to resample and the bootstrap gives no interval (NaN; e.g. the RTE of a single
recalled pair). A **rate**'s interval is never narrower than the Wilson score interval of
the same count (``scipy.stats.binomtest`` ``proportion_ci(method="wilson")``): its bounds
are the smaller of the two lows and the larger of the two highs. The percentile bootstrap
is too narrow with few clusters (with all pairs recalled it collapses to [1, 1]); the
Wilson interval is too narrow when the pairs are correlated; the union covers both. An
aggregate that is NaN (no pair to average over, or a NaN in a counted pair) has NaN bounds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations_with_replacement
from math import comb

import numpy as np
import pandas as pd

from mbesreg.metrics.aggregate import (
    RECALL_RRE_THRESHOLDS_DEG,
    RECALL_RTE_THRESHOLDS_M,
    summary_columns,
)
from mbesreg.metrics.features import feature_sweep_columns

__all__ = [
    "CONFIDENCE",
    "DEFAULT_BLOCK_SUBMAPS",
    "DEFAULT_RESAMPLES",
    "DEFAULT_SEED",
    "Resamples",
    "cluster_resamples",
    "cluster_strata",
    "exact_rate_bounds",
    "interval_columns",
    "mid_quantiles",
    "pair_blocks",
    "ratio_terms",
    "summary_intervals",
    "wilson_interval",
]

#: Coverage of every interval.
CONFIDENCE = 0.95
#: Random resamples of a mean's bootstrap distribution (rates use the exact one). Measured
#: by ``benchmarks/bench_intervals.py`` (54 synthetic groups of 6 to 400 pairs in blocks of
#: 5, two seeds): with 4000 the bounds of a mean of fractions (IR, predicted overlap) differ
#: by at most 0.0047 and those of any other mean by at most 8 % of the interval's width
#: (1000: 0.0095 and 15 %; 10000: 0.0044 and 5 %); rates' bounds do not depend on the seed.
DEFAULT_RESAMPLES = 4000
#: Seed of the resampling (the same for every group).
DEFAULT_SEED = 0
#: Source submaps per block: ``ceil(pings_per_submap / ping_step)`` with the defaults 100, 20.
DEFAULT_BLOCK_SUBMAPS = 5

#: Feature aggregates (NaN in the summary when no pair of the group has correspondences).
_FEATURE = frozenset(["fmr", "ir", *feature_sweep_columns()])
#: Aggregates of :func:`mbesreg.metrics.summarize` that are counts (no interval).
_COUNTS = ("n_pairs", "n_success", "n_recalled")


def interval_columns(runtime: bool = True) -> list[str]:
    """The aggregates that get an interval, in summary order (``runtime_s_mean`` last)."""
    cols = [c for c in summary_columns() if c not in _COUNTS]
    return [*cols, "runtime_s_mean"] if runtime else cols


def _is_rate(name: str) -> bool:
    return name in ("success_rate", "recall", "recall_all") or name.startswith(
        ("fmr", "recall_rte", "recall_rre")
    )


def ratio_terms(
    metrics_df: pd.DataFrame, runtime_s: Sequence[float] | np.ndarray | None = None
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every aggregate with an interval as ``g(sum(x) / sum(d))`` over the pairs.

    Args:
        metrics_df: one group's per-pair metrics (columns of
            :func:`mbesreg.metrics.metric_columns`).
        runtime_s: the pairs' runtimes (s), in the order of ``metrics_df``; None leaves
            ``runtime_s_mean`` out.

    Returns:
        ``(names, X, D, root, rate)``: the aggregates (:func:`interval_columns`), ``X`` and
        ``D`` (pairs x aggregates, float64), ``root`` (bool per aggregate: ``g`` is the
        square root, else the identity) and ``rate`` (bool: a 0/1 ``x``, Wilson applies).
        With unit weights, ``g(X.sum(0) / D.sum(0))`` is :func:`mbesreg.metrics.summarize`'s
        value of each aggregate (a feature metric that no pair has is all zeros here; its
        value is NaN there).
    """
    df = metrics_df
    n = len(df)
    ok = np.asarray(df["success"], dtype=bool)
    hit = ok & np.asarray(df["recalled"], dtype=bool)
    one = np.ones(n)

    numeric = [
        "rre_deg", "rte_m", "consistency", "std_of_mean", "std_of_points", "hit_by_both",
        "hit_by_one", "registration_mse", "r_mae", "r_mse", "t_mae", "t_mse",
        "fmr", "ir", *feature_sweep_columns(),
    ]  # fmt: skip
    block = df.reindex(columns=numeric).to_numpy(dtype=np.float64)  # a missing column: NaN
    where = {c: k for k, c in enumerate(numeric)}

    def col(name: str) -> np.ndarray:
        return block[:, where[name]]

    def over(mask: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.where(mask, values, 0.0), mask.astype(np.float64)

    terms: dict[str, tuple[np.ndarray, np.ndarray, bool]] = {}
    terms["success_rate"] = (ok.astype(np.float64), one, False)
    for c in ("consistency", "std_of_mean", "std_of_points"):
        terms[c] = (*over(ok, col(c)), False)
    terms["predicted_overlap"] = (*over(ok, col("hit_by_both")), False)
    terms["hit_by_one"] = (*over(ok, col("hit_by_one")), False)
    terms["predicted_overlap_ratio"] = (
        np.where(ok, col("hit_by_both"), 0.0),
        np.where(ok, col("hit_by_one"), 0.0),
        False,
    )
    terms["recall"] = (hit.astype(np.float64), ok.astype(np.float64), False)
    terms["recall_all"] = (hit.astype(np.float64), one, False)
    for c, unit in (("rre", "deg"), ("rte", "m")):
        v = col(f"{c}_{unit}")
        terms[f"{c}_{unit}_mean"] = (*over(hit, v), False)
        terms[f"{c}_{unit}_rmse"] = (*over(hit, v**2), True)
    terms["registration_rmse"] = (*over(ok, col("registration_mse")), True)
    for c in ("r", "t"):
        terms[f"{c}_mae"] = (*over(ok, col(f"{c}_mae")), False)
        terms[f"{c}_rmse"] = (*over(ok, col(f"{c}_mse")), True)
    features = np.nan_to_num(block[:, where["fmr"] :], nan=0.0)
    for k, c in enumerate(numeric[where["fmr"] :]):
        terms[c] = (features[:, k], one, False)
    rte, rre = col("rte_m"), col("rre_deg")
    for k in RECALL_RTE_THRESHOLDS_M:
        terms[f"recall_rte{k}"] = (*over(ok, (rte < k).astype(np.float64)), False)
    for k in RECALL_RRE_THRESHOLDS_DEG:
        terms[f"recall_rre{k}"] = (*over(ok, (rre < k).astype(np.float64)), False)
    names = interval_columns(runtime=runtime_s is not None)
    if runtime_s is not None:
        rt = np.asarray(runtime_s, dtype=np.float64)
        if rt.shape != (n,):
            raise ValueError(f"runtime_s has shape {rt.shape}, expected ({n},)")
        terms["runtime_s_mean"] = (rt, one, False)
    X = np.stack([terms[c][0] for c in names], axis=1) if n else np.zeros((0, len(names)))
    D = np.stack([terms[c][1] for c in names], axis=1) if n else np.zeros((0, len(names)))
    root = np.array([terms[c][2] for c in names], dtype=bool)
    rate = np.array([_is_rate(c) for c in names], dtype=bool)
    return names, X, D, root, rate


def pair_blocks(
    src_submap: Sequence[int] | np.ndarray,
    block_submaps: int = DEFAULT_BLOCK_SUBMAPS,
    group: Sequence[str] | np.ndarray | None = None,
) -> np.ndarray:
    """Cluster id of each pair: its block of ``block_submaps`` neighbouring source submaps.

    Per group (a terrain, or a terrain's survey line: pairs of different groups never share
    a cluster; one group when ``group`` is None), ``(src_submap - min) // block_submaps``,
    ``min`` the smallest source submap of that group among the given pairs. Returns int64
    ids, 0, 1, ... in order of first appearance of each (group, block).
    """
    if block_submaps < 1:
        raise ValueError(f"block_submaps must be >= 1, got {block_submaps}")
    src = np.asarray(src_submap, dtype=np.int64)
    grp = np.zeros(len(src), dtype=np.int64)
    if group is not None:
        _, grp = np.unique(np.asarray(group, dtype=str), return_inverse=True)
        grp = grp.ravel()
    block = np.empty(len(src), dtype=np.int64)
    for t in np.unique(grp):
        sel = grp == t
        block[sel] = (src[sel] - src[sel].min()) // int(block_submaps)
    codes, _ = pd.factorize(pd.MultiIndex.from_arrays([grp, block]))
    return codes.astype(np.int64)


@dataclass(frozen=True)
class Resamples:
    """Resampled clusters: ``counts`` (resamples, clusters) float64, how often each cluster
    (in sorted order of the ids) is drawn; ``prob`` (resamples,), each resample's
    probability (summing to 1); ``inverse`` (pairs,), each pair's cluster, so
    ``counts[:, inverse]`` is each pair's weight; ``exact``: the whole bootstrap
    distribution rather than random draws; ``cluster_strata`` (clusters,) int64, the
    stratum of each cluster (all 0 when the bootstrap is not stratified)."""

    counts: np.ndarray
    prob: np.ndarray
    inverse: np.ndarray
    exact: bool
    cluster_strata: np.ndarray | None = None


@lru_cache(maxsize=16)
def _all_resamples(g: int) -> tuple[np.ndarray, np.ndarray]:
    """Every multiset of ``g`` draws from ``g`` clusters: counts and multinomial probability."""
    from scipy.stats import multinomial

    counts = np.array(
        [np.bincount(c, minlength=g) for c in combinations_with_replacement(range(g), g)],
        dtype=np.float64,
    )
    prob = multinomial.pmf(counts, g, np.full(g, 1.0 / g))
    return counts, prob / prob.sum()


def cluster_strata(
    inverse: np.ndarray, strata: Sequence | np.ndarray | None, n_clusters: int
) -> np.ndarray:
    """Stratum code (0, 1, ... in order of first appearance) of each of ``n_clusters``
    clusters, from each pair's cluster index ``inverse`` and stratum label ``strata``
    (None: all 0). Raises ValueError when a cluster holds pairs of two strata."""
    if strata is None:
        return np.zeros(n_clusters, dtype=np.int64)
    codes, _ = pd.factorize(np.asarray(strata))
    if len(codes) != len(inverse):
        raise ValueError(f"{len(codes)} strata for {len(inverse)} pairs")
    out = np.full(n_clusters, -1, dtype=np.int64)
    out[inverse] = codes
    if (out[inverse] != codes).any():
        raise ValueError("a cluster lies in two strata")
    return out


def cluster_resamples(
    clusters: Sequence | np.ndarray,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
    strata: Sequence | np.ndarray | None = None,
) -> Resamples | None:
    """The cluster bootstrap's resamples of a group; None when no stratum has two clusters.

    Each resample draws, in each stratum (one stratum when ``strata``, one label per pair,
    is None), as many of its clusters as it has, uniformly with replacement. Where there
    are at most ``resamples`` distinct outcomes (``C(2g - 1, g)`` for ``g`` clusters, the
    product of these over strata: up to 8 clusters with the default count) all of them are
    listed with their multinomial probabilities, the exact bootstrap distribution;
    otherwise ``resamples`` random draws (``numpy.random.default_rng(seed).multinomial``
    per stratum, in order of the strata's first appearance), each of probability
    1 / resamples. Raises ValueError when a cluster holds pairs of two strata.
    """
    _, inverse = np.unique(np.asarray(clusters), return_inverse=True)
    inverse = inverse.ravel()
    g = int(inverse.max()) + 1 if len(inverse) else 0
    cs = cluster_strata(inverse, strata, g)
    sizes = np.bincount(cs, minlength=int(cs.max()) + 1 if g else 0)
    if g == 0 or sizes.max() < 2:
        return None
    members = [np.flatnonzero(cs == s) for s in range(len(sizes))]
    outcomes = np.prod([float(comb(2 * len(m) - 1, len(m))) for m in members])
    if outcomes <= resamples:
        counts = np.ones((1, g))
        prob = np.ones(1)
        for m in members:  # the cartesian product of the strata's exact distributions
            c_s, p_s = _all_resamples(len(m))
            rows = np.repeat(counts, len(p_s), axis=0)
            rows[:, m] = np.tile(c_s, (len(counts), 1))
            counts, prob = rows, np.repeat(prob, len(p_s)) * np.tile(p_s, len(prob))
        if len(members) > 1:
            prob = prob / prob.sum()
        return Resamples(counts, prob, inverse, True, cs)
    rng = np.random.default_rng(seed)
    counts = np.zeros((int(resamples), g))
    for m in members:
        counts[:, m] = rng.multinomial(len(m), np.full(len(m), 1.0 / len(m)), size=int(resamples))
    return Resamples(counts, np.full(len(counts), 1.0 / len(counts)), inverse, False, cs)


@lru_cache(maxsize=65536)
def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of ``k`` successes in ``n`` (``scipy.stats.binomtest``); NaN if n=0."""
    if n <= 0:
        return (float("nan"), float("nan"))
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def mid_quantiles(stats: np.ndarray, prob: np.ndarray, probs: Sequence[float]) -> np.ndarray:
    """``(len(probs), K)`` mid-quantiles of each row of ``stats`` (K, R), values of
    probability ``prob`` (R,); non-finite values are left out (the rest renormalised).

    The quantile function of the mid-distribution (Parzen): each distinct value v of a row
    sits at probability ``F(v-) + P(v) / 2`` and the quantile interpolates linearly between
    these points (below the first point it is the minimum, above the last the maximum).
    With distinct equally likely values it is numpy's ``method="hazen"`` quantile. Unlike an
    order statistic it moves continuously with the probabilities of tied values, so the
    bound of a statistic with few possible values (a rate over a few pairs) does not jump a
    whole step from one set of random resamples to the next. A row without a finite value
    gives NaN.
    """
    k, r = stats.shape
    finite = np.isfinite(stats)
    order = np.argsort(np.where(finite, stats, np.inf), axis=1, kind="stable")
    s = np.take_along_axis(stats, order, axis=1)
    w = np.where(np.take_along_axis(finite, order, axis=1), np.asarray(prob)[order], 0.0)
    total = w.sum(axis=1, keepdims=True)
    valid = np.isfinite(s)
    m = valid.sum(axis=1)
    col = np.arange(r)[None, :]
    first = np.ones(s.shape, dtype=bool)
    first[:, 1:] = s[:, 1:] != s[:, :-1]
    last = np.ones(s.shape, dtype=bool)
    last[:, :-1] = s[:, :-1] != s[:, 1:]
    start = np.maximum.accumulate(np.where(first, col, 0), axis=1)
    end = np.minimum.accumulate(np.where(last, col, r - 1)[:, ::-1], axis=1)[:, ::-1]
    cum = np.cumsum(w, axis=1)
    rows = np.arange(k)[:, None]
    below = np.where(start > 0, cum[rows, np.maximum(start - 1, 0)], 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mid = np.where(valid, 0.5 * (below + cum[rows, end]) / total, np.inf)
    top = np.maximum(m - 1, 0)
    idx = np.arange(k)
    out = np.full((len(probs), k), np.nan)
    for j, p in enumerate(probs):
        c = (mid <= p).sum(axis=1)
        i0, i1 = np.clip(c - 1, 0, top), np.minimum(c, top)
        x0, x1 = mid[idx, i0], mid[idx, i1]
        y0, y1 = s[idx, i0], s[idx, i1]
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(x1 > x0, np.clip((p - x0) / (x1 - x0), 0.0, 1.0), 0.0)
        out[j] = np.where(m > 0, y0 + t * (y1 - y0), np.nan)
    return out


@lru_cache(maxsize=65536)
def exact_rate_bounds(
    xc: tuple[int, ...],
    dc: tuple[int, ...],
    probs: tuple[float, ...],
    strata: tuple[int, ...] | None = None,
) -> tuple[float, ...]:
    """Mid-quantiles of the exact cluster-bootstrap distribution of ``sum(x) / sum(d)``.

    ``xc``, ``dc``: each cluster's sums (small non-negative integers: successes and
    trials); ``strata``: each cluster's stratum (None: one). A resample is, in each stratum
    of ``g_s`` clusters, ``g_s`` independent uniform draws of one of them, so the resampled
    ``(sum x, sum d)`` is the convolution over strata of each stratum's ``g_s``-fold
    convolution of one draw's distribution: 2-D FFTs on a grid that holds every sum (so
    nothing wraps), each raised to its ``g_s``, multiplied and transformed back. Resamples
    with ``sum d = 0`` are left out (the rest renormalised); the quantiles are those of
    :func:`mid_quantiles` (``numpy.interp`` of the distinct rates at their
    mid-probabilities).
    """
    x = np.asarray(xc, dtype=np.int64)
    d = np.asarray(dc, dtype=np.int64)
    st = np.zeros(len(x), dtype=np.int64) if strata is None else np.asarray(strata, np.int64)
    g = len(x)
    shape = (g * int(x.max()) + 1, g * int(d.max()) + 1)
    spectrum = np.ones((shape[0], shape[1] // 2 + 1), dtype=np.complex128)
    for s in np.unique(st):
        sel = st == s
        one = np.zeros(shape)
        np.add.at(one, (x[sel], d[sel]), 1.0 / int(sel.sum()))
        spectrum *= np.fft.rfft2(one) ** int(sel.sum())
    dist = np.fft.irfft2(spectrum, s=shape)
    sx, sd = np.nonzero((dist > 1e-13) & (np.arange(shape[1]) > 0)[None, :])
    values, inverse = np.unique(sx / sd, return_inverse=True)
    mass = np.bincount(inverse.ravel(), weights=dist[sx, sd], minlength=len(values))
    mass /= mass.sum()
    return tuple(float(v) for v in np.interp(probs, np.cumsum(mass) - mass / 2, values))


def summary_intervals(
    metrics_df: pd.DataFrame,
    clusters: Sequence | np.ndarray | None = None,
    runtime_s: Sequence[float] | np.ndarray | None = None,
    *,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
    confidence: float = CONFIDENCE,
    weights: Resamples | None = None,
    wilson_floor: bool = True,
    strata: Sequence | np.ndarray | None = None,
) -> dict[str, float]:
    """``<aggregate>_ci_low`` / ``_ci_high`` of every aggregate of :func:`interval_columns`.

    Args:
        metrics_df: one group's per-pair metrics.
        clusters: cluster id per pair (e.g. :func:`pair_blocks`), in row order; None: every
            pair its own cluster (the iid bootstrap).
        runtime_s: the pairs' runtimes (s) for ``runtime_s_mean``; None leaves it out.
        resamples, seed: of :func:`cluster_resamples`.
        confidence: coverage (0.95).
        weights: precomputed :func:`cluster_resamples` of ``clusters`` (they depend only
            on the clusters, resamples and seed: the methods of one level share them).
        wilson_floor: widen each rate's interval to at least Wilson's (False: the
            bootstrap percentile interval alone, to study it).
        strata: a stratum label per pair (e.g. its terrain) for the stratified bootstrap;
            None: one stratum. Ignored when ``weights`` are given (they carry their own).

    Returns:
        dict in :func:`interval_columns` order, low then high of each; see the module
        docstring for the interval and the Wilson floor of rates.
    """
    names, X, D, root, rate = ratio_terms(metrics_df, runtime_s)
    n = len(metrics_df)
    if weights is None and n:
        ids = np.arange(n) if clusters is None else np.asarray(clusters)
        if len(ids) != n:
            raise ValueError(f"{len(ids)} cluster ids for {n} pairs")
        weights = cluster_resamples(ids, resamples, seed, strata)
    with np.errstate(invalid="ignore", divide="ignore"):
        xs, ds = X.sum(axis=0), D.sum(axis=0)
        point = np.where(ds > 0, xs / ds, np.nan)
        point = np.where(root, np.sqrt(point), point)
    lo = np.full(len(names), np.nan)
    hi = np.full(len(names), np.nan)
    q = ((1 - confidence) / 2, (1 + confidence) / 2)
    if weights is not None:
        if len(weights.inverse) != n:
            raise ValueError(f"resamples of {len(weights.inverse)} pairs, the group has {n}")
        xc = np.zeros((weights.counts.shape[1], X.shape[1]))
        dc = np.zeros_like(xc)
        np.add.at(xc, weights.inverse, X)
        np.add.at(dc, weights.inverse, D)
        # an aggregate whose pairs (d > 0) lie in one cluster has nothing to resample
        spread = (dc > 0).sum(axis=0) >= 2
        exact = rate & np.isfinite(point) & spread  # rates: the exact distribution
        cs = weights.cluster_strata
        st = None if cs is None or not cs.any() else tuple(int(v) for v in cs)
        for j in np.flatnonzero(exact):
            xj = tuple(int(v) for v in np.rint(xc[:, j]))
            dj = tuple(int(v) for v in np.rint(dc[:, j]))
            lo[j], hi[j] = exact_rate_bounds(xj, dj, q, st)
        sampled = np.flatnonzero(~rate & np.isfinite(point) & spread)
        if len(sampled):
            num = xc[:, sampled].T @ weights.counts.T  # (aggregates, resamples)
            den = dc[:, sampled].T @ weights.counts.T
            with np.errstate(invalid="ignore", divide="ignore"):
                stats = np.where(den > 0, num / den, np.nan)
            stats[root[sampled]] = np.sqrt(stats[root[sampled]])
            lo[sampled], hi[sampled] = mid_quantiles(stats, weights.prob, q)
    for j in np.flatnonzero(rate if wilson_floor else []):
        k, m = round(xs[j]), round(ds[j])
        w_lo, w_hi = wilson_interval(k, m, confidence)
        lo[j] = np.fmin(lo[j], w_lo)
        hi[j] = np.fmax(hi[j], w_hi)
    bad = ~np.isfinite(point)
    feature = [j for j, c in enumerate(names) if c in _FEATURE]
    present = metrics_df.reindex(columns=[names[j] for j in feature]).notna().any(axis=0)
    bad[feature] |= ~present.to_numpy()  # a feature metric no pair has: NaN in summarize
    lo[bad] = np.nan
    hi[bad] = np.nan
    out: dict[str, float] = {}
    for j, c in enumerate(names):
        out[f"{c}_ci_low"] = float(lo[j])
        out[f"{c}_ci_high"] = float(hi[j])
    return out
