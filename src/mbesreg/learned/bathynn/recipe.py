"""BathyNN's training recipe (weighted triplet loss, :mod:`.loss`), run by ``train.train``.

The fork (``mbes_train.py``): Adam lr 1e-5 (torch's betas, no weight decay), StepLR
gamma 0.95 stepped once per epoch, batch 16, 10 epochs fine-tuned from the Antarctica-2019
model ``sin0627_19.pt`` (epoch 19 -> 29; pass such weights as the initial model, e.g.
:func:`.convert.load_upstream_checkpoint`). Every cloud is resampled to exactly
``max_points`` (the fork's ``SIZE_SUBMAP``, 7000) points in a random order: without
replacement when it has as many, else all of them plus repeats drawn with replacement (the
fork's ``Resampler``); a cloud with fewer points than the keypoint candidates
(``0.73 * max_points``) raises ``ValueError``. 512 keypoints per source cloud (FPS over the
5110 candidates nearest its centre in XY). Batches without any anchor are skipped (no step).

Model selection: validation FMR (mutual-NN matches of the per-point descriptors of all
points with inlier ratio > 5 % at 2 m), ties broken by the mean inlier ratio; the fork
logged the validation triplet loss only.

Profiles: ``tiny`` (2000-point clouds, 128 keypoints, lr 1e-3, 2 epochs of 8 pairs: seconds,
for tests and CI); ``cpu`` (the full network from scratch on a CPU: 7000 points, lr 1e-3,
batch 4, 10 epochs of 64 pairs, 8 validation pairs; measured on one thread of the shared
2-core machine (``docs/decisions/learned-cpu-cost.md``): 1.2-1.7 s per training pair at batch
1, 2.3 s per pair at batch 4, 1.6-2.4 s per validation pair, so under 30 min); ``full``
(the fork's, for a GPU).
"""

from __future__ import annotations

import numpy as np
import torch

from ..trainer import Trainer, nan_low, validation_mutual_nn
from .infer import extract
from .loss import LOSS_DEFAULTS, training_loss
from .network import BathyNN, build_bathynn

__all__ = ["DEFAULTS", "TRAINER", "BathyNNTrainer", "resample_exact"]

#: Training parameters: ``common`` values, then per-profile values.
DEFAULTS: dict[str, dict] = {
    "common": {
        **LOSS_DEFAULTS,
        "lr": 1e-5,
        "adam_betas": [0.9, 0.999],
        "weight_decay": 0.0,
        "step_gamma": 0.95,
        "step_size_epochs": 1,
        "num_keypoints": None,  # None: the profile's (512; tiny 128)
        "ir_threshold_m": 2.0,
        "fmr_threshold": 0.05,
        "deterministic": True,
    },
    "tiny": {
        "lr": 1e-3,
        "epochs": 2,
        "batch_size": 2,
        "max_pairs_per_epoch": 8,
        "max_points": 2000,
        "max_val_pairs": 2,
    },
    "cpu": {
        "lr": 1e-3,
        "epochs": 10,
        "batch_size": 4,
        "max_pairs_per_epoch": 64,
        "max_points": 7000,
        "max_val_pairs": 8,
    },
    "full": {
        "epochs": 10,
        "batch_size": 16,
        "max_pairs_per_epoch": None,
        "max_points": 7000,
        "max_val_pairs": None,
    },
}


def resample_exact(points: np.ndarray, n: int, n_min: int, rng: np.random.Generator) -> np.ndarray:
    """Exactly ``n`` rows of ``points`` in a random order (the fork's ``Resampler``): without
    replacement when there are as many, else all rows plus ``n - N`` repeats; fewer than
    ``n_min`` rows raise ``ValueError``."""
    N = len(points)
    if N < n_min:
        raise ValueError(
            f"bathynn: a cloud of {N} points is too small: the model samples {n_min} keypoint "
            f"candidates per {n}-point submap"
        )
    if N >= n:
        return points[rng.permutation(N)[:n]]
    idx = np.concatenate([rng.permutation(N), rng.choice(N, n - N, replace=True)])
    return points[idx]


class BathyNNTrainer(Trainer):
    """BathyNN's weighted-triplet training; selection by validation FMR, then IR."""

    method = "bathynn"

    def build(self, init_model) -> None:
        p = self.p
        overrides = {}
        if p["max_points"] is not None:
            overrides["size_submap"] = int(p["max_points"])
        if p["num_keypoints"] is not None:
            overrides["num_keypoints"] = int(p["num_keypoints"])
        model = build_bathynn(p["profile"], **overrides)
        if init_model is not None:
            if not isinstance(init_model, BathyNN):
                raise ValueError(
                    f"the initial weights are a {getattr(init_model, 'method', '?')!r} model, "
                    "not a BathyNN one"
                )
            try:
                model.load_state_dict(init_model.state_dict(), strict=True)
            except RuntimeError as e:
                raise ValueError(f"the initial weights do not fit BathyNN: {e}") from e
        self.model = model.to(self.device)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(),
            lr=p["lr"],
            betas=tuple(p["adam_betas"]),
            weight_decay=p["weight_decay"],
        )
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=int(p["step_size_epochs"]), gamma=p["step_gamma"]
        )

    def _batch(self, pairs):
        n = int(self.model.arch["size_submap"])
        n_min = self.model.min_points
        src = [resample_exact(pr.points_src, n, n_min, self.np_rng) for pr in pairs]
        ref = [resample_exact(pr.points_ref, n, n_min, self.np_rng) for pr in pairs]
        T = [np.asarray(pr.T_ref_src_gt, dtype=np.float64) for pr in pairs]

        def t(a):
            return torch.from_numpy(np.stack(a).astype(np.float32)).to(self.device)

        return t(src), t(ref), t(T)

    def train_step(self, pairs) -> float | None:
        src, ref, T = self._batch(pairs)
        loss, _ = training_loss(self.model, src, ref, T, self.p, self.gen)
        if loss is None or not bool(torch.isfinite(loss)):
            return None
        self.optimizer_step(loss)
        return float(loss.item())

    @torch.no_grad()
    def validate(self) -> dict:
        irs = []
        for i in self.val_indices():
            pair = self.val_pairs[i]
            fs = extract(self.model, pair.points_src, seed=self.seed + 2 * i).features
            fr = extract(self.model, pair.points_ref, seed=self.seed + 2 * i + 1).features
            irs.append(self.pair_inlier_ratio(pair, *validation_mutual_nn(fs, fr)))
        return self.match_metrics(irs)

    def selection_key(self, metrics: dict) -> tuple:
        return (nan_low(metrics["val_fmr"]), nan_low(metrics["val_ir"]))


TRAINER = BathyNNTrainer
