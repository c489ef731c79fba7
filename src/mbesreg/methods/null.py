"""The ``null`` baseline: identity, i.e. no registration at all."""

from __future__ import annotations

import numpy as np

from .base import MethodResult

DEFAULTS: dict = {}


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """Return identity: the metrics of the unregistered pair."""
    return MethodResult(T_ref_src_pred=np.eye(4), status="ok", iterations=0)
