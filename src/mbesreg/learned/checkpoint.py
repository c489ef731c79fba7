"""Checkpoints of the learned methods: ours, and the authors' formats.

Our format (``torch.save`` of a dict, written to a temporary name then renamed)::

    {"format": "mbesreg.learned/1", "method": "fcgf" | "dgr" | ..., "profile": str,
     "arch": {...},                 # rebuilds the modules (see ResUNet.arch, DGRModel.arch)
     "model_state": state_dict,     # for DGR: keys "fcgf.*" and "inlier.*"
     "optimizer": ..., "scheduler": ..., "epoch": int, "config": {...},
     "rng_state": {...}, "voxel_size_m": float | None,   # the training voxel size
     ...extra}

It holds only tensors and plain Python values. :func:`mbesreg.learned.weights.load_model`
turns a checkpoint dict into our model: ours directly; MinkowskiEngine FCGF/DGR checkpoints
(``state_dict`` [+ ``state_dict_inlier``] and a pickled EasyDict ``config``) through
:mod:`mbesreg.learned.convert`, the Predator fork's ``state_dict`` (KPFCNN key names)
through :mod:`mbesreg.learned.predator.convert`, an upstream BathyNN ``.pt``
(``model_state_dict``) through :mod:`mbesreg.learned.bathynn.convert`. Every file is
unpickled by :func:`mbesreg.safe_pickle.torch_load`: tensors, plain values,
``argparse.Namespace`` and EasyDict (as a dict subclass, so easydict need not be installed)
load, any other global is refused (:class:`~mbesreg.safe_pickle.RefusedGlobalError`, naming
the file and the global) before it is called. ``sha256=`` pins a file (checked before it is
read).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from .._atomic import atomic_file, sha256_file
from ..safe_pickle import torch_load

__all__ = [
    "CHECKPOINT_FORMAT",
    "LEARNED_PACKAGES",
    "ChecksumError",
    "load_checkpoint",
    "model_voxel_size",
    "save_checkpoint",
    "sha256_file",
]

CHECKPOINT_FORMAT = "mbesreg.learned/1"

#: Methods with checkpoints of our format, each a package under mbesreg.learned that rebuilds
#: its model (:func:`mbesreg.learned.weights.model_from_payload`).
LEARNED_PACKAGES = ("fcgf", "dgr", "predator", "bathynn", "heightnet")


class ChecksumError(ValueError):
    """A weights file does not have the expected sha256."""


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    *,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler=None,
    epoch: int | None = None,
    config: dict | None = None,
    rng_state: dict | None = None,
    extra: dict | None = None,
) -> Path:
    """Write ``model`` (and optionally the training state) atomically to ``path``."""
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "method": getattr(model, "method", "fcgf"),
        "profile": getattr(model, "profile", "custom"),
        "arch": model.arch,
        "model_state": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "epoch": epoch,
        "config": config or {},
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "rng_state": rng_state,
    }
    voxel = ((config or {}).get("params") or {}).get("voxel_size_m")
    if voxel is None:
        voxel = getattr(model, "voxel_size_m", None)
    payload["voxel_size_m"] = None if voxel is None else float(voxel)
    payload.update(extra or {})
    # torch.save records its file's name up to the last dot: ".<name>" for every
    # temporary name of atomic_file (".<name>.tmp-<random>")
    with atomic_file(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(path: str | Path, *, sha256: str | None = None) -> dict:
    """Load a checkpoint dict on the CPU (ours or MinkowskiEngine's), checking ``sha256``.

    Raises :class:`~mbesreg.safe_pickle.RefusedGlobalError` (a ``ValueError``) when the
    pickle names a global outside :data:`mbesreg.safe_pickle.ALLOWED_GLOBALS`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    if sha256 is not None:
        actual = sha256_file(path)
        if actual.lower() != sha256.strip().lower():
            raise ChecksumError(
                f"sha256 mismatch for weights file {path}: expected {sha256}, got {actual}"
            )
    obj = torch_load(path)  # only tensors and plain values; any other global is refused
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: not a checkpoint dict (got {type(obj).__name__})")
    return obj


def model_voxel_size(model: nn.Module, requested: float | None, *, method: str) -> float:
    """The voxel size (metres) to run ``model`` at.

    ``requested`` ``None`` takes the size the model was trained at (``model.voxel_size_m``;
    1 m, the paper's, when the weights do not record one). A requested size that differs
    from the recorded one raises: features of another voxel size are not the ones learned.
    """
    trained = getattr(model, "voxel_size_m", None)
    if requested is None:
        return float(trained) if trained is not None else 1.0
    if trained is not None and abs(float(requested) - float(trained)) > 1e-9:
        where = getattr(model, "weights_path", None) or "the model"
        raise ValueError(
            f"{method}: voxel_size_m {requested} m, but {where} was trained at "
            f"{float(trained)} m voxels (leave voxel_size_m unset to use the model's)"
        )
    return float(requested)
