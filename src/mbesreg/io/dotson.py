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
:func:`build_submaps_from_dotson` writes the output of :func:`mbesreg.submaps.build_submaps`
directly: the same ``manifest.parquet`` columns and the same ``submaps.zarr`` layout, points
relative to a float64 origin (the float64 mean of the raw patch points) in the cube's frame
(x = easting, y = northing, z = elevation = -depth, m), voxelised with
:func:`mbesreg.submaps.voxel_downsample`.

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
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import zarr

from .. import __version__
from ..cube import SPLIT_NAMES
from ..submaps import SubmapWriter
from .base import ReaderError

__all__ = [
    "DOTSON_EPSG",
    "PATCH_FOLDER",
    "DotsonPatch",
    "build_submaps_from_dotson",
    "patch_paths",
    "read_patch",
]

#: The folder of the released patches inside each split folder.
PATCH_FOLDER = "patches-100pings-400beams-20pings_step-400beams_step"
#: CRS of the release: WGS 84 / UTM zone 12S.
DOTSON_EPSG = 32712

_FOLDER_RE = re.compile(r"^patches-(\d+)pings-(\d+)beams-(\d+)pings_step-(\d+)beams_step$")
_STEM_RE = re.compile(r"^[0-9]+$")
_ZSTD = zarr.codecs.ZstdCodec(level=3)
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


def _survey_order(first_files: dict[str, str], splits: Sequence[str]) -> list[str]:
    """Splits in survey order: by the source file id of their first patch, when numeric."""
    ids = {s: first_files.get(s, "") for s in splits}
    if all(re.fullmatch(r"[0-9]+", v) for v in ids.values()):
        return sorted(splits, key=lambda s: (int(ids[s]), SPLIT_NAMES.index(s)))
    return list(splits)


