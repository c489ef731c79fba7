"""Unpickling of files from elsewhere: only the globals our file formats hold, nothing else.

Checkpoints (``torch.save``: ours, MinkowskiEngine's FCGF / DGR, the Predator fork's,
upstream BathyNN's) and the authors' result files (``np.savez`` of pickled dicts) are
pickles, and a pickle may name any importable function and call it. Every loader of
pickled data goes through :class:`RestrictedUnpickler`, which resolves the names of
:data:`ALLOWED_GLOBALS` and refuses every other one before anything is called, with
:class:`RefusedGlobalError`: ``<file>: refused to load global 'posix.system'``.

* :func:`torch_load`: ``torch.load`` with this unpickler as its ``pickle_module``, for
  every torch format (zip archive, legacy). Tensor storages never reach the allow-list:
  ``torch.load`` types them by name (``torch.FloatStorage`` is a dtype) and reads their
  bytes from the archive.
* :func:`load_npz_entry`: one entry of an ``.npz`` archive, numeric arrays read by numpy
  (``allow_pickle=False``), object arrays unpickled here.

The allow-list is what these files contain: numpy's array and scalar reconstruction
(numpy 2 names and numpy 1's ``numpy.core`` ones), torch's tensor and parameter rebuild
functions, ``collections.OrderedDict`` (state dicts), the builtin containers and scalars
that have no opcode of their own (``set``, ``frozenset``, ``bytearray``, ``bytes``,
``complex``; protocol 2 names them ``__builtin__.*`` and writes bytes as
``_codecs.encode(text, 'latin1')``, allowed for latin-1 only), ``argparse.Namespace``
and ``easydict.EasyDict`` (MinkowskiEngine's configs; mapped to :class:`AttrDict`, so
easydict need not be installed).
"""

from __future__ import annotations

import _compat_pickle
import importlib
import pickle
import types
from pathlib import Path

import numpy as np

__all__ = [
    "ALLOWED_GLOBALS",
    "AttrDict",
    "RefusedGlobalError",
    "RestrictedUnpickler",
    "load_npz_entry",
    "torch_load",
]


class AttrDict(dict):
    """Stand-in for ``easydict.EasyDict``: a dict whose items are also attributes."""

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError as e:
            raise AttributeError(name) from e

    def __setattr__(self, name, value):
        self[name] = value

    def __setstate__(self, state):
        if isinstance(state, dict):
            self.update(state)


class RefusedGlobalError(pickle.UnpicklingError, ValueError):
    """A pickle names a global outside :data:`ALLOWED_GLOBALS` (``path``, ``name``)."""

    def __init__(self, path, name: str):
        self.path, self.name = str(path), name
        super().__init__(f"{path}: refused to load global {name!r}")

    def __reduce__(self):
        return type(self), (self.path, self.name)


#: Every global a pickle may name (``module.qualname``); any other is refused.
ALLOWED_GLOBALS: frozenset[str] = frozenset(
    {
        # numpy arrays, scalars and dtypes (numpy 2 names, and numpy 1's numpy.core ones)
        "numpy.ndarray",
        "numpy.dtype",
        "numpy._core.multiarray._reconstruct",
        "numpy._core.multiarray.scalar",
        "numpy.core.multiarray._reconstruct",
        "numpy.core.multiarray.scalar",
        # torch tensors and parameters (storages are typed by torch.load itself)
        "torch._utils._rebuild_tensor_v2",
        "torch._utils._rebuild_parameter",
        # state dicts, builtin containers and scalars without an opcode of their own
        "collections.OrderedDict",
        "builtins.set",
        "builtins.frozenset",
        "builtins.bytearray",
        "builtins.bytes",
        "builtins.complex",
        "_codecs.encode",  # bytes in protocol 2; latin-1 only (see _latin1)
        # MinkowskiEngine's configs
        "argparse.Namespace",
        "easydict.EasyDict",  # -> AttrDict
    }
)


def _latin1(text, encoding="latin1", errors="strict"):
    """``_codecs.encode`` as pickle protocol 2 uses it (bytes as latin-1 text), no more."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1") or errors != "strict":
        raise pickle.UnpicklingError("_codecs.encode is allowed for latin-1 text only")
    return text.encode("latin1")


def _resolve(name: str):
    """The object of an allowed global (imports only the allowed modules)."""
    module, _, attr = name.rpartition(".")
    if name == "easydict.EasyDict":
        return AttrDict
    if name == "_codecs.encode":
        return _latin1
    if module in ("numpy._core.multiarray", "numpy.core.multiarray"):  # no numpy.core import
        return {
            "_reconstruct": np.ndarray.__reduce__(np.empty(0))[0],
            "scalar": np.float64(0.0).__reduce__()[0],
        }[attr]
    return getattr(importlib.import_module(module), attr)


class RestrictedUnpickler(pickle.Unpickler):
    """A :class:`pickle.Unpickler` that resolves only :data:`ALLOWED_GLOBALS`.

    ``origin`` (the file) names the source in :class:`RefusedGlobalError`. Names are
    looked up whole (``module.qualname``), so no attribute of an allowed object is
    reachable; there is no ``persistent_load`` (torch adds its own, for storages).
    """

    origin: str = "<pickle>"

    def __init__(self, file, *args, origin=None, **kwargs):
        super().__init__(file, *args, **kwargs)
        if origin is not None:
            self.origin = str(origin)

    def find_class(self, module, name):
        # protocols 0-2 carry Python 2's names (__builtin__, commands.Popen): map them back
        # as pickle itself does, so that the allow-list and the messages use Python 3's
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        else:
            module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        full = f"{module}.{name}"
        if full not in ALLOWED_GLOBALS:
            raise RefusedGlobalError(self.origin, full)
        return _resolve(full)


def _pickle_module(origin) -> types.ModuleType:
    """A ``pickle_module`` for ``torch.load`` whose unpickler names ``origin``."""

    class Unpickler(RestrictedUnpickler):
        pass

    Unpickler.origin = str(origin)
    mod = types.ModuleType("mbesreg_restricted_pickle")
    mod.Unpickler = Unpickler
    mod.load = lambda file, **kwargs: Unpickler(file, **kwargs).load()
    mod.UnpicklingError = pickle.UnpicklingError
    return mod


def torch_load(path: str | Path):
    """``torch.load(path)`` onto the CPU through :class:`RestrictedUnpickler`."""
    import torch

    return torch.load(
        path, map_location="cpu", weights_only=False, pickle_module=_pickle_module(path)
    )


def load_npz_entry(npz: np.lib.npyio.NpzFile, key: str, *, origin):
    """Entry ``key`` of an open ``.npz`` archive: numpy reads numeric arrays (no pickle),
    object arrays are unpickled by :class:`RestrictedUnpickler` (errors name ``origin``)."""
    member = f"{key}.npy" if f"{key}.npy" in npz.zip.namelist() else key
    with npz.zip.open(member) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            dtype = np.lib.format.read_array_header_1_0(f)[2]
        else:  # 2.0 and 3.0 headers share a layout; object dtypes are ASCII
            dtype = np.lib.format.read_array_header_2_0(f)[2]
        if dtype.hasobject:
            return RestrictedUnpickler(f, origin=origin).load()
    with npz.zip.open(member) as f:
        return np.lib.format.read_array(f, allow_pickle=False)
