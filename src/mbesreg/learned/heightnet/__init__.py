"""HeightNet: learned registration made for bathymetry, on 2-D height maps.

Each cloud becomes a plane-removed height map with occupancy (:mod:`.raster`), a small
2-D U-Net gives unit descriptors per cell (:mod:`.network`, :mod:`.infer`), trained with a
symmetric InfoNCE on ground-truth cell correspondences (:mod:`.loss`, :mod:`.recipe`); the
pose is a 4-DoF RANSAC on mutual-NN cell matches, refined by GICP (:mod:`.pose`). The
registration adapter is :mod:`mbesreg.methods.heightnet`, whose parameters are
:mod:`.params` (torch-free: the network's names below are imported on first use).
"""

from importlib import import_module

__all__ = [
    "HEIGHTNET_PROFILES",
    "HeightNet",
    "build_heightnet",
    "count_parameters",
    "model_from_arch",
    "profile_arch",
]


def __getattr__(name: str):
    if name in __all__:
        return getattr(import_module(f"{__name__}.network"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
