"""The training loop the recipes subclass: :class:`Trainer` (epochs, resume, model
selection, logging, checkpoints) and the helpers the recipes share.

:func:`mbesreg.learned.train.train` picks a method's recipe and runs its :class:`Trainer`
(the outputs, resuming and determinism are described there). This module sits below the
method packages, whose recipes import it; :mod:`mbesreg.learned.train` sits above them.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from mbesreg._atomic import atomic_file
from mbesreg.metrics.features import mutual_nearest_neighbours

from .checkpoint import load_checkpoint, save_checkpoint

__all__ = [
    "CHECKPOINT_NAME",
    "PARTIAL_NAME",
    "Trainer",
    "inlier_ratio",
    "nan_low",
    "point_mutual_nn",
    "validation_mutual_nn",
]

#: The final and the per-epoch checkpoint files in ``out_dir``.
CHECKPOINT_NAME = "checkpoint.pt"
PARTIAL_NAME = "checkpoint.partial.pt"


def _on_epoch_saved(epoch: int) -> None:
    """Called after each epoch's partial checkpoint is on disk (a hook for tests)."""


def inlier_ratio(points_src, points_ref, T, idx_src, idx_ref, threshold_m) -> float:
    """Fraction of matches ``(idx_src, idx_ref)`` within ``threshold_m`` after mapping the
    source points by ``T`` (the ground-truth ``T_ref_src``); 0 without matches."""
    from mbesreg.metrics.features import correspondence_distances

    if len(idx_src) == 0:
        return 0.0
    d = correspondence_distances(points_src, points_ref, idx_src, idx_ref, T)
    return float(np.mean(d < threshold_m))


def validation_mutual_nn(features_src, features_ref) -> tuple[np.ndarray, np.ndarray]:
    """The validation's feature matches: :func:`mbesreg.metrics.mutual_nearest_neighbours`
    by float32 torch ``cdist`` (about 3x faster than the k-d tree on 7000 x 32-D features;
    the same pairs as the benchmark's float64 search except where descriptors tie, e.g. two
    points of one voxel sharing its feature), every row matched, as int64
    ``(idx_src, idx_ref)`` ordered by source."""
    return mutual_nearest_neighbours(features_src, features_ref, search="torch", order="src",
                                     dedupe=False, index_dtype=np.int64)  # fmt: skip


def point_mutual_nn(vox_src, feats_src, vox_ref, feats_ref):
    """:func:`validation_mutual_nn` of per-point features (each point gets its voxel's)."""
    fs = feats_src.detach().float().cpu().numpy()[vox_src.inverse]
    fr = feats_ref.detach().float().cpu().numpy()[vox_ref.inverse]
    return validation_mutual_nn(fs, fr)


