"""DGR (Choy, Dong, Koltun, CVPR 2020): deep global registration on frozen FCGF features.

* :mod:`.network`: the 6-D inlier network, :class:`DGRModel` (FCGF + inlier net) and the
  registration pipeline :func:`register_dgr` (weighted Procrustes, robust refinement,
  safeguard, ICP);
* :mod:`.loss`: the inlier BCE and the Procrustes loss;
* :mod:`.recipe`: the training recipe (:data:`~.recipe.DEFAULTS`, the trainer run by
  :func:`mbesreg.learned.train.train`).

The registration adapter is :mod:`mbesreg.methods.dgr`.
"""

from .loss import inlier_bce_loss, procrustes_loss
from .network import (
    DGR_INLIER_PROFILES,
    DGR_REGISTRATION_DEFAULTS,
    DGRModel,
    Putative,
    build_dgr,
    correspondence_input,
    model_from_arch,
    profile_arch,
    putative_correspondences,
    register_dgr,
    robust_refinement,
    rotation_from_6d,
)

__all__ = [
    "DGR_INLIER_PROFILES",
    "DGR_REGISTRATION_DEFAULTS",
    "DGRModel",
    "Putative",
    "build_dgr",
    "correspondence_input",
    "inlier_bce_loss",
    "model_from_arch",
    "procrustes_loss",
    "profile_arch",
    "putative_correspondences",
    "register_dgr",
    "robust_refinement",
    "rotation_from_6d",
]
