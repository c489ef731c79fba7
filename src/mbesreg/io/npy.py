"""The DotsonEast authors' ping arrays: ``.npy`` files of shape ``(pings, beams, 3)``.

The authors' notebook wrote one float64 array per NaviEdit export, ``pings x 400 x 3`` with
``(X, Y, Z)`` = (easting, northing, depth positive DOWN) in the survey's UTM zone (EPSG:32712
for DotsonEast), and ``(0, 0, 0)`` for every beam without a sounding. This reader maps them to
the cube's conventions: all-zero beams become NaN and ``z = -depth``. The arrays carry no CRS,
no time and no navigation, so ``epsg`` comes from the reader's options, time and nav are NaN.

The file is memory-mapped (``numpy.load(mmap_mode="r")``) and copied out one block of pings at a
time. A file cut short (fewer data bytes than its header declares) is read up to its last
complete ping, with a warning saying how many pings and bytes were dropped.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .base import NAV_FIELDS, FileInfo, PingBlock, Reader, ReaderError
from .georef import check_projected_epsg

__all__ = ["NpyPingsReader"]

_MAGIC = b"\x93NUMPY"


def _header(path: Path) -> tuple[tuple, bool, np.dtype, int]:
    """``(shape, fortran_order, dtype, data_offset)`` of an ``.npy`` file, or ReaderError."""
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
            offset = f.tell()
    except (ValueError, OSError, SyntaxError) as e:
        raise ReaderError(path, f"not a readable .npy array ({e})") from e
    return shape, fortran, dtype, offset


class NpyPingsReader(Reader):
    """Reader of ``(pings, beams, 3)`` ``.npy`` ping arrays (see the module docstring).

    Args:
        epsg: EPSG code of the projected CRS the X/Y columns are in (the file does not say;
            32712 for DotsonEast). None leaves the cube's CRS unset unless the caller gives it.
        sonar: sonar name recorded in the cube.
        depth_positive_down: True (the authors' arrays) flips z to elevation; False takes z
            as elevation already.
    """

    name = "npy"
    suffixes = (".npy",)

    def __init__(
        self, epsg: int | None = None, sonar: str = "unknown", depth_positive_down: bool = True
    ):
        self.epsg = check_projected_epsg(epsg) if epsg is not None else None
        self.sonar = sonar
        self.depth_positive_down = bool(depth_positive_down)

    def sniff(self, path: Path) -> bool:
        try:
            with open(path, "rb") as f:
                return f.read(6) == _MAGIC
        except OSError:
            return False

    def _layout(self, path: Path) -> tuple[int, int, np.dtype, int, int]:
        """``(pings_declared, beams, dtype, data_offset, pings_complete)``, validated."""
        if not path.is_file():
            raise ReaderError(path, "file not found")
        size = path.stat().st_size
        if size == 0:
            raise ReaderError(path, "file is empty")
        if not self.sniff(path):
            raise ReaderError(path, "not a .npy file (no \\x93NUMPY magic)")
        shape, fortran, dtype, offset = _header(path)
        if len(shape) != 3 or shape[2] != 3:
            raise ReaderError(path, f"expected a (pings, beams, 3) array, found shape {shape}")
        if dtype.kind != "f" or dtype.hasobject:
            raise ReaderError(path, f"expected a float array, found dtype {dtype}")
        n_pings, n_beams = int(shape[0]), int(shape[1])
        ping_bytes = n_beams * 3 * dtype.itemsize
        complete = n_pings if ping_bytes == 0 else min(n_pings, (size - offset) // ping_bytes)
        if complete < n_pings and fortran:
            raise ReaderError(path, "truncated Fortran-ordered array: cannot recover pings")
        return n_pings, n_beams, dtype, offset, complete

    def info(self, path: Path) -> FileInfo:
        path = Path(path)
        _declared, n_beams, dtype, _offset, complete = self._layout(path)
        return FileInfo(
            sonar=self.sonar,
            epsg=self.epsg,
            n_beams=n_beams,
            extra={"format": "npy pings", "pings": complete, "dtype": str(dtype)},
        )

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        path = Path(path)
        self._check_chunk(chunk_pings)
        n_pings, n_beams, dtype, offset, complete = self._layout(path)
        if complete < n_pings:
            ping_bytes = n_beams * 3 * dtype.itemsize
            dropped = path.stat().st_size - offset - complete * ping_bytes
            warnings.warn(
                f"{path}: truncated .npy file: header declares {n_pings} pings, data holds "
                f"{complete} complete pings; dropped {n_pings - complete} pings "
                f"({dropped} bytes of a partial ping)",
                stacklevel=2,
            )
        if complete == 0:
            return
        if complete == n_pings:
            try:
                arr = np.load(path, mmap_mode="r", allow_pickle=False)
            except (ValueError, OSError) as e:
                raise ReaderError(path, f"cannot map the array ({e})") from e
        else:
            arr = np.memmap(
                path, dtype=dtype, mode="r", offset=offset, shape=(complete, n_beams, 3)
            )
        for a in range(0, complete, chunk_pings):
            b = min(a + chunk_pings, complete)
            xyz = np.array(arr[a:b], dtype=np.float64)
            empty = np.all(xyz == 0.0, axis=-1) | ~np.isfinite(xyz).all(axis=-1)
            if self.depth_positive_down:
                xyz[..., 2] *= -1.0
            xyz[empty] = np.nan
            n = b - a
            yield PingBlock(
                xyz=xyz,
                time=np.full(n, np.nan),
                nav=np.full((n, len(NAV_FIELDS)), np.nan),
                ping_in_file=np.arange(a, b, dtype=np.int64),
            )
        del arr
