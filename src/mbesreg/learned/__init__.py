"""Learned registration methods in plain PyTorch, one package per method.

* :mod:`~mbesreg.learned.fcgf`: FCGF's ``ResUNetBN2C`` (``full`` / ``cpu`` / ``tiny``
  profiles), its hardest-contrastive loss and training recipe;
* :mod:`~mbesreg.learned.dgr`: DGR's 6-D inlier network, registration pipeline, losses and
  recipe;
* :mod:`~mbesreg.learned.train`: ``train()``, which runs a method's recipe (resumable,
  deterministic checkpoints, logs, provenance; import it from the submodule:
  ``from mbesreg.learned.train import train``), on the shared loop of
  :mod:`~mbesreg.learned.trainer` that every recipe subclasses;
* :mod:`~mbesreg.learned.sparse`, :mod:`~mbesreg.learned.kernel_map`: sparse (transposed)
  convolution on integer voxel coordinates with MinkowskiEngine's kernel layout;
* :mod:`~mbesreg.learned.losses`: pieces the losses share (pairwise distances, weighted
  Procrustes, pose errors);
* :mod:`~mbesreg.learned.checkpoint`: our checkpoint format (:func:`save_checkpoint`,
  ``load_checkpoint``);
* :mod:`~mbesreg.learned.weights`: :func:`load_model`, any supported weights file as our
  model (our checkpoints, and the authors' formats through the converters);
* :mod:`~mbesreg.learned.convert`: MinkowskiEngine checkpoints onto our modules;
* :mod:`~mbesreg.learned.data`: pair files, pairs drawn from submaps, synthetic pairs,
  voxelisation.

Open3D's RANSAC and ICP are :mod:`mbesreg.registration_open3d`'s, descriptor nearest
neighbours :mod:`mbesreg.metrics.features`' (shared with the classical methods).

Everything runs on the CPU and, unchanged, on CUDA (models carry their device). Within the
package the shared pieces (checkpoint, data, sparse, trainer) sit below the method
packages and the loaders (weights, train) above them: the import contract in pyproject.toml.

The names below are imported on first use, so that a torch-free module of the package
(:mod:`~mbesreg.learned.heightnet.params`) imports without torch.
"""

from importlib import import_module

#: name -> the submodule that defines it.
_EXPORTS = {
    "DGRModel": "dgr",
    "ResUNet": "fcgf",
    "build_dgr": "dgr",
    "build_fcgf": "fcgf",
    "load_model": "weights",
    "save_checkpoint": "checkpoint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
