"""Learned registration methods in plain PyTorch: FCGF and DGR (and their training).

* :mod:`~mbesreg.learned.sparse`: sparse (transposed) convolution on integer voxel
  coordinates with MinkowskiEngine's kernel layout, batch norm, pooling;
* :mod:`~mbesreg.learned.fcgf`: FCGF's ``ResUNetBN2C`` (``full`` / ``tiny`` profiles);
* :mod:`~mbesreg.learned.dgr`: DGR's 6-D inlier network and registration pipeline;
* :mod:`~mbesreg.learned.losses`: hardest-contrastive, inlier BCE, weighted Procrustes;
* :mod:`~mbesreg.learned.train`: ``train()`` with resumable, deterministic checkpoints
  (import it from the submodule: ``from mbesreg.learned.train import train``);
* :mod:`~mbesreg.learned.checkpoint`: :func:`save_checkpoint`, :func:`load_model`;
* :mod:`~mbesreg.learned.convert`: MinkowskiEngine checkpoints onto our modules;
* :mod:`~mbesreg.learned.data`: pair files, synthetic pairs, voxelisation;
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
