"""DGR's training recipe (the inlier network on a frozen FCGF), run by ``train.train``.

Frozen FCGF (the initial checkpoint, required: a trained FCGF or DGR model), Adam lr 1e-3
(weight decay 1e-4), exponential decay 0.9 per epoch, batch 8, 20 epochs; loss = inlier BCE
+ Procrustes loss (angle in rad + 1 x translation in m, over items with weight sum > 10;
weights below 0.005 clipped). Model selection: validation registration success of weighted
Procrustes (RTE < 10 m and RRE < 5 deg, weight sum > 10; the fork's ``best_val_metric:
succ_rate``), ties broken by the inlier precision. The FCGF features are frozen, so the
validation FMR (logged) cannot change during DGR training. The voxel size is the FCGF's.

Profiles: ``tiny`` (48 pairs x 2 epochs, 2000 points, 8 validation pairs); ``cpu`` (a
balanced BCE, lr 0.01, Procrustes weight 0.1, 30 epochs of 64 pairs: about 14 minutes on one
thread); ``full`` (the paper's, for a GPU).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from mbesreg.metrics.features import nearest_rows_torch

from ..checkpoint import model_voxel_size
from ..data import subsample
from ..fcgf.network import extract_features
from ..losses import rotation_error_rad, translation_error_m, weighted_procrustes
from ..trainer import Trainer, nan_low, point_mutual_nn
from .loss import inlier_bce_loss, procrustes_loss
from .network import DGRModel, build_dgr, correspondence_input

__all__ = ["DEFAULTS", "TRAINER", "DGRTrainer"]

#: Training parameters: ``common`` values, then per-profile values.
DEFAULTS: dict[str, dict] = {
    "common": {
        "voxel_size_m": None,  # None: the FCGF's training voxel size
        "pos_radius_m": 1.5,
        "lr": 1e-3,
        "weight_decay": 1e-4,
        "adam_betas": [0.9, 0.999],
        "exp_gamma": 0.9,
        "clip_weight_thresh": 0.005,
        "bce_weight": 1.0,
        "balanced_bce": False,
        "procrustes_weight": 1.0,
        "trans_weight": 1.0,
        "min_weight_sum": 10.0,
        "success_rte_m": 10.0,
        "success_rre_deg": 5.0,
        "ir_threshold_m": 2.0,
        "fmr_threshold": 0.05,
        "bn_momentum": 0.05,
        "deterministic": True,
    },
    "cpu": {
        "pos_radius_m": 2.0,
        "lr": 0.01,
        "exp_gamma": 0.95,
        "balanced_bce": True,
        "procrustes_weight": 0.1,
        "epochs": 30,
        "batch_size": 4,
        "max_pairs_per_epoch": 64,
        "max_points": None,
        "max_val_pairs": None,
    },
    "tiny": {
        "epochs": 2,
        "batch_size": 4,
        "max_pairs_per_epoch": 48,
        "max_points": 2000,
        "max_val_pairs": 8,
    },
    "full": {
        "epochs": 20,
        "batch_size": 8,
        "max_pairs_per_epoch": None,
        "max_points": None,
        "max_val_pairs": 30,
    },
}


class DGRTrainer(Trainer):
    """DGR's inlier-network training on frozen FCGF features; selection by validation
    registration success, then inlier precision."""

    method = "dgr"

    @classmethod
    def prepare_params(cls, params: dict, init_model) -> dict:
        """The inlier network learns on the FCGF's features: at the FCGF's voxel size."""
        if init_model is not None:
            params["voxel_size_m"] = model_voxel_size(
                init_model, params["voxel_size_m"], method="dgr training"
            )
        return params

    def build(self, init_model) -> None:
        p = self.p
        if init_model is None:
            raise ValueError(
                "DGR training needs a trained FCGF: pass init_checkpoint (or fcgf_checkpoint)"
            )
        fcgf = init_model.fcgf if isinstance(init_model, DGRModel) else init_model
        fcgf = copy.deepcopy(fcgf).cpu()
        model = build_dgr(p["profile"], fcgf)
        model.inlier = type(model.inlier)(**{**model.inlier.arch, "bn_momentum": p["bn_momentum"]})
        self.model = model.to(self.device)
        self.model.freeze_fcgf()
        self.optimizer = torch.optim.Adam(
            self.model.inlier.parameters(),
            lr=p["lr"],
            betas=tuple(p["adam_betas"]),
            weight_decay=p["weight_decay"],
        )
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, p["exp_gamma"])
        self._val_cache: dict[int, dict] = {}

    def _putative(self, pair, max_points):
        p = self.p
        src = subsample(pair.points_src, max_points, self.np_rng)
        ref = subsample(pair.points_ref, max_points, self.np_rng)
        vs, fs = extract_features(self.model.fcgf, src, p["voxel_size_m"])
        vr, fr = extract_features(self.model.fcgf, ref, p["voxel_size_m"])
        nn_idx = nearest_rows_torch(fs, fr).cpu().numpy()
        x0 = vs.points
        x1 = vr.points[nn_idx]
        T = pair.T_ref_src_gt
        d = np.linalg.norm(x0 @ T[:3, :3].T + T[:3, 3] - x1, axis=1)
        labels = d < p["pos_radius_m"]
        return {
            "vs": vs,
            "vr": vr,
            "fs": fs,
            "fr": fr,
            "nn": nn_idx,
            "x0": x0,
            "x1": x1,
            "labels": labels,
            "T": T,
        }

    def _forward(self, items):
        x = correspondence_input(
            [(it["vs"].coords, it["vr"].coords[it["nn"]]) for it in items], self.device
        )
        logits = self.model.inlier(x).feats.reshape(-1)
        weights = torch.sigmoid(logits)
        thr = self.p["clip_weight_thresh"]
        if thr > 0:
            weights = torch.where(weights > thr, weights, torch.zeros_like(weights))
        Rs, ts, ws = [], [], []
        start = 0
        for it in items:
            n = len(it["x0"])
            w = weights[start : start + n]
            start += n
            R, t, wsum = weighted_procrustes(
                torch.from_numpy(it["x0"]).float().to(self.device),
                torch.from_numpy(it["x1"]).float().to(self.device),
                w,
            )
            Rs.append(R)
            ts.append(t)
            ws.append(wsum)
        return logits, torch.stack(Rs), torch.stack(ts), torch.stack(ws)

    def train_step(self, pairs) -> float | None:
        p = self.p
        items = [self._putative(pair, p["max_points"]) for pair in pairs]
        logits, Rs, ts, ws = self._forward(items)
        T_gt = torch.from_numpy(np.stack([it["T"] for it in items])).float().to(self.device)
        labels = torch.from_numpy(np.concatenate([it["labels"] for it in items])).to(self.device)
        proc, _ = procrustes_loss(
            Rs,
            ts,
            T_gt[:, :3, :3],
            T_gt[:, :3, 3],
            ws,
            trans_weight=p["trans_weight"],
            min_weight_sum=p["min_weight_sum"],
        )
        loss = p["bce_weight"] * inlier_bce_loss(logits, labels, balanced=p["balanced_bce"])
        if proc is not None:
            loss = loss + p["procrustes_weight"] * proc
        if not bool(torch.isfinite(loss)):
            return None
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grads_ok = all(
            bool(torch.isfinite(q.grad).all())
            for q in self.model.inlier.parameters()
            if q.grad is not None
        )
        if grads_ok:
            self.optimizer.step()
            self.stepped = True
        else:
            self.optimizer.zero_grad(set_to_none=True)
        return float(loss.item())

    def _val_item(self, i: int) -> dict:
        if i not in self._val_cache:
            pair = self.val_pairs[i]
            it = self._putative(pair, None)
            matches = point_mutual_nn(it["vs"], it["fs"], it["vr"], it["fr"])
            it["ir"] = self.pair_inlier_ratio(pair, *matches)
            for k in ("fs", "fr"):
                it.pop(k)
            self._val_cache[i] = it
        return self._val_cache[i]

    @torch.no_grad()
    def validate(self) -> dict:
        p = self.p
        self.model.eval()
        ok, irs, precisions, base = [], [], [], []
        for i in self.val_indices():
            it = self._val_item(i)
            logits, Rs, ts, ws = self._forward([it])
            T = torch.from_numpy(it["T"]).float().to(self.device)
            rre = math.degrees(float(rotation_error_rad(Rs, T[:3, :3].unsqueeze(0))[0]))
            rte = float(translation_error_m(ts, T[:3, 3].unsqueeze(0))[0])
            ok.append(
                rte < p["success_rte_m"]
                and rre < p["success_rre_deg"]
                and float(ws[0]) > p["min_weight_sum"]
            )
            irs.append(it["ir"])
            pred = (torch.sigmoid(logits) > 0.5).cpu().numpy()
            precisions.append(float(it["labels"][pred].mean()) if pred.any() else 0.0)
            base.append(float(it["labels"].mean()))
        nan = float("nan")
        return {
            **self.match_metrics(irs),
            "val_succ_rate": float(np.mean(ok)) if ok else nan,
            "val_inlier_precision": float(np.mean(precisions)) if precisions else nan,
            "val_putative_inlier_ratio": float(np.mean(base)) if base else nan,
        }

    def selection_key(self, metrics: dict) -> tuple:
        return (nan_low(metrics["val_succ_rate"]), nan_low(metrics["val_inlier_precision"]))


TRAINER = DGRTrainer
