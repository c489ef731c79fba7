"""Training FCGF and DGR (the authors' recipes, with CPU-sized ``tiny`` defaults).

:func:`train` writes into ``out_dir``:

* ``checkpoint.pt``: the selected (best-validation) weights as ``model_state`` (what
  :func:`~mbesreg.learned.checkpoint.load_model` loads), the last epoch's weights as
  ``last_model_state``, optimiser, scheduler, epoch, config, profile, RNG states, ``best``;
* ``config.json``: method, resolved parameters, seed, inputs and versions;
* ``train_log.csv``: one row per epoch: ``epoch, train_loss, val_fmr, val_ir`` (FMR and mean
  inlier ratio of the mutual-NN feature matches at 2 m), for DGR also ``val_succ_rate``,
  ``val_inlier_precision`` (fraction of correct matches among those with sigmoid > 0.5) and
  ``val_putative_inlier_ratio`` (fraction of correct k=1 matches), then ``lr`` (after the
  epoch) and ``seconds`` (wall time of the epoch);
* ``train_log.png``: loss and validation curves (Agg, no timestamp metadata);
* ``provenance.json``: :func:`write_provenance` (configuration, commit, seed, data, wall
  time, the checkpoint's sha256, the training log), written last.

Interruption: after every epoch the whole state goes to ``checkpoint.partial.pt`` (written
to a temporary name, then renamed). A later call with the same configuration resumes from
it (a different configuration raises); ``checkpoint.pt`` is written, and the partial file
removed, only when all epochs are done. Seeds are fixed: model initialisation from
``seed``, pair order / point subsets / loss sampling from RNGs derived from it and saved
with the state, and ``torch.use_deterministic_algorithms`` on, so the same configuration
trains the same weights on the CPU with the same thread count, interrupted or not (on CUDA
the deterministic mode is warn-only).

Recipes (every paper-versus-code difference is a parameter; ``full`` = paper values):

FCGF (hardest-contrastive): Adam (weight decay 1e-4) with OneCycle, max lr 0.01 (torch's
defaults otherwise: 30 % warm-up, div factors 25 and 1e4, beta1 cycled 0.85-0.95), stepped
per iteration (``onecycle_extra_epoch_step`` adds the fork's additional per-epoch step;
``scheduler="exp"`` with ``exp_gamma`` 0.99 and ``lr`` 0.003 is the repository's stale
``train.yaml``); batch 4 (paper; the MBES data config says 2: ``tiny`` uses 2); margins 0.4 /
3.0, positives = ground-truth matches within 1.5 m; up to 1024 positives and 256 hard-negative
candidates per batch; 100 epochs (paper, fine-tuned from KITTI: pass that checkpoint as
``fcgf_checkpoint``). Model selection: validation FMR (mutual-NN feature matches with
inlier ratio > 5 % at 2 m), ties broken by the mean inlier ratio. (Validation finds the
mutual NNs with :func:`~mbesreg.learned.ransac.mutual_nn_torch`, 3x faster than the metric's
k-d tree and identical up to ties between equal descriptors.)

DGR: frozen FCGF (``fcgf_checkpoint``, required), Adam lr 1e-3 (weight decay 1e-4),
exponential decay 0.9 per epoch, batch 8, 20 epochs; loss = inlier BCE + Procrustes loss
(angle in rad + 1 x translation in m, over items with weight sum > 10; weights below 0.005
clipped). Model selection: validation registration success of weighted Procrustes (RTE <
10 m and RRE < 5 deg, weight sum > 10; the fork's ``best_val_metric: succ_rate``), ties
broken by the inlier precision. The FCGF features are frozen, so the validation FMR
(logged) cannot change during DGR training. Without validation pairs the last epoch is kept.

Profiles: ``tiny`` (48 pairs x 2 epochs, 2000 points per cloud, 8 validation pairs: about a
minute per method, for tests and CI); ``cpu`` (the recipe that learns on a CPU: FCGF at half
width and 2 m voxels, positives within 2 m, FCGF's margins 0.1 / 1.4, 40 epochs of 64 pairs
of 7000 points; DGR with a balanced BCE, lr 0.01, Procrustes weight 0.1, 30 epochs; about
21 and 14 minutes on one thread); ``full`` (the paper's, for a GPU). Training pairs may be a
:class:`~.data.SubmapPairs`, drawn afresh every epoch (the trainer calls ``set_epoch``).
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import time
import uuid
from pathlib import Path

import numpy as np
import torch

from .checkpoint import (
    load_checkpoint,
    load_model,
    model_voxel_size,
    save_checkpoint,
    sha256_file,
)
from .data import PairSet, as_pair_set, ground_truth_matches, subsample, voxelize
from .dgr import DGRModel, build_dgr, correspondence_input
from .fcgf import ResUNet, batched_input, build_fcgf, extract_features
from .losses import (
    hardest_contrastive_loss,
    inlier_bce_loss,
    procrustes_loss,
    rotation_error_rad,
    translation_error_m,
    weighted_procrustes,
)
from .ransac import feature_nearest_neighbours, mutual_nn_torch

__all__ = ["TRAIN_DEFAULTS", "default_params", "resolve_device", "resolve_params", "train"]

#: Training parameters per method: ``common`` values, then per-profile values.
TRAIN_DEFAULTS: dict[str, dict[str, dict]] = {
    "fcgf": {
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
    },
    "dgr": {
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
    },
}

CHECKPOINT_NAME = "checkpoint.pt"
PARTIAL_NAME = "checkpoint.partial.pt"


def _on_epoch_saved(epoch: int) -> None:
    """Called after each epoch's partial checkpoint is on disk (a hook for tests)."""


