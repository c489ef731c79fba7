"""HeightNet's pose estimation: descriptor matching, a 4-DoF RANSAC, then a fine GICP.

Coarse stage. The occupied cells of both height maps are matched in descriptor space
(``matching: mutual``: mutual nearest neighbours by cosine similarity; ``knn``: every source
cell with its ``feature_knn`` nearest reference cells; ``both``: hypotheses from each set).
Each match pairs the two cells' keypoints (cell centre x, y and the mean z of the cell's
points, :mod:`.raster`), and :func:`mbesreg.registration4dof.ransac_4dof` estimates
``T_ref_src`` (yaw + 3-D translation: the INS removes roll and pitch) from them, up to
``n_hypotheses`` times, each run on the matches that are no inlier of an earlier one. Each
hypothesis is verified on the height maps (:func:`height_agreement`): the source cells it
moves onto occupied reference cells whose mean height is within ``verify_agree_m``, minus
those farther than ``verify_disagree_m``; the best is the coarse estimate. The first
hypothesis that scores ``confident_score`` or more (450 cells of 2 m are 1800 m^2 of
seafloor matching in height) ends the search: on a nearly flat seafloor every placement of
the overlap agrees in height, so later hypotheses, which RANSAC supports with fewer
inliers, would win by covering more cells. (On the default
test pairs at 10 % effective overlap a wrong hypothesis often has more RANSAC inliers than
the true one, about 100 against 60, while the true one's heights agree in 100-400 cells
and disagree in 0-2.) No hypothesis with ``min_inliers`` inliers is a failure (``status
"no_consensus"``, identity).

Fine stage (``fine: gicp_small``): :func:`mbesreg.registration_gicp.align` (the
``gicp_small`` method's GICP) on the source moved by the coarse estimate, composed as
``T_ref_src = T_fine @ T_coarse``; first up to ``fine_wide_iterations`` iterations with the
correspondence distance ``fine_wide_distance_m`` (the coarse estimate is only good to about
a cell, 2 m, and 1-3 deg), then up to ``fine_max_iterations`` at ``gicp_small``'s 1.5 m (its
other parameters are its defaults). ``fine: none`` keeps the coarse estimate. The fine
result is rejected (the coarse one kept, ``fine_rejected`` in the diagnostics) when GICP
found no correspondences or moved the coarse estimate by more than ``fine_max_shift_m`` or
``fine_max_rotation_deg``: from a correct coarse estimate GICP only polishes, and a large
step means that it slid along the seafloor.

Navigation prior (``prior: gicp_small``). A pair's clouds come in frames that navigation
already put close together (the protocol perturbs the source by at most 10 deg of yaw and
40 m), so the identity is a hypothesis too: ``gicp_small`` from the identity (up to
``prior_max_iterations``) is scored by :func:`height_agreement` like the RANSAC hypotheses
and replaces the descriptors' final estimate when its score is higher, or when the
descriptors found no consensus (``diagnostics["chosen"]``: ``descriptors`` or ``prior``;
both scores are kept). It matters at the lowest overlaps, where the strip the clouds share
holds too few distinctive cells for the descriptors while GICP from a close start still
aligns it. Where the descriptors' final estimate already scores ``confident_score`` or more,
the prior is not run (``prior_status: "skipped"``). ``confident_score: null`` draws all
``n_hypotheses`` and runs the prior on every pair; ``prior: none`` keeps the descriptors'
estimate alone.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from mbesreg.metrics.features import mutual_nearest_neighbours
from mbesreg.registration4dof import Ransac4DofParams, ransac_4dof, yaw_deg_of
from mbesreg.registration_gicp import DEFAULTS as GICP_DEFAULTS
from mbesreg.registration_gicp import align as gicp_align

from .infer import CellDescriptors, describe
from .network import HeightNet
from .params import POSE_DEFAULTS

__all__ = [
    "POSE_DEFAULTS",
    "coarse_pose",
    "fine_pose",
    "height_agreement",
    "match_cells",
    "register_pair",
]


def match_cells(
    f_src: np.ndarray, f_ref: np.ndarray, matching: str = "mutual", k: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Matches ``(rows into f_src, rows into f_ref)`` of (K1, D) / (K2, D) unit descriptors:
    mutual nearest neighbours (``"mutual"``) or each source row's ``k`` nearest (``"knn"``)."""
    if len(f_src) == 0 or len(f_ref) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e
    if matching == "mutual":  # cosine similarity: the largest inner product, in f's dtype
        return mutual_nearest_neighbours(
            f_src, f_ref, search="torch", similarity="dot", order="src", dedupe=False,
            index_dtype=np.int64,
        )  # fmt: skip
    if matching == "knn":
        s = (
            torch.from_numpy(np.ascontiguousarray(f_src))
            @ torch.from_numpy(np.ascontiguousarray(f_ref)).T
        )
        k = max(1, min(int(k), len(f_ref)))
        j = s.topk(k, dim=1).indices
        i = torch.arange(len(f_src)).repeat_interleave(k)
        return i.numpy().astype(np.int64), j.reshape(-1).numpy().astype(np.int64)
    raise ValueError(f"heightnet: matching must be 'mutual', 'knn' or 'both', got {matching!r}")


