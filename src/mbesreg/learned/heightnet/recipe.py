"""HeightNet's training recipe (symmetric InfoNCE on cell correspondences, :mod:`.loss`),
run by the shared loop ``mbesreg.learned.train.train``.

Adam (lr per profile, no weight decay), StepLR ``step_gamma`` every ``step_size_epochs``
epochs. Each step takes ``batch_size`` pairs: both clouds of a pair are first rotated about
the pair-frame origin by one random yaw, uniform in ``+-augment_yaw_deg`` (the ground truth
conjugated accordingly, so the relative pose keeps the protocol's distribution while the
terrain's orientation on the grid varies); then, each with probability
``augment_crop_prob``, either cloud loses one side, a fraction uniform in
``[0, augment_crop_max)`` of its points cut along a random direction (:func:`crop_side`:
lower overlaps than the training levels' 20-50 %, and map edges inside the overlap); the
clouds are optionally subsampled to ``max_points``, then rasterised; the step's loss is
the mean of the pairs' losses. Training pairs come from
:class:`~mbesreg.learned.data.SubmapPairs` (fresh crop, yaw, translation and jitter every
epoch) in the workflow.

Validation (model selection) on the val pairs: the cells' mutual-NN descriptor matches,
their inlier ratio at ``ir_threshold_m`` under the ground truth (the keypoints of
:mod:`.raster`), FMR (IR > ``fmr_threshold``), and ``val_succ_rate``: the share of pairs
whose coarse pose (:func:`.pose.coarse_pose`, default parameters) is within 5 deg and 10 m
of the ground truth. Selection: mean IR, then the success rate (the IR is the smoother of
the two on 18 val pairs, and rose with the success rate in the cpu runs).

Profiles: ``tiny`` (seconds: tests and CI), ``cpu`` (trains from scratch on one CPU
thread in minutes; see the zoo's provenance for the measured time), ``full`` (a GPU).
"""

from __future__ import annotations

import numpy as np
import torch

from ..data import subsample
from ..trainer import Trainer, nan_low
from .infer import describe
from .loss import LOSS_DEFAULTS, pair_loss
from .network import HeightNet, build_heightnet
from .pose import POSE_DEFAULTS, coarse_pose, match_cells

__all__ = ["DEFAULTS", "TRAINER", "HeightNetTrainer", "crop_side", "rotate_pair"]

#: Training parameters: ``common`` values, then per-profile values.
DEFAULTS: dict[str, dict] = {
    "common": {
        **LOSS_DEFAULTS,
        "lr": 1e-3,
        "weight_decay": 0.0,
        "step_gamma": 0.5,
        "step_size_epochs": 4,
        "augment_yaw_deg": 180.0,
        "augment_crop_prob": 0.5,
        "augment_crop_max": 0.5,
        "ir_threshold_m": 2.0,
        "fmr_threshold": 0.05,
        "deterministic": True,
    },
    "tiny": {
        "epochs": 2,
        "batch_size": 2,
        "max_pairs_per_epoch": 4,
        "max_points": 2000,
        "max_val_pairs": 2,
        "n_positives": 64,
    },
    "cpu": {
        "epochs": 30,
        "batch_size": 4,
        "max_pairs_per_epoch": 200,
        "max_points": None,
        "max_val_pairs": None,
        "step_size_epochs": 10,
    },
    "full": {
        "epochs": 40,
        "batch_size": 8,
        "max_pairs_per_epoch": None,
        "max_points": None,
        "max_val_pairs": None,
        "n_positives": 512,
        "step_size_epochs": 10,
    },
}