def default_params(method: str, profile: str = "tiny") -> dict:
    """The default training parameters of ``method`` (``"fcgf"``/``"dgr"``) and ``profile``."""
    if method not in TRAIN_DEFAULTS:
        raise ValueError(f"unknown method {method!r}; use 'fcgf' or 'dgr'")
    table = TRAIN_DEFAULTS[method]
    if profile not in table or profile == "common":
        names = sorted(k for k in table if k != "common")
        raise ValueError(f"unknown profile {profile!r}; use one of {names}")
    return {"profile": profile, **copy.deepcopy(table["common"]), **copy.deepcopy(table[profile])}


def resolve_params(method: str, params: dict | None) -> dict:
    """Defaults of the requested profile updated by ``params``; unknown keys raise."""
    params = dict(params or {})
    p = default_params(method, params.get("profile", "tiny"))
    unknown = sorted(set(params) - set(p))
    if unknown:
        raise ValueError(f"unknown {method} training parameters: {unknown}")
    p.update(params)
    if p["batch_size"] < 1 or p["epochs"] < 1:
        raise ValueError("batch_size and epochs must be >= 1")
    return json.loads(json.dumps(p))


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"``: CUDA when available, else the CPU."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _describe(pairs: PairSet) -> list[str]:
    return [str(d) for d in pairs.describe()]


def _inlier_ratio(points_src, points_ref, T, idx_src, idx_ref, threshold_m) -> float:
    if len(idx_src) == 0:
        return 0.0
    p = points_src[idx_src] @ T[:3, :3].T + T[:3, 3]
    d = np.linalg.norm(p - points_ref[idx_ref], axis=1)
    return float(np.mean(d < threshold_m))


def _point_mutual_nn(vox_src, feats_src, vox_ref, feats_ref):
    """Mutual NN of per-point features (each point gets its voxel's feature)."""
    fs = feats_src.detach().float().cpu().numpy()[vox_src.inverse]
    fr = feats_ref.detach().float().cpu().numpy()[vox_ref.inverse]
    return mutual_nn_torch(fs, fr)


class _Trainer:
    """Shared epoch loop, checkpointing and logging; subclasses define step and validation."""

    method = ""

    def __init__(self, train_pairs, val_pairs, out_dir, params, device, seed, progress):
        self.time_limit_s: float | None = None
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
    def build(self, init_model) -> None:
        raise NotImplementedError

    def train_step(self, pairs) -> float | None:
        raise NotImplementedError

    def validate(self) -> dict:
        raise NotImplementedError

    def selection_key(self, metrics: dict) -> tuple:
        raise NotImplementedError

    # --- shared -------------------------------------------------------------------------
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
        tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
        try:
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=cols)
                w.writeheader()
                for r in self.rows:
                    w.writerow(r)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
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
        tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}.png")
        try:
            fig.savefig(tmp, dpi=100, metadata={"Software": None})
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()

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
            metrics = self.validate()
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
            self.save_partial(epoch, config)
            self.write_log()
            bar.set_postfix(loss=row["train_loss"], fmr=row["val_fmr"])
            _on_epoch_saved(epoch)
            if self.time_limit_s is not None and time.perf_counter() - t_all > self.time_limit_s:
                epochs = epoch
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

    def end_epoch(self) -> None:
        pass


