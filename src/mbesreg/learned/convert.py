"""MinkowskiEngine (ME) FCGF / DGR checkpoints onto our plain-torch modules, and back.

Our :class:`~mbesreg.learned.fcgf.ResUNet` mirrors the module tree of the authors'
``ResUNet2`` family (``ResUNetBN2C``, ``ResUNetBN2CX``, ``ResUNetBN2B``, ...), so parameter
*names* carry over unchanged; only some *shapes* differ:

==========================================  ==========================================
ME state-dict entry                         ours
==========================================  ==========================================
``<conv>.kernel`` (K, C_in, C_out)          ``<conv>.kernel`` (K, C_in, C_out), same K order
``<conv>.kernel`` (C_in, C_out)             ``<conv>.kernel`` (1, C_in, C_out)
(ME 0.5 stores 1x1 kernels without K)
``<conv>.bias`` (1, C_out)                  ``<conv>.bias`` (C_out,)
``<norm>.bn.weight / bias / running_mean``  identical (``SparseBatchNorm`` wraps ``bn``)
``/ running_var / num_batches_tracked``
``module.<name>`` (DataParallel)            ``<name>``
==========================================  ==========================================

Layers: ``conv1, norm1, block1.{conv1,norm1,conv2,norm2}``, the same for levels 2-4,
``conv4_tr, norm4_tr, block4_tr``, ``conv3_tr ...``, ``conv2_tr ...``, ``conv1_tr``, ``final``.
Transposed convolutions (``conv*_tr``) have ME kernels of shape (K, C_in, C_out) too.

Kernel-offset order (the K axis): MinkowskiEngine's ``kernel_region`` iterates the first
spatial axis fastest, so the hypercube offset with per-axis indices ``(i_x, i_y, i_z)``
(each in 0..K-1, offset ``i - K // 2`` times the input tensor stride) has flat index
``i_x + K i_y + K^2 i_z`` (6-D: ``i_1 + K i_2 + ... + K^5 i_6``), exactly
:func:`mbesreg.learned.sparse.kernel_offsets`; hyper-cross kernels are the centre first,
then per axis ``+1..+r, -r..-1``. Concatenated skips are decoder-first (``conv3_tr`` input
= ``[conv4_tr output, conv3 output]``), as in ``ME.cat(out_s4_tr, out_s4)``. No kernel is
flipped or permuted: an ME weight is used as is.

Checkpoints: FCGF's ``checkpoint['state_dict']`` -> an FCGF :class:`ResUNet`; DGR's
``state_dict`` -> :attr:`DGRModel.fcgf` and ``state_dict_inlier`` -> :attr:`DGRModel.inlier`.
The architecture (channels, conv1 kernel size, region type) is read off the kernel shapes;
``normalize_feature`` and ``bn_momentum`` come from the pickled ``config`` when present.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from .fcgf import ResUNet
from .sparse import HYPERCROSS, HYPERCUBE

__all__ = [
    "infer_arch",
    "me_state_to_ours",
    "model_from_me_checkpoint",
    "ours_state_to_me",
]

_ONE_BY_ONE = ("conv1_tr.kernel", "final.kernel")


def _strip(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in state.items():
        key = k[len("module.") :] if k.startswith("module.") else k
        out[key] = v
    return out


def me_state_to_ours(me_state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename/reshape an ME ``ResUNet2`` state dict into our :class:`ResUNet` layout."""
    out = {}
    for key, value in _strip(me_state).items():
        v = torch.as_tensor(value)
        if key.endswith(".kernel") and v.ndim == 2:
            v = v.unsqueeze(0)
        elif key.endswith(".bias") and ".bn." not in key and v.ndim == 2:
            v = v.reshape(-1)
        out[key] = v.detach().clone()
    return out


