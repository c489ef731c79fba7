"""Registration methods: one adapter per method, one registry.

A method in the config is data: ``methods: {name: {adapter: ..., params: {...}}}``.
``adapter`` is one of

* a built-in name (:data:`ADAPTERS`: ``gicp``, ``fpfh``, ``fcgf``, ...);
* the name of an entry point in the group ``mbesreg.methods`` (:data:`ENTRY_POINT_GROUP`)
  of an installed package, whose value is a module path or ``module:function``;
* an importable module path (``mypkg.mymethod``) or ``module:function``
  (``mypkg.mymethod:register_coarse``), importable where the workflow runs (installed, on
  ``PYTHONPATH``, or in the working directory).

Built-in names come first, then entry points, then module paths. ``params`` override the
adapter's ``DEFAULTS`` (unknown keys are an error). The interface an adapter implements,
version :data:`API_VERSION`, is described in :mod:`mbesreg.methods.base`.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import re
import sys
from dataclasses import dataclass
from importlib import import_module, metadata
from pathlib import Path
from types import ModuleType, SimpleNamespace

from .base import API_VERSION, MethodContext, MethodResult, protocol_success

__all__ = [
    "ADAPTERS",
    "API_VERSION",
    "ENTRY_POINT_GROUP",
    "AdapterError",
    "AdapterInfo",
    "MethodContext",
    "MethodResult",
    "adapter_import_root",
    "adapter_info",
    "adapter_source_hash",
    "check_adapter_params",
    "get_adapter",
    "load_adapter",
    "protocol_success",
    "resolve_params",
]

#: Entry-point group under which installed packages register adapters.
ENTRY_POINT_GROUP = "mbesreg.methods"

_TARGET_RE = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*(:[A-Za-z_]\w*)?$")


class AdapterError(ValueError):
    """An adapter that cannot be used (the message names the adapter and the problem)."""


@dataclass(frozen=True)
class AdapterInfo:
    """What the pipeline needs to know about an adapter besides its code.

    ``module`` (and ``function``, default ``register``) locate the registration call.
    ``baseline``: success is true by definition (null, gt). ``needs_gt``: the runner hands
    it the ground truth (gt only). ``feature_based``: returns feature correspondences (IR
    and FMR are scored). ``learned``: a built-in learned method (a ``train`` rule or
    ``weights`` give its checkpoint). ``loads_model``: an external adapter's
    ``load_model(params, device)`` runs once per worker and its value reaches ``register``
    as ``context.model`` (also the built-in ``two_stage``, which loads its stages'
    models). ``external``: predictions made elsewhere, read from files (no prediction
    jobs). ``builtin``: one of :data:`ADAPTERS`. ``descriptors``: a learned adapter whose
    ``describe`` computes the descriptors that the workflow caches once per pair and model
    and hands to every method of that model (:mod:`mbesreg.descriptors`).
    """

    module: str
    function: str = "register"
    baseline: bool = False
    needs_gt: bool = False
    feature_based: bool = False
    learned: bool = False
    external: bool = False
    loads_model: bool = False
    builtin: bool = True
    descriptors: bool = False

    @property
    def target(self) -> str:
        """``module:function``, what the prediction worker imports and calls."""
        return f"{self.module}:{self.function}"


ADAPTERS: dict[str, AdapterInfo] = {
    "null": AdapterInfo("mbesreg.methods.null", baseline=True),
    "gt": AdapterInfo("mbesreg.methods.gt", baseline=True, needs_gt=True),
    "icp": AdapterInfo("mbesreg.methods.icp"),
    "gicp": AdapterInfo("mbesreg.methods.gicp"),
    "gicp_small": AdapterInfo("mbesreg.methods.gicp_small"),
    "fpfh": AdapterInfo("mbesreg.methods.fpfh", feature_based=True),
    "fpfh_4dof": AdapterInfo("mbesreg.methods.fpfh_4dof", feature_based=True),
    "fcgf": AdapterInfo("mbesreg.methods.fcgf", feature_based=True, learned=True, descriptors=True),
    "dgr": AdapterInfo("mbesreg.methods.dgr", feature_based=True, learned=True),
    "predator": AdapterInfo(
        "mbesreg.methods.predator", feature_based=True, learned=True, descriptors=True
    ),
    "bathynn": AdapterInfo(
        "mbesreg.methods.bathynn", feature_based=True, learned=True, descriptors=True
    ),
    "heightnet": AdapterInfo("mbesreg.methods.heightnet", feature_based=True, learned=True),
    "external": AdapterInfo("mbesreg.methods.external", external=True),
    # its stages' models are loaded by its own load_model(params, device) (loads_model)
    "two_stage": AdapterInfo("mbesreg.methods.two_stage", loads_model=True),
}


def _import(module: str, adapter: str) -> ModuleType:
    """Import ``module``; the working directory is searched too (as the worker does)."""
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)
    try:
        return import_module(module)
    except ModuleNotFoundError as e:
        if e.name is not None and module.startswith(e.name):
            raise AdapterError(
                f"unknown adapter {adapter!r}: not a built-in ({', '.join(ADAPTERS)}), not "
                f"an entry point of {ENTRY_POINT_GROUP}, and module {module} is not found "
                "(installed, on PYTHONPATH or in the working directory)"
            ) from e
        raise AdapterError(
            f"adapter {adapter!r}: module {module} does not import ({type(e).__name__}: {e})"
        ) from e
    except Exception as e:
        raise AdapterError(
            f"adapter {adapter!r}: module {module} does not import ({type(e).__name__}: {e})"
        ) from e


def _entry_point(name: str) -> str | None:
    eps = metadata.entry_points(group=ENTRY_POINT_GROUP).select(name=name)
    values = sorted({ep.value for ep in eps})
    if len(values) > 1:
        raise AdapterError(
            f"adapter {name!r}: installed packages register it {len(values)} times under "
            f"{ENTRY_POINT_GROUP} ({', '.join(values)})"
        )
    return values[0].replace(" ", "") if values else None


def _flag(mod: ModuleType, fn, name: str) -> bool:
    value = getattr(fn, name, getattr(mod, name, False))
    return bool(value)


@functools.cache
def adapter_info(adapter: str) -> AdapterInfo:
    """The :class:`AdapterInfo` of a built-in name, entry point or module path.

    An external adapter is imported here and checked: it must have a callable
    ``register`` (or the named function), ``DEFAULTS`` (if any) must be a dict, a declared
    ``MBESREG_API`` must equal :data:`API_VERSION`, and ``LEARNED = True`` needs a
    ``load_model``. Its flags are the module's (or the function's) ``FEATURE_BASED``,
    ``BASELINE`` and ``LEARNED`` attributes. Raises :class:`AdapterError`.
    """
    if adapter in ADAPTERS:
        return ADAPTERS[adapter]
    target = _entry_point(adapter)
    origin = f"entry point {target}" if target else None
    if target is None:
        target = adapter
    if not _TARGET_RE.match(target):
        raise AdapterError(
            f"unknown adapter {adapter!r}: not a built-in ({', '.join(ADAPTERS)}), not an "
            f"entry point of {ENTRY_POINT_GROUP}, not a module path (pkg.module or "
            "pkg.module:function)"
        )
    module, _, function = target.partition(":")
    function = function or "register"
    where = f"{module} ({origin})" if origin else module
    mod = _import(module, adapter)
    fn = getattr(mod, function, None)
    if not callable(fn):
        raise AdapterError(f"adapter {adapter!r}: module {where} has no function {function}()")
    api = getattr(mod, "MBESREG_API", API_VERSION)
    if api != API_VERSION:
        raise AdapterError(
            f"adapter {adapter!r}: module {where} is written for adapter API version {api}; "
            f"this mbesreg implements version {API_VERSION}"
        )
    defaults = getattr(fn, "DEFAULTS", getattr(mod, "DEFAULTS", {}))
    if not isinstance(defaults, dict):
        raise AdapterError(f"adapter {adapter!r}: module {where}: DEFAULTS must be a dict")
    loads_model = _flag(mod, fn, "LEARNED")
    if loads_model and not callable(getattr(mod, "load_model", None)):
        raise AdapterError(
            f"adapter {adapter!r}: module {where} sets LEARNED but has no load_model(params, "
            "device)"
        )
    return AdapterInfo(
        module,
        function,
        baseline=_flag(mod, fn, "BASELINE"),
        feature_based=_flag(mod, fn, "FEATURE_BASED"),
        loads_model=loads_model,
        builtin=False,
    )


def load_adapter(target: str) -> SimpleNamespace:
    """The adapter at ``module:function``: ``register`` plus the module's optional
    ``DEFAULTS``, ``features``, ``load_model`` and ``check_params`` (``None`` if absent)."""
    module, _, function = target.partition(":")
    mod = _import(module, target)
    fn = getattr(mod, function or "register")
    return SimpleNamespace(
        __name__=target,
        module=mod,
        register=fn,
        DEFAULTS=dict(getattr(fn, "DEFAULTS", getattr(mod, "DEFAULTS", {}))),
        features=getattr(mod, "features", None),
        load_model=getattr(mod, "load_model", None),
        check_params=getattr(mod, "check_params", None),
    )


def get_adapter(adapter: str) -> ModuleType | SimpleNamespace:
    """The adapter module of a built-in name, else :func:`load_adapter` of its target."""
    info = adapter_info(adapter)
    if info.builtin:
        return import_module(info.module)
    return load_adapter(info.target)


def resolve_params(adapter: str, params: dict | None) -> dict:
    """The adapter's ``DEFAULTS`` updated with ``params``; unknown keys raise ValueError."""
    defaults = dict(getattr(get_adapter(adapter), "DEFAULTS", None) or {})
    params = dict(params or {})
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        raise ValueError(
            f"adapter {adapter!r} has no parameter(s) {', '.join(unknown)}; "
            f"known: {', '.join(sorted(defaults)) or 'none'}"
        )
    defaults.update(params)
    return defaults


