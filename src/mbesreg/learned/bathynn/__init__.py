"""BathyNN (Tan et al. 2023) in plain torch: network, loss, training recipe, converter.

See :mod:`.network` for the architecture, :mod:`.ops` for the point operators,
:mod:`.loss` for the weighted triplet loss, :mod:`.recipe` for training and
:mod:`.convert` for the upstream checkpoint format. The registration adapter is
:mod:`mbesreg.methods.bathynn`.
"""

from .network import (
    BATHYNN_PROFILES,
    BathyNN,
    build_bathynn,
    count_parameters,
    model_from_arch,
    profile_arch,
)

__all__ = [
    "BATHYNN_PROFILES",
    "BathyNN",
    "build_bathynn",
    "count_parameters",
    "model_from_arch",
    "profile_arch",
]
