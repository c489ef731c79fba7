"""4-DoF (yaw + 3-D translation) rigid estimation from putative correspondences.

Bathymetric submaps come with roll and pitch already removed by the vehicle's INS, so the
transform between two clouds of the same seafloor is a rotation about the vertical axis plus
a translation: ``p_ref = R_z(yaw) p_src + t``. Four unknowns need only **two** point
correspondences instead of three, and two properties hold for any pair of correct
correspondences, whatever the yaw and translation:

* the horizontal distance between the two points is the same in both clouds;
* the vertical difference between the two points is the same in both clouds, i.e. every
  correct correspondence shows the same depth offset ``tz = z_ref - z_src``.

:func:`ransac_4dof` uses both as a correspondence checker (the 4-DoF analogue of Open3D's
edge-length checker) before a sample is ever scored, and :func:`fit_4dof` is the closed-form
weighted least-squares fit used for the minimal samples and the final refinement.

Conventions (protocol section 0): ``T_ref_src`` is a 4x4 float64 matrix mapping source points
into the reference frame; points are (N, 3) arrays in metres in the pair frame; ``z`` is up.

A rotation with a roll or pitch component is **not representable**: :func:`fit_4dof` then
returns the least-squares best yaw-only transform (its rotation is always a pure ``R_z``) and
the residuals keep the part the model cannot explain.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from .geometry import make_transform, rot_z

__all__ = ["Ransac4DofParams", "fit_4dof", "ransac_4dof", "yaw_deg_of"]

#: Most elements of the flattened (hypothesis x correspondence) arrays held at once.
_FLAT = 1 << 21
#: Most inliers used to estimate the guided sampler's all-inlier probability.
_N_ESTIMATE = 64


def fit_4dof(P_src: np.ndarray, P_ref: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Closed-form weighted least-squares yaw + translation mapping ``P_src`` onto ``P_ref``.

    Minimises ``sum_i w_i ||R_z(yaw) p_src_i + t - p_ref_i||^2`` over the yaw and the 3-D
    translation. With weighted centroids ``c_src``, ``c_ref`` and centred points ``a_i``,
    ``b_i``, the z part decouples (``R_z`` leaves z alone): ``t_z`` is the weighted mean of
    ``z_ref - z_src``; the yaw is the 2-D Procrustes angle of the horizontal components,
    ``atan2(sum w (a_x b_y - a_y b_x), sum w (a_x b_x + a_y b_y))``; then
    ``t = c_ref - R c_src``. Exact (to rounding) for noiseless yaw-only data.

    Args:
        P_src: (n, 3) source points (metres, source frame), n >= 2.
        P_ref: (n, 3) the matching reference points (metres, reference frame).
        weights: optional (n,) non-negative weights (not all zero); default all 1.

    Returns:
        ``T_ref_src``, 4x4 float64, whose rotation is a pure rotation about +z. A rotation
        with roll or pitch cannot be represented: the result is the best yaw-only fit. If all
        points share one horizontal position the yaw is undetermined and 0 is returned.

    Raises:
        ValueError: on mismatched shapes, fewer than 2 points, non-finite input or bad
            weights.
    """
    ps = np.asarray(P_src, dtype=np.float64)
    pr = np.asarray(P_ref, dtype=np.float64)
    if ps.ndim != 2 or ps.shape[1] != 3 or ps.shape != pr.shape:
        raise ValueError(f"P_src and P_ref must both be (n, 3), got {ps.shape} and {pr.shape}")
    if len(ps) < 2:
        raise ValueError(f"fit_4dof needs at least 2 correspondences, got {len(ps)}")
    if not (np.isfinite(ps).all() and np.isfinite(pr).all()):
        raise ValueError("P_src / P_ref hold non-finite values")
    if weights is None:
        w = np.full(len(ps), 1.0 / len(ps))
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != (len(ps),) or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ValueError("weights must be (n,) finite, non-negative and not all zero")
        w = w / w.sum()
    c_s = w @ ps
    c_r = w @ pr
    a = ps - c_s
    b = pr - c_r
    s = np.sum(w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    c = np.sum(w * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    R = rot_z(math.atan2(s, c))
    return make_transform(R, c_r - R @ c_s)


def yaw_deg_of(T_ref_src: np.ndarray) -> float:
    """The yaw of a transform's rotation in degrees, ``atan2(R[1, 0], R[0, 0])``."""
    T = np.asarray(T_ref_src, dtype=np.float64)
    return float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))


