"""Submaps (protocol section 2): 100 consecutive pings, every 20 pings, voxelised at 1 m.

Outputs of :func:`build_submaps`:

``manifest.parquet``, one row per submap: ``submap_id`` (0.. over the survey), ``split``,
``index_in_split``, ``ping_start``/``ping_end`` (cube ping indices, end exclusive),
``n_soundings`` (beams with a sounding), ``n_voxels``, ``origin_x/y/z`` (the float64 mean of
the raw soundings, the submap's origin), ``min_x .. max_z`` (absolute bounds of the raw
soundings), ``time_start``/``time_end`` and ``file_start``/``file_end`` (source file names),
``block`` (the survey block it lies in) and ``terrain`` (that block's seafloor).

A split may hold several blocks (the simulator's ``test``, ``test-plain``, ...: physically
apart): each block is cut on its own, so no submap straddles two; ``index_in_split`` runs
over the whole split. A user's survey has one block per split (named after it).

``submaps.zarr``: ``points`` (N, 3) float32, the voxel means of every submap relative to
its origin, concatenated; ``offsets`` (n_submaps + 1,) int64 so submap ``k`` is
``points[offsets[k]:offsets[k + 1]]``; ``origin`` (n_submaps, 3) float64; ``n_soundings``
(n_submaps,) int64. Local float32 coordinates within ~300 m keep ~0.03 mm precision; the
float64 origin keeps the absolute position exactly.

:func:`build_submaps_from_dotson` writes the same outputs from the released DotsonEast patches
(read by :mod:`mbesreg.io.dotson`), one submap per patch.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import zarr
from tqdm.auto import tqdm

from . import __version__
from ._atomic import atomic_dir, atomic_file
from .cube import SPLIT_NAMES, open_cube
from .io.base import ReaderError
from .io.dotson import DOTSON_EPSG, PATCH_FOLDER, patch_paths, read_patch

__all__ = [
    "SubmapStore",
    "SubmapWriter",
    "build_submaps",
    "build_submaps_from_dotson",
    "n_submaps_for",
    "open_submaps",
    "submap_starts",
    "voxel_downsample",
]

_ZSTD = zarr.codecs.ZstdCodec(level=3)


def n_submaps_for(n_pings: int, pings_per_submap: int = 100, ping_step: int = 20) -> int:
    """Submap count of a split of ``n_pings``: ``ceil((n_pings - 99) / 20)`` by default."""
    if n_pings < pings_per_submap:
        return 0
    return math.ceil((n_pings - pings_per_submap + 1) / ping_step)


def submap_starts(n_pings: int, pings_per_submap: int = 100, ping_step: int = 20) -> np.ndarray:
    """Start pings ``0, 20, 40, ...`` while ``start + 100 <= n_pings``."""
    return np.arange(0, max(n_pings - pings_per_submap + 1, 0), ping_step, dtype=np.int64)


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Open3D's ``voxel_down_sample``: one point per occupied voxel, the mean of its points.

    The grid is anchored at the cloud's own minimum bound minus half a voxel; a point's
    voxel is ``floor((p - (min - voxel / 2)) / voxel)``. Output is ordered by voxel index
    (x, then y, then z), which is deterministic (Open3D's order is its hash map's).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[0] == 0:
        return np.zeros((0, 3))
    origin = p.min(axis=0) - 0.5 * voxel_size
    idx = np.floor((p - origin) / voxel_size).astype(np.int64)
    dims = idx.max(axis=0) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    uniq, inv = np.unique(key, return_inverse=True)
    counts = np.bincount(inv, minlength=uniq.size).astype(np.float64)
    out = np.empty((uniq.size, 3))
    for k in range(3):
        out[:, k] = np.bincount(inv, weights=p[:, k], minlength=uniq.size) / counts
    return out


@dataclass
class SubmapStore:
    """Read access to ``submaps.zarr`` and its manifest."""

    path: Path
    manifest: pd.DataFrame
    group: zarr.Group

    def __post_init__(self):
        self._offsets = self.group["offsets"][...]
        self._origin = self.group["origin"][...]

    def __len__(self) -> int:
        return len(self.manifest)

    def origin(self, submap_id: int) -> np.ndarray:
        """The submap's float64 origin (mean of its raw soundings), absolute coordinates."""
        return self._origin[submap_id]

    def local_points(self, submap_id: int) -> np.ndarray:
        """Voxelised points relative to the origin, (M, 3) float32."""
        a, b = self._offsets[submap_id], self._offsets[submap_id + 1]
        return self.group["points"][a:b]

    def points(self, submap_id: int) -> np.ndarray:
        """Voxelised points in absolute coordinates, (M, 3) float64."""
        return self.local_points(submap_id).astype(np.float64) + self.origin(submap_id)

    def split_ids(self, split: str) -> np.ndarray:
        """Submap ids of a split, in ping order."""
        m = self.manifest
        return m.loc[m["split"] == split].sort_values("ping_start")["submap_id"].to_numpy()


