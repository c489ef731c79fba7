"""The fork's checkpoints (OverlapPredator's ``KPFCNN`` state dict) onto :class:`Predator`.

The fork saves ``{"epoch", "state_dict", "optimizer", "scheduler", "best_loss",
"best_recall"}``; its module names map onto ours as follows (1x1 ``Conv1d``/``Conv2d``
weights of shape (out, in, 1[, 1]) become ``Linear`` weights (out, in)):

=============================================  ======================================
fork                                           ours
=============================================  ======================================
``encoder_blocks.i.KPConv.weights``            ``encoder.i.conv.weights``
``encoder_blocks.i.KPConv.kernel_points``      ``encoder.i.conv.kernel_points``
``encoder_blocks.i.unary1.mlp.weight``         ``encoder.i.down.linear.weight``
``encoder_blocks.i.unary2.mlp.weight``         ``encoder.i.up.linear.weight``
``encoder_blocks.i.unary_shortcut.mlp.weight``  ``encoder.i.shortcut.linear.weight``
``bottle``                                     ``bottleneck``
``gnn.layers.j.conv1/conv2/conv3`` (self)      ``gnn.j.edge1/edge2/fuse``
``gnn.layers.j.attn.proj.0/1/2`` (cross)       ``gnn.j.query/key/value``
``gnn.layers.j.attn.merge``, ``.mlp.0/.mlp.3``  ``gnn.j.merge``, ``gnn.j.mlp1/mlp2``
``proj_gnn``, ``proj_score``, ``epsilon``      ``proj``, ``score``, ``epsilon``
``decoder_blocks.1/3/5.mlp.weight``            ``decoder.0.linear``, ``decoder.1.linear``,
                                               ``decoder.2``
=============================================  ======================================

The fork's norms are parameter-free instance norms, so nothing else is stored. The
neighbour caps are not in the fork's files (they are calibrated at start-up): pass them.
"""

from __future__ import annotations

import re

import torch

from .network import Predator, model_from_arch

__all__ = [
    "from_fork_state_dict",
    "is_fork_state_dict",
    "model_from_fork_checkpoint",
    "to_fork_state_dict",
]

_ENC = {
    "conv.weights": "KPConv.weights",
    "conv.kernel_points": "KPConv.kernel_points",
    "down.linear.weight": "unary1.mlp.weight",
    "up.linear.weight": "unary2.mlp.weight",
    "shortcut.linear.weight": "unary_shortcut.mlp.weight",
}
_GNN = {
    "edge1": "conv1",
    "edge2": "conv2",
    "fuse": "conv3",
    "query": "attn.proj.0",
    "key": "attn.proj.1",
    "value": "attn.proj.2",
    "merge": "attn.merge",
    "mlp1": "mlp.0",
    "mlp2": "mlp.3",
}
_TOP = {"bottleneck": "bottle", "proj": "proj_gnn", "score": "proj_score"}
_DEC = {
    "decoder.0.linear.weight": "decoder_blocks.1.mlp.weight",
    "decoder.1.linear.weight": "decoder_blocks.3.mlp.weight",
    "decoder.2.weight": "decoder_blocks.5.mlp.weight",
}


def _fork_name(ours: str) -> tuple[str, int]:
    """The fork's key of one of our keys, and the trailing 1-dims its weight has there."""
    if ours == "epsilon":
        return ours, 0
    if ours in _DEC:
        return _DEC[ours], 0
    m = re.fullmatch(r"encoder\.(\d+)\.(.+)", ours)
    if m and m.group(2) in _ENC:
        return f"encoder_blocks.{m.group(1)}.{_ENC[m.group(2)]}", 0
    m = re.fullmatch(r"gnn\.(\d+)\.(\w+)\.(weight|bias)", ours)
    if m and m.group(2) in _GNN:
        conv2d = m.group(2) in ("edge1", "edge2", "fuse")
        dims = (2 if conv2d else 1) if m.group(3) == "weight" else 0
        return f"gnn.layers.{m.group(1)}.{_GNN[m.group(2)]}.{m.group(3)}", dims
    m = re.fullmatch(r"(\w+)\.(weight|bias)", ours)
    if m and m.group(1) in _TOP:
        return f"{_TOP[m.group(1)]}.{m.group(2)}", 1 if m.group(2) == "weight" else 0
    raise KeyError(f"no fork name for parameter {ours!r}")


