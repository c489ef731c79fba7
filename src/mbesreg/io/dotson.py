"""The released DotsonEast patch files, read straight into the submaps stage output.

The public DotsonEast release (Ling et al., ICRA 2024; reference notes sections 1.7 and 1.9)
holds no pings, only the patches the authors cut from them::

    {root}/{train,val,test}/patches-100pings-400beams-20pings_step-400beams_step/{i}.npz

one ``np.savez`` file per patch, ``i = 0, 1, 2, ...`` (consecutive, sorted by the integer
stem), with the keys

==================================  ==========================================================
``submap``                          float32 (M, 3): easting, northing (m, UTM zone 12S,
                                    EPSG:32712) and DEPTH (m, positive down), ABSOLUTE, the
                                    beams with a sounding of 100 pings, ping-major
``idx``                             the patch index (= the stem)
``ping_id_start``, ``ping_id_end``  ping range, end exclusive, indices into the concatenated
                                    pings of the split (``start + 100``)
``beam_id_start``, ``beam_id_end``  0, 400
``start_filename``,                 file id (e.g. 77) and ping index within that file of
``start_id_in_file``                ``ping_id_start``
``end_filename``, ``end_id_in_file``  the same for ``ping_id_end``: one ping PAST the patch
==================================  ==========================================================

A patch is already a submap (100 consecutive pings, every 20 pings), so
:func:`mbesreg.submaps.build_submaps_from_dotson` writes the output of
:func:`mbesreg.submaps.build_submaps` directly: the same ``manifest.parquet`` columns and the
same ``submaps.zarr`` layout, points relative to a float64 origin (the float64 mean of the
raw patch points) in the cube's frame (x = easting, y = northing, z = elevation = -depth, m),
voxelised with :func:`mbesreg.submaps.voxel_downsample`.

Precision caveat: the authors stored absolute UTM in float32. At northing 1.77e6 m the
float32 spacing is 0.125 m (0.031 m at easting 4.6e5 m), so every northing in the release is
quantised to 12.5 cm. Nothing can undo that here; from the patch on, everything is float64
(the origin is the float64 mean of the float32 values, exactly widened), and the stored local
float32 coordinates are relative to that origin, so no further precision is lost.
"""

from __future__ import annotations

import hashlib
import io
import re
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .base import ReaderError

__all__ = [
    "DOTSON_EPSG",
    "PATCH_FOLDER",
    "DotsonPatch",
    "patch_paths",
    "read_patch",
]

#: The folder of the released patches inside each split folder.
PATCH_FOLDER = "patches-100pings-400beams-20pings_step-400beams_step"
#: CRS of the release: WGS 84 / UTM zone 12S.
DOTSON_EPSG = 32712

_STEM_RE = re.compile(r"^[0-9]+$")
_REQUIRED = ("submap", "ping_id_start", "ping_id_end")
#: The keys read (the others, e.g. ``beam_id_start``, are not needed and not loaded).
_KEYS = (*_REQUIRED, "idx", "start_filename", "end_filename", "end_id_in_file")


@dataclass
class DotsonPatch:
    """One released patch, converted to the cube's frame.

    Attributes:
        path: the ``{i}.npz`` file.
        xyz: (M, 3) float64 absolute soundings, x = easting, y = northing (m, EPSG:32712),
            z = elevation (m, up: the file's depth negated); rows with a non-finite value
            dropped. The values are the file's float32 values, exactly widened.
        idx: the ``idx`` key (the patch index the authors stored; -1 when absent).
        ping_id_start, ping_id_end: the patch's ping range in its split (end exclusive).
        start_filename, end_filename: source file id of ``ping_id_start`` and of
            ``ping_id_end`` (one ping past the patch), as text; "" when absent.
        end_id_in_file: ping index of ``ping_id_end`` within ``end_filename`` (-1 if absent).
        sha256: hex digest of the file's bytes.
    """

    path: Path
    xyz: np.ndarray
    idx: int
    ping_id_start: int
    ping_id_end: int
    start_filename: str
    end_filename: str
    end_id_in_file: int
    sha256: str

    @property
    def last_filename(self) -> str:
        """Source file of the patch's LAST ping (``ping_id_end - 1``).

        ``end_filename`` names the file of the ping after the patch; when that ping is the
        first of its file (``end_id_in_file == 0``) the last ping lies in the previous file,
        which is ``start_filename`` because a patch (100 pings) is shorter than any source
        file (2258 pings or more in DotsonEast), so it spans at most two files.
        """
        if self.end_id_in_file == 0 and self.start_filename:
            return self.start_filename
        return self.end_filename


def _scalar_text(path: Path, data, key: str) -> str:
    """A one-value npz entry (int file id or string) as text: ``77`` -> "77"; "" if absent."""
    if key not in data:
        return ""
    arr = np.asarray(data[key])
    if arr.size != 1:
        raise ReaderError(path, f"key {key!r} holds {arr.size} values, not one")
    v = arr.reshape(-1)[0].item()
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    return str(v)


