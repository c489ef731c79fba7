"""Predator (Huang et al., CVPR 2021), as the authors' MBES fork of OverlapPredator ran it.

* :mod:`.ops`: grid subsampling, capped radius neighbours and the per-layer collate
  (numpy + scipy, instead of KPConv's C++ wrappers);
* :mod:`.kernels`: the deterministic 15-point 'center' kernel disposition;
* :mod:`.network`: the KPFCNN (:func:`build_predator`, profiles ``full`` / ``cpu`` /
  ``tiny``);
* :mod:`.loss`: circle loss, overlap and matchability BCE;
* :mod:`.recipe`: the training recipe (:data:`~.recipe.DEFAULTS`, the trainer run by
  :func:`mbesreg.learned.train.train`);
* :mod:`.convert`: the fork's ``state_dict`` onto these modules and back.

The registration adapter is :mod:`mbesreg.methods.predator`.
"""

from .convert import from_fork_state_dict, model_from_fork_checkpoint, to_fork_state_dict
from .loss import circle_loss, predator_loss, weighted_bce
from .network import (
    PREDATOR_PROFILES,
    Predator,
    build_predator,
    count_parameters,
    model_from_arch,
    profile_arch,
)
from .ops import calibrate_neighbors, collate, grid_subsample, radius_neighbors

__all__ = [
    "PREDATOR_PROFILES",
    "Predator",
    "build_predator",
    "calibrate_neighbors",
    "circle_loss",
    "collate",
    "count_parameters",
    "from_fork_state_dict",
    "grid_subsample",
    "model_from_arch",
    "model_from_fork_checkpoint",
    "predator_loss",
    "profile_arch",
    "radius_neighbors",
    "to_fork_state_dict",
    "weighted_bce",
]
