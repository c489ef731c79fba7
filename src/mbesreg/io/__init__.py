"""Sonar-file readers, one module per format, and the registry that picks one.

``get_reader(name)`` returns a reader by format name; ``detect_format(path)`` sniffs the
content (not the file name) for ``--format auto``. Every reader implements
:class:`mbesreg.io.base.Reader` and yields :class:`mbesreg.io.base.PingBlock` objects.
"""

from __future__ import annotations

from importlib import import_module
from pathlib import Path

from .base import NAV_FIELDS, FileInfo, PingBlock, Reader, ReaderError

__all__ = [
    "FORMATS",
    "NAV_FIELDS",
    "FileInfo",
    "PingBlock",
    "Reader",
    "ReaderError",
    "detect_format",
    "get_reader",
]

#: format name -> "module:class". Sniffing tries them in this order.
FORMATS: dict[str, str] = {
    "gsf": "mbesreg.io.gsf:GSFReader",
    "xtf": "mbesreg.io.xtf:XTFReader",
    "all": "mbesreg.io.kongsberg_all:KongsbergAllReader",
    "kmall": "mbesreg.io.kongsberg_kmall:KongsbergKmallReader",
    "npy": "mbesreg.io.npy:NpyPingsReader",
    "xyz": "mbesreg.io.xyz:NaviEditXYZReader",
}


def get_reader(name: str, **options) -> Reader:
    """The reader for format ``name`` (one of :data:`FORMATS`), built with ``options``."""
    if name not in FORMATS:
        raise ValueError(f"unknown format {name!r}; choose one of {', '.join(FORMATS)} or auto")
    module, cls = FORMATS[name].split(":")
    return getattr(import_module(module), cls)(**options)


def detect_format(path: str | Path) -> str:
    """Name of the format whose reader recognises the file's content.

    Raises :class:`ReaderError` when the file is missing, empty or matches no format.
    """
    path = Path(path)
    if not path.is_file():
        raise ReaderError(path, "file not found")
    if path.stat().st_size == 0:
        raise ReaderError(path, "file is empty")
    for name in FORMATS:
        if get_reader(name).sniff(path):
            return name
    raise ReaderError(path, f"not a recognised sonar file (tried {', '.join(FORMATS)})")