def rotate_pair(points_src, points_ref, T_ref_src, yaw_deg: float):
    """Both clouds rotated about the origin by ``yaw_deg`` (z axis) and the ground truth
    that maps the rotated source onto the rotated reference (``R T R^T``)."""
    a = np.deg2rad(float(yaw_deg))
    R = np.eye(4)
    R[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    src = np.asarray(points_src, dtype=np.float64) @ R[:3, :3].T
    ref = np.asarray(points_ref, dtype=np.float64) @ R[:3, :3].T
    return src, ref, R @ np.asarray(T_ref_src, dtype=np.float64) @ R.T


def crop_side(points: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """The points beyond the ``fraction`` quantile along a random horizontal direction
    (through the cloud's centroid): one side of the cloud cut away, lowering the overlap."""
    phi = rng.uniform(0.0, 2.0 * np.pi)
    s = (points[:, :2] - points[:, :2].mean(axis=0)) @ np.array([np.cos(phi), np.sin(phi)])
    return points[s > np.quantile(s, float(fraction))]


def _errors(T: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    c = np.clip((np.trace(T[:3, :3].T @ T_gt[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


class HeightNetTrainer(Trainer):
    """HeightNet's InfoNCE training; selection by validation coarse success, then IR."""

    method = "heightnet"

    def build(self, init_model) -> None:
        p = self.p
        model = build_heightnet(p["profile"])
        if init_model is not None:
            if not isinstance(init_model, HeightNet):
                raise ValueError(
                    f"the initial weights are a {getattr(init_model, 'method', '?')!r} model, "
                    "not a HeightNet one"
                )
            try:
                model.load_state_dict(init_model.state_dict(), strict=True)
            except RuntimeError as e:
                raise ValueError(f"the initial weights do not fit HeightNet: {e}") from e
        self.model = model.to(self.device)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=p["lr"], weight_decay=p["weight_decay"]
        )
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=int(p["step_size_epochs"]), gamma=p["step_gamma"]
        )

    def train_step(self, pairs) -> float | None:
        p = self.p
        losses = []
        for pr in pairs:
            yaw = self.np_rng.uniform(-1.0, 1.0) * float(p["augment_yaw_deg"])
            src, ref, T = rotate_pair(pr.points_src, pr.points_ref, pr.T_ref_src_gt, yaw)
            for_crop = self.np_rng.random(2) < float(p["augment_crop_prob"])
            cut = self.np_rng.uniform(0.0, float(p["augment_crop_max"]), 2)
            if for_crop[0]:
                src = crop_side(src, cut[0], self.np_rng)
            if for_crop[1]:
                ref = crop_side(ref, cut[1], self.np_rng)
            src = subsample(src, p["max_points"], self.np_rng)
            ref = subsample(ref, p["max_points"], self.np_rng)
            loss, _ = pair_loss(self.model, src, ref, T, p, self.np_rng)
            if loss is not None and bool(torch.isfinite(loss)):
                losses.append(loss)
        if not losses:
            return None
        loss = torch.stack(losses).mean()
        self.optimizer_step(loss)
        return float(loss.item())

    @torch.no_grad()
    def validate(self) -> dict:
        irs, ok = [], []
        thr = float(self.p["ir_threshold_m"])
        for k in self.val_indices():
            pair = self.val_pairs[k]
            ds = describe(self.model, pair.points_src)
            dr = describe(self.model, pair.points_ref)
            i, j = match_cells(ds.features, dr.features)
            T_gt = np.asarray(pair.T_ref_src_gt, dtype=np.float64)
            if len(i):
                q = ds.hmap.cell_xyz_m[i] @ T_gt[:3, :3].T + T_gt[:3, 3]
                irs.append(float(np.mean(np.linalg.norm(q - dr.hmap.cell_xyz_m[j], axis=1) < thr)))
            else:
                irs.append(0.0)
            T, status, _, _ = coarse_pose(ds, dr, POSE_DEFAULTS, seed=self.seed + k)
            rre, rte = _errors(T, T_gt)
            ok.append(status == "ok" and rre < 5.0 and rte < 10.0)
        out = self.match_metrics(irs)
        out["val_succ_rate"] = float(np.mean(ok)) if ok else float("nan")
        return out

    def selection_key(self, metrics: dict) -> tuple:
        return (nan_low(metrics["val_ir"]), nan_low(metrics["val_succ_rate"]))


TRAINER = HeightNetTrainer
