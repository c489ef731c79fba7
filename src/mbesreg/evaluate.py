"""Score one predictions file against one pairs folder, without the workflow.

A pairs folder is what the pairs stage writes for one (split, level):
``pairs.parquet`` (the pair table) and ``clouds.zarr`` (the cropped, transformed clouds),
e.g. ``results/dotson-sim/pairs/test/overlap~0.6``. A predictions file holds one row per
pair, in our predictions schema (:data:`mbesreg.predict.PREDICTION_SCHEMA`) or any subset
of it with at least ``pair_id`` and ``T_ref_src_pred``:

* parquet: ``T_ref_src_pred`` a list of 16 floats (row-major 4 x 4);
* CSV: ``pair_id`` and 16 columns ``t00`` .. ``t33`` (``t<row><column>``), optionally
  ``success``, ``status``, ``runtime_s``.
* npz: arrays ``pair_id`` (N strings) and ``T_ref_src_pred`` ((N, 16) row-major or
  (N, 4, 4)), optionally ``success``, ``status``, ``runtime_s`` (N each); no pickled
  objects.

Missing optional columns get neutral values: ``success`` from the protocol's rule (a
returned identity is a failure), ``status`` ``"ok"``, ``runtime_s`` NaN, no
correspondences (IR / FMR then NaN). :func:`read_predictions` checks the file and raises
:class:`PredictionsError` naming it and the first offending rows: missing or duplicate
pair ids, ids not in the pairs, non-finite matrices, rotations that are not orthonormal
(``R R^T = I`` and ``det R = 1`` within 1e-4) or a last row other than ``0 0 0 1``.
:func:`evaluate_file` then gives the per-pair metrics and the summary row of the tables.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ._atomic import sha256_file
from .methods.base import protocol_success

__all__ = [
    "ROTATION_TOLERANCE",
    "PredictionsError",
    "evaluate_file",
    "import_predictions",
    "predictions_sha256",
    "read_predictions",
]

#: Largest deviation of ``R R^T`` from the identity, and of ``det R`` from 1, of a rigid
#: prediction.
ROTATION_TOLERANCE = 1e-4

_MATRIX_COLUMNS = [f"t{i}{j}" for i in range(4) for j in range(4)]


class PredictionsError(ValueError):
    """A predictions file that cannot be scored (the message names the file and rows)."""


def _first(ids, n: int = 5) -> str:
    ids = list(ids)
    more = f" (and {len(ids) - n} more)" if len(ids) > n else ""
    return ", ".join(map(str, ids[:n])) + more


def _npz_table(path: Path) -> pd.DataFrame:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for key in ("pair_id", "T_ref_src_pred"):
        if key not in arrays:
            raise PredictionsError(f"{path}: no {key} array")
    n = len(arrays["pair_id"])
    T = np.asarray(arrays["T_ref_src_pred"], dtype=np.float64)
    if T.shape not in ((n, 16), (n, 4, 4)):
        raise PredictionsError(
            f"{path}: T_ref_src_pred must be ({n}, 16) or ({n}, 4, 4), got {T.shape}"
        )
    df = pd.DataFrame({"pair_id": arrays["pair_id"].astype(str)})
    df["T_ref_src_pred"] = list(T.reshape(n, 16))
    for key in ("success", "status", "runtime_s"):
        if key in arrays:
            if len(arrays[key]) != n:
                raise PredictionsError(f"{path}: {key} has {len(arrays[key])} values for {n} pairs")
            df[key] = arrays[key]
    return df


def _load_table(path: Path) -> pd.DataFrame:
    if not path.is_file():
        raise PredictionsError(f"{path}: predictions file not found")
    suffix = path.suffix.lower()
    try:
        if suffix == ".parquet":
            df = pd.read_parquet(path)
        elif suffix == ".csv":
            df = pd.read_csv(path, dtype={"pair_id": str})
        elif suffix == ".npz":
            df = _npz_table(path)
        else:
            raise PredictionsError(
                f"{path}: unknown predictions format {suffix!r} (parquet, csv, npz)"
            )
    except PredictionsError:
        raise
    except Exception as e:  # a truncated or foreign file
        raise PredictionsError(f"{path}: cannot be read as {suffix[1:]}: {e}") from e
    if "pair_id" not in df.columns:
        raise PredictionsError(f"{path}: no pair_id column")
    if suffix == ".csv":
        missing = [c for c in _MATRIX_COLUMNS if c not in df.columns]
        if missing:
            raise PredictionsError(f"{path}: CSV needs the columns t00 .. t33; missing {missing}")
        mats = df[_MATRIX_COLUMNS].to_numpy(dtype=np.float64)
        df = df.drop(columns=_MATRIX_COLUMNS)
        df["T_ref_src_pred"] = list(mats)
    elif "T_ref_src_pred" not in df.columns:
        raise PredictionsError(f"{path}: no T_ref_src_pred column")
    return df


def _matrices(path: Path, df: pd.DataFrame) -> np.ndarray:
    bad_len = [pid for pid, t in zip(df["pair_id"], df["T_ref_src_pred"], strict=True)
               if t is None or np.size(t) != 16]  # fmt: skip
    if bad_len:
        raise PredictionsError(
            f"{path}: T_ref_src_pred must hold 16 values (row-major 4 x 4); "
            f"not so for pair(s) {_first(bad_len)}"
        )
    T = np.stack([np.asarray(t, dtype=np.float64).reshape(4, 4) for t in df["T_ref_src_pred"]])
    ids = df["pair_id"].to_numpy()
    finite = np.isfinite(T).all(axis=(1, 2))
    if not finite.all():
        raise PredictionsError(
            f"{path}: non-finite T_ref_src_pred for pair(s) {_first(ids[~finite])}"
        )
    R = T[:, :3, :3]
    ortho = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    last = np.abs(T[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    rigid = (ortho <= ROTATION_TOLERANCE) & (np.abs(det - 1.0) <= ROTATION_TOLERANCE)
    rigid &= last <= ROTATION_TOLERANCE
    if not rigid.all():
        raise PredictionsError(
            f"{path}: T_ref_src_pred is not a rigid transform (rotation orthonormal with det 1 "
            f"within {ROTATION_TOLERANCE:g}, last row 0 0 0 1) for pair(s) {_first(ids[~rigid])}"
        )
    return T


def predictions_sha256(path: str | Path) -> str:
    """sha256 of a predictions file, or of a folder of them (every file below it, by
    relative path and content, in sorted order): the ``import_predictions`` jobs' rerun
    trigger."""
    import hashlib

    path = Path(path)
    if not path.is_dir():
        return sha256_file(path)
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(f"{f.relative_to(path).as_posix()}\0{sha256_file(f)}\0".encode())
    return h.hexdigest()


def read_predictions(path: str | Path, pair_ids) -> pd.DataFrame:
    """The predictions of ``path`` for exactly the pairs ``pair_ids``, checked, with every
    column the metrics read (see the module docstring for formats and defaults)."""
    path = Path(path)
    df = _load_table(path)
    df["pair_id"] = df["pair_id"].astype(str)
    dup = df["pair_id"][df["pair_id"].duplicated()]
    if len(dup):
        raise PredictionsError(f"{path}: pair id(s) predicted more than once: {_first(dup)}")
    want = [str(p) for p in pair_ids]
    unknown = sorted(set(df["pair_id"]) - set(want))
    if unknown:
        raise PredictionsError(f"{path}: pair id(s) not in the pairs: {_first(unknown)}")
    missing = [p for p in want if p not in set(df["pair_id"])]
    if missing:
        raise PredictionsError(f"{path}: no prediction for pair(s) {_first(missing)}")
    T = _matrices(path, df)
    df["T_ref_src_pred"] = [t.reshape(16).tolist() for t in T]
    if "success" not in df.columns:
        df["success"] = [protocol_success(t) for t in T]
    df["success"] = df["success"].astype(bool)
    if "status" not in df.columns:
        df["status"] = "ok"
    if "runtime_s" not in df.columns:
        df["runtime_s"] = np.nan
    for c in ("corr_src", "corr_ref"):
        if c not in df.columns:
            df[c] = None
    return df.set_index("pair_id", drop=False).loc[want].reset_index(drop=True)


def import_predictions(
    path: str | Path, pairs_path: str | Path, out_path: str | Path, *, method: str
) -> pd.DataFrame:
    """Check an external predictions file against its pairs table and write it as our
    predictions file (every column of the schema; ``adapter`` ``external``, ``threads`` 0,
    the file's path and sha256 in ``diagnostics``); returns the rows as written."""
    import json

    from .predict import PREDICTION_COLUMNS, write_predictions

    table = pd.read_parquet(pairs_path, columns=["pair_id"])
    df = read_predictions(path, table["pair_id"])
    n = len(df)
    defaults = {
        "iterations": [None] * n,
        "fitness": [None] * n,
        "inlier_rmse": [None] * n,
        "n_correspondences": [None if c is None else len(c) for c in df["corr_src"]],
        "diagnostics": [json.dumps({"source": str(path), "sha256": sha256_file(path)})] * n,
    }
    for k, v in defaults.items():
        if k not in df.columns:
            df[k] = v
    df["method"] = method
    df["adapter"] = "external"
    df["threads"] = 0
    return write_predictions(df[list(PREDICTION_COLUMNS)], out_path)


def evaluate_file(
    predictions_path: str | Path,
    pairs_folder: str | Path,
    *,
    method: str | None = None,
    resolution_m: float = 2.0,
    distance_scale: float = 1.0,
    progress: bool = False,
) -> tuple[pd.DataFrame, dict]:
    """``(per-pair metrics, summary row)`` of one predictions file on one pairs folder.

    The summary row has the summary table's columns (:func:`mbesreg.tables.summary_table_columns`):
    ``method`` (default: the file's ``method`` column, else its stem), ``split``,
    ``terrain`` (the pairs' only terrain, else ``all``), ``overlap`` and
    ``effective_overlap`` from the pairs, then the protocol's aggregates, the runtimes and
    the intervals (clusters: blocks of 5 neighbouring source submaps, the default
    submaps' :data:`mbesreg.metrics.intervals.DEFAULT_BLOCK_SUBMAPS`; every pair its own
    where the pairs table has no ``src_submap``).
    """
    from .metrics import evaluate_predictions
    from .pairs import open_pairs
    from .tables import ALL_TERRAINS, pair_clusters, summarize_entry

    folder = Path(pairs_folder)
    pairs_path, clouds_path = folder / "pairs.parquet", folder / "clouds.zarr"
    for p in (pairs_path, clouds_path):
        if not p.exists():
            raise PredictionsError(f"{folder}: not a pairs folder (no {p.name})")
    data = open_pairs(pairs_path, clouds_path)
    preds = read_predictions(predictions_path, data.table["pair_id"])
    metrics = evaluate_predictions(
        data.table,
        data.src[...],
        data.ref[...],
        preds,
        resolution=resolution_m,
        progress=progress,
        distance_scale=distance_scale,
    )
    if method is None:
        col = preds["method"].dropna().unique() if "method" in preds.columns else []
        method = str(col[0]) if len(col) == 1 else Path(predictions_path).stem
    overlap = float(data.table["overlap"].iloc[0]) if len(data.table) else float("nan")
    keys = None  # a pairs table without source submaps: every pair its own cluster
    if "src_submap" in data.table.columns:
        keys = data.table[["pair_id", "src_submap"]].assign(
            terrain=data.table["terrain"].astype(str)
            if "terrain" in data.table.columns
            else ALL_TERRAINS
        )
    terrain, clusters = pair_clusters(metrics, keys)
    names = set(terrain)
    row = {
        "method": method,
        "split": str(data.table["split"].iloc[0]) if len(data.table) else "",
        "terrain": names.pop() if len(names) == 1 else ALL_TERRAINS,
        "overlap": overlap,
        "effective_overlap": 0.5 * overlap,
        **summarize_entry(metrics, preds, clusters),
    }
    return metrics, row
