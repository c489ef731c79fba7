"""DGR (Choy, Dong, Koltun, CVPR 2020) as the MBES fork ran it, in plain torch + Open3D.

Pipeline (:func:`register_dgr`), all in the pair frame (metres):

1. voxelise both clouds (1 m) and compute frozen FCGF features per voxel;
2. one putative correspondence per source voxel: its nearest reference voxel in feature
   space (k = 1);
3. each correspondence becomes a 6-D sparse point, the concatenation of the two voxel
   coordinates, with the constant input feature 1;
4. a 6-D :class:`~mbesreg.learned.fcgf.ResUNet` (conv1 kernel 3, one output logit) scores
   it; weights = sigmoid, zeroed below ``clip_weight_thresh`` (0.005); ``wsum`` = their sum;
5. if ``wsum >= wsum_threshold`` (500 in the MBES fork; upstream used max(200, 5 % of N)):
   weighted Procrustes (closed-form SVD) as the initial pose, then the robust refinement
   (:func:`robust_refinement`: 6-D rotation + translation optimised with Adam) -> status
   ``"ok"``;
6. otherwise the **safeguard**: Open3D RANSAC on the putative correspondences (4 points,
   2 m) -> status ``"safeguard"``. The fork codes it as ``RANSACConvergenceCriteria(4e6,
   80000)``, which after Open3D 0.17 means 4 M iterations (hours per pair on a CPU: about
   2.5 ms per hypothesis at 5k correspondences without checkers). We cap the iterations:
   ``safeguard_iterations`` defaults to 80,000 (the upstream number of validations) and,
   for the ``tiny`` profile, turns on Open3D's edge-length (0.9) and distance (2 m)
   checkers, which reject almost all hypotheses before the expensive evaluation (about
   0.2 s instead of about 200 s at 80k). Both are parameters. (If the SVD of step 5
   fails, the fork kept the identity; we run the safeguard instead).
   ``safeguard_method: 4dof`` replaces Open3D's RANSAC by
   :func:`mbesreg.registration4dof.ransac_4dof` (yaw + translation, 2-point samples,
   adaptive stop at 0.999, at most ``safeguard_iterations`` samples, inliers within
   ``safeguard_distance_m``; the checker settings are its own), seeded by ``seed``;
7. always: point-to-point ICP (2 m = 2 voxels) from that pose.

Profiles of the inlier network: ``full`` = the authors' ``ResUNetBN2C`` hypercube (3^6 = 729
offsets, 235,926,689 parameters: GPU only), ``tiny`` = the hyper-cross variant
(``ResUNetBN2CX``, 13 offsets) at a quarter of the width (channels 8-16-32-64, decoder
16-16-16-32).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from mbesreg.metrics.features import nearest_rows_torch
from mbesreg.registration_open3d import icp_point_to_point, ransac_open3d

from ..checkpoint import model_voxel_size
from ..data import Voxels
from ..fcgf.network import FCGF_PROFILES, ResUNet, build_fcgf, extract_features, model_device
from ..losses import weighted_procrustes
from ..sparse import HYPERCROSS, HYPERCUBE, SparseTensor

__all__ = [
    "DGR_INLIER_PROFILES",
    "DGR_REGISTRATION_DEFAULTS",
    "DGRModel",
    "Putative",
    "build_dgr",
    "correspondence_input",
    "model_from_arch",
    "profile_arch",
    "putative_correspondences",
    "register_dgr",
    "robust_refinement",
    "rotation_from_6d",
]

#: Architecture of DGR's 6-D inlier network per profile (keyword arguments of ResUNet).
DGR_INLIER_PROFILES: dict[str, dict] = {
    "full": {
        "in_channels": 1,
        "out_channels": 1,
        "channels": (32, 64, 128, 256),
        "tr_channels": (64, 64, 64, 128),
        "conv1_kernel_size": 3,
        "bn_momentum": 0.05,
        "normalize_feature": False,
        "dimension": 6,
        "region": HYPERCUBE,
    },
    "tiny": {
        "in_channels": 1,
        "out_channels": 1,
        "channels": (8, 16, 32, 64),
        "tr_channels": (16, 16, 16, 32),
        "conv1_kernel_size": 3,
        "bn_momentum": 0.05,
        "normalize_feature": False,
        "dimension": 6,
        "region": HYPERCROSS,
    },
}
# the cpu recipe trains the tiny inlier network (longer, on the cpu FCGF's features)
DGR_INLIER_PROFILES["cpu"] = dict(DGR_INLIER_PROFILES["tiny"])

#: Registration parameters (the fork's values; ``None`` = the profile's default, see below).
DGR_REGISTRATION_DEFAULTS: dict = {
    # None: the voxel size the model was trained at (1 m when its weights do not say)
    "voxel_size_m": None,
    "clip_weight_thresh": 0.005,
    "wsum_threshold": 500.0,
    "use_refinement": True,
    "refine_max_iter": 1000,
    "refine_lr": 0.1,
    "refine_gamma": 0.999,
    "refine_break_ratio": 1e-4,
    "refine_max_break_count": 20,
    "refine_quantization_m": 2.0,
    "safeguard_distance_m": 2.0,
    "safeguard_ransac_n": 4,
    "safeguard_iterations": 80_000,
    "safeguard_checkers": None,  # None: off for profile "full" (as the fork), else on
    "safeguard_edge_length": 0.9,
    "safeguard_method": "open3d",
    "use_icp": True,
    "icp_distance_m": 2.0,
    "icp_max_iteration": 30,
}


class DGRModel(nn.Module):
    """DGR's two networks: a frozen FCGF (``fcgf``) and the 6-D inlier net (``inlier``)."""

    def __init__(self, fcgf: ResUNet, inlier: ResUNet, profile: str = "tiny"):
        super().__init__()
        if fcgf.arch["dimension"] != 3 or inlier.arch["dimension"] != 6:
            raise ValueError("DGR needs a 3-D FCGF network and a 6-D inlier network")
        self.fcgf = fcgf
        self.inlier = inlier
        self.method = "dgr"
        self.profile = profile
        self.freeze_fcgf()

    def freeze_fcgf(self) -> None:
        """Stop gradients into the FCGF weights and keep it in eval mode."""
        for p in self.fcgf.parameters():
            p.requires_grad_(False)
        self.fcgf.eval()

    def train(self, mode: bool = True):
        super().train(mode)
        self.fcgf.eval()  # frozen features: BN running statistics, always
        return self

    @property
    def arch(self) -> dict:
        return {"fcgf": copy.deepcopy(self.fcgf.arch), "inlier": copy.deepcopy(self.inlier.arch)}