class _FCGFTrainer(_Trainer):
    method = "fcgf"

    def build(self, init_model) -> None:
        p = self.p
        model = build_fcgf(p["profile"], bn_momentum=p["bn_momentum"])
        if isinstance(init_model, DGRModel):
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
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.stepped = True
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
            i_s, i_r = _point_mutual_nn(vs, fs, vr, fr)
            irs.append(
                _inlier_ratio(
                    pair.points_src,
                    pair.points_ref,
                    pair.T_ref_src_gt,
                    i_s,
                    i_r,
                    p["ir_threshold_m"],
                )
            )
        irs = np.asarray(irs, dtype=np.float64)
        return {
            "val_fmr": float(np.mean(irs > p["fmr_threshold"])) if len(irs) else float("nan"),
            "val_ir": float(np.mean(irs)) if len(irs) else float("nan"),
        }

    def selection_key(self, metrics: dict) -> tuple:
        return (_nan_low(metrics["val_fmr"]), _nan_low(metrics["val_ir"]))


def _nan_low(x: float) -> float:
    return -1.0 if x is None or not math.isfinite(x) else float(x)


class _DGRTrainer(_Trainer):
    method = "dgr"

    def build(self, init_model) -> None:
        p = self.p
        if init_model is None:
            raise ValueError("DGR training needs a trained FCGF: pass fcgf_checkpoint")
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
        nn_idx = feature_nearest_neighbours(fs, fr).cpu().numpy()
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

    def end_epoch(self) -> None:
        if self.stepped:
            self.scheduler.step()

    def _val_item(self, i: int) -> dict:
        if i not in self._val_cache:
            pair = self.val_pairs[i]
            it = self._putative(pair, None)
            i_s, i_r = _point_mutual_nn(it["vs"], it["fs"], it["vr"], it["fr"])
            it["ir"] = _inlier_ratio(
                pair.points_src,
                pair.points_ref,
                pair.T_ref_src_gt,
                i_s,
                i_r,
                self.p["ir_threshold_m"],
            )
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
        irs = np.asarray(irs, dtype=np.float64)
        nan = float("nan")
        return {
            "val_fmr": float(np.mean(irs > p["fmr_threshold"])) if len(irs) else nan,
            "val_ir": float(np.mean(irs)) if len(irs) else nan,
            "val_succ_rate": float(np.mean(ok)) if ok else nan,
            "val_inlier_precision": float(np.mean(precisions)) if precisions else nan,
            "val_putative_inlier_ratio": float(np.mean(base)) if base else nan,
        }

    def selection_key(self, metrics: dict) -> tuple:
        return (_nan_low(metrics["val_succ_rate"]), _nan_low(metrics["val_inlier_precision"]))


def _fcgf_input(fcgf_checkpoint, device):
    if fcgf_checkpoint is None:
        return None, None
    if isinstance(fcgf_checkpoint, torch.nn.Module):
        return fcgf_checkpoint, "<in-memory model>"
    path = Path(fcgf_checkpoint)
    model = load_model(path, "cpu")
    if not isinstance(model, ResUNet | DGRModel):
        raise ValueError(f"{path} holds no FCGF network")
    return model, f"{path}|sha256:{sha256_file(path)}"


