"""FCGF (Choy, Park, Koltun, ICCV 2019): fully convolutional geometric features.

* :mod:`.network`: the sparse-convolution ``ResUNetBN2C`` (:func:`build_fcgf`, profiles
  ``full`` / ``cpu`` / ``tiny``), feature extraction per voxel;
* :mod:`.loss`: the hardest-contrastive loss;
* :mod:`.recipe`: the training recipe (:data:`~.recipe.DEFAULTS`, the trainer run by
  :func:`mbesreg.learned.train.train`).

The registration adapter is :mod:`mbesreg.methods.fcgf`.
"""

from .loss import hardest_contrastive_loss
from .network import (
    FCGF_PROFILES,
    BasicBlock,
    ResUNet,
    batched_input,
    build_fcgf,
    count_parameters,
    extract_features,
    model_device,
    model_from_arch,
    profile_arch,
)

__all__ = [
    "FCGF_PROFILES",
    "BasicBlock",
    "ResUNet",
    "batched_input",
    "build_fcgf",
    "count_parameters",
    "extract_features",
    "hardest_contrastive_loss",
    "model_device",
    "model_from_arch",
    "profile_arch",
]