def build_dgr(
    profile: str = "tiny", fcgf: ResUNet | None = None, *, fcgf_profile: str | None = None
) -> DGRModel:
    """A DGR model with a fresh inlier network of ``profile`` and the given FCGF network.

    Without ``fcgf`` a fresh FCGF of ``fcgf_profile`` (default: the same profile) is built.
    """
    if profile not in DGR_INLIER_PROFILES:
        raise ValueError(f"unknown DGR profile {profile!r}; use {sorted(DGR_INLIER_PROFILES)}")
    if fcgf is None:
        fp = fcgf_profile or profile
        if fp not in FCGF_PROFILES:
            raise ValueError(f"unknown FCGF profile {fp!r}")
        fcgf = build_fcgf(fp)
    inlier = ResUNet(**DGR_INLIER_PROFILES[profile])
    return DGRModel(fcgf, inlier, profile)


def profile_arch(profile: str) -> dict:
    """What ``profile`` fixes of a DGR model's ``arch``: the inlier network (the FCGF is the
    one it was trained on), without building it."""
    if profile not in DGR_INLIER_PROFILES:
        raise ValueError(f"unknown DGR profile {profile!r}; use {sorted(DGR_INLIER_PROFILES)}")
    return {"inlier": copy.deepcopy(DGR_INLIER_PROFILES[profile])}


