"""Import the authors' result files (``pairs_{min}_to_{max}_res.npz``) as our predictions.

The authors' ``main.py test()`` (reference notes section 6) writes, every 100 pairs and at
the end, ``np.savez(path, results=..., config=..., allow_pickle=True)``: ``results`` is a
0-d object array holding a pickled dict ``{idx: pair dict}``, ``config`` a pickled
(Easy)Dict, and ``allow_pickle`` a spurious array made by the keyword. Each pair dict has
``idx``, ``src_idx`` / ``ref_idx`` (the FULL path of the patch file, in a 1-element list),
``points_src``, ``points_ref``, ``transform_gt`` (float32 3 x 4), ``transform_gt_rot``,
``transform_gt_trans``, ``transform_pred`` (4 x 4), ``success`` and optional ``feat_*``.
Only ``results`` is unpickled (``config``, a pickled EasyDict, is not read), by
:func:`mbesreg.safe_pickle.load_npz_entry`: numpy arrays, scalars and plain values load,
any other global is refused (``<file>: refused to load global 'posix.system'``).

Frames. The authors' pair frame is (E, N, depth down) about the joint raw centroid of both
patches; ours for ``survey.source: dotson`` is (E, N, elevation up = -depth) about the
same origin (:func:`mbesreg.pairs.pair_centroid`). A transform ``T`` of theirs is
``F T F`` in ours, ``F = diag(1, 1, -1, 1)`` (:func:`authors_to_ours`).

Re-expression. Our pairs do not reproduce the authors' random crops and transforms, so
their ``transform_pred`` cannot be applied to our clouds as it is. What carries over is
the predicted placement of the raw source in the pair frame: with
``T_pred_a = F transform_pred F`` and ``T_gt_a = F [transform_gt; 0 0 0 1] F`` the
prediction moves the raw source by ``E = T_pred_a inv(T_gt_a)``, and our prediction is
``T_ref_src_pred = E T_ref_src_gt`` (:func:`reexpress_prediction`). Consequences: the
rotation error on our pair equals theirs (``R_gt^T R_pred`` is a conjugate of ``R_E`` in
both, and ``F`` keeps angles); the translation error does not, because
``t_pred - t_gt = (R_E - I) t_gt + t_E`` depends on the ground-truth translation, which
differs between their draw and ours. Their raw matrices are kept in ``diagnostics``.

Matching. Their pairs are matched to ours by (split, source patch index, reference patch
index): ours come from ``pairs.parquet`` (``src_submap``, ``ref_submap``) and the submaps
manifest (``index_in_split``, which is the patch index for a dotson survey).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
import zipfile
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import pandas as pd

from .cube import SPLIT_NAMES
from .evaluate import ROTATION_TOLERANCE
from .safe_pickle import RefusedGlobalError, load_npz_entry

__all__ = [
    "AUTHORS_FLIP",
    "AuthorsResultsError",
    "MatchReport",
    "authors_predictions",
    "authors_to_ours",
    "import_authors_results",
    "match_authors_results",
    "read_authors_results",
    "reexpress_prediction",
]

#: ``F``: their (E, N, depth down) axes to ours (E, N, elevation up), and back (F = F^-1).
AUTHORS_FLIP = np.diag([1.0, 1.0, -1.0, 1.0])

#: Keys every pair dict must have.
_REQUIRED = ("src_idx", "ref_idx", "transform_gt", "transform_pred", "success")
_STEM_RE = re.compile(r"^[0-9]+$")
#: Columns of :func:`read_authors_results`.
RESULT_COLUMNS = (
    "authors_idx",
    "src_patch",
    "ref_patch",
    "src_path",
    "ref_path",
    "split",
    "T_pred_authors",
    "T_gt_authors",
    "success",
    "source_file",
    "source_sha256",
)


class AuthorsResultsError(ValueError):
    """Authors' result files, or the pairs they are imported for, that cannot be used (the
    message names the file and the problem)."""


def _first(ids, n: int = 5) -> str:
    ids = list(ids)
    more = f" (and {len(ids) - n} more)" if len(ids) > n else ""
    return ", ".join(map(str, ids[:n])) + more


# -- frames ---------------------------------------------------------------------------------


def authors_to_ours(T_authors: np.ndarray) -> np.ndarray:
    """A 4x4 transform of the authors' (E, N, depth) pair frame in ours (E, N, elevation):
    ``F T F`` (the same formula maps ours back to theirs)."""
    T = np.asarray(T_authors, dtype=np.float64)
    return AUTHORS_FLIP @ T @ AUTHORS_FLIP


def reexpress_prediction(
    T_pred_authors: np.ndarray, T_gt_authors: np.ndarray, T_ref_src_gt: np.ndarray
) -> np.ndarray:
    """Our ``T_ref_src_pred`` (4x4) that places the raw source where their prediction does.

    ``E = (F T_pred_authors F) inv(F T_gt_authors F)`` (the general matrix inverse of their
    possibly float32-rounded ground truth), then ``E @ T_ref_src_gt``, so that
    ``T_ref_src_pred @ inv(T_ref_src_gt) == E`` and the rotation error equals theirs.
    """
    T_pred_a = authors_to_ours(T_pred_authors)
    T_gt_a = authors_to_ours(T_gt_authors)
    E = T_pred_a @ np.linalg.inv(T_gt_a)
    return E @ np.asarray(T_ref_src_gt, dtype=np.float64)


# -- reading --------------------------------------------------------------------------------


def _result_files(folder_or_files) -> list[Path]:
    if isinstance(folder_or_files, (str, os.PathLike)):
        p = Path(folder_or_files)
        if p.is_dir():
            files = sorted(
                (f for f in p.iterdir() if f.suffix == ".npz" and "metrics" not in f.name),
                key=lambda f: f.name,
            )
            if not files:
                raise AuthorsResultsError(
                    f"{p}: no result files (*.npz whose name does not contain 'metrics')"
                )
            return files
        if not p.exists():
            raise AuthorsResultsError(f"{p}: results folder or file not found")
        return [p]
    files = [Path(f) for f in folder_or_files]
    if not files:
        raise AuthorsResultsError("no result files given")
    return files


def _load_results(path: Path) -> tuple[dict, str]:
    """The unpickled ``results`` dict of one file and the sha256 of its bytes."""
    try:
        blob = path.read_bytes()
    except OSError as e:
        raise AuthorsResultsError(f"{path}: cannot read ({e.strerror or e})") from e
    digest = hashlib.sha256(blob).hexdigest()
    try:
        z = np.load(io.BytesIO(blob), allow_pickle=False)  # pickles: load_npz_entry
    except (zipfile.BadZipFile, zlib.error, pickle.UnpicklingError, ValueError, OSError,
            EOFError) as e:  # fmt: skip
        raise AuthorsResultsError(f"{path}: not a readable .npz file ({e})") from e
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise AuthorsResultsError(f"{path}: not an .npz archive (a single array or pickle)")
    with z:
        names = list(z.files)
        if "results" not in names:
            raise AuthorsResultsError(
                f"{path}: no 'results' array (keys: {', '.join(names) or 'none'}); "
                "not an authors' pairs_*_res.npz file"
            )
        try:
            arr = load_npz_entry(z, "results", origin=path)  # only this entry is unpickled
        except RefusedGlobalError as e:
            raise AuthorsResultsError(str(e)) from e
        except (pickle.UnpicklingError, AttributeError, TypeError) as e:
            raise AuthorsResultsError(f"{path}: cannot unpickle 'results' ({e})") from e
        except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError) as e:
            raise AuthorsResultsError(f"{path}: 'results' cannot be read ({e})") from e
    results = arr.item() if isinstance(arr, np.ndarray) and arr.shape == () else arr
    if not isinstance(results, dict):
        raise AuthorsResultsError(
            f"{path}: 'results' holds {type(results).__name__}, not a dict of pairs"
        )
    return results, digest


def _one(value):
    """The element of a 1-element list / tuple / array (the DataLoader's batch of one)."""
    while isinstance(value, (list, tuple, np.ndarray)) and not (
        isinstance(value, np.ndarray) and value.shape == ()
    ):
        if len(value) != 1:
            raise ValueError(f"{len(value)} values, not one")
        value = value[0]
    return value.item() if isinstance(value, (np.ndarray, np.generic)) else value


def _patch_of(where: str, key: str, value) -> tuple[str, int, str | None]:
    """``(path, patch index, split)`` of a ``src_idx`` / ``ref_idx`` entry."""
    try:
        path = _one(value)
    except ValueError as e:
        raise AuthorsResultsError(f"{where}: {key} holds {e}") from e
    if not isinstance(path, (str, os.PathLike)):
        raise AuthorsResultsError(
            f"{where}: {key} is {type(path).__name__}, not a patch path string"
        )
    text = os.fspath(path)
    p = PurePosixPath(text.replace("\\", "/"))
    if not _STEM_RE.match(p.stem) or p.suffix not in (".npz", ""):
        raise AuthorsResultsError(
            f"{where}: {key} {text!r} does not name an integer patch file ({{i}}.npz)"
        )
    parts = p.parent.parts
    split = parts[-2] if len(parts) >= 2 and parts[-2] in SPLIT_NAMES else None
    return text, int(p.stem), split


def _matrix(where: str, key: str, value) -> np.ndarray:
    """A (3, 4) or (4, 4) entry as a 4x4 float64 transform, checked for shape."""
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise AuthorsResultsError(f"{where}: {key} is not a numeric matrix ({e})") from e
    if M.shape not in ((3, 4), (4, 4)):
        raise AuthorsResultsError(f"{where}: {key} has shape {M.shape}, expected (3, 4) or (4, 4)")
    if M.shape == (3, 4):
        M = np.vstack([M, [0.0, 0.0, 0.0, 1.0]])
    return M


def _rigid(M: np.ndarray) -> bool:
    R = M[:3, :3]
    return bool(
        np.abs(R @ R.T - np.eye(3)).max() <= ROTATION_TOLERANCE
        and abs(np.linalg.det(R) - 1.0) <= ROTATION_TOLERANCE
        and np.abs(M[3] - [0.0, 0.0, 0.0, 1.0]).max() <= ROTATION_TOLERANCE
    )


def _pair_row(path: Path, digest: str, key, pair) -> dict:
    try:
        idx = int(key)
    except (TypeError, ValueError) as e:
        raise AuthorsResultsError(f"{path}: results key {key!r} is not an integer idx") from e
    where = f"{path}: pair {idx}"
    if not isinstance(pair, dict):
        raise AuthorsResultsError(f"{where}: holds {type(pair).__name__}, not a dict")
    missing = [k for k in _REQUIRED if k not in pair]
    if missing:
        raise AuthorsResultsError(f"{where}: missing key(s) {', '.join(map(repr, missing))}")
    if "idx" in pair:
        try:
            own = int(_one(pair["idx"]))
        except (TypeError, ValueError) as e:
            raise AuthorsResultsError(f"{where}: 'idx' is not one integer ({e})") from e
        if own != idx:
            raise AuthorsResultsError(f"{where}: its 'idx' is {own}, not its key {idx}")
    src_path, src_patch, src_split = _patch_of(where, "src_idx", pair["src_idx"])
    ref_path, ref_patch, ref_split = _patch_of(where, "ref_idx", pair["ref_idx"])
    if src_split != ref_split:
        raise AuthorsResultsError(
            f"{where}: source and reference are in different splits ({src_path}, {ref_path})"
        )
    T_gt = _matrix(where, "transform_gt", pair["transform_gt"])
    T_pred = _matrix(where, "transform_pred", pair["transform_pred"])
    if not (np.isfinite(T_gt).all() and _rigid(T_gt)):
        raise AuthorsResultsError(f"{where}: transform_gt is not a finite rigid transform")
    if np.isfinite(T_pred).all() and not _rigid(T_pred):
        raise AuthorsResultsError(
            f"{where}: transform_pred is not a rigid transform (rotation orthonormal with "
            f"det 1 within {ROTATION_TOLERANCE:g}, last row 0 0 0 1)"
        )
    try:
        success = bool(_one(pair["success"]))
    except (TypeError, ValueError) as e:
        raise AuthorsResultsError(f"{where}: 'success' is not one boolean ({e})") from e
    return {
        "authors_idx": idx,
        "src_patch": src_patch,
        "ref_patch": ref_patch,
        "src_path": src_path,
        "ref_path": ref_path,
        "split": src_split,
        "T_pred_authors": T_pred,
        "T_gt_authors": T_gt,
        "success": success,
        "source_file": str(path),
        "source_sha256": digest,
    }


def read_authors_results(folder_or_files) -> pd.DataFrame:
    """One row per pair of the authors' result files (see :data:`RESULT_COLUMNS`).

    ``folder_or_files`` is a results folder (every ``*.npz`` whose name does not contain
    "metrics", sorted by name, as their aggregation reads it), one file, or a list of
    files. ``src_patch`` / ``ref_patch`` are the integer stems of ``src_idx`` /
    ``ref_idx``; ``split`` is the folder above the patch folder when it is train, val or
    test, else None; ``T_pred_authors`` / ``T_gt_authors`` are 4x4 float64 in their frame.
    Rows are sorted by ``authors_idx``. Raises :class:`AuthorsResultsError` naming the
    file for: no result files, a file without ``results``, a pair missing a key, a path
    whose stem is not an integer, an idx read twice, a matrix of the wrong shape or a
    ground truth (or finite prediction) that is not rigid.
    """
    rows, seen = [], {}
    for path in _result_files(folder_or_files):
        results, digest = _load_results(path)
        for key, pair in results.items():
            row = _pair_row(path, digest, key, pair)
            idx = row["authors_idx"]
            if idx in seen:
                raise AuthorsResultsError(f"{path}: pair idx {idx} already read from {seen[idx]}")
            seen[idx] = path
            rows.append(row)
    df = pd.DataFrame(rows, columns=list(RESULT_COLUMNS))
    return df.sort_values("authors_idx", kind="stable").reset_index(drop=True)


# -- matching -------------------------------------------------------------------------------


@dataclass(frozen=True)
class MatchReport:
    """How the authors' results matched our pairs.

    ``unmatched_results``: their idx that match none of our pairs; ``unmatched_pairs``: our
    pair ids without a result of theirs (they get ``status`` "authors: no result").
    """

    n_results: int
    n_pairs: int
    n_matched: int
    unmatched_results: tuple[int, ...]
    unmatched_pairs: tuple[str, ...]

    def summary(self) -> str:
        """A few lines for people: counts, then the first unmatched ids both ways."""
        lines = [
            f"matched {self.n_matched} of {self.n_results} authors' result(s) to "
            f"{self.n_matched} of {self.n_pairs} pair(s)"
        ]
        if self.unmatched_results:
            lines.append(
                f"{len(self.unmatched_results)} authors' result(s) match no pair: idx "
                f"{_first(self.unmatched_results)}"
            )
        if self.unmatched_pairs:
            lines.append(
                f"{len(self.unmatched_pairs)} pair(s) have no authors' result (status "
                f"'authors: no result'): {_first(self.unmatched_pairs)}"
            )
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """The report as plain JSON-able values."""
        return {
            "n_results": self.n_results,
            "n_pairs": self.n_pairs,
            "n_matched": self.n_matched,
            "unmatched_results": list(self.unmatched_results),
            "unmatched_pairs": list(self.unmatched_pairs),
        }


def _our_keys(
    pairs_table: pd.DataFrame,
    manifest: pd.DataFrame,
    labels: tuple[str, str] = ("the pairs table", "the submaps manifest"),
) -> pd.DataFrame:
    """``pair_id, split, src_patch, ref_patch`` of our pairs (patch = ``index_in_split``);
    ``labels`` name the pairs table and the manifest in errors."""
    pairs_label, man_label = labels
    man = manifest.set_index("submap_id") if "submap_id" in manifest.columns else manifest
    for col in ("split", "index_in_split"):
        if col not in man.columns:
            raise AuthorsResultsError(f"{man_label}: no {col!r} column")
    for col in ("pair_id", "split", "src_submap", "ref_submap", "T_ref_src_gt"):
        if col not in pairs_table.columns:
            raise AuthorsResultsError(f"{pairs_label}: no {col!r} column")
    used = pd.concat([pairs_table["src_submap"], pairs_table["ref_submap"]]).astype(int)
    absent = sorted(set(used) - set(man.index.astype(int)))
    if absent:
        raise AuthorsResultsError(
            f"{man_label}: no submap {_first(absent)}, used by {pairs_label} (is it the "
            "manifest these pairs were built from?)"
        )
    out = pd.DataFrame({"pair_id": pairs_table["pair_id"].astype(str).to_numpy()})
    out["split"] = pairs_table["split"].astype(str).to_numpy()
    for end in ("src", "ref"):
        rows = man.loc[pairs_table[f"{end}_submap"].astype(int).to_numpy()]
        wrong = out["pair_id"][rows["split"].astype(str).to_numpy() != out["split"].to_numpy()]
        if len(wrong):
            raise AuthorsResultsError(
                f"{man_label}: the {end} submap of pair(s) {_first(wrong)} lies in another "
                f"split than in {pairs_label} (not the manifest of these pairs?)"
            )
        out[f"{end}_patch"] = rows["index_in_split"].astype(int).to_numpy()
    return out


def match_authors_results(
    authors_df: pd.DataFrame,
    pairs_table: pd.DataFrame,
    manifest: pd.DataFrame,
    *,
    labels: tuple[str, str] = ("the pairs table", "the submaps manifest"),
) -> tuple[pd.DataFrame, MatchReport]:
    """Match the authors' pairs to ours by (split, source patch, reference patch).

    ``manifest`` is the submaps manifest (``submap_id``, ``split``, ``index_in_split``;
    indexed by ``submap_id`` or with it as a column). A result without a split matches on
    the pairs table's split (which must then be unique). Returns ``(matched, report)``:
    ``matched`` has our ``pair_id`` and ``T_ref_src_gt`` (16 floats) joined to their
    columns, in the pairs table's order. Raises :class:`AuthorsResultsError` when two of
    their results match the same pair of ours, or the manifest does not fit the pairs
    (``labels`` name the pairs table and the manifest in the messages).
    """
    ours = _our_keys(pairs_table, manifest, labels)
    ours["T_ref_src_gt"] = list(pairs_table["T_ref_src_gt"])
    theirs = authors_df.copy()
    if theirs["split"].isna().any():
        splits = ours["split"].unique()
        if len(splits) > 1:
            raise AuthorsResultsError(
                f"{labels[0]}: holds several splits ({', '.join(splits)}) and the authors' "
                "paths name none; import one split at a time"
            )
        if len(splits) == 1:
            theirs["split"] = theirs["split"].fillna(splits[0])
    key = ["split", "src_patch", "ref_patch"]
    dup = theirs[theirs.duplicated(key, keep=False)]
    if len(dup):
        first = dup.iloc[0]
        same = dup.loc[(dup[key] == first[key]).all(axis=1), "authors_idx"].tolist()
        raise AuthorsResultsError(
            f"{first['source_file']}: authors' idx {_first(same)} are the same pair "
            f"({first['split']}, patches {first['src_patch']} -> {first['ref_patch']})"
        )
    merged = ours.merge(theirs, on=key, how="left", indicator=True, validate="one_to_one")
    matched = merged[merged["_merge"] == "both"].drop(columns="_merge").reset_index(drop=True)
    matched["authors_idx"] = matched["authors_idx"].astype(int)
    found = set(matched["authors_idx"])
    report = MatchReport(
        n_results=len(theirs),
        n_pairs=len(ours),
        n_matched=len(matched),
        unmatched_results=tuple(int(i) for i in theirs["authors_idx"] if int(i) not in found),
        unmatched_pairs=tuple(merged.loc[merged["_merge"] == "left_only", "pair_id"]),
    )
    return matched, report


# -- predictions ----------------------------------------------------------------------------


def _row(pair_id: str, T, success: bool, status: str, diagnostics: dict, method: str) -> dict:
    from .predict import prediction_row

    return prediction_row(pair_id, T, method=method, adapter="external", threads=0,
                          status=status, success=success,
                          diagnostics=json.dumps(diagnostics, sort_keys=True))  # fmt: skip


def _predictions(
    authors_df: pd.DataFrame,
    pairs_table: pd.DataFrame,
    manifest: pd.DataFrame,
    method: str,
    labels: tuple[str, str] = ("the pairs table", "the submaps manifest"),
) -> tuple[pd.DataFrame, MatchReport]:
    from .predict import PREDICTION_COLUMNS

    matched, report = match_authors_results(authors_df, pairs_table, manifest, labels=labels)
    by_id = {str(r.pair_id): r for r in matched.itertuples(index=False)}
    keys = _our_keys(pairs_table, manifest, labels).set_index("pair_id")
    rows = []
    for pid in pairs_table["pair_id"].astype(str):
        r = by_id.get(pid)
        if r is None:
            k = keys.loc[pid]
            rows.append(_row(pid, np.eye(4), False, "authors: no result", {
                "authors": "no result for (split, src patch, ref patch)",
                "split": str(k["split"]), "src_patch": int(k["src_patch"]),
                "ref_patch": int(k["ref_patch"]),
            }, method))  # fmt: skip
            continue
        diag = {
            "authors_idx": int(r.authors_idx),
            "src_path": r.src_path,
            "ref_path": r.ref_path,
            "T_pred_authors": np.asarray(r.T_pred_authors, dtype=float).reshape(16).tolist(),
            "T_gt_authors": np.asarray(r.T_gt_authors, dtype=float).reshape(16).tolist(),
            "frame_authors": "pair frame, E N depth-down (ours: F T F, F = diag(1, 1, -1, 1))",
            "source": r.source_file,
            "sha256": r.source_sha256,
        }
        T_gt = np.asarray(r.T_ref_src_gt, dtype=np.float64).reshape(4, 4)
        if not np.isfinite(r.T_pred_authors).all():
            rows.append(_row(pid, np.eye(4), False, "authors: non-finite prediction", diag,
                             method))  # fmt: skip
            continue
        T = reexpress_prediction(r.T_pred_authors, r.T_gt_authors, T_gt)
        status = "ok" if r.success else "authors: failure"
        rows.append(_row(pid, T, r.success, status, diag, method))
    return pd.DataFrame(rows, columns=list(PREDICTION_COLUMNS)), report


def authors_predictions(
    authors_df: pd.DataFrame, pairs_table: pd.DataFrame, manifest: pd.DataFrame, *, method: str
) -> pd.DataFrame:
    """Our predictions rows (:data:`mbesreg.predict.PREDICTION_COLUMNS`), one per pair of ours.

    Matched pairs: ``T_ref_src_pred`` re-expressed (:func:`reexpress_prediction`),
    ``success`` theirs, ``status`` "ok" or "authors: failure" ("authors: non-finite
    prediction", identity and failure, when their matrix is not finite); ``diagnostics``
    JSON with their idx, paths, raw ``T_pred_authors`` / ``T_gt_authors`` (16 floats each,
    their frame), the source file and its sha256. Pairs of ours without a result: identity,
    ``success`` False, ``status`` "authors: no result". Always ``runtime_s`` NaN, no
    correspondences, ``adapter`` "external", ``threads`` 0.
    """
    return _predictions(authors_df, pairs_table, manifest, method)[0]


def _table_path(path: str | Path, name: str, what: str) -> Path:
    """``path`` itself, or ``path / name`` for a folder; checked to exist."""
    p = Path(path)
    if p.is_dir():
        if not (p / name).is_file():
            raise AuthorsResultsError(f"{p}: not a {what} folder (no {name})")
        return p / name
    if not p.is_file():
        raise AuthorsResultsError(f"{p}: not found (expected {name} or its {what} folder)")
    return p


def import_authors_results(
    results_folder: str | Path | Iterable[str | Path],
    pairs_path: str | Path,
    manifest_path: str | Path,
    out_path: str | Path,
    *,
    method: str,
) -> tuple[pd.DataFrame, MatchReport]:
    """Read, match and re-express the authors' results, and write our predictions file.

    ``pairs_path``: ``pairs.parquet`` or its pairs folder; ``manifest_path``: the submaps'
    ``manifest.parquet`` or its folder. The file is written atomically
    (:func:`mbesreg.predict.write_predictions`) after every check passed, so a failure
    leaves nothing. Returns ``(rows as written, report)``.
    """
    from .predict import write_predictions

    authors_df = read_authors_results(results_folder)
    pairs_file = _table_path(pairs_path, "pairs.parquet", "pairs")
    manifest_file = _table_path(manifest_path, "manifest.parquet", "submaps")
    table = pd.read_parquet(pairs_file)
    manifest = pd.read_parquet(manifest_file)
    labels = (str(pairs_file), str(manifest_file))
    df, report = _predictions(authors_df, table, manifest, method, labels)
    return write_predictions(df, out_path), report
