"""Export a pairs folder for other frameworks (``mbesreg export-pairs``).

Two formats:

``npz`` (default): exactly our clouds. One file per pair, ``<pair_id>.npz``, of plain
arrays (loadable with ``allow_pickle=False``): ``points_src``, ``points_ref`` (float32
(N, 3), the clouds of ``clouds.zarr`` byte for byte, pair frame, z up), ``T_ref_src_gt``
(float64 4 x 4), ``pair_id``, ``split`` (strings), ``overlap`` (float64), ``centroid``
(float64 (3,), the pair frame's absolute origin), ``index``, ``src_submap``,
``ref_submap`` (int64); plus ``index.csv`` (``pair_id``, ``file``). A method run elsewhere
returns ``pair_id`` and ``T_ref_src_pred`` (npz, CSV or parquet, see
:mod:`mbesreg.evaluate`), which ``mbesreg evaluate`` scores.

``authors``: the authors' dataset tree (reference notes sections 1.7, 1.9) for the submaps
the pairs use, ``<out>/<split>/patches-100pings-400beams-20pings_step-400beams_step/{i}.npz``,
renumbered ``0 .. n - 1`` in submap order, plus ``<out>/pairs.csv`` (``pair_id``,
``split``, ``overlap``, ``src_patch``, ``ref_patch``, ``step``). The authors' dataloader
re-crops, re-transforms, resamples and jitters with its own random draws, so their pairs
are NOT our clouds (for exactly our clouds use ``npz``); their results come back through
``mbesreg import-results``. The points are the submaps store's voxels (the voxel means at
the store's voxel size, 1 m by default), not the raw soundings, in absolute float64
(:func:`mbesreg.pairs.submap_points`) written as float32 E, N, DEPTH (down, z negated) as
the release does, so northing is quantised to 0.125 m at 1.77e6 m. Their dataloader then
voxelises again on its own 1 m grid (merging some neighbouring voxel means) and puts its
pair frame's origin at the mean of these points, not of the raw soundings as ours does;
results of their code on an exported tree therefore sit in a frame shifted by that
centroid difference ``dc``, which ``mbesreg import-results`` does not undo (a prediction
error ``E`` then moves by ``(I - R_E) dc``: centimetres for a few degrees and ``dc`` of a
metre). Keys per patch (see :func:`_patch_arrays`):
``submap``, ``idx``, ``ping_id_start``, ``ping_id_end``, ``beam_id_start`` = 0,
``beam_id_end`` = 400, and the file names where the manifest knows them;
:func:`mbesreg.io.dotson.read_patch` reads the files back.

Everything is written to a temporary folder renamed into place at the end (a failure
leaves nothing); ``out`` must not exist or be an empty folder.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import zarr
from tqdm.auto import tqdm

from ._atomic import atomic_dir
from .io.dotson import PATCH_FOLDER
from .pairs import index_step, open_pairs, pair_centroid, submap_points
from .submaps import SubmapStore

__all__ = ["EXPORT_FORMATS", "ExportError", "export_pairs"]

#: The formats of :func:`export_pairs`.
EXPORT_FORMATS = ("npz", "authors")
#: ``beam_id_end`` of an exported patch: the authors' 400-beam window (folder name).
AUTHORS_BEAMS = 400
#: Largest distance (m) between a pair's stored centroid and the one the manifest gives.
_CENTROID_TOLERANCE_M = 1e-6


class ExportError(ValueError):
    """Input that cannot be exported (the message names the path and the problem)."""


def _check_folder(folder: Path) -> tuple[Path, Path]:
    pairs_path, clouds_path = folder / "pairs.parquet", folder / "clouds.zarr"
    for p in (pairs_path, clouds_path):
        if not p.exists():
            raise ExportError(f"{folder}: not a pairs folder (no {p.name})")
    return pairs_path, clouds_path


def _check_out(out: Path) -> None:
    if out.exists() and not (out.is_dir() and not any(out.iterdir())):
        raise ExportError(f"{out}: already exists and is not an empty folder")


def _blocks(n: int, size: int):
    for a in range(0, n, size):
        yield a, min(a + size, n)


def _export_npz(data, tmp: Path, progress: bool) -> pd.DataFrame:
    table = data.table
    n = len(table)
    rows = []
    bar = tqdm(total=n, desc="export npz", unit="pair", disable=not progress)
    with bar:
        for a, b in _blocks(n, max(int(data.src.chunks[0]), 1)):
            src, ref = data.src[a:b], data.ref[a:b]
            for j in range(a, b):
                r = table.iloc[j]
                pid = str(r["pair_id"])
                name = f"{pid}.npz"
                np.savez(
                    tmp / name,
                    points_src=np.ascontiguousarray(src[j - a]),
                    points_ref=np.ascontiguousarray(ref[j - a]),
                    T_ref_src_gt=data.T_ref_src_gt(j),
                    pair_id=np.array(pid),
                    split=np.array(str(r.get("split", ""))),
                    overlap=np.float64(r.get("overlap", np.nan)),
                    centroid=np.asarray(r.get("centroid", [np.nan] * 3), dtype=np.float64),
                    index=np.int64(r.get("index", j)),
                    src_submap=np.int64(r.get("src_submap", -1)),
                    ref_submap=np.int64(r.get("ref_submap", -1)),
                )
                rows.append({"pair_id": pid, "file": name})
                bar.update(1)
    index = pd.DataFrame(rows, columns=["pair_id", "file"])
    index.to_csv(tmp / "index.csv", index=False)
    return index


def _file_id(name) -> int | str | None:
    """A manifest file name as the release stores it: an int id when all digits."""
    if name is None or (isinstance(name, float) and np.isnan(name)) or str(name) == "":
        return None
    text = str(name)
    return int(text) if re.fullmatch(r"[0-9]+", text) else text


def _split_offsets(store: SubmapStore, man: pd.DataFrame) -> dict[str, int]:
    """Ping offset of each split: the dotson import's recorded offset, else the split's
    first ping (its first submap starts on it), so exported ping ids count from 0."""
    info = dict(store.group.attrs).get("dotson", {}).get("splits", {})
    out = {}
    for split, rows in man.groupby("split"):
        rec = info.get(split, {})
        out[str(split)] = int(rec.get("ping_offset", rows["ping_start"].min()))
    return out


def _patch_arrays(store: SubmapStore, man: pd.DataFrame, sid: int, idx: int, offset: int):
    """The keys of one exported patch (reference notes section 1.7).

    ``start_filename``: the file of the first ping (manifest ``file_start``).
    ``end_filename`` is the file of ``ping_id_end``, ONE PING PAST the patch (the authors'
    meaning): the ``file_start`` of the submap of the split that starts on that ping when
    there is one, else the file of the patch's last ping (``file_end``, the same unless the
    patch ends on a file boundary). ``end_id_in_file`` = 0 when those two files differ
    (that ping then opens its file), else absent; ``start_id_in_file`` is absent (the
    manifest keeps no in-file ping index). A file name that is all digits is stored as an
    int, like the release's file ids; an unknown one is left out.
    """
    m = man.loc[sid]
    xyz = submap_points(store, man, sid)
    xyz[:, 2] = -xyz[:, 2]  # elevation up -> depth down
    arrays = {
        "submap": xyz.astype(np.float32),
        "idx": np.int64(idx),
        "ping_id_start": np.int64(int(m.ping_start) - offset),
        "ping_id_end": np.int64(int(m.ping_end) - offset),
        "beam_id_start": np.int64(0),
        "beam_id_end": np.int64(AUTHORS_BEAMS),
    }
    start = _file_id(m.file_start)
    if start is not None:
        arrays["start_filename"] = np.array(start)
    last = _file_id(m.file_end)
    after = man[(man["split"] == m.split) & (man["ping_start"] == m.ping_end)]
    past = _file_id(after.iloc[0].file_start) if len(after) else None
    if past is not None and last is not None and past != last:
        arrays["end_filename"] = np.array(past)
        arrays["end_id_in_file"] = np.int64(0)
    elif last is not None or past is not None:
        arrays["end_filename"] = np.array(last if last is not None else past)
    return arrays


def _open_store(manifest_path: Path, store_path: Path) -> SubmapStore:
    if manifest_path.is_dir():
        manifest_path = manifest_path / "manifest.parquet"
    if not manifest_path.is_file():
        raise ExportError(f"{manifest_path}: submaps manifest not found")
    if not store_path.exists():
        raise ExportError(f"{store_path}: submaps store not found")
    man = pd.read_parquet(manifest_path)
    try:
        group = zarr.open_group(store_path, mode="r")
        store = SubmapStore(path=store_path.parent, manifest=man, group=group)
    except (KeyError, FileNotFoundError, ValueError) as e:
        raise ExportError(f"{store_path}: not a submaps store ({e})") from e
    n_store = int(group["offsets"].shape[0]) - 1
    if n_store != len(man):
        raise ExportError(
            f"{store_path}: holds {n_store} submaps, {manifest_path} "
            f"{len(man)} (not the same submaps)"
        )
    return store


def _export_authors(data, store: SubmapStore, tmp: Path, progress: bool) -> pd.DataFrame:
    table = data.table
    man = store.manifest.set_index("submap_id", drop=False)
    used = pd.concat([table["src_submap"], table["ref_submap"]]).astype(int)
    absent = sorted(set(used) - set(man.index))
    if absent:
        raise ExportError(f"{store.path}: the manifest has no submap {absent[:5]} of the pairs")
    for r in table.itertuples(index=False):
        c = pair_centroid(man, int(r.src_submap), int(r.ref_submap))
        if np.abs(c - np.asarray(r.centroid, dtype=np.float64)).max() > _CENTROID_TOLERANCE_M:
            raise ExportError(
                f"{store.path}: pair {r.pair_id}'s centroid differs from the one its submaps "
                "give (not the submaps these pairs were built from)"
            )
    offsets = _split_offsets(store, man)
    patch_of: dict[int, tuple[str, int]] = {}
    for split in sorted(set(table["split"].astype(str))):
        in_split = table["split"].astype(str) == split
        ids = sorted(
            set(table.loc[in_split, "src_submap"]) | set(table.loc[in_split, "ref_submap"])
        )
        for i, sid in enumerate(ids):
            patch_of[int(sid)] = (split, i)
    for split in sorted({s for s, _ in patch_of.values()}):
        (tmp / split / PATCH_FOLDER).mkdir(parents=True)
    bar = tqdm(total=len(patch_of), desc="export patches", unit="patch", disable=not progress)
    with bar:
        for sid, (split, i) in sorted(patch_of.items()):
            arrays = _patch_arrays(store, man, sid, i, offsets[split])
            np.savez(tmp / split / PATCH_FOLDER / f"{i}.npz", **arrays)
            bar.update(1)
    rows = [
        {
            "pair_id": str(r.pair_id),
            "split": str(r.split),
            "overlap": float(r.overlap),
            "src_patch": patch_of[int(r.src_submap)][1],
            "ref_patch": patch_of[int(r.ref_submap)][1],
            "step": index_step(float(r.overlap)),
        }
        for r in table.itertuples(index=False)
    ]
    out = pd.DataFrame(rows, columns=["pair_id", "split", "overlap", "src_patch", "ref_patch",
                                      "step"])  # fmt: skip
    out.to_csv(tmp / "pairs.csv", index=False)
    return out


def export_pairs(
    pairs_folder: str | Path,
    out: str | Path,
    *,
    format: str = "npz",
    manifest: str | Path | None = None,
    store: str | Path | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Export one pairs folder (``pairs.parquet`` + ``clouds.zarr``) to ``out``.

    ``format`` ``npz`` writes one file per pair and ``index.csv``; ``authors`` writes the
    authors' dataset tree and ``pairs.csv`` and needs ``manifest`` (the submaps'
    ``manifest.parquet`` or its folder) and ``store`` (``submaps.zarr``; default: next to
    the manifest). See the module docstring for the keys, and why the authors' tree does
    not give our clouds. Returns the written index (npz) or pairs.csv (authors) table.
    Raises :class:`ExportError` for a folder that is not a pairs folder, an ``out`` that
    exists and is not an empty folder, a missing or mismatched submaps manifest / store.
    """
    if format not in EXPORT_FORMATS:
        raise ExportError(f"unknown export format {format!r} (choose from npz, authors)")
    folder, out = Path(pairs_folder), Path(out)
    pairs_path, clouds_path = _check_folder(folder)
    _check_out(out)
    sub = None
    if format == "authors":
        if manifest is None:
            raise ExportError("the authors' format needs the submaps manifest (--submaps)")
        manifest = Path(manifest)
        base = manifest if manifest.is_dir() else manifest.parent
        sub = _open_store(manifest, Path(store) if store is not None else base / "submaps.zarr")
    try:
        data = open_pairs(pairs_path, clouds_path)
    except (ValueError, KeyError, FileNotFoundError) as e:
        raise ExportError(f"{folder}: cannot open the pairs ({e})") from e
    need = ("pair_id", "T_ref_src_gt")
    if format == "authors":
        need += ("split", "overlap", "src_submap", "ref_submap", "centroid")
    missing = [c for c in need if c not in data.table.columns]
    if missing:
        raise ExportError(f"{pairs_path}: no column {', '.join(missing)}")
    with atomic_dir(out) as tmp:
        tmp.mkdir()
        if format == "npz":
            return _export_npz(data, tmp, progress)
        return _export_authors(data, sub, tmp, progress)
