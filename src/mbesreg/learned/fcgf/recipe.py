"""FCGF's training recipe (hardest-contrastive loss), run by ``train.train``.

Adam (weight decay 1e-4) with OneCycle, max lr 0.01 (torch's defaults otherwise: 30 %
warm-up, div factors 25 and 1e4, beta1 cycled 0.85-0.95), stepped per iteration
(``onecycle_extra_epoch_step`` adds the fork's additional per-epoch step; ``scheduler="exp"``
with ``exp_gamma`` 0.99 and ``lr`` 0.003 is the repository's stale ``train.yaml``); batch 4
(paper; the MBES data config says 2: ``tiny`` and ``cpu`` use 2); margins 0.4 / 3.0,
positives = ground-truth matches within 1.5 m; up to 1024 positives and 256 hard-negative
candidates per batch; 100 epochs (paper, fine-tuned from KITTI: pass that checkpoint as the
initial weights). Model selection: validation FMR (mutual-NN feature matches with inlier
ratio > 5 % at 2 m), ties broken by the mean inlier ratio.

Profiles: ``tiny`` (48 pairs x 2 epochs, 2000 points per cloud, 8 validation pairs: about a
minute, for tests and CI); ``cpu`` (the recipe that learns on a CPU: half width, 2 m voxels,
positives within 2 m, FCGF's own margins 0.1 / 1.4, 40 epochs of 64 pairs of 7000 points:
about 21 minutes on one thread); ``full`` (the paper's, for a GPU).
"""

from __future__ import annotations

import numpy as np
import torch

from ..data import ground_truth_matches, subsample, voxelize
from ..trainer import Trainer, nan_low, point_mutual_nn
from .loss import hardest_contrastive_loss
from .network import batched_input, build_fcgf, extract_features

__all__ = ["DEFAULTS", "TRAINER", "FCGFTrainer"]

#: Training parameters: ``common`` values, then per-profile values.
DEFAULTS: dict[str, dict] = {
    "common": {
        "voxel_size_m": 1.0,
        "pos_radius_m": 1.5,
        "pos_margin": 0.4,
        "neg_margin": 3.0,
        "neg_weight": 1.0,
        "num_pos_per_batch": 1024,
        "num_hn_samples_per_batch": 256,
        "lr": 0.01,
        "weight_decay": 1e-4,
        "adam_betas": [0.9, 0.999],
        "scheduler": "onecycle",
        "onecycle_pct_start": 0.3,
        "onecycle_div_factor": 25.0,
        "onecycle_final_div_factor": 1e4,
        "onecycle_extra_epoch_step": False,
        "exp_gamma": 0.99,
        "bn_momentum": 0.05,
        "ir_threshold_m": 2.0,
        "fmr_threshold": 0.05,
        "deterministic": True,
    },
    "tiny": {
        "epochs": 2,
        "batch_size": 2,
        "max_pairs_per_epoch": 48,
        "max_points": 2000,
        "max_val_pairs": 8,
    },
    "cpu": {
        "voxel_size_m": 2.0,
        "pos_radius_m": 2.0,
        "pos_margin": 0.1,
        "neg_margin": 1.4,
        "epochs": 40,
        "batch_size": 2,
        "max_pairs_per_epoch": 64,
        "max_points": None,
        "max_val_pairs": None,
    },
    "full": {
        "epochs": 100,
        "batch_size": 4,
        "max_pairs_per_epoch": None,
        "max_points": None,
        "max_val_pairs": None,
    },
}


class FCGFTrainer(Trainer):
    """FCGF's hardest-contrastive training; model selection by validation FMR, then IR."""

    method = "fcgf"

    def build(self, init_model) -> None:
        p = self.p
        model = build_fcgf(p["profile"], bn_momentum=p["bn_momentum"])
        if getattr(init_model, "method", None) == "dgr":  # a DGR model: its FCGF
            init_model = init_model.fcgf
        if init_model is not None:
            if init_model.arch["channels"] != model.arch["channels"] or (
                init_model.arch["tr_channels"] != model.arch["tr_channels"]
            ):
                raise ValueError("fcgf_checkpoint does not match the FCGF profile's architecture")
            model.load_state_dict(init_model.state_dict())
        self.model = model.to(self.device)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(),
            lr=p["lr"],
            betas=tuple(p["adam_betas"]),
            weight_decay=p["weight_decay"],
        )
        if p["scheduler"] == "onecycle":
            total = p["epochs"] * self.steps_per_epoch()
            if p["onecycle_extra_epoch_step"]:
                total += p["epochs"]
            self.scheduler = torch.optim.lr_scheduler.OneCycleLR(
                self.optimizer,
                max_lr=p["lr"],
                total_steps=total,
                pct_start=p["onecycle_pct_start"],
                div_factor=p["onecycle_div_factor"],
                final_div_factor=p["onecycle_final_div_factor"],
            )
        elif p["scheduler"] == "exp":
            self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, p["exp_gamma"])
        else:
            raise ValueError(f"unknown scheduler {p['scheduler']!r}; use 'onecycle' or 'exp'")

    def _sample(self, pair):
        p = self.p
        src = subsample(pair.points_src, p["max_points"], self.np_rng)
        ref = subsample(pair.points_ref, p["max_points"], self.np_rng)
        vs = voxelize(src, p["voxel_size_m"])
        vr = voxelize(ref, p["voxel_size_m"])
        pos = ground_truth_matches(vs.points, vr.points, pair.T_ref_src_gt, p["pos_radius_m"])
        return vs, vr, pos

    def train_step(self, pairs) -> float | None:
        p = self.p
        items = [self._sample(pair) for pair in pairs]
        off0 = off1 = 0
        pos_all = []
        for vs, vr, pos in items:
            pos_all.append(pos + np.array([off0, off1]))
            off0 += len(vs)
            off1 += len(vr)
        pos_all = torch.from_numpy(np.concatenate(pos_all, axis=0))
        loss_value = None
        if len(pos_all):
            f0 = self.model(batched_input([v.coords for v, _, _ in items], self.device)).feats
            f1 = self.model(batched_input([v.coords for _, v, _ in items], self.device)).feats
            loss, _, _ = hardest_contrastive_loss(
                f0,
                f1,
                pos_all,
                pos_margin=p["pos_margin"],
                neg_margin=p["neg_margin"],
                neg_weight=p["neg_weight"],
                num_pos=p["num_pos_per_batch"],
                num_hn_samples=p["num_hn_samples_per_batch"],
                generator=self.gen,
            )
            self.optimizer_step(loss)
            loss_value = float(loss.item())
            if p["scheduler"] == "onecycle":
                self.scheduler.step()
        return loss_value

    def end_epoch(self) -> None:
        if self.stepped and (self.p["scheduler"] == "exp" or self.p["onecycle_extra_epoch_step"]):
            self.scheduler.step()

    def validate(self) -> dict:
        p = self.p
        irs = []
        self.model.eval()
        for i in self.val_indices():
            pair = self.val_pairs[i]
            vs, fs = extract_features(self.model, pair.points_src, p["voxel_size_m"])
            vr, fr = extract_features(self.model, pair.points_ref, p["voxel_size_m"])
            irs.append(self.pair_inlier_ratio(pair, *point_mutual_nn(vs, fs, vr, fr)))
        return self.match_metrics(irs)

    def selection_key(self, metrics: dict) -> tuple:
        return (nan_low(metrics["val_fmr"]), nan_low(metrics["val_ir"]))


TRAINER = FCGFTrainer