def train(
    method: str,
    train_pairs,
    val_pairs,
    out_dir: str | Path,
    params: dict | None = None,
    *,
    device: str | torch.device = "auto",
    seed: int = 0,
    fcgf_checkpoint=None,
    progress: bool = True,
    threads: int | None = None,
    time_limit_s: float | None = None,
) -> dict:
    """Train FCGF or DGR and write the outputs listed in the module docstring.

    Args:
        method: ``"fcgf"`` or ``"dgr"``.
        train_pairs, val_pairs: lists of ``(pairs_parquet_path, clouds_zarr_path)`` tuples
            (every row is used), or in-memory pair sources (:class:`~.data.ArrayPairs`,
            :class:`~.data.Pair`), see :func:`~.data.as_pair_set`.
        out_dir: output folder (created).
        params: training parameters; see :data:`TRAIN_DEFAULTS` (``profile`` picks the
            ``tiny`` or ``full`` column; CPU knobs: ``epochs``, ``max_pairs_per_epoch``,
            ``max_points``, ``batch_size``, ``max_val_pairs``).
        device: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"``, ...
        seed: fixes initialisation and all sampling.
        fcgf_checkpoint: DGR: the trained FCGF (checkpoint path or model; required).
            FCGF: optional initial weights (the paper fine-tuned from KITTI).
        progress: show a tqdm progress bar.
        threads: ``torch.set_num_threads`` for the run (restored afterwards); ``None`` keeps
            the current setting. Results are bit-identical only for the same thread count.
        time_limit_s: stop after the first epoch that ends past this wall time (seconds;
            the final checkpoint then holds the best of the epochs run). For learning-curve
            measurements: where an epoch ends depends on the machine, so the result is no
            longer a pure function of the configuration. ``None``: all epochs.

    Returns a summary dict (``checkpoint`` path, ``best_epoch``, ``seconds``, ``log``, ...).
    """
    p = resolve_params(method, params)
    dev = resolve_device(device)
    train_set = as_pair_set(train_pairs)
    val_set = as_pair_set(val_pairs)
    if len(train_set) == 0:
        raise ValueError("no training pairs")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    init_model, init_desc = _fcgf_input(fcgf_checkpoint, dev)
    if method == "dgr" and init_model is not None:
        # the inlier network learns on the FCGF's features: at the FCGF's voxel size
        p["voxel_size_m"] = model_voxel_size(init_model, p["voxel_size_m"], method="dgr training")
    config = {
        "method": method,
        "params": p,
        "seed": int(seed),
        "train_pairs": _describe(train_set),
        "val_pairs": _describe(val_set),
        "fcgf_checkpoint": init_desc,
    }
    from mbesreg import __version__

    info = {**config, "device": dev.type, "torch": torch.__version__, "mbesreg": __version__}
    _atomic_write_text(out_dir / "config.json", json.dumps(info, indent=2, sort_keys=True) + "\n")
    cls = {"fcgf": _FCGFTrainer, "dgr": _DGRTrainer}[method]
    threads_prev = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(max(1, int(threads)))
    det_prev = torch.are_deterministic_algorithms_enabled()
    warn_prev = torch.is_deterministic_algorithms_warn_only_enabled()
    devices = [dev.index or 0] if dev.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(int(seed))
        if p["deterministic"]:
            if dev.type == "cuda":
                os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.use_deterministic_algorithms(True, warn_only=dev.type == "cuda")
        try:
            trainer = cls(train_set, val_set, out_dir, p, dev, seed, progress)
            trainer.time_limit_s = time_limit_s
            trainer.build(init_model)
            summary = trainer.run(config)
            threads_used = torch.get_num_threads()
        finally:
            torch.use_deterministic_algorithms(det_prev, warn_only=warn_prev)
            torch.set_num_threads(threads_prev)
    write_provenance(out_dir, info, summary, threads_used)
    return summary


def source_commit() -> dict:
    """The git commit of the mbesreg checkout (``commit``, ``dirty``), or nulls outside one."""
    import subprocess

    root = Path(__file__).resolve().parents[3]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": head, "dirty": bool(status.strip())}


def write_provenance(out_dir: Path, info: dict, summary: dict, threads: int) -> dict:
    """``provenance.json`` next to the checkpoint: what was trained, on what, how long.

    Holds the training configuration (method, resolved parameters, seed, the training and
    validation data, the initial FCGF), the source commit, torch / mbesreg versions, the
    device and thread count, the wall time of this call and the summed epoch times (s; they
    differ for a resumed run), the selected epoch, the checkpoint's sha256
    and the per-epoch training log.
    """
    ckpt = Path(summary["checkpoint"])
    prov = {
        **info,
        **source_commit(),
        "threads": int(threads),
        "wall_time_s": summary["seconds"],
        "epoch_time_s": round(sum(float(r["seconds"]) for r in summary["log"]), 3),
        "epochs": summary["epochs"],
        "best_epoch": summary["best_epoch"],
        "resumed_from_epoch": summary["resumed_from_epoch"],
        "checkpoint": ckpt.name,
        "sha256": sha256_file(ckpt),
        "train_log": summary["log"],
    }
    _atomic_write_text(
        out_dir / "provenance.json", json.dumps(prov, indent=2, sort_keys=True) + "\n"
    )
    return prov
