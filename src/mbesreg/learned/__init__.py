"""Learned registration methods in plain PyTorch, one package per method.

* :mod:`~mbesreg.learned.fcgf`: FCGF's ``ResUNetBN2C`` (``full`` / ``cpu`` / ``tiny``
  profiles), its hardest-contrastive loss and training recipe;
* :mod:`~mbesreg.learned.dgr`: DGR's 6-D inlier network, registration pipeline, losses and
  recipe;
* :mod:`~mbesreg.learned.train`: the shared training loop (``train()``: resumable,
  deterministic checkpoints, logs, provenance; import it from the submodule:
  ``from mbesreg.learned.train import train``);
* :mod:`~mbesreg.learned.sparse`, :mod:`~mbesreg.learned.kernel_map`: sparse (transposed)
  convolution on integer voxel coordinates with MinkowskiEngine's kernel layout;
* :mod:`~mbesreg.learned.losses`: pieces the losses share (pairwise distances, weighted
  Procrustes, pose errors);
* :mod:`~mbesreg.learned.checkpoint`: :func:`save_checkpoint`, :func:`load_model`;
* :mod:`~mbesreg.learned.convert`: MinkowskiEngine checkpoints onto our modules;
* :mod:`~mbesreg.learned.data`: pair files, pairs drawn from submaps, synthetic pairs,
  voxelisation;
* :mod:`~mbesreg.learned.ransac`: Open3D RANSAC/ICP wrappers, feature nearest neighbours.

Everything runs on the CPU and, unchanged, on CUDA (models carry their device).
"""

from .checkpoint import load_model, save_checkpoint
from .dgr import DGRModel, build_dgr
from .fcgf import ResUNet, build_fcgf

__all__ = [
    "DGRModel",
    "ResUNet",
    "build_dgr",
    "build_fcgf",
    "load_model",
    "save_checkpoint",
]
