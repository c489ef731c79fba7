"""File helpers: write-then-rename (a stage's output appears complete or not at all), and
the sha256 of a file. Every atomic write of the package goes through :func:`atomic_file`
(a file, or a text with :func:`write_text_atomic`) or :func:`atomic_dir` (a directory,
e.g. a zarr store)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_dir", "atomic_file", "remove_path", "sha256_file", "write_text_atomic"]


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def remove_path(path: Path) -> None:
    """Delete a file or a directory tree if it exists."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _tmp_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary directory next to ``path``; rename it to ``path`` on success.

    On any exception the temporary directory is removed and ``path`` is left untouched.
    An existing ``path`` is replaced only once the new one is complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(path)
    try:
        yield tmp
        if path.exists():
            remove_path(path)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            remove_path(tmp)


@contextlib.contextmanager
def atomic_file(path: str | Path, *, tmp_name: str | None = None) -> Iterator[Path]:
    """Yield a temporary file path next to ``path``; rename it to ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left untouched. The
    temporary file is a hidden sibling with a unique name, or ``tmp_name`` in ``path``'s
    folder (for writers that record their file's name, e.g. ``torch.save``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(tmp_name) if tmp_name is not None else _tmp_sibling(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            remove_path(tmp)


def write_text_atomic(
    path: str | Path, text: str, *, encoding: str | None = None, newline: str | None = None
) -> None:
    """Write ``text`` to ``path`` through :func:`atomic_file` (``encoding`` and ``newline``
    as :meth:`pathlib.Path.write_text` takes them)."""
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding=encoding, newline=newline)
