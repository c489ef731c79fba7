"""The upstream BathyNN checkpoint format, and loading any BathyNN weights file.

Upstream (tjr16/bathy_nn_learning and the MBES fork) saves
``torch.save({"epoch", "model_state_dict", "optimizer_state_dict", "loss"}, "*.pt")``, the
``model_state_dict`` being the ``Matcher``'s (PyG 2.0.3 module names). The names map onto
ours by prefix (parameters and BN buffers below each prefix are named alike, ``lins.<i>.*``
and ``norms.<i>.*``):

==========================================  ================================
upstream                                    ours
==========================================  ================================
``dense_feat.sa1_module.conv.local_nn.``    ``backbone.sa1.conv.mlp.``
``dense_feat.sa2_module.conv.local_nn.``    ``backbone.sa2.conv.mlp.``
``dense_feat.sa3_module.nn.``               ``backbone.sa3.``
``dense_feat.fp3_module.nn.``               ``backbone.fp3.``
``dense_feat.fp2_module.nn.``               ``backbone.fp2.``
``dense_feat.fp1_module.nn.``               ``backbone.fp1.``
``dense_feat.mlp.``                         ``backbone.head.``
``detector.mlp.0.``                         ``detector.mlp.``
``detector.mlp.1.``                         ``detector.score.``
``descriptor.conv.local_nn.``               ``descriptor.mlp.``
==========================================  ================================

Also accepted: a bare state dict, a ``module.`` prefix (``DataParallel``) and PyG >= 2.1's
``norms.<i>.module.*`` BN names. The upstream file holds no architecture: it is loaded onto
the ``full`` profile (or the given one) and any missing, unexpected or mis-shaped tensor
raises ``ValueError`` naming it.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from ..checkpoint import CHECKPOINT_FORMAT, load_checkpoint, sha256_file
from .network import BathyNN, build_bathynn, model_from_arch

__all__ = [
    "UPSTREAM_PREFIXES",
    "from_upstream_state_dict",
    "load_any",
    "load_upstream_checkpoint",
    "model_from_upstream",
    "to_upstream_state_dict",
]

#: (upstream prefix, our prefix) pairs.
UPSTREAM_PREFIXES: tuple[tuple[str, str], ...] = (
    ("dense_feat.sa1_module.conv.local_nn.", "backbone.sa1.conv.mlp."),
    ("dense_feat.sa2_module.conv.local_nn.", "backbone.sa2.conv.mlp."),
    ("dense_feat.sa3_module.nn.", "backbone.sa3."),
    ("dense_feat.fp3_module.nn.", "backbone.fp3."),
    ("dense_feat.fp2_module.nn.", "backbone.fp2."),
    ("dense_feat.fp1_module.nn.", "backbone.fp1."),
    ("dense_feat.mlp.", "backbone.head."),
    ("detector.mlp.0.", "detector.mlp."),
    ("detector.mlp.1.", "detector.score."),
    ("descriptor.conv.local_nn.", "descriptor.mlp."),
)

_PYG21_NORM = re.compile(r"\.norms\.(\d+)\.module\.")


def _swap(key: str, pairs) -> str | None:
    for a, b in pairs:
        if key.startswith(a):
            return b + key[len(a) :]
    return None


def to_upstream_state_dict(model: BathyNN) -> dict[str, torch.Tensor]:
    """Our model's weights under the upstream ``Matcher`` names."""
    inverse = [(b, a) for a, b in UPSTREAM_PREFIXES]
    out = {}
    for k, v in model.state_dict().items():
        up = _swap(k, inverse)
        if up is None:
            raise ValueError(f"no upstream name for parameter {k!r}")
        out[up] = v.detach().cpu().clone()
    return out


def from_upstream_state_dict(state: dict) -> dict[str, torch.Tensor]:
    """An upstream ``model_state_dict`` under our names (unknown keys raise)."""
    out, unknown = {}, []
    for k, v in state.items():
        k2 = k[len("module.") :] if k.startswith("module.") else k
        k2 = _PYG21_NORM.sub(r".norms.\1.", k2)
        ours = _swap(k2, UPSTREAM_PREFIXES)
        if ours is None:
            unknown.append(k)
        else:
            out[ours] = v
    if unknown:
        raise ValueError(f"not a BathyNN (Matcher) state dict: unexpected keys {unknown[:5]}")
    return out


def _load_strict(model: BathyNN, state: dict, where: str) -> BathyNN:
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    shapes = [
        f"{k} {tuple(state[k].shape)} (expected {tuple(own[k].shape)})"
        for k in sorted(set(own) & set(state))
        if tuple(state[k].shape) != tuple(own[k].shape)
    ]
    if missing or extra or shapes:
        raise ValueError(
            f"{where}: weights do not fit the BathyNN architecture: missing {missing[:5]}, "
            f"unexpected {extra[:5]}, shape mismatch {shapes[:5]}"
        )
    model.load_state_dict(state, strict=True)
    return model


def model_from_upstream(payload: dict, profile: str = "full", **overrides) -> BathyNN:
    """A :class:`BathyNN` (``profile`` architecture) with the weights of an upstream
    checkpoint dict (``{"model_state_dict": ...}``) or bare upstream state dict."""
    state = payload.get("model_state_dict", payload)
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError("not an upstream BathyNN checkpoint (no tensor state dict)")
    model = build_bathynn(profile, **overrides)
    return _load_strict(model, from_upstream_state_dict(state), "upstream BathyNN checkpoint")


def load_upstream_checkpoint(
    path: str | Path, device: str | torch.device = "cpu", *, sha256: str | None = None
) -> BathyNN:
    """Load an upstream ``.pt`` file (e.g. ``sin0627_19.pt``) onto the ``full`` profile."""
    payload = load_checkpoint(path, sha256=sha256)
    model = model_from_upstream(payload)
    return _finish(model, path, device, sha256)


def _finish(model, path, device, sha256):
    if str(device) == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    model = model.to(torch.device(device))
    model.eval()
    model.voxel_size_m = None
    model.weights_path = str(path)
    model.weights_sha256 = sha256 or sha256_file(path)
    return model


def load_any(
    path: str | Path, device: str | torch.device = "cpu", *, sha256: str | None = None
) -> BathyNN:
    """Load BathyNN weights from our checkpoint format or the upstream one.

    A checkpoint of another method, or weights of another architecture, raise
    ``ValueError`` naming the problem.
    """
    payload = load_checkpoint(path, sha256=sha256)
    if payload.get("format") == CHECKPOINT_FORMAT:
        method = payload.get("method")
        if method != "bathynn":
            raise ValueError(f"{path} holds a {method!r} model, not a BathyNN one")
        try:
            model = model_from_arch(payload["arch"], payload.get("profile", "custom"))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: not a BathyNN architecture: {e}") from e
        model = _load_strict(model, payload["model_state"], str(path))
    elif "model_state_dict" in payload or any(k.startswith("dense_feat.") for k in payload):
        model = model_from_upstream(payload)
    else:
        raise ValueError(f"{path}: neither an mbesreg nor an upstream BathyNN checkpoint")
    return _finish(model, path, device, sha256)