def model_from_arch(arch: dict, profile: str = "custom") -> DGRModel:
    """Rebuild a :class:`DGRModel` from its ``arch`` dict (``{"fcgf": ..., "inlier": ...}``)."""
    return DGRModel(ResUNet(**arch["fcgf"]), ResUNet(**arch["inlier"]), profile)


@dataclass
class Putative:
    """FCGF voxels, features and k=1 feature correspondences of one pair.

    Attributes:
        vox_src, vox_ref: the voxelised clouds.
        feats_src, feats_ref: (M0, C), (M1, C) FCGF features (model device).
        idx_src, idx_ref: (M0,) int64 correspondence rows (every source voxel, its nearest
            reference voxel in feature space).
    """

    vox_src: Voxels
    vox_ref: Voxels
    feats_src: torch.Tensor
    feats_ref: torch.Tensor
    idx_src: np.ndarray
    idx_ref: np.ndarray


@torch.no_grad()
def putative_correspondences(
    fcgf: ResUNet, points_src: np.ndarray, points_ref: np.ndarray, voxel_size: float = 1.0
) -> Putative:
    """Steps 1-2 of DGR: FCGF features and one feature-space NN per source voxel."""
    vs, fs = extract_features(fcgf, points_src, voxel_size)
    vr, fr = extract_features(fcgf, points_ref, voxel_size)
    nn_idx = nearest_rows_torch(fs, fr).cpu().numpy()
    return Putative(vs, vr, fs, fr, np.arange(len(vs), dtype=np.int64), nn_idx.astype(np.int64))


def correspondence_input(
    items: list[tuple[np.ndarray, np.ndarray]], device: torch.device | str
) -> SparseTensor:
    """The 6-D sparse input of the inlier net for a batch.

    ``items`` holds per batch item the (M_i, 3) source and reference voxel coordinates of
    the correspondences, row-aligned; the 6-D point is ``(b, c_src, c_ref)``, feature 1.
    """
    rows = []
    for b, (c_src, c_ref) in enumerate(items):
        c_src = np.asarray(c_src, dtype=np.int64)
        c_ref = np.asarray(c_ref, dtype=np.int64)
        batch = np.full((len(c_src), 1), b, dtype=np.int64)
        rows.append(np.concatenate([batch, c_src, c_ref], axis=1))
    coords = torch.from_numpy(np.concatenate(rows, axis=0)).to(device)
    feats = torch.ones((coords.shape[0], 1), dtype=torch.float32, device=device)
    return SparseTensor.from_coords(coords, feats)


def rotation_from_6d(r6: torch.Tensor) -> torch.Tensor:
    """(3, 3) rotation from a 6-vector (two columns, Gram-Schmidt; Zhou et al. 2019)."""
    a1, a2 = r6[:3], r6[3:]
    x = a1 / torch.clamp(torch.linalg.vector_norm(a1), min=1e-8)
    y = a2 - (x * a2).sum() * x
    y = y / torch.clamp(torch.linalg.vector_norm(y), min=1e-8)
    z = torch.linalg.cross(x, y)
    return torch.stack([x, y, z], dim=1)


def _smooth_l1_dgr(residual: torch.Tensor, weights: torch.Tensor, q: float) -> torch.Tensor:
    """DGR's ``HighDimSmoothL1Loss``: with ``d = ||r|| / q``, ``0.5 d^2`` for ``d < 1`` and
    ``0.5 (d - 0.5)`` otherwise (sic: not continuous at 1, as in the authors' code),
    weighted mean."""
    sq = ((residual / q) ** 2).sum(dim=1)
    eps = float(np.finfo(np.float32).eps)
    loss = torch.where(sq < 1.0, 0.5 * sq, 0.5 * (torch.sqrt(sq + eps) - 0.5))
    return (loss * weights).sum() / weights.sum()


