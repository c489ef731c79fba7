"""Any supported weights file as our model: :func:`load_model`.

Our checkpoints (:mod:`mbesreg.learned.checkpoint`) are rebuilt by their method's package
(:func:`model_from_payload`); the authors' formats go through their converters: a
MinkowskiEngine FCGF/DGR checkpoint through :mod:`mbesreg.learned.convert`, the Predator
fork's ``state_dict`` (KPFCNN key names) through :mod:`mbesreg.learned.predator.convert`, an
upstream BathyNN ``.pt`` (``model_state_dict``) through :mod:`mbesreg.learned.bathynn.convert`.
This module sits above the method packages (they import :mod:`~mbesreg.learned.checkpoint`,
never this one).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from .checkpoint import CHECKPOINT_FORMAT, LEARNED_PACKAGES, load_checkpoint, sha256_file

__all__ = ["load_model", "model_from_payload"]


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
        sha256: expected hex digest; a mismatch raises
            :class:`~mbesreg.learned.checkpoint.ChecksumError` naming the file.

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