def check_adapter_params(adapter: str, params: dict) -> None:
    """Run an external adapter's ``check_params(params)``; a ``ValueError`` or
    ``TypeError`` from it becomes an :class:`AdapterError` naming the adapter."""
    info = adapter_info(adapter)
    if info.builtin:
        return
    check = get_adapter(adapter).check_params
    if check is None:
        return
    try:
        check(dict(params))
    except (ValueError, TypeError) as e:
        raise AdapterError(
            f"adapter {adapter!r}: module {info.module} rejects its params: {e}"
        ) from e


def _package_sources(mod: ModuleType) -> tuple[Path, list[Path]]:
    """``(root, files)``: the adapter module's own file, or every ``.py`` file of its
    top-level package (root: the package folder)."""
    top = import_module(mod.__name__.partition(".")[0])
    top_file = getattr(top, "__file__", None)
    if top is mod or top_file is None or Path(top_file).name != "__init__.py":
        path = Path(inspect.getfile(mod))
        return path.parent, [path]
    root = Path(top_file).parent
    return root, sorted(root.rglob("*.py"))


def adapter_import_root(adapter: str) -> str | None:
    """The folder from which an external adapter's top-level module or package imports
    (handed to the prediction workers' ``PYTHONPATH``); None for built-ins."""
    info = adapter_info(adapter)
    if info.builtin:
        return None
    root, files = _package_sources(import_module(info.module))
    return str(root.parent if len(files) > 1 or files[0].name == "__init__.py" else root)


def adapter_source_hash(adapter: str) -> str:
    """sha256 of the adapter's source (a rerun trigger: edits rerun its jobs).

    A built-in adapter hashes its module; an external one every ``.py`` file of its
    top-level package (or its single module file), so an edit anywhere in it counts.
    """
    info = adapter_info(adapter)
    mod = import_module(info.module)
    if info.builtin:
        return hashlib.sha256(Path(inspect.getfile(mod)).read_bytes()).hexdigest()[:16]
    h = hashlib.sha256()
    root, files = _package_sources(mod)
    for f in files:
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]