def robust_refinement(
    points_src: torch.Tensor,
    points_ref: torch.Tensor,
    weights: torch.Tensor,
    R_init: torch.Tensor,
    t_init: torch.Tensor,
    *,
    max_iter: int = 1000,
    lr: float = 0.1,
    gamma: float = 0.999,
    break_ratio: float = 1e-4,
    max_break_count: int = 20,
    quantization_m: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """DGR's ``GlobalRegistration`` refinement of ``y = R x + t`` on weighted correspondences.

    Optimises a 6-D rotation (initialised with the first two columns of ``R_init``) and the
    translation with Adam (``lr``, exponential decay ``gamma`` per step) on
    :func:`_smooth_l1_dgr` for at most ``max_iter`` steps; stops early when the loss falls
    below 1e-7 or after ``max_break_count`` steps (counted, not necessarily consecutive, as
    the authors) whose relative loss change is below ``break_ratio``.
    Returns ``(R (3, 3), t (3,), info)`` as float64 numpy.
    """
    x = points_src.detach().float().cpu()
    y = points_ref.detach().float().cpu()
    w = weights.detach().float().cpu().reshape(-1)
    R0 = R_init.detach().float().cpu()
    r6 = torch.nn.Parameter(torch.cat([R0[:, 0], R0[:, 1]]).clone())
    t = torch.nn.Parameter(t_init.detach().float().cpu().reshape(3).clone())
    with torch.enable_grad():
        opt = torch.optim.Adam([r6, t], lr=lr)
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=gamma)

        def loss_fn():
            R = rotation_from_6d(r6)
            return _smooth_l1_dgr(x @ R.T + t - y, w, quantization_m)

        loss_prev = float(loss_fn().item())
        breaks = 0
        it = 0
        loss_val = loss_prev
        for it in range(max_iter):  # noqa: B007 - the count is reported
            loss = loss_fn()
            loss_val = float(loss.item())
            if loss_val < 1e-7:
                break
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            if abs(loss_prev - loss_val) < loss_prev * break_ratio:
                breaks += 1
                if breaks >= max_break_count:
                    break
            loss_prev = loss_val
    with torch.no_grad():
        R = rotation_from_6d(r6).double().numpy()
    info = {"iterations": int(it) + 1, "loss": loss_val, "break_count": breaks}
    return R, t.detach().double().numpy(), info


def _profile_default_checkers(profile: str) -> bool:
    return profile != "full"