def ours_state_to_me(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Our :class:`ResUNet` state dict in ME 0.5 layout (1x1 kernels 2-D, bias (1, C))."""
    out = {}
    for key, value in state.items():
        v = value.detach().clone()
        if key.endswith(".kernel") and v.shape[0] == 1 and key in _ONE_BY_ONE:
            v = v[0]
        elif key.endswith(".bias") and ".bn." not in key:
            v = v.reshape(1, -1)
        out[key] = v
    return out


def _cfg(config, key, default):
    if config is None:
        return default
    if isinstance(config, Mapping):
        return config.get(key, default)
    return getattr(config, key, default)


def infer_arch(
    state: Mapping[str, torch.Tensor],
    dimension: int,
    *,
    normalize_feature: bool,
    bn_momentum: float = 0.05,
) -> dict:
    """:class:`ResUNet` keyword arguments matching a state dict (ours or ME's)."""
    s = me_state_to_ours(state)
    required = ["conv1.kernel", "conv2.kernel", "conv3.kernel", "conv4.kernel", "conv4_tr.kernel"]
    required += ["conv3_tr.kernel", "conv2_tr.kernel", "conv1_tr.kernel", "final.kernel"]
    required += ["block1.conv1.kernel"]
    missing = [k for k in required if k not in s]
    if missing:
        raise ValueError(f"not a ResUNet2-family state dict: missing {missing}")
    k1, c_in, c1 = s["conv1.kernel"].shape
    c2 = s["conv2.kernel"].shape[2]
    c3 = s["conv3.kernel"].shape[2]
    c4 = s["conv4.kernel"].shape[2]
    t4 = s["conv4_tr.kernel"].shape[2]
    t3 = s["conv3_tr.kernel"].shape[2]
    t2 = s["conv2_tr.kernel"].shape[2]
    t1 = s["conv1_tr.kernel"].shape[2]
    c_out = s["final.kernel"].shape[2]
    k_block = s["block1.conv1.kernel"].shape[0]
    if k_block == 3**dimension:
        region = HYPERCUBE
        k_size = round(k1 ** (1.0 / dimension))
        if k_size**dimension != k1:
            raise ValueError(f"conv1 has {k1} offsets: not a {dimension}-D hypercube kernel")
    elif k_block == 1 + 2 * dimension:
        region = HYPERCROSS
        if (k1 - 1) % dimension:
            raise ValueError(f"conv1 has {k1} offsets: not a {dimension}-D hypercross kernel")
        k_size = (k1 - 1) // dimension + 1
    else:
        raise ValueError(f"block kernels have {k_block} offsets: unknown {dimension}-D region")
    return {
        "in_channels": int(c_in),
        "out_channels": int(c_out),
        "channels": [int(c1), int(c2), int(c3), int(c4)],
        "tr_channels": [int(t1), int(t2), int(t3), int(t4)],
        "conv1_kernel_size": int(k_size),
        "bn_momentum": float(bn_momentum),
        "normalize_feature": bool(normalize_feature),
        "dimension": int(dimension),
        "region": region,
    }


def _load_into(model: ResUNet, state: dict[str, torch.Tensor], what: str) -> None:
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        raise ValueError(
            f"{what}: state dict does not match the architecture "
            f"(missing {missing[:5]}, unexpected {unexpected[:5]}, wrong shapes {wrong[:5]})"
        )
    model.load_state_dict(state, strict=True)


def fcgf_from_me_state(state, config=None) -> ResUNet:
    """An FCGF :class:`ResUNet` holding an ME FCGF state dict."""
    arch = infer_arch(
        state,
        3,
        normalize_feature=bool(_cfg(config, "normalize_feature", True)),
        bn_momentum=float(_cfg(config, "bn_momentum", 0.05)),
    )
    model = ResUNet(**arch)
    _load_into(model, me_state_to_ours(state), "FCGF")
    model.method = "fcgf"
    model.profile = "full" if arch["channels"] == [32, 64, 128, 256] else "custom"
    return model


def model_from_me_checkpoint(checkpoint: Mapping):
    """Our model from a loaded ME checkpoint dict.

    A checkpoint with ``state_dict_inlier`` becomes a :class:`~mbesreg.learned.dgr.DGRModel`
    (its FCGF from ``state_dict``), otherwise an FCGF :class:`ResUNet`.
    """
    from .dgr import DGRModel

    if "state_dict" not in checkpoint:
        raise ValueError("not a MinkowskiEngine FCGF/DGR checkpoint: no 'state_dict'")
    config = checkpoint.get("config")
    fcgf = fcgf_from_me_state(checkpoint["state_dict"], config)
    if "state_dict_inlier" not in checkpoint:
        return fcgf
    inlier_state = checkpoint["state_dict_inlier"]
    arch = infer_arch(
        inlier_state,
        6,
        normalize_feature=False,
        bn_momentum=float(_cfg(config, "bn_momentum", 0.05)),
    )
    inlier = ResUNet(**arch)
    _load_into(inlier, me_state_to_ours(inlier_state), "DGR inlier")
    full = arch["region"] == HYPERCUBE and arch["channels"] == [32, 64, 128, 256]
    return DGRModel(fcgf, inlier, profile="full" if full else "custom")