def _transform(yc: float, ys: float, t) -> np.ndarray:
    """4x4 transform from cos / sin of the yaw and the translation (metres)."""
    return make_transform([[yc, -ys, 0.0], [ys, yc, 0.0], [0.0, 0.0, 1.0]], t)


def _residuals2(prob, idx, yc, ys, t):
    """Squared residuals ``||R_z p_src + t - p_ref||^2`` (m^2, float32) of flat arrays.

    Element e pairs correspondence ``idx[e]`` (sorted order) with the hypothesis given by
    ``yc[e]``, ``ys[e]`` (cos / sin of the yaw) and ``t[e]`` (metres).
    """
    xs, ys_, zs, xr, yr, zr = prob.xyz32[:, idx]
    c = yc.astype(np.float32)
    si = ys.astype(np.float32)
    t = t.astype(np.float32)
    dx = c * xs - si * ys_ + t[:, 0] - xr
    dy = si * xs + c * ys_ + t[:, 1] - yr
    dz = zs + t[:, 2] - zr
    return dx * dx + dy * dy + dz * dz


def _expand(lo: np.ndarray, hi: np.ndarray):
    """Flatten the slices ``[lo_j, hi_j)``: ``(owner j, index)`` of every element."""
    L = hi - lo
    owner = np.repeat(np.arange(len(lo)), L)
    offs = np.cumsum(L) - L
    return owner, np.repeat(lo - offs, L) + np.arange(L.sum())


@dataclass(frozen=True)
class Ransac4DofParams:
    """The settings of :func:`ransac_4dof` and their defaults (the one place they are set).

    The methods that run it take their configuration keys of the same names from here
    (``fpfh_4dof``'s table and the learned adapters' ``ransac_method: 4dof``); HeightNet's
    pose stage sets its own values of some (:mod:`mbesreg.learned.heightnet.params`).

    Attributes:
        inlier_distance_m: inlier threshold d on the 3-D residual (m).
        confidence: p of the adaptive bound, in [0, 1]; 1 runs ``max_iterations``.
        max_iterations: cap on the minimal samples drawn.
        checker_horizontal_m: checker, horizontal distances agree within this (m).
        checker_vertical_m: checker, vertical differences agree within this (m).
        min_separation_m: checker, least horizontal separation of a sample's two points (m).
        inlier_cell_m: cell size of the spread score (m, reference frame; 0 = plain count).
        guided: use the checker-guided sampler (:func:`ransac_4dof`).
        partners_per_sample: second correspondences drawn per first one (guided).
        partner_candidates: window candidates checked per first one (guided; 0 = all).
        refine_iterations: refit / re-collect rounds of the local optimisation (0 = none).
        batch_size: first draws per batch (guided) or samples / 4 per batch (plain), at most.
        n_candidates: hypotheses kept for exact rescoring (guided).
    """

    inlier_distance_m: float = 1.5
    confidence: float = 0.999
    max_iterations: int = 200_000
    checker_horizontal_m: float = 1.5
    checker_vertical_m: float = 0.5
    min_separation_m: float = 5.0
    inlier_cell_m: float = 3.0
    guided: bool = True
    partners_per_sample: int = 8
    partner_candidates: int = 256
    refine_iterations: int = 10
    batch_size: int = 256
    n_candidates: int = 64

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> Ransac4DofParams:
        """The settings named in ``params`` (a method's parameter dict; other keys are
        ignored), each converted to its field's type, the rest at their defaults."""
        return cls(
            **{f.name: type(f.default)(params[f.name]) for f in fields(cls) if f.name in params}
        )

    def _normalised(self) -> Ransac4DofParams:
        """These settings as the samplers use them: typed, with negative window / batch /
        round counts clipped to their least values."""
        p = Ransac4DofParams.from_params(asdict(self))
        return replace(
            p,
            partner_candidates=max(0, p.partner_candidates),
            refine_iterations=max(0, p.refine_iterations),
            batch_size=max(1, p.batch_size),
            n_candidates=max(1, p.n_candidates),
        )


