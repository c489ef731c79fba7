"""The reader interface shared by every sonar-file format.

A reader turns one source file into a stream of :class:`PingBlock` objects: consecutive pings
of that file, with soundings already georeferenced in the survey's projected CRS, z up
(elevation, negative under the sea surface), NaN for beams without a sounding. The cube writer
(:mod:`mbesreg.cube`) concatenates the blocks of all files of a survey, in file-name order,
into the zarr ping cube of protocol section 1.

Readers stream: ``read`` yields blocks of at most ``chunk_pings`` pings so a multi-GB file is
never held in memory at once.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

__all__ = ["NAV_FIELDS", "FileInfo", "PingBlock", "Reader", "ReaderError"]

#: Columns of the per-ping navigation array: vehicle (or vessel) position in the survey CRS
#: (metres, z up), attitude in degrees (roll positive starboard down, pitch positive bow up,
#: heading clockwise from grid north). NaN where the source does not have the value.
NAV_FIELDS = ("x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "heading_deg")


class ReaderError(ValueError):
    """A source file cannot be read. The message names the file and the problem."""

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclass
class PingBlock:
    """Consecutive pings of one source file.

    Attributes:
        xyz: (n_pings, n_beams, 3) float64 soundings, x = easting (m), y = northing (m),
            z = elevation (m, up). NaN rows are beams without a sounding.
        time: (n_pings,) float64 ping time, seconds since the UTC epoch (NaN if unknown).
        nav: (n_pings, 6) float64, columns :data:`NAV_FIELDS` (NaN where unknown).
        ping_in_file: (n_pings,) int64 index of each ping within its source file (0-based).
    """

    xyz: np.ndarray
    time: np.ndarray
    nav: np.ndarray
    ping_in_file: np.ndarray

    def __post_init__(self):
        n = self.xyz.shape[0]
        if self.xyz.ndim != 3 or self.xyz.shape[2] != 3:
            raise ValueError(f"xyz must be (pings, beams, 3), got {self.xyz.shape}")
        if self.time.shape != (n,) or self.nav.shape != (n, len(NAV_FIELDS)):
            raise ValueError("time must be (pings,) and nav (pings, 6)")
        if self.ping_in_file.shape != (n,):
            raise ValueError("ping_in_file must be (pings,)")

    @property
    def n_pings(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.xyz.shape[1])


@dataclass
class FileInfo:
    """What a reader knows about a file before (or after) reading it.

    ``epsg`` is the EPSG code of the projected CRS the soundings are given in (None if the
    reader cannot tell; the survey config must then say it). ``extra`` holds format-specific
    facts worth recording in the cube's attributes.
    """

    sonar: str = "unknown"
    epsg: int | None = None
    n_beams: int | None = None
    extra: dict = field(default_factory=dict)


class Reader:
    """Base class of the format readers. Subclasses set ``name`` and implement the methods."""

    name: ClassVar[str] = ""
    #: Typical file-name suffixes, used only to make error messages helpful.
    suffixes: ClassVar[tuple[str, ...]] = ()

    @staticmethod
    def _check_file(path: Path) -> int:
        """The size of ``path`` in bytes; :class:`ReaderError` if it is missing or empty."""
        if not path.is_file():
            raise ReaderError(path, "file not found")
        size = path.stat().st_size
        if size == 0:
            raise ReaderError(path, "file is empty")
        return size

    @staticmethod
    def _check_chunk(chunk_pings: int) -> None:
        """``ValueError`` unless ``read``'s block size ``chunk_pings`` is at least 1."""
        if chunk_pings < 1:
            raise ValueError("chunk_pings must be >= 1")

    @classmethod
    def _scan_key(cls, path: Path) -> tuple[str, int, int]:
        """The cache key of a file's scan (resolved path, size, mtime); checks the file
        first (:meth:`_check_file`)."""
        cls._check_file(path)
        st = path.stat()
        return (str(path.resolve()), st.st_size, st.st_mtime_ns)

    def sniff(self, path: Path) -> bool:
        """True if the file's *content* looks like this format (used by ``--format auto``)."""
        raise NotImplementedError

    def info(self, path: Path) -> FileInfo:
        """Cheap facts about the file (sonar, CRS, beam count)."""
        raise NotImplementedError

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        """Yield the file's pings in blocks of at most ``chunk_pings``.

        Raises :class:`ReaderError` naming the file and the problem for missing, empty,
        garbage or truncated input (a truncated file may instead be read up to its last
        complete ping, with a ``warnings.warn`` saying how much was dropped).
        """
        raise NotImplementedError