def _scalar_int(path: Path, data, key: str) -> int:
    try:
        arr = np.asarray(data[key])
        if arr.size != 1:
            raise ValueError(f"{arr.size} values")
        v = arr.reshape(-1)[0].item()
        if isinstance(v, float) and not v.is_integer():
            raise ValueError(f"{v} is not an integer")
        return int(v)
    except (ValueError, TypeError) as e:
        raise ReaderError(path, f"key {key!r} is not one integer ({e})") from e


def _load_npz(path: Path) -> tuple[dict[str, np.ndarray], list[str], str]:
    """The entries :data:`_KEYS` of an npz file, all its key names, and the sha256 of its
    bytes (the file is read once; no pickle)."""
    try:
        blob = path.read_bytes()
    except OSError as e:
        raise ReaderError(path, f"cannot read ({e.strerror or e})") from e
    digest = hashlib.sha256(blob).hexdigest()
    try:
        z = np.load(io.BytesIO(blob), allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not an .npz archive")
        with z:
            names = list(z.files)
            data = {k: z[k] for k in _KEYS if k in names}
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError) as e:
        raise ReaderError(path, f"not a readable .npz patch file ({e})") from e
    return data, names, digest


def read_patch(path: str | Path) -> DotsonPatch:
    """Read one released patch file (see the module docstring) into the cube's frame.

    Raises :class:`ReaderError` naming the file when it is unreadable, lacks ``submap``,
    ``ping_id_start`` or ``ping_id_end``, has a ``submap`` that is not (M, 3) with M > 0
    finite rows, or a ping range with ``end <= start``.
    """
    path = Path(path)
    data, names, digest = _load_npz(path)
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise ReaderError(
            path,
            f"not a DotsonEast patch: no key {', '.join(map(repr, missing))} "
            f"(keys: {', '.join(names) or 'none'})",
        )
    sub = np.asarray(data["submap"])
    if sub.ndim != 2 or sub.shape[1] != 3:
        raise ReaderError(path, f"'submap' must have shape (M, 3), got {sub.shape}")
    if not np.issubdtype(sub.dtype, np.number):
        raise ReaderError(path, f"'submap' must be numeric, got dtype {sub.dtype}")
    xyz = sub.astype(np.float64)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    if xyz.shape[0] == 0:
        raise ReaderError(path, f"'submap' holds no finite point (shape {sub.shape})")
    xyz[:, 2] = -xyz[:, 2]  # depth down -> elevation up
    p0 = _scalar_int(path, data, "ping_id_start")
    p1 = _scalar_int(path, data, "ping_id_end")
    if p0 < 0 or p1 <= p0:
        raise ReaderError(path, f"bad ping range ping_id_start={p0}, ping_id_end={p1}")
    return DotsonPatch(
        path=path,
        xyz=xyz,
        idx=_scalar_int(path, data, "idx") if "idx" in data else -1,
        ping_id_start=p0,
        ping_id_end=p1,
        start_filename=_scalar_text(path, data, "start_filename"),
        end_filename=_scalar_text(path, data, "end_filename"),
        end_id_in_file=(
            _scalar_int(path, data, "end_id_in_file") if "end_id_in_file" in data else -1
        ),
        sha256=digest,
    )


def patch_paths(root: str | Path, split: str, *, folder: str = PATCH_FOLDER) -> list[Path]:
    """The ``{i}.npz`` files of one split, sorted by the integer stem ``i``.

    Files not ending in ``.npz`` are ignored. Raises :class:`ReaderError` for a missing root
    or split folder, a folder without patches, a stem that is not a non-negative integer,
    or stems that are not ``0, 1, ..., n - 1`` (a missing patch would silently pair the
    wrong submaps downstream).
    """
    root = Path(root)
    if not root.is_dir():
        raise ReaderError(root, "DotsonEast root folder not found")
    d = root / split / folder
    if not d.is_dir():
        raise ReaderError(d, f"no patch folder for split {split!r}")
    files = [p for p in d.iterdir() if p.suffix == ".npz" and p.is_file()]
    if not files:
        raise ReaderError(d, f"split {split!r} has no patch files ({{i}}.npz)")
    for p in files:
        if not _STEM_RE.match(p.stem):
            raise ReaderError(p, "patch file name is not an integer index ({i}.npz)")
    files.sort(key=lambda p: int(p.stem))
    stems = np.array([int(p.stem) for p in files])
    expected = np.arange(len(files))
    if not np.array_equal(stems, expected):
        k = int(np.flatnonzero(stems != expected)[0])
        raise ReaderError(
            d,
            f"patch indices are not consecutive from 0: expected {k}.npz, found "
            f"{files[k].name} ({len(files)} files)",
        )
    return files