def height_agreement(
    d_src: CellDescriptors, d_ref: CellDescriptors, T_ref_src: np.ndarray, params: dict
) -> tuple[int, int]:
    """``(agree, disagree)``: source cells whose keypoint ``T_ref_src`` maps into an occupied
    reference cell with a mean height within ``verify_agree_m`` of it / farther than
    ``verify_disagree_m`` from it (the verification score is their difference)."""
    q = d_src.hmap.cell_xyz_m @ T_ref_src[:3, :3].T + T_ref_src[:3, 3]
    j = d_ref.hmap.cell_of_xy(q[:, :2])
    hit = j >= 0
    dz = np.abs(q[hit, 2] - d_ref.hmap.cell_xyz_m[j[hit], 2])
    return int(np.sum(dz < float(params["verify_agree_m"]))), int(
        np.sum(dz > float(params["verify_disagree_m"]))
    )


def coarse_pose(
    d_src: CellDescriptors, d_ref: CellDescriptors, params: dict, seed: int = 0
) -> tuple[np.ndarray, str, dict, tuple[np.ndarray, np.ndarray]]:
    """``(T_ref_src, status, diagnostics, (cell rows src, cell rows ref))`` of the coarse
    stage (module docstring); the matches are the putative ones handed to RANSAC.

    Up to ``n_hypotheses`` RANSAC runs, each on the matches that are not inliers of an
    earlier hypothesis; every hypothesis with at least ``min_inliers`` inliers is scored
    by :func:`height_agreement` (agreeing minus disagreeing cells) and the best one kept;
    one scoring ``confident_score`` or more ends the search.
    """
    p = params
    modes = ["mutual", "knn"] if p["matching"] == "both" else [p["matching"]]
    sets = [match_cells(d_src.features, d_ref.features, m, p["feature_knn"]) for m in modes]
    mi, mj = sets[0]
    diag = {"n_cells_src": len(d_src.hmap), "n_cells_ref": len(d_ref.hmap),
            "n_matches": len(mi)}  # fmt: skip
    if max(len(a) for a, _ in sets) < 2:
        return np.eye(4), "no_correspondences", {**diag, "n_inliers_coarse": 0}, (mi, mj)
    hyps = []
    n_iter = 0
    rng = np.random.default_rng(seed)
    for set_i, set_j in sets:
        n_iter += _hypotheses(d_src, d_ref, set_i, set_j, p, rng, hyps)
        if any(_confident(h[0], p) for h in hyps):
            break
    diag["ransac_iterations"] = n_iter
    diag["hypotheses"] = [[int(h[0]), int(h[1])] for h in hyps]
    if not hyps:
        diag["n_inliers_coarse"] = 0
        return np.eye(4), "no_consensus", diag, (mi, mj)
    k = max(range(len(hyps)), key=lambda h: hyps[h][0])
    diag.update({"n_inliers_coarse": int(hyps[k][1]), "hypothesis": int(k)})
    return hyps[k][2], "ok", diag, (mi, mj)


def _confident(score: float, p: dict) -> bool:
    """Whether a height-agreement ``score`` reaches ``confident_score`` (never when null)."""
    gate = p.get("confident_score")
    return gate is not None and score >= float(gate)


def _hypotheses(d_src, d_ref, mi, mj, p, rng, hyps: list) -> int:
    """Append ``(score, n_inliers, T)`` of up to ``n_hypotheses`` sequential RANSAC runs on
    the matches ``(mi, mj)`` to ``hyps``, stopping after a confident one; returns the
    samples drawn."""
    free = np.ones(len(mi), dtype=bool)
    n_iter = 0
    for _ in range(max(1, int(p["n_hypotheses"]))):
        idx = np.nonzero(free)[0]
        if len(idx) < 2:
            break
        T, mask, it = ransac_4dof(
            d_src.hmap.cell_xyz_m,
            d_ref.hmap.cell_xyz_m,
            mi[idx],
            mj[idx],
            Ransac4DofParams.from_params(p),
            rng=rng,
        )
        n_iter += int(it)
        n_in = int(mask.sum())
        if n_in < int(p["min_inliers"]):
            break
        free[idx[mask]] = False
        agree, disagree = height_agreement(d_src, d_ref, T, p)
        hyps.append((agree - disagree, n_in, T))
        if _confident(agree - disagree, p):
            break
    return n_iter