class Trainer:
    """The shared training loop: epochs, resume, model selection, logging, checkpoints.

    A recipe subclasses it and implements :meth:`build` (``self.model``, ``self.optimizer``,
    ``self.scheduler``), :meth:`train_step` (one optimiser step on a batch of pairs, setting
    ``self.stepped``; :meth:`optimizer_step` does the usual one), :meth:`validate` (a dict
    with at least ``val_fmr`` and ``val_ir``) and :meth:`selection_key` (larger is better);
    optionally :meth:`end_epoch` (default: step ``self.scheduler`` once per epoch after the
    first optimiser step) and :meth:`prepare_params`. It gets ``self.p`` (the resolved
    parameters), ``self.device``, ``self.gen`` (a torch generator for sampling) and
    ``self.np_rng`` (a numpy generator), both seeded from ``seed`` and saved with the state.
    """

    method = ""

    def __init__(self, train_pairs, val_pairs, out_dir, params, device, seed, progress):
        self.time_limit_s: float | None = None
        #: validate the initial weights as "epoch 0", a candidate of the model selection
        #: (fine-tuning: the result is never worse on the validation pairs than its start)
        self.validate_initial = False
        self.train_pairs = train_pairs
        self.val_pairs = val_pairs
        self.out_dir = Path(out_dir)
        self.p = params
        self.device = device
        self.seed = int(seed)
        self.progress = progress
        self.gen = torch.Generator().manual_seed(self.seed + 1)
        self.np_rng = np.random.default_rng([self.seed, 2])
        self.rows: list[dict] = []
        self.best: dict = {"epoch": None, "key": None, "state": None}
        self.start_epoch = 1
        self.stepped = False  # whether the optimiser has stepped (schedulers step after it)

    # --- to implement -----------------------------------------------------------------
    @classmethod
    def prepare_params(cls, params: dict, init_model) -> dict:
        """Adjust the resolved parameters to the initial model before training (no-op)."""
        return params

    def build(self, init_model) -> None:
        raise NotImplementedError

    def train_step(self, pairs) -> float | None:
        raise NotImplementedError

    def validate(self) -> dict:
        raise NotImplementedError

    def selection_key(self, metrics: dict) -> tuple:
        raise NotImplementedError

    # --- shared -------------------------------------------------------------------------
    def pair_inlier_ratio(self, pair, idx_src, idx_ref) -> float:
        """IR of feature matches ``(idx_src, idx_ref)`` (indices into the pair's clouds) at
        ``ir_threshold_m`` under the pair's ground truth."""
        return inlier_ratio(
            pair.points_src,
            pair.points_ref,
            pair.T_ref_src_gt,
            idx_src,
            idx_ref,
            self.p["ir_threshold_m"],
        )

    def match_metrics(self, irs) -> dict:
        """``val_fmr`` (share of pairs with IR > ``fmr_threshold``) and ``val_ir`` (mean IR)
        of the validation pairs' inlier ratios; NaN without pairs."""
        irs = np.asarray(irs, dtype=np.float64)
        if not len(irs):
            return {"val_fmr": float("nan"), "val_ir": float("nan")}
        return {
            "val_fmr": float(np.mean(irs > self.p["fmr_threshold"])),
            "val_ir": float(np.mean(irs)),
        }

    def steps_per_epoch(self) -> int:
        n = len(self.train_pairs)
        if self.p["max_pairs_per_epoch"] is not None:
            n = min(n, int(self.p["max_pairs_per_epoch"]))
        return max(1, math.ceil(n / int(self.p["batch_size"])))

    def epoch_batches(self) -> list[list[int]]:
        order = self.np_rng.permutation(len(self.train_pairs))
        if self.p["max_pairs_per_epoch"] is not None:
            order = order[: int(self.p["max_pairs_per_epoch"])]
        b = int(self.p["batch_size"])
        return [order[i : i + b].tolist() for i in range(0, len(order), b)]

    def val_indices(self) -> list[int]:
        n = len(self.val_pairs)
        if self.p["max_val_pairs"] is not None:
            n = min(n, int(self.p["max_val_pairs"]))
        return list(range(n))

    def rng_state(self) -> dict:
        state = {
            "torch": torch.get_rng_state(),
            "sampler": self.gen.get_state(),
            "numpy": json.dumps(self.np_rng.bit_generator.state),
        }
        if self.device.type == "cuda":
            state["cuda"] = torch.cuda.get_rng_state(self.device)
        return state

    def set_rng_state(self, state: dict) -> None:
        torch.set_rng_state(state["torch"])
        self.gen.set_state(state["sampler"])
        self.np_rng.bit_generator.state = json.loads(state["numpy"])
        if self.device.type == "cuda" and "cuda" in state:
            torch.cuda.set_rng_state(state["cuda"], self.device)

    def model_state(self) -> dict:
        return {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()}

    def save_partial(self, epoch: int, config: dict) -> None:
        save_checkpoint(
            self.out_dir / PARTIAL_NAME,
            self.model,
            optimizer=self.optimizer,
            scheduler=self.scheduler,
            epoch=epoch,
            config=config,
            rng_state=self.rng_state(),
            extra={"log": self.rows, "best": self.best, "stepped": self.stepped},
        )

    def try_resume(self, config: dict) -> int | None:
        path = self.out_dir / PARTIAL_NAME
        if not path.exists():
            return None
        state = load_checkpoint(path)
        if state.get("config") != config:
            raise ValueError(
                f"{path} was written with a different training configuration; "
                "delete it to start afresh"
            )
        self.model.load_state_dict(state["model_state"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.set_rng_state(state["rng_state"])
        self.rows = list(state["log"])
        self.best = state["best"]
        self.start_epoch = int(state["epoch"]) + 1
        self.stepped = bool(state.get("stepped", True))
        return int(state["epoch"])

    def write_log(self) -> None:
        cols = list(self.rows[0].keys()) if self.rows else ["epoch"]
        path = self.out_dir / "train_log.csv"
        with atomic_file(path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            for r in self.rows:
                w.writerow(r)
        self.plot_log()

    def plot_log(self) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        ep = [r["epoch"] for r in self.rows]
        fig = Figure(figsize=(8, 3.2))
        FigureCanvasAgg(fig)
        ax1, ax2 = fig.subplots(1, 2)
        ax1.plot(ep, [r["train_loss"] for r in self.rows], marker="o")
        ax1.set_xlabel("epoch")
        ax1.set_ylabel("train loss")
        ax1.set_title(f"{self.method.upper()} ({self.p['profile']})")
        ax2.plot(ep, [r["val_fmr"] for r in self.rows], marker="o", label="val FMR")
        ax2.plot(ep, [r["val_ir"] for r in self.rows], marker="s", label="val mean IR")
        if self.rows and "val_succ_rate" in self.rows[0]:
            ax2.plot(ep, [r["val_succ_rate"] for r in self.rows], marker="^", label="val success")
        ax2.set_xlabel("epoch")
        ax2.set_ylim(-0.02, 1.02)
        ax2.legend(loc="best", fontsize="small")
        fig.tight_layout()
        path = self.out_dir / "train_log.png"
        with atomic_file(path) as tmp:
            fig.savefig(tmp, format="png", dpi=100, metadata={"Software": None})

    def run(self, config: dict) -> dict:
        from tqdm.auto import tqdm

        resumed = self.try_resume(config)
        epochs = int(self.p["epochs"])
        t_all = time.perf_counter()
        bar = tqdm(
            range(self.start_epoch, epochs + 1),
            desc=f"train {self.method}",
            disable=not self.progress,
            leave=False,
        )
        if self.validate_initial and self.start_epoch == 1 and not self.rows:
            t0 = time.perf_counter()
            self.model.eval()
            self._record_epoch(0, [], self.validate(), t0)
        for epoch in bar:
            t0 = time.perf_counter()
            self.model.train()
            if hasattr(self.train_pairs, "set_epoch"):
                self.train_pairs.set_epoch(epoch)
            losses = []
            for batch in self.epoch_batches():
                loss = self.train_step([self.train_pairs[i] for i in batch])
                if loss is not None:
                    losses.append(loss)
            self.end_epoch()
            row = self._record_epoch(epoch, losses, self.validate(), t0)
            self.save_partial(epoch, config)
            self.write_log()
            bar.set_postfix(loss=row["train_loss"], fmr=row["val_fmr"])
            _on_epoch_saved(epoch)
            now = time.perf_counter()
            if self.time_limit_s is not None and (now - t_all) + (now - t0) > self.time_limit_s:
                epochs = epoch  # another epoch as long as this one would end past the limit
                break
        # All epochs done: the final checkpoint holds the selected weights.
        last_state = self.model_state()
        self.model.load_state_dict(self.best["state"])
        save_checkpoint(
            self.out_dir / CHECKPOINT_NAME,
            self.model,
            optimizer=self.optimizer,
            scheduler=self.scheduler,
            epoch=epochs,
            config=config,
            rng_state=self.rng_state(),
            extra={
                "last_model_state": last_state,
                "best": {"epoch": self.best["epoch"], "key": self.best["key"]},
                "log": self.rows,
            },
        )
        (self.out_dir / PARTIAL_NAME).unlink(missing_ok=True)
        return {
            "checkpoint": str(self.out_dir / CHECKPOINT_NAME),
            "best_epoch": self.best["epoch"],
            "best_key": self.best["key"],
            "epochs": epochs,
            "resumed_from_epoch": resumed,
            "seconds": round(time.perf_counter() - t_all, 3),
            "log": self.rows,
        }

    def _record_epoch(self, epoch: int, losses: list, metrics: dict, t0: float) -> dict:
        """Log an epoch's row (its mean loss, validation metrics, learning rate and seconds
        since ``t0``) and keep its weights if they are the best so far; returns the row."""
        row = {
            "epoch": epoch,
            "train_loss": float(np.mean(losses)) if losses else float("nan"),
            **metrics,
            "lr": float(self.optimizer.param_groups[0]["lr"]),
            "seconds": round(time.perf_counter() - t0, 3),
        }
        self.rows.append(row)
        # without validation pairs the last epoch is kept
        key = list(self.selection_key(metrics)) if self.val_indices() else [float(epoch)]
        if self.best["key"] is None or key > self.best["key"]:
            self.best = {"epoch": epoch, "key": key, "state": self.model_state()}
        return row

    def optimizer_step(self, loss: torch.Tensor) -> None:
        """Zero the gradients, backpropagate ``loss``, step the optimiser, mark ``stepped``."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.stepped = True

    def end_epoch(self) -> None:
        """Step the per-epoch scheduler, once the optimiser has stepped (override for others)."""
        if self.stepped:
            self.scheduler.step()


def nan_low(x: float) -> float:
    """A metric for model selection: NaN (nothing to validate on) ranks lowest."""
    return -1.0 if x is None or not math.isfinite(x) else float(x)