def open_submaps(directory: str | Path) -> SubmapStore:
    """Open the submaps stage output (the folder holding manifest.parquet and submaps.zarr)."""
    directory = Path(directory)
    man = directory / "manifest.parquet"
    store = directory / "submaps.zarr"
    if not man.is_file() or not store.exists():
        raise FileNotFoundError(f"{directory}: no submaps here (manifest.parquet, submaps.zarr)")
    return SubmapStore(
        path=directory,
        manifest=pd.read_parquet(man),
        group=zarr.open_group(store, mode="r"),
    )


class SubmapWriter:
    """Writes ``submaps.zarr`` and ``manifest.parquet``, one submap at a time (streaming).

    ``add`` takes a submap's raw soundings (absolute, float64, z up), voxelises them
    relative to their mean (the submap's origin) and records the manifest row; ``close``
    writes the arrays, the attributes and the manifest. Used as a context manager, both
    outputs are written atomically: nothing is left behind if anything fails.
    """

    #: Points kept in memory before they are appended to the store.
    FLUSH_POINTS = 1 << 20

    def __init__(self, manifest_path, store_path, *, voxel_size: float, progress_total: int = 0,
                 progress: bool = True, desc: str = "submaps"):  # fmt: skip
        self.manifest_path = Path(manifest_path)
        self.store_path = Path(store_path)
        self.voxel_size = float(voxel_size)
        self.rows: list[dict] = []
        self._buf: list[np.ndarray] = []
        self._n_buf = 0
        self._origins: list[np.ndarray] = []
        self._counts: list[int] = [0]
        self._n_sound: list[int] = []
        self._bar = tqdm(total=progress_total, desc=desc, unit="submap", disable=not progress)
        self.attrs: dict = {}

    def __enter__(self) -> SubmapWriter:
        self._store_ctx = atomic_dir(self.store_path)
        tmp = self._store_ctx.__enter__()
        self._group = zarr.open_group(tmp, mode="w", zarr_format=3)
        self._points = self._group.create_array(
            "points", shape=(0, 3), dtype="f4", chunks=(1 << 18, 3), compressors=[_ZSTD],
            dimension_names=["point", "xyz"],
        )  # fmt: skip
        return self

    def add(self, raw: np.ndarray, **row) -> dict:
        """Add one submap from its raw (M, 3) soundings; ``row`` holds its other columns
        (``block`` defaults to the split, ``terrain`` to ``"survey"``)."""
        origin = raw.mean(axis=0)
        vox = voxel_downsample(raw - origin, self.voxel_size)
        self._buf.append(vox.astype(np.float32))
        self._n_buf += vox.shape[0]
        self._origins.append(origin)
        self._counts.append(self._counts[-1] + vox.shape[0])
        self._n_sound.append(int(raw.shape[0]))
        lo, hi = raw.min(axis=0), raw.max(axis=0)
        full_split = row["split"]
        full = {
            "submap_id": len(self.rows),
            "split": row.pop("split"),
            "index_in_split": row.pop("index_in_split"),
            "ping_start": int(row.pop("ping_start")),
            "ping_end": int(row.pop("ping_end")),
            "n_soundings": int(raw.shape[0]),
            "n_voxels": int(vox.shape[0]),
            "origin_x": origin[0], "origin_y": origin[1], "origin_z": origin[2],
            "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
            "max_x": hi[0], "max_y": hi[1], "max_z": hi[2],
            "time_start": float(row.pop("time_start")),
            "time_end": float(row.pop("time_end")),
            "file_start": row.pop("file_start"),
            "file_end": row.pop("file_end"),
            "block": str(row.pop("block", None) or full_split),
            "terrain": str(row.pop("terrain", None) or "survey"),
        }  # fmt: skip
        if row:
            raise TypeError(f"unexpected manifest columns: {sorted(row)}")
        self.rows.append(full)
        self._bar.update(1)
        if self._n_buf >= self.FLUSH_POINTS:
            self._flush()
        return full

    def _flush(self) -> None:
        if self._buf:
            self._points.append(np.concatenate(self._buf), axis=0)
            self._buf, self._n_buf = [], 0

    def __exit__(self, exc_type, exc, tb):
        self._bar.close()
        try:
            if exc_type is None:
                self._flush()
                g = self._group
                g.create_array("offsets", data=np.asarray(self._counts, dtype=np.int64),
                               dimension_names=["submap_edge"])  # fmt: skip
                g.create_array("origin", data=np.asarray(self._origins, dtype=np.float64),
                               dimension_names=["submap", "xyz"])  # fmt: skip
                g.create_array("n_soundings", data=np.asarray(self._n_sound, dtype=np.int64),
                               dimension_names=["submap"])  # fmt: skip
                g.attrs.update({"voxel_size_m": self.voxel_size, **self.attrs})
                with atomic_file(self.manifest_path) as mtmp:
                    self.manifest.to_parquet(mtmp, index=False)
        except BaseException as e:
            self._store_ctx.__exit__(type(e), e, e.__traceback__)
            raise
        return self._store_ctx.__exit__(exc_type, exc, tb)

    @property
    def manifest(self) -> pd.DataFrame:
        return pd.DataFrame(self.rows)


