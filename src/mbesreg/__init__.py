"""mbesreg: an open benchmark for registering multibeam echo-sounder point clouds.

The package holds all the logic of the Snakemake workflow in this repository: the survey
simulator, the sonar-file readers, the ping cube, submaps and pairs, the registration methods,
the metrics, the tables and the figures. Every stage is importable and unit-tested; the
workflow's scripts are thin shims around it.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("mbesreg")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
