"""The command line's user-facing error, shared by :mod:`mbesreg.cli` and its command modules."""

from __future__ import annotations

__all__ = ["CommandError"]


class CommandError(Exception):
    """A user-facing failure: printed as ``mbesreg: error: <message>``, exit code 2."""
