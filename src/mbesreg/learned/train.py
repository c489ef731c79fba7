"""The shared training loop of the learned methods (each method's recipe in its package).

:func:`train` writes into ``out_dir``:

* ``checkpoint.pt``: the selected (best-validation) weights as ``model_state`` (what
  :func:`~mbesreg.learned.weights.load_model` loads), the last epoch's weights as
  ``last_model_state``, optimiser, scheduler, epoch, config, profile, RNG states, ``best``;
* ``config.json``: method, resolved parameters, seed, inputs and versions;
* ``train_log.csv``: one row per epoch: ``epoch, train_loss, val_fmr, val_ir`` (FMR and mean
  inlier ratio of the mutual-NN feature matches at 2 m), for DGR also ``val_succ_rate``,
  ``val_inlier_precision`` (fraction of correct matches among those with sigmoid > 0.5) and
  ``val_putative_inlier_ratio`` (fraction of correct k=1 matches), then ``lr`` (after the
  epoch) and ``seconds`` (wall time of the epoch); when fine-tuning, a first row, epoch 0,
  validates the initial weights;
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

Recipes: each learned method's package holds its own (``fcgf.recipe``, ``dgr.recipe``,
...: the ``DEFAULTS`` per profile and a :class:`~.trainer.Trainer` subclass; every
paper-versus-code difference is a parameter; ``full`` = the paper's values), listed in
:data:`RECIPES`.
Profiles: ``tiny`` (seconds to a minute, for tests and CI), ``cpu`` (the recipe that learns
on a CPU), ``full`` (the paper's, for a GPU). Training pairs may be a
:class:`~.data.SubmapPairs`, drawn afresh every epoch (the trainer calls ``set_epoch``).
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Mapping
from importlib import import_module
from pathlib import Path

import torch

from .._atomic import write_text_atomic
from .checkpoint import LEARNED_PACKAGES, sha256_file
from .data import PairSet, as_pair_set
from .trainer import Trainer, inlier_ratio, nan_low, point_mutual_nn
from .weights import load_model

__all__ = [
    "RECIPES",
    "TRAIN_DEFAULTS",
    "Trainer",
    "default_params",
    "inlier_ratio",
    "nan_low",
    "point_mutual_nn",
    "recipe",
    "resolve_device",
    "resolve_params",
    "train",
]

#: The training recipe of each learned method, its package's ``recipe`` module:
#: ``DEFAULTS`` (training parameters: ``common`` values, then per-profile values) and
#: ``TRAINER`` (a :class:`Trainer` subclass). Imported on first use.
RECIPES: dict[str, str] = {m: f"mbesreg.learned.{m}.recipe" for m in LEARNED_PACKAGES}


def recipe(method: str):
    """The recipe module of ``method`` (see :data:`RECIPES`)."""
    if method not in RECIPES:
        raise ValueError(f"unknown learned method {method!r}; use one of {sorted(RECIPES)}")
    return import_module(RECIPES[method])


class _TrainDefaults(Mapping):
    """Read-only view ``method -> recipe DEFAULTS`` (the recipes' own dicts, imported lazily)."""

    def __getitem__(self, method: str) -> dict:
        if method not in RECIPES:
            raise KeyError(method)
        return recipe(method).DEFAULTS

    def __iter__(self):
        return iter(RECIPES)

    def __len__(self) -> int:
        return len(RECIPES)


#: ``TRAIN_DEFAULTS[method][profile]``: every recipe's training parameters.
TRAIN_DEFAULTS: Mapping[str, dict[str, dict]] = _TrainDefaults()


def default_params(method: str, profile: str = "tiny") -> dict:
    """The default training parameters of ``method`` (see :data:`RECIPES`) and ``profile``."""
    table = recipe(method).DEFAULTS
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


def _describe(pairs: PairSet) -> list[str]:
    return [str(d) for d in pairs.describe()]


def _initial_model(checkpoint, sha256: str | None = None):
    """``(model, description)`` of the initial weights (a path, its digest checked against
    ``sha256`` when given, or a module), or Nones."""
    if checkpoint is None:
        return None, None
    if isinstance(checkpoint, torch.nn.Module):
        return checkpoint, "<in-memory model>"
    path = Path(checkpoint)
    return load_model(path, "cpu", sha256=sha256), f"{path}|sha256:{sha256_file(path)}"


def train(
    method: str,
    train_pairs,
    val_pairs,
    out_dir: str | Path,
    params: dict | None = None,
    *,
    device: str | torch.device = "auto",
    seed: int = 0,
    init_checkpoint=None,
    init_sha256: str | None = None,
    fcgf_checkpoint=None,
    progress: bool = True,
    threads: int | None = None,
    time_limit_s: float | None = None,
) -> dict:
    """Train a learned method and write the outputs listed in the module docstring.

    Args:
        method: a key of :data:`RECIPES` (``"fcgf"``, ``"dgr"``, ...).
        train_pairs, val_pairs: lists of ``(pairs_parquet_path, clouds_zarr_path)`` tuples
            (every row is used), or in-memory pair sources (:class:`~.data.ArrayPairs`,
            :class:`~.data.Pair`, :class:`~.data.SubmapPairs`), see :func:`~.data.as_pair_set`.
        out_dir: output folder (created).
        params: training parameters; see :data:`TRAIN_DEFAULTS` (``profile`` picks the
            column; CPU knobs: ``epochs``, ``max_pairs_per_epoch``, ``max_points``,
            ``batch_size``, ``max_val_pairs``).
        device: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"``, ...
        seed: fixes initialisation and all sampling.
        init_checkpoint: initial weights (checkpoint path or model): fine-tuning for most
            recipes (the paper fine-tuned FCGF from KITTI); DGR's frozen FCGF (required).
        init_sha256: the initial weights' expected sha256; a mismatch raises
            :class:`~mbesreg.learned.checkpoint.ChecksumError` naming the file, before
            anything is written.
        fcgf_checkpoint: the same as ``init_checkpoint`` (the name DGR's callers use).
        progress: show a tqdm progress bar.
        threads: ``torch.set_num_threads`` for the run (restored afterwards); ``None`` keeps
            the current setting. Results are bit-identical only for the same thread count.
        time_limit_s: a wall-time budget (seconds): training stops at the end of the first
            epoch after which another as long as it would end past the budget (the first
            epoch always runs; the final checkpoint holds the best of the epochs run). Where
            an epoch ends depends on the machine, so the result is no longer a pure function
            of the configuration. ``None``: all epochs.

    With initial weights (``init_checkpoint``, not DGR's frozen FCGF) they are validated
    first, as epoch 0 of the log, and stay the selected model unless an epoch beats them on
    the validation pairs: fine-tuning never returns a model worse there than its start.

    Returns a summary dict (``checkpoint`` path, ``best_epoch``, ``seconds``, ``log``, ...).
    """
    if init_checkpoint is not None and fcgf_checkpoint is not None:
        raise ValueError("pass init_checkpoint or fcgf_checkpoint, not both")
    cls = recipe(method).TRAINER
    p = resolve_params(method, params)
    dev = resolve_device(device)
    train_set = as_pair_set(train_pairs)
    val_set = as_pair_set(val_pairs)
    if len(train_set) == 0:
        raise ValueError("no training pairs")
    init_model, init_desc = _initial_model(
        init_checkpoint if init_checkpoint is not None else fcgf_checkpoint, init_sha256
    )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    p = cls.prepare_params(p, init_model)
    config = {
        "method": method,
        "params": p,
        "seed": int(seed),
        "train_pairs": _describe(train_set),
        "val_pairs": _describe(val_set),
        "init_checkpoint": init_desc,
    }
    from mbesreg import __version__

    info = {**config, "device": dev.type, "torch": torch.__version__, "mbesreg": __version__}
    write_text_atomic(out_dir / "config.json", json.dumps(info, indent=2, sort_keys=True) + "\n")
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
            trainer.validate_initial = init_checkpoint is not None and method != "dgr"
            trainer.build(init_model)
            summary = trainer.run(config)
            threads_used = torch.get_num_threads()
        finally:
            torch.use_deterministic_algorithms(det_prev, warn_only=warn_prev)
            torch.set_num_threads(threads_prev)
    write_provenance(out_dir, info, summary, threads_used)
    return summary


def _checkout_root() -> Path | None:
    """The repository folder when this package runs from a checkout (``<root>/src/mbesreg``
    beside ``<root>/pyproject.toml``), else ``None`` (an installed package)."""
    package = Path(__file__).resolve().parents[1]
    root = package.parents[1]
    if package.parent.name != "src" or not (root / "pyproject.toml").is_file():
        return None
    return root


def source_commit() -> dict:
    """The git commit of the mbesreg checkout (``commit``, ``dirty``), or nulls where the
    package does not run from one (installed) or git cannot tell."""
    import subprocess

    root = _checkout_root()

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                              check=True, timeout=10).stdout  # fmt: skip

    if root is None:
        return {"commit": None, "dirty": None}
    try:
        head = git("rev-parse", "HEAD").strip()
        status = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": head, "dirty": bool(status.strip())}


def write_provenance(out_dir: Path, info: dict, summary: dict, threads: int) -> dict:
    """``provenance.json`` next to the checkpoint: what was trained, on what, how long.

    Holds the training configuration (method, resolved parameters, seed, the training and
    validation data, the initial weights: a fine-tuned start or DGR's FCGF), the source
    commit, torch / mbesreg versions, the device and thread count, the wall time of this call
    and the summed epoch times (s; they differ for a resumed run), the selected epoch, the
    checkpoint's sha256 and the per-epoch training log.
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
    write_text_atomic(
        out_dir / "provenance.json", json.dumps(prov, indent=2, sort_keys=True) + "\n"
    )
    return prov
