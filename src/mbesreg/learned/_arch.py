"""What the learned methods' networks share about their architectures: profile tables."""

from __future__ import annotations

import copy

from torch import nn

__all__ = ["count_parameters", "profile_arch_from"]


def profile_arch_from(table: dict, profile: str, name: str, overrides: dict | None = None) -> dict:
    """A copy of ``table[profile]`` (a network's keyword arguments) updated by ``overrides``.

    ``name`` (``"FCGF"``, ...) goes into the errors: an unknown profile, or override keys
    the profile does not have.
    """
    if profile not in table:
        raise ValueError(f"unknown {name} profile {profile!r}; use one of {sorted(table)}")
    arch = copy.deepcopy(table[profile])
    unknown = set(overrides or {}) - set(arch)
    if unknown:
        raise ValueError(f"unknown {name} architecture keys: {sorted(unknown)}")
    arch.update(overrides or {})
    return arch


def count_parameters(model: nn.Module) -> int:
    """Number of the module's parameters (buffers such as BN running statistics excluded;
    non-trainable parameters, e.g. Predator's fixed kernel points, included)."""
    return sum(p.numel() for p in model.parameters())