def to_fork_state_dict(model: Predator) -> dict[str, torch.Tensor]:
    """Our model's weights in the fork's layout (key names and Conv weight shapes)."""
    out = {}
    for k, v in model.state_dict().items():
        name, dims = _fork_name(k)
        v = v.detach().cpu().clone()
        for _ in range(dims):
            v = v.unsqueeze(-1)
        out[name] = v
    return out


def from_fork_state_dict(state: dict, model: Predator) -> dict[str, torch.Tensor]:
    """The fork's ``state_dict`` as a state dict for ``model`` (raises ValueError on a
    missing, unexpected or mis-shaped key)."""
    state = {k.removeprefix("module."): v for k, v in state.items()}
    out, used = {}, set()
    for k, ref in model.state_dict().items():
        name, _ = _fork_name(k)
        if name not in state:
            raise ValueError(f"Predator checkpoint lacks {name!r} (a different architecture?)")
        v = state[name]
        v = v.reshape(v.shape[: ref.dim()]) if v.dim() > ref.dim() else v
        if tuple(v.shape) != tuple(ref.shape):
            raise ValueError(
                f"Predator checkpoint: {name} has shape {tuple(state[name].shape)}, the "
                f"architecture needs {tuple(ref.shape)}"
            )
        out[k] = v
        used.add(name)
    extra = sorted(set(state) - used)
    if extra:
        raise ValueError(f"Predator checkpoint has keys this architecture lacks: {extra[:5]}")
    return out


def is_fork_state_dict(state: dict) -> bool:
    """Whether a state dict looks like the fork's KPFCNN."""
    return any(k.removeprefix("module.") == "encoder_blocks.0.KPConv.weights" for k in state)


def _arch_from_state(state: dict) -> dict:
    s = {k.removeprefix("module."): v for k, v in state.items()}
    try:
        w0 = s["encoder_blocks.0.KPConv.weights"]
        layers = []
        for j in range(100):
            if f"gnn.layers.{j}.conv1.weight" in s:
                layers.append("self")
            elif f"gnn.layers.{j}.attn.merge.weight" in s:
                layers.append("cross")
            else:
                break
        return {
            "first_feats_dim": int(w0.shape[2]) * 2,
            "in_feats_dim": int(w0.shape[1]),
            "num_kernel_points": int(w0.shape[0]),
            "gnn_feats_dim": int(s["bottle.weight"].shape[0]),
            "final_feats_dim": int(s["decoder_blocks.5.mlp.weight"].shape[0]) - 2,
            "gnn_layers": layers,
        }
    except KeyError as e:
        raise ValueError(f"not a Predator KPFCNN state dict (no {e.args[0]!r})") from e


def model_from_fork_checkpoint(
    payload: dict,
    *,
    neighbor_limits=None,
    voxel_size_m: float = 1.0,
    profile: str = "fork",
    **arch_overrides,
) -> Predator:
    """A :class:`Predator` with the weights of a fork checkpoint (``{"state_dict": ...}``
    or a bare state dict). Widths, kernel count and GNN layers are read from the weights;
    ``neighbor_limits`` (default: ours) and other ``arch`` entries can be given."""
    from .network import PREDATOR_PROFILES

    state = payload.get("state_dict", payload)
    if not isinstance(state, dict) or not is_fork_state_dict(state):
        raise ValueError("not a Predator (KPFCNN) checkpoint: no encoder_blocks.0.KPConv.weights")
    arch = {**PREDATOR_PROFILES["full"], **_arch_from_state(state)}
    arch["first_subsampling_dl"] = float(voxel_size_m)
    if neighbor_limits is not None:
        arch["neighbor_limits"] = [int(v) for v in neighbor_limits]
    arch.update(arch_overrides)
    model = model_from_arch(arch, profile)
    model.load_state_dict(from_fork_state_dict(state, model), strict=True)
    model.voxel_size_m = float(voxel_size_m)
    return model
