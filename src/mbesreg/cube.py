"""The zarr ping cube (protocol section 1).

One cube per survey, a zarr v3 group:

==================  =====================  ==========================================
array               shape / dtype          meaning
==================  =====================  ==========================================
``xyz``             (pings, beams, 3) f8   soundings, x = easting, y = northing,
                                           z = elevation (m, up); NaN = no sounding
``time``            (pings,) f8            ping time, s since the UTC epoch
``nav``             (pings, 6) f8          vehicle x, y, z (m), roll, pitch, heading
                                           (deg); NaN where unknown
``file_index``      (pings,) i4            index into the ``source_files`` attribute
``ping_in_file``    (pings,) i8            ping number within its source file
``split``           (pings,) i1            index into the ``split_names`` attribute,
                                           -1 = in no split
==================  =====================  ==========================================

Every array records its dimension names (``ping``, ``beam``, ``xyz``, ``nav_field``) so
xarray opens the store. Group attributes: ``survey``, ``sonar``, ``crs`` (``EPSG:<code>``),
``epsg``, ``z_convention`` (``elevation_up``), ``source_files`` (name, sha256, pings, file
id, split of each file, and its ``block`` and ``terrain`` where the survey tags them: the
submaps stage cuts each block on its own and records its terrain), ``split_names``,
``nav_fields``, ``mbesreg_version``. No timestamps, so the same input gives a byte-identical cube.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr
from tqdm.auto import tqdm

from . import __version__
from ._atomic import atomic_dir
from .io.base import NAV_FIELDS, PingBlock, Reader, ReaderError

__all__ = [
    "SPLIT_NAMES",
    "Cube",
    "file_id_from_name",
    "open_cube",
    "sha256_of",
    "write_cube",
]

#: Split codes stored in the cube's ``split`` array.
SPLIT_NAMES = ("train", "val", "test")

_ZSTD = zarr.codecs.ZstdCodec(level=3)


def sha256_of(path: str | Path, *, bufsize: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(bufsize):
            h.update(chunk)
    return h.hexdigest()


_FILE_ID = re.compile(r"^[A-Za-z0-9]+-(\d+)")


def file_id_from_name(path: str | Path) -> int | None:
    """The file id of a Kongsberg/NaviEdit-style name, e.g. 70 for ``EM2040-0070-L12-...``.

    This is the number the DotsonEast split uses (train 12-76, test 77-84, val 85-95).
    None when the name does not follow the pattern.
    """
    m = _FILE_ID.match(Path(path).name)
    return int(m.group(1)) if m else None


def _create(group, name, shape, dtype, chunks, dims, fill):
    return group.create_array(
        name,
        shape=shape,
        dtype=dtype,
        chunks=chunks,
        compressors=[_ZSTD],
        fill_value=fill,
        dimension_names=dims,
    )


def write_cube(
    output: str | Path,
    files: Sequence[str | Path],
    reader: Reader,
    *,
    survey: str,
    split_of_file: Callable[[Path], str | None],
    n_beams: int | None = None,
    epsg: int | None = None,
    sonar: str | None = None,
    chunk_pings: int = 1000,
    progress: bool = True,
    extra_attrs: dict | None = None,
    tags_of_file: Callable[[Path], dict] | None = None,
    ping_splits: dict[str, Sequence[int]] | None = None,
) -> Cube:
    """Read ``files`` (concatenated in the given order) with ``reader`` into a new cube.

    ``split_of_file`` maps each file to ``"train"``, ``"val"``, ``"test"`` or None;
    ``tags_of_file`` (optional) to extra entries of its ``source_files`` record (the
    survey's ``block`` and ``terrain``). ``ping_splits`` (``{split: (first, end)}`` over
    the concatenated pings, end exclusive) replaces the files' splits: each range is its
    split, the other pings belong to none, and a file's record then carries no split. The
    cube is written to a temporary folder and renamed into place when complete, so a failure
    leaves no half-written output. Raises :class:`ReaderError` for unreadable input.
    """
    files = [Path(f) for f in files]
    if not files:
        raise ValueError("no source files given for the ping cube")
    for f in files:
        if not f.is_file():
            raise ReaderError(f, "file not found")
    infos = [reader.info(f) for f in files]
    if n_beams is None:
        counts = [i.n_beams for i in infos if i.n_beams]
        if not counts:
            raise ValueError("the reader could not tell the beam count; pass n_beams")
        n_beams = max(counts)
    if epsg is None:
        codes = {i.epsg for i in infos if i.epsg is not None}
        if len(codes) > 1:
            raise ValueError(f"source files are in different CRSs: EPSG {sorted(codes)}")
        epsg = codes.pop() if codes else None
    if sonar is None:
        sonar = infos[0].sonar

    output = Path(output)
    with atomic_dir(output) as tmp:
        root = zarr.open_group(tmp, mode="w", zarr_format=3)
        xyz = _create(
            root,
            "xyz",
            (0, n_beams, 3),
            "f8",
            (chunk_pings, n_beams, 3),
            ["ping", "beam", "xyz"],
            np.nan,
        )
        time = _create(root, "time", (0,), "f8", (chunk_pings * 16,), ["ping"], np.nan)
        nav = _create(
            root,
            "nav",
            (0, len(NAV_FIELDS)),
            "f8",
            (chunk_pings * 16, len(NAV_FIELDS)),
            ["ping", "nav_field"],
            np.nan,
        )
        file_index = _create(root, "file_index", (0,), "i4", (chunk_pings * 16,), ["ping"], -1)
        ping_in_file = _create(root, "ping_in_file", (0,), "i8", (chunk_pings * 16,), ["ping"], -1)
        split = _create(root, "split", (0,), "i1", (chunk_pings * 16,), ["ping"], -1)

        sources = []
        bar = tqdm(total=len(files), desc=f"cube {survey}", unit="file", disable=not progress)
        for k, (f, info) in enumerate(zip(files, infos, strict=True)):
            split_name = None if ping_splits else split_of_file(f)
            if split_name is not None and split_name not in SPLIT_NAMES:
                raise ValueError(f"{f}: unknown split {split_name!r}")
            code = SPLIT_NAMES.index(split_name) if split_name is not None else -1
            n_file = 0
            for block in reader.read(f, chunk_pings=chunk_pings):
                _append(xyz, time, nav, file_index, ping_in_file, split, block, k, code, n_beams, f)
                n_file += block.n_pings
            if n_file == 0:
                raise ReaderError(f, "no pings found")
            sources.append(
                {
                    "name": f.name,
                    "sha256": sha256_of(f),
                    "pings": n_file,
                    "file_id": file_id_from_name(f),
                    "split": split_name,
                    **(tags_of_file(f) if tags_of_file else {}),
                    "sonar": info.sonar,
                    **({"extra": info.extra} if info.extra else {}),
                }
            )
            bar.update(1)
        bar.close()
        if ping_splits:
            _set_ping_splits(split, ping_splits, files)
        root.attrs.update(
            {
                "survey": survey,
                "sonar": sonar,
                "crs": f"EPSG:{epsg}" if epsg is not None else None,
                "epsg": epsg,
                "z_convention": "elevation_up",
                "source_files": sources,
                "split_names": list(SPLIT_NAMES),
                "nav_fields": list(NAV_FIELDS),
                "mbesreg_version": __version__,
                **(extra_attrs or {}),
            }
        )
    return open_cube(output)


def _set_ping_splits(split, ping_splits: dict, files: Sequence[Path]) -> None:
    """Each ``[first, end)`` range of ``ping_splits`` as its split, every other ping none;
    a range past the last ping is a ValueError naming the files."""
    n = split.shape[0]
    codes = np.full(n, -1, dtype=np.int8)
    for name, (a, b) in ping_splits.items():
        if name not in SPLIT_NAMES:
            raise ValueError(f"survey.ping_splits: unknown split {name!r}")
        if not 0 <= a < b <= n:
            where = ", ".join(f.name for f in files)
            raise ValueError(
                f"survey.ping_splits.{name}: pings [{a}, {b}) are not within the {n} pings of "
                f"{where}"
            )
        codes[a:b] = SPLIT_NAMES.index(name)
    split[:] = codes


def _append(xyz, time, nav, file_index, ping_in_file, split, block: PingBlock, k, code, n_beams, f):
    if block.n_beams > n_beams:
        raise ReaderError(f, f"{block.n_beams} beams per ping, more than the cube's {n_beams}")
    data = block.xyz
    if block.n_beams < n_beams:
        pad = np.full((block.n_pings, n_beams - block.n_beams, 3), np.nan)
        data = np.concatenate([data, pad], axis=1)
    xyz.append(np.ascontiguousarray(data, dtype=np.float64), axis=0)
    time.append(block.time.astype(np.float64), axis=0)
    nav.append(block.nav.astype(np.float64), axis=0)
    n = block.n_pings
    file_index.append(np.full(n, k, dtype=np.int32), axis=0)
    ping_in_file.append(block.ping_in_file.astype(np.int64), axis=0)
    split.append(np.full(n, code, dtype=np.int8), axis=0)


@dataclass
class Cube:
    """Read access to a ping cube. Arrays are zarr arrays: slice them to read."""

    path: Path
    group: zarr.Group

    @property
    def attrs(self) -> dict:
        return dict(self.group.attrs)

    @property
    def xyz(self) -> zarr.Array:
        return self.group["xyz"]

    @property
    def n_pings(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.xyz.shape[1])

    def array(self, name: str) -> np.ndarray:
        """A whole per-ping array (``time``, ``nav``, ``split``, ...) as numpy."""
        return self.group[name][...]

    def split_ranges(self) -> dict[str, tuple[int, int]]:
        """Each split's ping range ``(start, end)`` (end exclusive).

        Raises ValueError when a split's pings are not one contiguous run, which the
        protocol requires (a split is a contiguous block of the cube).
        """
        codes = self.array("split")
        out = {}
        for c, name in enumerate(SPLIT_NAMES):
            idx = np.flatnonzero(codes == c)
            if idx.size == 0:
                continue
            if idx[-1] - idx[0] + 1 != idx.size:
                raise ValueError(
                    f"{self.path}: the pings of split {name!r} are not contiguous "
                    "(files of one split must be consecutive in name order)"
                )
            out[name] = (int(idx[0]), int(idx[-1]) + 1)
        return out

    def iter_chunks(self, start: int, end: int, chunk_pings: int | None = None) -> Iterator:
        """Yield ``(first_ping, xyz_block)`` over pings ``start:end`` in chunks."""
        step = chunk_pings or self.xyz.chunks[0]
        for a in range(start, end, step):
            b = min(a + step, end)
            yield a, self.xyz[a:b]


def open_cube(path: str | Path) -> Cube:
    """Open an existing ping cube read-only."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no ping cube here")
    try:
        group = zarr.open_group(path, mode="r")
        group["xyz"]
    except Exception as e:  # zarr raises several types for a store that is not a cube
        raise ValueError(f"{path}: not a ping cube ({e})") from e
    return Cube(path=path, group=group)