def register_dgr(
    model: DGRModel,
    points_src: np.ndarray,
    points_ref: np.ndarray,
    params: dict | None = None,
    putative: Putative | None = None,
    *,
    seed: int = 0,
) -> dict:
    """Register one pair with DGR (see the module docstring); ``T_ref_src`` maps src -> ref.

    Returns a dict with ``T_ref_src`` (4x4 float64), ``status`` (``"ok"`` when weighted
    Procrustes ran, ``"safeguard"`` when the safeguard RANSAC ran), ``wsum``,
    ``n_correspondences``, ``putative`` (the :class:`Putative`, for the caller's metrics),
    and diagnostics (``refine``, ``icp_fitness``, ``icp_inlier_rmse``,
    ``safeguard_iterations`` (the samples drawn), ...). ``seed`` seeds the safeguard, either
    one (Open3D's by :func:`mbesreg.registration_open3d.seed_open3d`).
    """
    p = {**DGR_REGISTRATION_DEFAULTS, **(params or {})}
    unknown = set(p) - set(DGR_REGISTRATION_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown DGR registration parameters: {sorted(unknown)}")
    if p["safeguard_method"] not in ("open3d", "4dof"):
        raise ValueError(f"unknown DGR safeguard_method {p['safeguard_method']!r} (open3d, 4dof)")
    voxel = model_voxel_size(model, p["voxel_size_m"], method="dgr")
    if putative is None:
        putative = putative_correspondences(model.fcgf, points_src, points_ref, voxel)
    dev = model_device(model)
    pts_src = putative.vox_src.points[putative.idx_src]
    pts_ref = putative.vox_ref.points[putative.idx_ref]
    with torch.no_grad():
        was_training = model.inlier.training
        model.inlier.eval()
        try:
            x = correspondence_input(
                [
                    (
                        putative.vox_src.coords[putative.idx_src],
                        putative.vox_ref.coords[putative.idx_ref],
                    )
                ],
                dev,
            )
            logits = model.inlier(x).feats.reshape(-1)
        finally:
            model.inlier.train(was_training)
        weights = torch.sigmoid(logits)
        if p["clip_weight_thresh"] > 0:
            weights = torch.where(
                weights < p["clip_weight_thresh"], torch.zeros_like(weights), weights
            )
        weights = weights.cpu()
    wsum = float(weights.sum().item())
    out: dict = {"wsum": wsum, "n_correspondences": len(pts_src), "putative": putative}
    T = np.eye(4)
    use_procrustes = wsum >= float(p["wsum_threshold"]) and wsum > 0
    if use_procrustes:
        xs = torch.from_numpy(pts_src).float()
        ys = torch.from_numpy(pts_ref).float()
        try:
            R, t, _ = weighted_procrustes(xs, ys, weights.float())
        except torch.linalg.LinAlgError:  # SVD failed: go to the safeguard (DGR kept identity)
            use_procrustes = False
            out["svd_failed"] = True
    if use_procrustes:
        if p["use_refinement"]:
            R_np, t_np, info = robust_refinement(
                xs,
                ys,
                weights,
                R,
                t,
                max_iter=int(p["refine_max_iter"]),
                lr=float(p["refine_lr"]),
                gamma=float(p["refine_gamma"]),
                break_ratio=float(p["refine_break_ratio"]),
                max_break_count=int(p["refine_max_break_count"]),
                quantization_m=float(p["refine_quantization_m"]),
            )
            out["refine"] = info
        else:
            R_np, t_np = R.double().numpy(), t.double().numpy()
        T[:3, :3] = R_np
        T[:3, 3] = t_np
        out["status"] = "ok"
    elif p["safeguard_method"] == "4dof":
        from mbesreg.registration4dof import Ransac4DofParams, ransac_4dof

        settings = Ransac4DofParams(
            inlier_distance_m=float(p["safeguard_distance_m"]),
            max_iterations=int(p["safeguard_iterations"]),
        )
        T, mask, n_iter = ransac_4dof(
            putative.vox_src.points,
            putative.vox_ref.points,
            putative.idx_src,
            putative.idx_ref,
            settings,
            rng=np.random.default_rng(int(seed)),
        )
        out["status"] = "safeguard"
        out["safeguard_method"] = "4dof"
        out["safeguard_iterations"] = int(n_iter)
        out["safeguard_fitness"] = float(mask.mean()) if len(mask) else 0.0
    else:
        checkers = p["safeguard_checkers"]
        if checkers is None:
            checkers = _profile_default_checkers(getattr(model, "profile", "tiny"))
        corr = np.stack([putative.idx_src, putative.idx_ref], axis=1)
        res = ransac_open3d(
            putative.vox_src.points,
            putative.vox_ref.points,
            correspondences=corr,
            seed=seed,
            distance_m=float(p["safeguard_distance_m"]),
            ransac_n=int(p["safeguard_ransac_n"]),
            iterations=int(p["safeguard_iterations"]),
            checker_edge_length=float(p["safeguard_edge_length"]) if checkers else None,
            checker_distance_m=float(p["safeguard_distance_m"]) if checkers else None,
        )
        T = res.T_ref_src
        out["status"] = "safeguard"
        out["safeguard_method"] = "open3d"
        out["safeguard_iterations"] = int(p["safeguard_iterations"])
        out["safeguard_fitness"] = res.fitness
        out["safeguard_checkers"] = bool(checkers)
    if p["use_icp"]:
        icp = icp_point_to_point(
            putative.vox_src.points,
            putative.vox_ref.points,
            T,
            distance_m=float(p["icp_distance_m"]),
            max_iteration=int(p["icp_max_iteration"]),
        )
        T = icp.T_ref_src
        out["icp_fitness"] = icp.fitness
        out["icp_inlier_rmse"] = icp.inlier_rmse
    out["T_ref_src"] = T
    return out
