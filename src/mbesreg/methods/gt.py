"""The ``gt`` baseline: the ground truth, the best any method could do on a pair.

The only adapter that reads ``context.T_ref_src_gt``; its metrics show the floor set by
the jitter and the crop (consistency and overlap of a perfect alignment).
"""

from __future__ import annotations

import numpy as np

from .base import MethodResult

DEFAULTS: dict = {}


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """Return the ground-truth ``T_ref_src`` handed over in ``context``."""
    if context is None or context.T_ref_src_gt is None:
        raise ValueError("the gt baseline needs the ground truth in its context")
    return MethodResult(
        T_ref_src_pred=np.asarray(context.T_ref_src_gt, dtype=np.float64), status="ok", iterations=0
    )
