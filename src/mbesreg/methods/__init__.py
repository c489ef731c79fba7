"""Registration methods: one adapter module per method, one registry.

A method in the config is data: ``methods: {name: {adapter: ..., params: {...}}}``. The
adapter names a module here; ``params`` override that adapter's ``DEFAULTS`` (unknown keys
are an error). See :mod:`mbesreg.methods.base` for the adapter interface.
"""

from __future__ import annotations

import hashlib
import inspect
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from types import ModuleType

from .base import MethodContext, MethodResult, protocol_success

__all__ = [
    "ADAPTERS",
    "AdapterInfo",
    "MethodContext",
    "MethodResult",
    "adapter_source_hash",
    "get_adapter",
    "protocol_success",
    "resolve_params",
]


@dataclass(frozen=True)
class AdapterInfo:
    """What the pipeline needs to know about an adapter besides its code.

    ``baseline``: success is true by definition (null, gt). ``needs_gt``: the runner hands
    it the ground truth (gt only). ``feature_based``: returns feature correspondences (IR
    and FMR are scored). ``learned``: needs a trained model (a ``train`` rule runs first).
    ``external``: predictions made elsewhere, read from files (no prediction jobs).
    """

    module: str
    baseline: bool = False
    needs_gt: bool = False
    feature_based: bool = False
    learned: bool = False
    external: bool = False


ADAPTERS: dict[str, AdapterInfo] = {
    "null": AdapterInfo("mbesreg.methods.null", baseline=True),
    "gt": AdapterInfo("mbesreg.methods.gt", baseline=True, needs_gt=True),
    "icp": AdapterInfo("mbesreg.methods.icp"),
    "gicp": AdapterInfo("mbesreg.methods.gicp"),
    "gicp_small": AdapterInfo("mbesreg.methods.gicp_small"),
    "fpfh": AdapterInfo("mbesreg.methods.fpfh", feature_based=True),
    "fpfh_4dof": AdapterInfo("mbesreg.methods.fpfh_4dof", feature_based=True),
    "fcgf": AdapterInfo("mbesreg.methods.fcgf", feature_based=True, learned=True),
    "dgr": AdapterInfo("mbesreg.methods.dgr", feature_based=True, learned=True),
    "predator": AdapterInfo("mbesreg.methods.predator", feature_based=True, learned=True),
    "bathynn": AdapterInfo("mbesreg.methods.bathynn", feature_based=True, learned=True),
    "external": AdapterInfo("mbesreg.methods.external", external=True),
}


def get_adapter(name: str) -> ModuleType:
    """The adapter module registered under ``name``."""
    if name not in ADAPTERS:
        raise ValueError(f"unknown adapter {name!r}; choose one of {', '.join(ADAPTERS)}")
    return import_module(ADAPTERS[name].module)


def resolve_params(adapter: str, params: dict | None) -> dict:
    """The adapter's ``DEFAULTS`` updated with ``params``; unknown keys raise ValueError."""
    mod = get_adapter(adapter)
    defaults = dict(getattr(mod, "DEFAULTS", {}))
    params = dict(params or {})
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        raise ValueError(
            f"adapter {adapter!r} has no parameter(s) {', '.join(unknown)}; "
            f"known: {', '.join(sorted(defaults)) or 'none'}"
        )
    defaults.update(params)
    return defaults


def adapter_source_hash(adapter: str) -> str:
    """sha256 of the adapter module's source (a rerun trigger: edits rerun its jobs)."""
    mod = get_adapter(adapter)
    src = Path(inspect.getfile(mod)).read_bytes()
    return hashlib.sha256(src).hexdigest()[:16]
