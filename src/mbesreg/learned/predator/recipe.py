"""Predator's training recipe (the MBES fork's), run by ``mbesreg.learned.train.train``.

One pair per step (the fork's collate asserts batch 1; ``batch_size`` > 1 averages the
pairs' losses into one step). Each step: the clouds as given (``max_points`` subsamples
them), ground-truth correspondences within ``overlap_radius_m`` (1.5 m, the dataset's), the
collate at ``voxel_size_m`` (first_subsampling_dl) and loss = ``w_circle`` x circle +
``w_overlap`` x overlap BCE + ``w_saliency`` x matchability BCE (:mod:`.loss`), where the
saliency weight starts at 0 and is 1 after every epoch whose validation feature-match recall
(the loss's, on at most 256 correspondences) exceeds ``saliency_recall_threshold`` (0.3),
else 0 again (the fork's switch). A step whose loss or gradients are not finite is skipped
(the fork's ``validate_gradient``), and so is a pair too small for the GNN's k-NN graph
(the fork's ``try``/``except``; in validation such a pair counts with inlier ratio 0).
SGD (momentum 0.98, weight decay 1e-6), ExponentialLR 0.95 stepped per epoch, lr 0.05
(paper and train yaml; the evaluated snapshot's folder says ``lr.005``: pass
``lr: 0.005``), 10 epochs from scratch (the fork's yaml: KITTI
initialisation, pass converted KITTI weights as the initial checkpoint).

``neighbor_limits`` null calibrates the neighbour caps on the training pairs as the fork
does (80 % of the neighbourhoods fit, :func:`~.ops.calibrate_neighbors`); the caps become
part of the model's ``arch``. Model selection (``selection``): ``last`` (the fork evaluated
the epoch-10 snapshot; the ``full`` default), ``recall`` (the fork's ``best_recall``) or
``fmr`` (validation FMR then mean IR of mutual-NN feature matches at ``ir_threshold_m``, as
the other recipes; ``tiny`` and ``cpu``).

Profiles: ``tiny`` (1/8 width, 2 epochs of 8 pairs of 2000 points, 4 validation pairs; for
tests and CI), ``cpu`` (1/4 width, 10 epochs of 48 pairs of 7000 points, lr 0.005: 2.5 s a
step on one thread, about 2 minutes an epoch plus validation; see
``docs/decisions/learned-cpu-cost.md``) and ``full`` (the paper's, for a GPU: 6.5 s a step
on one CPU thread).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..data import ground_truth_matches, subsample
from ..trainer import Trainer, nan_low, validation_mutual_nn
from .loss import predator_loss
from .network import build_predator
from .ops import calibrate_neighbors

__all__ = ["DEFAULTS", "TRAINER", "PredatorTrainer"]

#: Training parameters: ``common`` values, then per-profile values.
DEFAULTS: dict[str, dict] = {
    "common": {
        "voxel_size_m": 1.0,
        "overlap_radius_m": 1.5,
        "pos_radius_m": 1.5,
        "safe_radius_m": 4.5,
        "matchability_radius_m": 2.0,
        "pos_margin": 0.1,
        "neg_margin": 1.4,
        "log_scale": 16.0,
        "max_correspondences": 256,
        "w_circle": 1.0,
        "w_overlap": 1.0,
        "w_saliency": 0.0,
        "saliency_recall_threshold": 0.3,
        "lr": 0.05,
        "momentum": 0.98,
        "weight_decay": 1e-6,
        "exp_gamma": 0.95,
        "neighbor_limits": None,
        "selection": "fmr",
        "ir_threshold_m": 2.0,
        "fmr_threshold": 0.05,
        "deterministic": True,
    },
    "tiny": {
        "epochs": 2,
        "batch_size": 1,
        "max_pairs_per_epoch": 8,
        "max_points": 2000,
        "max_val_pairs": 4,
    },
    "cpu": {
        "lr": 0.005,
        "epochs": 10,
        "batch_size": 1,
        "max_pairs_per_epoch": 48,
        "max_points": None,
        "max_val_pairs": None,
    },
    "full": {
        "selection": "last",
        "epochs": 10,
        "batch_size": 1,
        "max_pairs_per_epoch": None,
        "max_points": None,
        "max_val_pairs": None,
    },
}

_SELECTIONS = ("last", "recall", "fmr")


class PredatorTrainer(Trainer):
    """Predator's training (circle + overlap + switched saliency losses, SGD)."""

    method = "predator"

    def build(self, init_model) -> None:
        p = self.p
        if p["selection"] not in _SELECTIONS:
            raise ValueError(f"unknown selection {p['selection']!r}; use one of {_SELECTIONS}")
        limits = p["neighbor_limits"]
        if limits is None:
            limits = calibrate_neighbors(
                (self.train_pairs[i].points_src, self.train_pairs[i].points_ref)
                for i in range(len(self.train_pairs))
            )
        model = build_predator(
            p["profile"], first_subsampling_dl=float(p["voxel_size_m"]), neighbor_limits=limits
        )
        if init_model is not None:
            if getattr(init_model, "method", None) != "predator":
                raise ValueError("the initial checkpoint is not a Predator model")
            keys = ("first_feats_dim", "gnn_feats_dim", "final_feats_dim", "num_kernel_points")
            if any(init_model.arch[k] != model.arch[k] for k in keys):
                raise ValueError(
                    "the initial Predator checkpoint does not match the profile's architecture"
                )
            model.load_state_dict(init_model.state_dict())
        model.voxel_size_m = float(p["voxel_size_m"])
        self.model = model.to(self.device)
        self.optimizer = torch.optim.SGD(
            self.model.parameters(),
            lr=p["lr"],
            momentum=p["momentum"],
            weight_decay=p["weight_decay"],
        )
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, p["exp_gamma"])
        self.w_saliency = float(p["w_saliency"])
        self._epochs_validated = 0

    def try_resume(self, config: dict) -> int | None:
        epoch = super().try_resume(config)
        if epoch is not None:
            self._epochs_validated = len(self.rows)
            if self.rows:
                self._switch_saliency(self.rows[-1].get("val_recall", float("nan")))
        return epoch

    def _switch_saliency(self, recall: float) -> None:
        if math.isfinite(recall):
            self.w_saliency = 1.0 if recall > self.p["saliency_recall_threshold"] else 0.0

    def _pair_losses(self, src, ref, T, rng):
        p = self.p
        corr = ground_truth_matches(src, ref, T, p["overlap_radius_m"])
        batch = self.model.collate(src, ref).to(self.device)
        feats, overlap, saliency = self.model(batch)
        n = len(src)
        return predator_loss(
            torch.from_numpy(src),
            torch.from_numpy(ref),
            feats[:n],
            feats[n:],
            overlap,
            saliency,
            torch.from_numpy(corr),
            torch.from_numpy(np.asarray(T)),
            pos_radius_m=p["pos_radius_m"],
            safe_radius_m=p["safe_radius_m"],
            matchability_radius_m=p["matchability_radius_m"],
            max_points=p["max_correspondences"],
            pos_margin=p["pos_margin"],
            neg_margin=p["neg_margin"],
            log_scale=p["log_scale"],
            rng=rng,
        ), feats

    def _total(self, stats) -> torch.Tensor:
        p = self.p
        return (
            p["w_circle"] * stats["circle_loss"]
            + p["w_overlap"] * stats["overlap_loss"]
            + self.w_saliency * stats["saliency_loss"]
        )

    def train_step(self, pairs) -> float | None:
        p = self.p
        self.optimizer.zero_grad(set_to_none=True)
        values = []
        for pair in pairs:
            src = subsample(pair.points_src, p["max_points"], self.np_rng)
            ref = subsample(pair.points_ref, p["max_points"], self.np_rng)
            try:
                stats, _ = self._pair_losses(src, ref, pair.T_ref_src_gt, self.np_rng)
            except ValueError:  # too few coarse points for the GNN: skipped, as the fork
                continue
            loss = self._total(stats)
            if not bool(torch.isfinite(loss)):
                continue
            (loss / len(pairs)).backward()
            values.append(float(loss.detach()))
        if not values:
            self.optimizer.zero_grad(set_to_none=True)
            return None
        grads = [q.grad for q in self.model.parameters() if q.grad is not None]
        grads_ok = all(bool(torch.isfinite(g).all()) for g in grads)
        if grads_ok:
            self.optimizer.step()
            self.stepped = True
        self.optimizer.zero_grad(set_to_none=True)
        return float(np.mean(values))

    @torch.no_grad()
    def validate(self) -> dict:
        self.model.eval()
        irs, recalls = [], []
        terms: dict[str, list] = {"circle_loss": [], "overlap_loss": [], "saliency_loss": []}
        for i in self.val_indices():
            pair = self.val_pairs[i]
            src = np.asarray(pair.points_src, dtype=np.float64)
            ref = np.asarray(pair.points_ref, dtype=np.float64)
            rng = np.random.default_rng([self.seed, 3, i])
            try:
                stats, feats = self._pair_losses(src, ref, pair.T_ref_src_gt, rng)
            except ValueError:  # too few coarse points for the GNN: no matches
                irs.append(0.0)
                continue
            f = feats.float().cpu().numpy()
            irs.append(
                self.pair_inlier_ratio(pair, *validation_mutual_nn(f[: len(src)], f[len(src) :]))
            )
            recalls.append(float(stats["recall"]))
            for k in terms:
                terms[k].append(float(stats[k]))
        self._epochs_validated += 1
        nan = float("nan")
        out = {
            **self.match_metrics(irs),
            "val_recall": float(np.nanmean(recalls)) if np.isfinite(recalls).any() else nan,
        }
        for k, v in terms.items():
            out[f"val_{k}"] = float(np.nanmean(v)) if np.isfinite(v).any() else nan
        out["w_saliency"] = self.w_saliency  # the weight the epoch trained with
        self._switch_saliency(out["val_recall"])
        return out

    def selection_key(self, metrics: dict) -> tuple:
        sel = self.p["selection"]
        if sel == "last":
            return (float(self._epochs_validated),)
        if sel == "recall":
            return (nan_low(metrics["val_recall"]), nan_low(metrics["val_fmr"]))
        return (nan_low(metrics["val_fmr"]), nan_low(metrics["val_ir"]))


TRAINER = PredatorTrainer