def build_submaps_from_dotson(
    root: str | Path,
    manifest_path: str | Path,
    store_path: str | Path,
    *,
    voxel_size: float = 1.0,
    splits: Sequence[str] = SPLIT_NAMES,
    folder: str = PATCH_FOLDER,
    progress: bool = True,
    terrain: str = "survey",
) -> pd.DataFrame:
    """Write the submaps stage output (as :func:`mbesreg.submaps.build_submaps`) from the
    released DotsonEast patches under ``root``.

    Each patch becomes one submap: elevation = -depth; ``origin`` = the float64 mean of the
    patch's raw (finite) points; ``points`` = ``voxel_downsample(raw - origin, voxel_size)``
    as float32. Patches are streamed one at a time (7263 train patches of ~35k points).
    Submap ids run over the splits in the order ``train, val, test`` (as build_submaps),
    each split in patch order.

    Manifest columns are exactly build_submaps' (see :mod:`mbesreg.submaps`), filled as:

    * ``index_in_split``: the patch index ``i``.
    * ``ping_start``/``ping_end``: ``ping_id_start``/``ping_id_end`` plus a per-split offset
      so ranges stay unique over the survey. The splits are laid end to end in survey order
      (by the source file id of their first patch: train 12-76, test 77-84, val 85-95 for
      DotsonEast; the order of ``splits`` when ids are not numeric), each taking the pings up
      to its last patch's ``ping_id_end``; the offsets are stored in the zarr attributes
      (``dotson.splits.<name>.ping_offset``) so the released ids are recoverable. They
      differ from a whole-survey ping index by the < 20 trailing pings of a split that no
      patch covers (not recorded in the release), and depend on which splits are built.
    * ``n_soundings``: the patch's point count (rows with a non-finite value dropped).
    * ``block``: the split (one block per split); ``terrain``: ``terrain``.
    * ``time_start``/``time_end``: NaN (the patches carry no time).
    * ``file_start``: ``start_filename``; ``file_end``: the file of the patch's last ping
      (``end_filename``, or ``start_filename`` when ``end_id_in_file == 0``, see
      :attr:`DotsonPatch.last_filename`); the file id as text, "" if the key is absent.

    Both outputs are written atomically. Raises :class:`ReaderError` (a ValueError) naming
    the file or folder for a missing root or split folder, a split without patches, a
    non-integer or non-consecutive stem, an unreadable patch, a patch without ``submap``
    or with a wrong shape, and ValueError for an unknown split, an ``idx`` key that is not
    the file's index, or ping ranges that do not increase with the patch index.
    """
    root = Path(root)
    splits = list(splits)
    if not splits:
        raise ValueError("no split requested (choose from train, val, test)")
    for s in splits:
        if s not in SPLIT_NAMES:
            raise ValueError(f"unknown split {s!r} (choose from {', '.join(SPLIT_NAMES)})")
    if len(set(splits)) != len(splits):
        raise ValueError(f"split listed twice in {splits}")
    if not root.is_dir():
        raise ReaderError(root, "DotsonEast root folder not found")
    m = _FOLDER_RE.match(folder)
    pings_per_submap = int(m.group(1)) if m else None
    ping_step = int(m.group(3)) if m else None

    order = [s for s in SPLIT_NAMES if s in splits]
    files = {s: patch_paths(root, s, folder=folder) for s in order}

    # pre-scan: first and last patch of each split give the survey order and the extents
    first_file, extent = {}, {}
    for s in order:
        head = read_patch(files[s][0])
        tail = read_patch(files[s][-1]) if len(files[s]) > 1 else head
        first_file[s] = head.start_filename
        extent[s] = tail.ping_id_end
    offsets, acc = {}, 0
    for s in _survey_order(first_file, order):
        offsets[s] = acc
        acc += extent[s]

    total = sum(len(v) for v in files.values())
    split_info = {}
    with SubmapWriter(manifest_path, store_path, voxel_size=voxel_size, progress_total=total,
                      progress=progress, desc="submaps (DotsonEast)") as out:  # fmt: skip
        for s in order:
            h = hashlib.sha256()
            prev = None
            for j, path in enumerate(files[s]):
                patch = read_patch(path)
                if patch.idx not in (-1, j):
                    raise ValueError(f"{path}: its 'idx' key is {patch.idx}, not {j}")
                if prev is not None and (
                    patch.ping_id_start <= prev.ping_id_start
                    or patch.ping_id_end <= prev.ping_id_end
                ):
                    raise ValueError(
                        f"{path}: ping range {patch.ping_id_start}..{patch.ping_id_end} does "
                        f"not follow {prev.path.name}'s {prev.ping_id_start}.."
                        f"{prev.ping_id_end} (ranges must increase with the patch index)"
                    )
                if patch.ping_id_end > extent[s]:
                    raise ValueError(
                        f"{path}: ping_id_end {patch.ping_id_end} lies past the split's last "
                        f"patch ({extent[s]})"
                    )
                h.update(f"{path.name} {patch.sha256}\n".encode())
                out.add(
                    patch.xyz,
                    split=s,
                    index_in_split=j,
                    ping_start=offsets[s] + patch.ping_id_start,
                    ping_end=offsets[s] + patch.ping_id_end,
                    time_start=float("nan"),
                    time_end=float("nan"),
                    file_start=patch.start_filename,
                    file_end=patch.last_filename,
                    terrain=terrain,
                )
                prev = patch
            split_info[s] = {
                "n_patches": len(files[s]),
                "ping_offset": offsets[s],
                "ping_extent": extent[s],
                "sha256_of_patches": h.hexdigest(),
            }
        out.attrs = {
            "pings_per_submap": pings_per_submap,
            "ping_step": ping_step,
            "cube_attrs": {
                "survey": "DotsonEast",
                "sonar": "Kongsberg EM2040",
                "crs": f"EPSG:{DOTSON_EPSG}",
                "epsg": DOTSON_EPSG,
                "z_convention": "elevation_up",
                "split_names": list(SPLIT_NAMES),
                "mbesreg_version": __version__,
            },
            "dotson": {
                "folder": folder,
                "source_dtype": "float32",
                "note": "absolute UTM stored as float32 in the release: northing "
                "quantised to 0.125 m",
                "splits": split_info,
            },
        }
    manifest = out.manifest
    return manifest