def _step(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation deg) of ``T_b`` relative to ``T_a`` at the pair origin."""
    D = T_b @ np.linalg.inv(T_a)
    c = np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(np.arccos(c)))


def fine_pose(
    points_src: np.ndarray, points_ref: np.ndarray, T_coarse: np.ndarray, params: dict,
    threads: int = 1,
) -> tuple[np.ndarray, dict]:  # fmt: skip
    """``(T_ref_src, diagnostics)`` of the fine stage from ``T_coarse`` (module docstring)."""
    if params["fine"] == "none":
        return T_coarse, {"fine": "none"}
    if params["fine"] != "gicp_small":
        raise ValueError(f"heightnet: fine must be 'gicp_small' or 'none', got {params['fine']!r}")
    src = np.asarray(points_src, dtype=np.float64) @ T_coarse[:3, :3].T + T_coarse[:3, 3]
    T_fine = np.eye(4)
    iterations = 0
    stages = []
    if int(params["fine_wide_iterations"]) > 0:  # pull in a cell-sized coarse error first
        stages.append((float(params["fine_wide_distance_m"]), int(params["fine_wide_iterations"])))
    stages.append((float(GICP_DEFAULTS["max_correspondence_distance_m"]),
                   int(params["fine_max_iterations"])))  # fmt: skip
    status = "ok"
    for dist_m, max_it in stages:
        moved = src @ T_fine[:3, :3].T + T_fine[:3, 3]
        gp = {**GICP_DEFAULTS, "max_correspondence_distance_m": dist_m,
              "max_iterations": max_it}  # fmt: skip
        res = gicp_align(moved, points_ref, gp, threads=threads)
        T_fine = np.asarray(res.T_ref_src) @ T_fine
        iterations += int(res.iterations or 0)
        status = res.status
        if status == "no_correspondences":
            break
    T = T_fine @ T_coarse
    shift_m, rot_deg = _step(T_coarse, T)
    diag = {"fine": "gicp_small", "fine_status": status, "fine_iterations": iterations,
            "fine_shift_m": shift_m, "fine_rotation_deg": rot_deg}  # fmt: skip
    too_far = shift_m > float(params["fine_max_shift_m"]) or rot_deg > float(
        params["fine_max_rotation_deg"]
    )
    diag["fine_rejected"] = bool(too_far or status == "no_correspondences")
    return (T_coarse if diag["fine_rejected"] else T), diag


def _with_prior(points_src, points_ref, d_src, d_ref, T, status, params, threads, diag):
    """``(T_ref_src, status)``: the descriptors' final estimate or ``gicp_small`` from the
    identity, whichever agrees better in height; the prior is not run where the descriptors'
    estimate scores at least ``confident_score`` (module docstring); fills ``diag``."""
    if status == "ok":
        agree, disagree = height_agreement(d_src, d_ref, T, params)
        diag["descriptors_score"] = int(agree - disagree)
        if _confident(diag["descriptors_score"], params):
            diag.update({"chosen": "descriptors", "prior_status": "skipped"})
            return T, status
    gp = {**GICP_DEFAULTS, "max_iterations": int(params["prior_max_iterations"])}
    res = gicp_align(points_src, points_ref, gp, threads=threads)
    T_prior = np.asarray(res.T_ref_src)
    agree, disagree = height_agreement(d_src, d_ref, T_prior, params)
    prior_score = agree - disagree
    diag["prior_score"] = int(prior_score)
    diag["prior_status"] = res.status
    usable = res.status != "no_correspondences"
    if usable and (status != "ok" or prior_score > diag["descriptors_score"]):
        diag["chosen"] = "prior"
        return T_prior, "ok"
    diag["chosen"] = "descriptors"
    return T, status


def register_pair(
    model: HeightNet,
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict,
    *,
    seed: int = 0,
    threads: int = 1,
) -> dict:
    """The whole pipeline on one pair: a dict with ``T_ref_src`` (final), ``T_ref_src_coarse``,
    ``status``, ``diagnostics``, the cell descriptors ``d_src`` / ``d_ref`` and the putative
    matches ``matches`` (cell rows)."""
    t0 = time.perf_counter()
    d_src = describe(model, points_src)
    d_ref = describe(model, points_ref)
    t1 = time.perf_counter()
    T_c, status, diag, matches = coarse_pose(d_src, d_ref, params, seed)
    t2 = time.perf_counter()
    T = T_c
    if status == "ok":
        T, fdiag = fine_pose(points_src, points_ref, T_c, params, threads)
        diag.update(fdiag)
    t3 = time.perf_counter()
    if params.get("prior", "none") == "gicp_small":
        T, status = _with_prior(points_src, points_ref, d_src, d_ref, T, status, params,
                                threads, diag)  # fmt: skip
    diag.update({
        "T_ref_src_coarse": [float(v) for v in T_c.reshape(-1)],
        "yaw_coarse_deg": yaw_deg_of(T_c),
        "seconds_features": round(t1 - t0, 4),
        "seconds_coarse": round(t2 - t1, 4),
        "seconds_fine": round(t3 - t2, 4),
        "seconds_prior": round(time.perf_counter() - t3, 4),
        "model_profile": getattr(model, "profile", "custom"),
    })  # fmt: skip
    return {"T_ref_src": T, "T_ref_src_coarse": T_c, "status": status, "diagnostics": diag,
            "d_src": d_src, "d_ref": d_ref, "matches": matches}  # fmt: skip
