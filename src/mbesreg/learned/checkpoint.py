"""Checkpoints of the learned methods: ours, and the authors' formats.

Our format (``torch.save`` of a dict, written to a temporary name then renamed)::

    {"format": "mbesreg.learned/1", "method": "fcgf" | "dgr" | ..., "profile": str,
     "arch": {...},                 # rebuilds the modules (see ResUNet.arch, DGRModel.arch)
     "model_state": state_dict,     # for DGR: keys "fcgf.*" and "inlier.*"
     "optimizer": ..., "scheduler": ..., "epoch": int, "config": {...},
     "rng_state": {...}, "voxel_size_m": float | None,   # the training voxel size
     ...extra}

It holds only tensors and plain Python values. MinkowskiEngine FCGF/DGR checkpoints
(``state_dict`` [+ ``state_dict_inlier``] and a pickled EasyDict ``config``) are converted
by :mod:`mbesreg.learned.convert`, the Predator fork's ``state_dict`` (KPFCNN key names) by
:mod:`mbesreg.learned.predator.convert`, an upstream BathyNN ``.pt``
(``model_state_dict``) by :mod:`mbesreg.learned.bathynn.convert`. Every file is unpickled
by :func:`mbesreg.safe_pickle.torch_load`: tensors, plain values, ``argparse.Namespace``
and EasyDict (as a dict subclass, so easydict need not be installed) load, any other
global is refused (:class:`~mbesreg.safe_pickle.RefusedGlobalError`, naming the file and
the global) before it is called. ``sha256=`` pins a file (checked before it is read).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import torch
from torch import nn

from .._atomic import sha256_file
from ..safe_pickle import torch_load

__all__ = [
    "CHECKPOINT_FORMAT",
    "LEARNED_PACKAGES",
    "ChecksumError",
    "load_checkpoint",
    "load_model",
    "model_from_payload",
    "model_voxel_size",
    "save_checkpoint",
    "sha256_file",
]

CHECKPOINT_FORMAT = "mbesreg.learned/1"

#: Methods whose checkpoints this module rebuilds (each a package under mbesreg.learned).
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
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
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


def model_from_payload(payload: dict, *, state_key: str = "model_state") -> nn.Module:
    """Rebuild our model from a checkpoint dict of our format (weights from ``state_key``).

    The method's package (``mbesreg.learned.<method>``) rebuilds the modules from the
    recorded ``arch`` with its ``model_from_arch(arch, profile)``; weights load strictly.
    """
    from importlib import import_module

    method = payload["method"]
    if method not in LEARNED_PACKAGES:
        raise ValueError(f"unknown method {method!r} in checkpoint")
    package = import_module(f"mbesreg.learned.{method}")
    model = package.model_from_arch(payload["arch"], profile=payload.get("profile", "custom"))
    try:
        model.load_state_dict(payload[state_key], strict=True)
    except RuntimeError as e:
        raise ValueError(f"weights do not fit the {method} architecture they record: {e}") from e
    return model


def load_model(
    path: str | Path, device: str | torch.device = "cpu", *, sha256: str | None = None
) -> nn.Module:
    """Load a model object (FCGF :class:`~mbesreg.learned.fcgf.ResUNet`,
    :class:`~mbesreg.learned.dgr.DGRModel`, Predator, BathyNN, HeightNet) from our checkpoint or one
    of the authors' formats (see the module docstring).

    Args:
        path: the weights file.
        device: where to put the model (``"cpu"``, ``"cuda"``, ``"auto"``).
        sha256: expected hex digest; a mismatch raises :class:`ChecksumError` naming the file.

    The model is returned in eval mode with ``method``, ``profile``, ``voxel_size_m`` (the
    voxel size it was trained at, metres; ``None`` when the file does not record it),
    ``weights_path`` and ``weights_sha256`` attributes.
    """
    from .convert import model_from_me_checkpoint

    payload = load_checkpoint(path, sha256=sha256)
    if payload.get("format") == CHECKPOINT_FORMAT:
        try:
            model = model_from_payload(payload)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from e
    elif "state_dict" in payload and _is_predator_fork(payload["state_dict"]):
        from .predator.convert import model_from_fork_checkpoint

        model = model_from_fork_checkpoint(payload)  # OverlapPredator's KPFCNN keys
    elif "state_dict" in payload:
        model = model_from_me_checkpoint(payload)
    elif "model_state_dict" in payload:
        from .bathynn.convert import model_from_upstream

        model = model_from_upstream(payload)  # upstream BathyNN .pt (Matcher keys)
    else:
        raise ValueError(
            f"{path}: not a checkpoint of ours, nor a MinkowskiEngine FCGF/DGR, Predator-fork or "
            "upstream BathyNN one"
        )
    if str(device) == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    model = model.to(torch.device(device))
    model.eval()
    model.voxel_size_m = payload.get("voxel_size_m")
    model.weights_path = str(path)
    model.weights_sha256 = sha256 or sha256_file(path)
    return model


def _is_predator_fork(state) -> bool:
    """Whether a ``state_dict`` is the Predator fork's (KPFCNN key names)."""
    from .predator.convert import is_fork_state_dict

    return isinstance(state, dict) and is_fork_state_dict(state)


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