class _Problem:
    """The correspondences sorted by their depth offset ``tz = z_ref - z_src``.

    Every inlier of a hypothesis with depth offset ``tz_h`` has ``|tz - tz_h| <= d`` (the
    yaw does not change z), so a hypothesis is scored exactly on one contiguous slice of this
    order, and the vertical checker is a slice too. ``cell`` numbers the horizontal cells
    (``cell_m`` wide, reference frame) of the reference points, for the spread of an inlier set.
    """

    def __init__(self, ps: np.ndarray, pr: np.ndarray, cell_m: float):
        tz = pr[:, 2] - ps[:, 2]
        self.order = np.argsort(tz, kind="stable")
        self.ps = ps[self.order]
        self.pr = pr[self.order]
        self.tz = tz[self.order]
        self.n = len(tz)
        # rows x, y, z of the source points, then of the reference points, in float32 for the
        # checker and the sample scores (metres; pair-frame coordinates are within a few
        # hundred metres, where float32 resolves tens of micrometres); h32: the x, y rows
        self.xyz32 = np.ascontiguousarray(np.concatenate([self.ps.T, self.pr.T]), np.float32)
        self.h32 = self.xyz32[[0, 1, 3, 4]]
        if cell_m > 0:
            ij = np.floor(self.pr[:, :2] / cell_m).astype(np.int64)
            ij -= ij.min(axis=0)
            key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
            self.cell = np.unique(key, return_inverse=True)[1].reshape(-1)
        else:
            self.cell = np.arange(self.n)
        self.n_cells = int(self.cell.max()) + 1 if self.n else 0

    def window(self, tz_centre: np.ndarray, half_width: float):
        lo = np.searchsorted(self.tz, tz_centre - half_width, side="left")
        hi = np.searchsorted(self.tz, tz_centre + half_width, side="right")
        return lo, hi

    def tally(self, hyp: np.ndarray, idx: np.ndarray, r2: np.ndarray, d: float, H: int):
        """Scores from flat (hypothesis, correspondence, squared residual) triples.

        Returns ``(cells, counts, msac)``: per hypothesis the number of distinct reference
        cells holding an inlier, the number of inliers (``r < d``) and the MSAC sum
        ``sum (1 - r^2 / d^2)`` over the inliers.
        """
        inl = r2 < d * d
        h = hyp[inl]
        counts = np.bincount(h, minlength=H)
        msac = np.bincount(h, weights=1.0 - r2[inl] / (d * d), minlength=H)
        keys = np.unique(h * self.n_cells + self.cell[idx[inl]])
        cells = np.bincount(keys // self.n_cells, minlength=H)
        return cells, counts, msac

    def score(self, yc, ys, t, d: float):
        """Exact ``(cells, counts, msac)`` of H hypotheses over all correspondences."""
        H = len(yc)
        lo, hi = self.window(t[:, 2], d)
        out = [np.zeros(H, dtype=np.int64), np.zeros(H, dtype=np.int64), np.zeros(H)]
        start = 0
        while start < H:
            stop = start + max(1, int(np.searchsorted(np.cumsum(hi[start:] - lo[start:]), _FLAT)))
            stop = min(stop, H)
            owner, c = _expand(lo[start:stop], hi[start:stop])
            h = owner + start
            r2 = _residuals2(self, c, yc[h], ys[h], t[h])
            for o, v in zip(out, self.tally(owner, c, r2, d, stop - start), strict=True):
                o[start:stop] = v
            start = stop
        return tuple(out)

    def evaluate(self, T: np.ndarray, d: float):
        """Exact ``((cells, count, msac), inlier mask in sorted order)`` of one transform."""
        mask = np.zeros(self.n, dtype=bool)
        lo, hi = self.window(np.array([T[2, 3]]), d)
        c = np.arange(lo[0], hi[0])
        r2 = np.sum((self.ps[c] @ T[:3, :3].T + T[:3, 3] - self.pr[c]) ** 2, axis=1)
        inl = r2 < d * d
        mask[c[inl]] = True
        cells = len(np.unique(self.cell[c[inl]]))
        return (cells, int(inl.sum()), float(np.sum(1.0 - r2[inl] / (d * d)))), mask

    def refine(self, T: np.ndarray, d: float, rounds: int):
        """Local optimisation: refit the inliers by :func:`fit_4dof`, re-collect, repeat.

        Up to ``rounds`` refits (until the inlier set stops changing); returns the iterate
        with the largest MSAC sum, the start included (the smooth objective: the cell count
        is for ranking hypotheses, too coarse to steer a refit), as
        ``(T, key, inlier mask in sorted order)``.
        """
        key, mask = self.evaluate(T, d)
        best = (T, key, mask)
        for _ in range(rounds):
            if mask.sum() < 2:
                break
            T = fit_4dof(self.ps[mask], self.pr[mask])
            key, new_mask = self.evaluate(T, d)
            if key[2] > best[1][2]:
                best = (T, key, new_mask)
            if np.array_equal(new_mask, mask):
                break
            mask = new_mask
        return best


class _Best:
    """The best hypothesis so far, ranked by (cells, count, MSAC sum), exact scores."""

    def __init__(self):
        self.key = (0, 0, -1.0)
        self.T = None
        self.mask = None

    def offer(self, prob: _Problem, yc, ys, t, s: Ransac4DofParams) -> bool:
        """Exact-score hypotheses; the best of them, refined, replaces this if better."""
        if len(yc) == 0:
            return False
        cells, counts, msac = prob.score(yc, ys, t, s.inlier_distance_m)
        k = int(np.lexsort((msac, counts, cells))[-1])
        if (cells[k], counts[k], msac[k]) <= self.key:
            return False
        T, key, mask = prob.refine(
            _transform(yc[k], ys[k], t[k]), s.inlier_distance_m, s.refine_iterations
        )
        if key <= self.key:  # the refit can lose a few cells; then the sample ranks lower
            return False
        self.key, self.T, self.mask = key, T, mask
        return True


def _two_point_hypotheses(ps_a, pr_a, ps_b, pr_b):
    """Vectorised :func:`fit_4dof` of 2-point samples: (cos yaw, sin yaw, t (H, 3))."""
    ds = ps_b[:, :2] - ps_a[:, :2]
    dr = pr_b[:, :2] - pr_a[:, :2]
    yaw = np.arctan2(ds[:, 0] * dr[:, 1] - ds[:, 1] * dr[:, 0], np.sum(ds * dr, axis=1))
    yc, ys = np.cos(yaw), np.sin(yaw)
    ms = 0.5 * (ps_a + ps_b)
    mr = 0.5 * (pr_a + pr_b)
    t = np.empty_like(ms)
    t[:, 0] = mr[:, 0] - (yc * ms[:, 0] - ys * ms[:, 1])
    t[:, 1] = mr[:, 1] - (ys * ms[:, 0] + yc * ms[:, 1])
    t[:, 2] = mr[:, 2] - ms[:, 2]
    return yc, ys, t


def _iterations_needed(p_sample: float, confidence: float) -> float:
    """The adaptive RANSAC bound ``log(1 - p) / log(1 - P(all-inlier sample))``."""
    if p_sample <= 0.0 or confidence >= 1.0:
        return math.inf
    if p_sample >= 1.0 or confidence <= 0.0:
        return 0.0
    return math.log(1.0 - confidence) / math.log1p(-p_sample)


def _partners(prob: _Problem, a: np.ndarray, s: Ransac4DofParams, n_check: int, rng=None):
    """Pairs (a, c) passing the 4-DoF checker, for each first correspondence in ``a``.

    The candidates of ``a`` are the correspondences of its vertical window
    ``|tz_c - tz_a| <= checker_vertical_m`` (a slice of the sorted order); with
    ``n_check > 0`` a longer window is thinned to ``n_check`` distinct candidates, every
    stride-th from a random start (``rng``). Returns flat arrays ``(owner, c, eligible)``
    grouped by owner: ``owner`` indexes ``a``, ``c`` is the partner (sorted order),
    ``eligible`` marks partners at least ``min_separation_m`` away horizontally (usable for
    a minimal sample). Every pair returned passes the vertical check and the horizontal one
    ``| |dxy_src| - |dxy_ref| | <= checker_horizontal_m``.
    """
    lo, hi = prob.window(prob.tz[a], s.checker_vertical_m)
    W = hi - lo
    L = np.minimum(W, n_check) if n_check > 0 else W
    i = np.arange(int(L.max()) if len(L) else 0)
    if n_check > 0:
        stride = np.maximum(W // np.maximum(L, 1), 1)
        start = np.floor(rng.random(len(a)) * stride).astype(np.int64)
        c = (lo + start)[:, None] + i[None, :] * stride[:, None]
    else:
        c = lo[:, None] + i[None, :]
    valid = i[None, :] < L[:, None]
    c = np.where(valid, c, lo[:, None])  # padding: an in-range index, masked out below
    h = prob.h32
    ha = h[:, a]
    dxs = h[0, c] - ha[0, :, None]
    dys = h[1, c] - ha[1, :, None]
    dxr = h[2, c] - ha[2, :, None]
    dyr = h[3, c] - ha[3, :, None]
    dh_s = np.sqrt(dxs * dxs + dys * dys)
    dh_r = np.sqrt(dxr * dxr + dyr * dyr)
    ok = valid & (np.abs(dh_s - dh_r) <= s.checker_horizontal_m) & (c != a[:, None])
    owner, col = np.nonzero(ok)  # row-major: grouped by owner
    eligible = np.minimum(dh_s[owner, col], dh_r[owner, col]) >= s.min_separation_m
    return owner, c[owner, col], eligible


def _guided_sample_probability(prob: _Problem, inliers: np.ndarray, s: Ransac4DofParams) -> float:
    """P(one first draw yields an all-inlier sample), estimated on the best inlier set ``I``.

    ``I`` is thinned to one inlier per reference cell (clustered inlier sets, typical of wrong
    hypotheses on smooth terrain, would otherwise promise an early stop). A first
    correspondence is in ``I`` with probability ``|I| / n``; given one, ``a``, each of its
    ``min(m, |E(a)|)`` partners drawn from its checked partner list ``E(a)`` is in ``I`` with
    probability ``q_a = |E(a) & I| / |E(a)|`` (as if drawn with replacement: a lower bound).
    ``|E(a)|`` is scaled by the thinning of ``a``'s window (``partner_candidates``).
    """
    idx = np.flatnonzero(inliers)
    idx = idx[np.unique(prob.cell[idx], return_index=True)[1]]
    if len(idx) == 0:
        return 0.0
    thinned = np.zeros(prob.n, dtype=bool)
    thinned[idx] = True
    sub = idx[:: -(-len(idx) // _N_ESTIMATE)]  # the mean over a large I: evenly spaced ones
    owner, c, eligible = _partners(prob, sub, s, 0)
    owner, c = owner[eligible], c[eligible]
    n_e = np.bincount(owner, minlength=len(sub))
    q = np.bincount(owner[thinned[c]], minlength=len(sub)) / np.maximum(n_e, 1)
    if s.partner_candidates > 0:
        lo, hi = prob.window(prob.tz[sub], s.checker_vertical_m)
        n_e = np.floor(n_e * np.minimum(1.0, s.partner_candidates / np.maximum(hi - lo, 1)))
    p_a = 1.0 - (1.0 - q) ** np.minimum(s.partners_per_sample, n_e)
    return float(len(idx) * p_a.mean() / prob.n)


def ransac_4dof(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    corr_src: np.ndarray,
    corr_ref: np.ndarray,
    params: Ransac4DofParams | None = None,
    *,
    rng: np.random.Generator | int | None = None,
    **overrides,
) -> tuple[np.ndarray, np.ndarray, int]:
    """RANSAC for a yaw + translation transform from putative point correspondences.

    Correspondence k pairs ``points_src[corr_src[k]]`` with ``points_ref[corr_ref[k]]``. A
    minimal sample is 2 correspondences, and a pair must pass the 4-DoF checker before it is
    scored: vertical differences agree within ``checker_vertical_m`` (the same depth offset
    ``z_ref - z_src``), horizontal distances agree within ``checker_horizontal_m``, and the
    two points are at least ``min_separation_m`` apart horizontally (the yaw of two close
    points is noise). Hypotheses are fitted and scored in batches, vectorised.

    Score: an inlier is a correspondence whose 3-D residual ``||T p_src - p_ref||`` is below
    ``inlier_distance_m``. Hypotheses rank by the number of distinct ``inlier_cell_m`` cells
    of the reference plane holding an inlier (an inlier count that a cluster of matches within
    a few metres cannot inflate; 0 counts every inlier), then by the inlier count, then by
    the MSAC sum ``sum (1 - r^2 / d^2)`` over the inliers. Each new best hypothesis is
    locally optimised: refitted by :func:`fit_4dof` on its inliers, the inliers re-collected,
    up to ``refine_iterations`` rounds or until the inlier set stops changing, keeping the
    iterate with the largest MSAC sum. The result is the best locally optimised hypothesis.

    Samplers:

    * ``guided=False``: plain RANSAC. Both correspondences are drawn uniformly; pairs that
      the checker rejects count as iterations; survivors are scored exactly on all
      correspondences. Stops after the standard adaptive bound
      ``N = log(1 - p) / log(1 - w^2)`` (w = best inlier fraction, p = ``confidence``).
    * ``guided=True`` (default): a first correspondence ``a`` is drawn uniformly, then up to
      ``partners_per_sample`` distinct second ones among those that pass the checker with
      ``a`` (among ``partner_candidates`` evenly spaced ones of ``a``'s vertical window; 0 =
      the whole window): the checker filters the pool instead of rejecting draws. Each
      hypothesis is scored on ``a`` and its checked candidates (two inliers of one hypothesis
      pass the checker with each other, up to its tolerances, so this samples the support),
      the ``n_candidates`` best are rescored exactly at the end, each batch's best at once.
      The bound is the same formula with this sampler's all-inlier probability, estimated on
      the best inlier set ``I`` (one inlier per cell): stop after ``log(1 - p) / log(1 - P)``
      first draws, ``P = (1/n) sum_{a in I} (1 - (1 - q_a)^m)``, ``q_a`` the fraction of
      ``a``'s checked partners in ``I`` and ``m`` the partners drawn per first (uniform
      partners over all correspondences, m = 1, give back ``w^2``). Measured on the
      benchmark's pairs (21,000 putative FPFH matches, inlier fraction about 0.2 %): about
      50,000 samples and 0.1 to 0.3 s on one core.

    Args:
        points_src, points_ref: (N, 3) and (M, 3) clouds (metres, source / reference frame).
        corr_src, corr_ref: (K,) integer indices of the putative correspondences.
        params: the settings (:class:`Ransac4DofParams`; None: its defaults).
        rng: a numpy Generator or a seed (deterministic for a fixed seed).
        overrides: settings replacing those of ``params``, by field name (``TypeError``
            for an unknown one).

    Returns:
        ``(T_ref_src, inlier_mask, n_iterations)``: the 4x4 float64 transform (identity when
        no sample passed the checker), the (K,) boolean inlier mask of the correspondences
        under it, and the number of minimal samples drawn (checker-rejected ones included).
    """
    p = replace(params or Ransac4DofParams(), **overrides)  # an unknown name: TypeError first
    pts_s = np.asarray(points_src, dtype=np.float64)
    pts_r = np.asarray(points_ref, dtype=np.float64)
    cs = np.asarray(corr_src, dtype=np.int64).reshape(-1)
    cr = np.asarray(corr_ref, dtype=np.int64).reshape(-1)
    if pts_s.ndim != 2 or pts_s.shape[1] != 3 or pts_r.ndim != 2 or pts_r.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts_s.shape} and {pts_r.shape}")
    if cs.shape != cr.shape:
        raise ValueError(f"corr_src and corr_ref differ in length: {cs.shape} vs {cr.shape}")
    if len(cs) and (
        min(cs.min(), cr.min()) < 0 or cs.max() >= len(pts_s) or cr.max() >= len(pts_r)
    ):
        raise IndexError("a correspondence index is out of range")
    if not 0.0 <= p.confidence <= 1.0:
        raise ValueError(f"confidence must lie in [0, 1], got {p.confidence}")
    if p.inlier_distance_m <= 0 or p.max_iterations < 1 or p.partners_per_sample < 1:
        raise ValueError("inlier_distance_m, max_iterations, partners_per_sample must be > 0")
    s = p._normalised()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    K = len(cs)
    if K < 2:
        return np.eye(4), np.zeros(K, dtype=bool), 0
    if not (np.isfinite(pts_s[cs]).all() and np.isfinite(pts_r[cr]).all()):
        raise ValueError("a corresponding point is not finite")
    prob = _Problem(pts_s[cs], pts_r[cr], s.inlier_cell_m)
    best = _Best()
    iterations = (_run_guided if s.guided else _run_plain)(prob, rng, best, s)
    if best.T is None:
        return np.eye(4), np.zeros(K, dtype=bool), iterations
    mask = np.zeros(K, dtype=bool)
    mask[prob.order] = best.mask
    return best.T, mask, iterations


def _run_plain(prob: _Problem, rng: np.random.Generator, best: _Best, s: Ransac4DofParams) -> int:
    """Uniform 2-point sampling with the checker as rejection; returns samples drawn."""
    n = prob.n
    iterations = 0
    needed = math.inf
    size = 64
    while iterations < min(s.max_iterations, needed):
        m = int(min(size, s.max_iterations - iterations))
        a = rng.integers(0, n, m)
        b = rng.integers(0, n - 1, m)
        b += b >= a  # distinct from a, still uniform
        iterations += m
        dh_s = np.hypot(*(prob.ps[b, :2] - prob.ps[a, :2]).T)
        dh_r = np.hypot(*(prob.pr[b, :2] - prob.pr[a, :2]).T)
        ok = (
            (np.abs(prob.tz[a] - prob.tz[b]) <= s.checker_vertical_m)
            & (np.abs(dh_s - dh_r) <= s.checker_horizontal_m)
            & (np.minimum(dh_s, dh_r) >= s.min_separation_m)
        )
        a, b = a[ok], b[ok]
        yc, ys, t = _two_point_hypotheses(prob.ps[a], prob.pr[a], prob.ps[b], prob.pr[b])
        if best.offer(prob, yc, ys, t, s):
            w = best.key[1] / n
            needed = _iterations_needed(w * w, s.confidence)
        size = min(2 * size, 4 * s.batch_size)
    return iterations


def _local_scores(prob: _Problem, a, owner, c, h_owner, yc, ys, t, d: float):
    """``(cells, counts, msac)`` of each hypothesis on its first's support ``{a} + partners``.

    ``owner``/``c`` list the checked partners of each first (flat, grouped by owner);
    hypothesis h was sampled from first ``h_owner[h]``.
    """
    n_a = np.bincount(owner, minlength=len(a))
    starts = np.cumsum(n_a) - n_a
    L = n_a[h_owner] + 1  # the first itself, then its partners
    H = len(h_owner)
    hyp, pos = _expand(np.zeros(H, dtype=np.int64), L)
    flat = np.maximum(starts[h_owner][hyp] + pos - 1, 0)
    idx = np.where(pos == 0, a[h_owner][hyp], c[flat])
    r2 = _residuals2(prob, idx, yc[hyp], ys[hyp], t[hyp])
    return prob.tally(hyp, idx, r2, d, H)


def _run_guided(prob: _Problem, rng: np.random.Generator, best: _Best, s: Ransac4DofParams) -> int:
    """Checker-guided sampling (see :func:`ransac_4dof`); returns samples drawn."""
    n, m = prob.n, s.partners_per_sample
    iterations = firsts = 0
    needed_firsts = math.inf
    size = 8
    cand = None  # (yc, ys, t, cells, counts, msac) of the best local hypotheses
    while iterations < s.max_iterations and firsts < needed_firsts:
        a = rng.integers(0, n, int(min(size, needed_firsts - firsts + 1)))
        lo, hi = prob.window(prob.tz[a], s.checker_vertical_m)
        W = np.minimum(hi - lo, s.partner_candidates) if s.partner_candidates > 0 else hi - lo
        a = a[: max(1, int(np.searchsorted(np.cumsum(W), _FLAT // 2)))]
        owner, c, eligible = _partners(prob, a, s, s.partner_candidates, rng)
        # up to m distinct eligible partners per first, uniformly: sort by (owner, random key)
        e_owner, e_c = owner[eligible], c[eligible]
        order = np.lexsort((rng.random(len(e_c)), e_owner))
        e_owner, e_c = e_owner[order], e_c[order]
        n_e = np.bincount(e_owner, minlength=len(a))
        rank = np.arange(len(e_owner)) - np.repeat(np.cumsum(n_e) - n_e, n_e)
        drawn = np.maximum(1, np.minimum(m, n_e))  # a first without partner: one failed draw
        room = s.max_iterations - iterations
        if drawn.sum() > room:  # cut the batch at the cap, exactly
            drawn = np.clip(room - (np.cumsum(drawn) - drawn), 0, drawn)
            n_first = int(np.count_nonzero(drawn))
            a, drawn = a[:n_first], drawn[:n_first]
            keep_c = owner < n_first
            c, owner = c[keep_c], owner[keep_c]
            keep_e = e_owner < n_first
            e_owner, e_c, rank = e_owner[keep_e], e_c[keep_e], rank[keep_e]
        pick = rank < np.minimum(m, drawn)[e_owner]
        h_owner, h_b = e_owner[pick], e_c[pick]
        iterations += int(drawn.sum())
        firsts += len(a)
        size = min(2 * size, s.batch_size)
        if len(h_owner) == 0:
            continue
        ha = a[h_owner]
        yc, ys, t = _two_point_hypotheses(prob.ps[ha], prob.pr[ha], prob.ps[h_b], prob.pr[h_b])
        cells, counts, msac = _local_scores(
            prob, a, owner, c, h_owner, yc, ys, t, s.inlier_distance_m
        )
        new = (yc, ys, t, cells, counts, msac)
        if cand is not None:
            new = tuple(np.concatenate(p) for p in zip(cand, new, strict=True))
        cand = new
        top = np.lexsort((cand[5], cand[4], cand[3]))[::-1][: s.n_candidates]
        cand = tuple(p[top] for p in cand)
        k = int(np.lexsort((msac, counts, cells))[-1])  # the batch's best: score it exactly
        if best.offer(prob, yc[k : k + 1], ys[k : k + 1], t[k : k + 1], s):
            needed_firsts = _iterations_needed(
                _guided_sample_probability(prob, best.mask, s), s.confidence
            )
    if cand is not None:
        cells, counts, msac = prob.score(cand[0], cand[1], cand[2], s.inlier_distance_m)
        for k in np.lexsort((msac, counts, cells))[::-1][:8]:  # refine the exact best few
            best.offer(prob, cand[0][k : k + 1], cand[1][k : k + 1], cand[2][k : k + 1], s)
    return iterations