def build_submaps(
    cube_path: str | Path,
    manifest_path: str | Path,
    store_path: str | Path,
    *,
    pings_per_submap: int = 100,
    ping_step: int = 20,
    voxel_size: float = 1.0,
    read_pings: int = 2000,
    progress: bool = True,
) -> pd.DataFrame:
    """Cut the cube into submaps per block, voxelise each, and write manifest and store.

    A block is a run of pings whose source files carry the same ``block`` tag (none: the
    split); its ``terrain`` tag (none: the cube's survey name) goes to the manifest. The
    cube is read in windows of ``read_pings`` pings (memory stays bounded whatever the
    survey size). Raises ValueError naming the cube when a split or block is too short for
    one submap or no split has pings.
    """
    cube = open_cube(cube_path)
    ranges = cube.split_ranges()
    if not ranges:
        raise ValueError(f"{cube.path}: no ping belongs to a split (train, val or test)")
    for name, (a, b) in ranges.items():
        if b - a < pings_per_submap:
            raise ValueError(
                f"{cube.path}: split {name!r} has {b - a} pings, fewer than one submap "
                f"({pings_per_submap} pings)"
            )
    time = cube.array("time")
    file_index = cube.array("file_index")
    sources = cube.attrs.get("source_files", [])
    names = [s["name"] for s in sources]
    segments = {
        name: _blocks_of(cube, sources, file_index, a, b) for name, (a, b) in ranges.items()
    }
    for name, segs in segments.items():
        for block, _, a, b in segs:
            if len(segs) > 1 and b - a < pings_per_submap:
                raise ValueError(
                    f"{cube.path}: block {block!r} of split {name!r} has {b - a} pings, "
                    f"fewer than one submap ({pings_per_submap} pings)"
                )
    read_pings = max(read_pings, pings_per_submap)
    total = sum(
        n_submaps_for(b - a, pings_per_submap, ping_step)
        for segs in segments.values()
        for _, _, a, b in segs
    )
    with SubmapWriter(manifest_path, store_path, voxel_size=voxel_size, progress_total=total,
                      progress=progress) as out:  # fmt: skip
        for name in SPLIT_NAMES:
            if name not in ranges:
                continue
            j = 0
            for block, terrain, a, b in segments[name]:
                w0, window = None, None
                for s in a + submap_starts(b - a, pings_per_submap, ping_step):
                    e = s + pings_per_submap
                    if window is None or e > w0 + window.shape[0]:
                        w0 = int(s)
                        window = cube.xyz[w0 : min(w0 + read_pings, b)]
                    pts = window[s - w0 : e - w0].reshape(-1, 3)
                    raw = pts[np.all(np.isfinite(pts), axis=1)]
                    if raw.shape[0] == 0:
                        raise ValueError(f"{cube.path}: pings {s}..{e - 1} hold no sounding")
                    out.add(
                        raw,
                        split=name,
                        index_in_split=j,
                        ping_start=s,
                        ping_end=e,
                        time_start=time[s],
                        time_end=time[e - 1],
                        file_start=names[file_index[s]] if names else "",
                        file_end=names[file_index[e - 1]] if names else "",
                        block=block,
                        terrain=terrain,
                    )
                    j += 1
        out.attrs = {
            "pings_per_submap": pings_per_submap,
            "ping_step": ping_step,
            "cube_attrs": {k: v for k, v in cube.attrs.items() if k != "source_files"},
        }
    manifest = out.manifest
    return manifest


def _blocks_of(cube, sources: list[dict], file_index: np.ndarray, a: int, b: int) -> list:
    """``[(block, terrain, start, end), ...]``: the runs of one block in pings ``a:b``."""
    default = str(cube.attrs.get("survey") or "survey")
    split = [s.get("split") for s in sources]
    block = np.array([s.get("block") or split[k] or "" for k, s in enumerate(sources)] or [""])
    terrain = [s.get("terrain") or default for s in sources] or [default]
    fi = file_index[a:b] if sources else np.zeros(b - a, dtype=np.int64)
    tag = block[fi]
    cuts = np.flatnonzero(tag[1:] != tag[:-1]) + 1
    starts = np.r_[0, cuts]
    ends = np.r_[cuts, b - a]
    split_name = SPLIT_NAMES[int(cube.array("split")[a])]
    return [
        (str(tag[s]) or split_name, str(terrain[fi[s]]), a + int(s), a + int(e))
        for s, e in zip(starts, ends, strict=True)
    ]


# -- the released DotsonEast patches ----------------------------------------------------

#: The folder name of the released patches: pings per patch, beams, ping step, beam step.
_DOTSON_FOLDER_RE = re.compile(r"^patches-(\d+)pings-(\d+)beams-(\d+)pings_step-(\d+)beams_step$")


def _dotson_survey_order(first_files: dict[str, str], splits: Sequence[str]) -> list[str]:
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
    m = _DOTSON_FOLDER_RE.match(folder)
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
    for s in _dotson_survey_order(first_file, order):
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
