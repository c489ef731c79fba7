"""Torch helpers of the learned adapters, importing torch only when called.

The workflow's shard jobs read an adapter's ``DEFAULTS`` before they start its worker:
keeping ``import torch`` out of the adapters' module level saves each such job the
seconds of a torch import.
"""

from __future__ import annotations

from contextlib import contextmanager

__all__ = ["torch_threads"]


@contextmanager
def torch_threads(threads: int):
    """``torch.set_num_threads(max(1, threads))`` inside the block, restored afterwards."""
    import torch

    prev = torch.get_num_threads()
    torch.set_num_threads(max(1, int(threads)))
    try:
        yield
    finally:
        torch.set_num_threads(prev)
