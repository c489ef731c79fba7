"""Run one method over a shard of pairs, one pair at a time, isolated in a worker process.

Each pair runs in a long-lived worker process (spawned once per shard, with its OpenMP /
torch thread count set before any library is imported). An exception in a pair becomes
that pair's failed row (status ``error: <message>``); a pair that runs past
``pair_timeout_s`` has its worker killed and is recorded as ``timeout`` (Open3D calls
cannot be interrupted in-process); a worker that crashes (a segfault in a library) gives
``error: worker died ...``. A fresh worker then takes the next pair, so the shard always
finishes.

Output columns (a contract, see :data:`PREDICTION_COLUMNS`): ``pair_id``,
``T_ref_src_pred`` (16 float64, row-major), ``success`` (the protocol's rule), ``status``
(the method's own signal), ``runtime_s`` (the registration call only, plus the recorded
runtime of the stored results it used: the pair's cached descriptors, see
:mod:`mbesreg.descriptors`, and a stored stage, ``MethodResult.runtime_extra_s``), ``iterations``,
``fitness``, ``inlier_rmse``, ``corr_src``/``corr_ref`` (int32 lists for feature methods,
else null), ``n_correspondences``, ``diagnostics`` (JSON), ``method``, ``adapter``,
``threads``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm.auto import tqdm

from ._atomic import atomic_file
from .descriptors import open_descriptors
from .length_scale import to_model_units, to_survey_units
from .methods import adapter_import_root, adapter_info, protocol_success, resolve_params
from .methods.base import pair_seed
from .pair_worker import PairWorker, failure_status, pair_tasks

__all__ = [
    "PREDICTION_COLUMNS",
    "PREDICTION_SCHEMA",
    "PairWorker",
    "failure_status",
    "gather_predictions",
    "job_blocks",
    "pair_tasks",
    "prediction_row",
    "run_pairs",
    "run_shard",
    "shard_blocks",
]

PREDICTION_SCHEMA = pa.schema(
    [
        ("pair_id", pa.string()),
        ("T_ref_src_pred", pa.list_(pa.float64(), 16)),
        ("success", pa.bool_()),
        ("status", pa.string()),
        ("runtime_s", pa.float64()),
        ("iterations", pa.int64()),
        ("fitness", pa.float64()),
        ("inlier_rmse", pa.float64()),
        ("corr_src", pa.list_(pa.int32())),
        ("corr_ref", pa.list_(pa.int32())),
        ("n_correspondences", pa.int64()),
        ("diagnostics", pa.string()),
        ("method", pa.string()),
        ("adapter", pa.string()),
        ("threads", pa.int64()),
    ]
)
PREDICTION_COLUMNS = tuple(PREDICTION_SCHEMA.names)


def prediction_row(pair_id: str, T, *, method: str, adapter: str, threads: int, status: str,
                   success: bool = False, runtime_s: float | None = None,
                   diagnostics: str = "{}") -> dict:  # fmt: skip
    """One row of a predictions file without correspondences or library diagnostics
    (``T`` 4 x 4; ``diagnostics`` a JSON string; ``runtime_s`` None -> NaN)."""
    return {
        "pair_id": pair_id,
        "T_ref_src_pred": np.asarray(T, dtype=np.float64).reshape(16).tolist(),
        "success": bool(success),
        "status": status,
        "runtime_s": float(runtime_s) if runtime_s is not None else float("nan"),
        "iterations": None,
        "fitness": None,
        "inlier_rmse": None,
        "corr_src": None,
        "corr_ref": None,
        "n_correspondences": None,
        "diagnostics": diagnostics,
        "method": method,
        "adapter": adapter,
        "threads": int(threads),
    }


def _row(pair_id, method, adapter, threads, T, status, runtime, res=None, baseline=False):
    row = prediction_row(pair_id, T, method=method, adapter=adapter, threads=threads,
                         status=status, runtime_s=runtime)  # fmt: skip
    if res is not None:
        row["runtime_s"] = float(runtime) + float(res.runtime_extra_s or 0.0)
        row["success"] = protocol_success(res.T_ref_src_pred, baseline=baseline)
        row["iterations"] = res.iterations
        row["fitness"] = res.fitness
        row["inlier_rmse"] = res.inlier_rmse
        if res.corr_src is not None:
            row["corr_src"] = res.corr_src.astype(np.int32).tolist()
            row["corr_ref"] = res.corr_ref.astype(np.int32).tolist()
            row["n_correspondences"] = int(res.corr_src.size)
        row["diagnostics"] = json.dumps(res.diagnostics, sort_keys=True, default=float)
    return row


STORED_COLUMNS = ("pair_id", "T_ref_src_pred", "status", "runtime_s", "iterations", "fitness",
                  "inlier_rmse", "corr_src", "corr_ref", "diagnostics", "method")  # fmt: skip


def stored_rows(paths, pair_ids=None) -> dict[str, dict]:
    """``pair_id -> row`` of prediction files, only the ``pair_ids`` rows if given (plain
    Python values: ``T_ref_src_pred`` 16 floats, ``corr_*`` int lists or None, NaN numbers
    None, ``diagnostics`` a JSON string), for reuse as a later method's stage. Raises
    ``ValueError`` naming a file that lacks a column."""
    filters = None if pair_ids is None else [("pair_id", "in", [str(p) for p in pair_ids])]
    out: dict[str, dict] = {}
    for f in paths:
        missing = [c for c in STORED_COLUMNS if c not in pq.read_schema(f).names]
        if missing:
            raise ValueError(f"{f}: not a predictions file (missing {', '.join(missing)})")
        for row in pq.read_table(f, columns=list(STORED_COLUMNS), filters=filters).to_pylist():
            for k in ("runtime_s", "fitness", "inlier_rmse", "iterations"):
                if row[k] is not None and row[k] != row[k]:
                    row[k] = None
            out[str(row["pair_id"])] = row
    return out


def shard_rows(n_pairs: int, shard: int, shard_size: int) -> range:
    """Row range of shard ``shard`` (0-based) of ``n_pairs`` pairs."""
    if shard_size <= 0:
        raise ValueError("shard_size must be positive")
    a = shard * shard_size
    if a >= n_pairs and not (n_pairs == 0 and shard == 0):
        raise ValueError(f"shard {shard} is past the last pair ({n_pairs} pairs)")
    return range(a, min(a + shard_size, n_pairs))


def shard_blocks(level_sizes, shard: int, shard_size: int) -> list[tuple[int, int, int]]:
    """``(level, start, stop)`` row ranges of shard ``shard`` (0-based) when the levels'
    pairs (``level_sizes`` of them, in order) are laid end to end and cut every
    ``shard_size`` pairs; levels without rows in the shard are left out."""
    sizes = [int(n) for n in level_sizes]
    rows = shard_rows(sum(sizes), shard, shard_size)
    out, offset = [], 0
    for level, n in enumerate(sizes):
        a, b = max(rows.start - offset, 0), min(rows.stop - offset, n)
        if a < b:
            out.append((level, a, b))
        offset += n
    return out


def run_shard(
    pairs_path: str | Path,
    clouds_path: str | Path,
    out_path: str | Path,
    *,
    shard: int,
    shard_size: int,
    **kwargs,
) -> pd.DataFrame:
    """Register the pairs of shard ``shard`` of one (split, level) (see :func:`run_pairs`
    for the keyword arguments)."""
    n = pq.ParquetFile(pairs_path).metadata.num_rows  # the footer only; run_pairs reads it
    rows = shard_rows(n, shard, shard_size)
    return run_pairs([(pairs_path, clouds_path, rows.start, rows.stop)], out_path,
                     desc=f"shard {shard}", **kwargs)  # fmt: skip


def job_blocks(pairs_paths, clouds_paths, layout) -> list[tuple]:
    """A shard job's ``blocks`` for :func:`run_pairs`: ``(pairs_path, clouds_path, start,
    stop)`` from its input files and its layout (``(split, level, start, stop)`` per
    block, in the order of the files)."""
    return [(p, c, a, b) for p, c, (_, _, a, b) in zip(pairs_paths, clouds_paths, layout,
                                                        strict=True)]  # fmt: skip


def run_pairs(
    blocks,
    out_path: str | Path,
    *,
    method: str,
    adapter: str,
    params: dict | None,
    threads: int = 1,
    pair_timeout_s: float = 300.0,
    model_path: str | Path | None = None,
    device: str = "cpu",
    progress: bool = True,
    adapter_module: str | None = None,
    desc: str = "",
    stored_coarse: list[str | Path] | None = None,
    stored_descriptors: list[str | Path] | None = None,
    length_scale: float = 1.0,
) -> pd.DataFrame:
    """Register every pair of ``blocks`` in one worker and write the rows (atomically).

    ``blocks``: ``(pairs_path, clouds_path, start, stop)``, rows ``start:stop`` of each
    pairs folder's table, in order (a shard may span several levels). One worker process
    serves them all (started at the first pair, restarted after a timeout or a crash).
    ``adapter_module`` runs another module in place of the registered adapter's (the tests
    use it to exercise failures); everything else about the adapter stays as registered.
    ``stored_coarse``: prediction files of a ``two_stage`` method's coarse method; each
    pair's row reaches the adapter as ``context.stored["coarse"]`` (:func:`stored_rows`), and
    a pair missing from them becomes a failed row saying so.
    ``stored_descriptors``: descriptor cache files (:mod:`mbesreg.descriptors`) of this
    method's model holding every pair of ``blocks``; each pair's descriptors reach the
    adapter as ``context.stored["descriptors"]``, their recorded seconds are added to the
    pair's ``runtime_s`` and taken from its timeout, and a pair whose descriptors failed
    gets their status (``timeout``, ``error: ...``). A cache of another model, other
    parameters, other pairs or other clouds raises ``ValueError`` naming the file.
    Every pair's descriptor seed is ``pair_seed(pair_id, adapter)``, cached or not.
    ``length_scale`` (``protocol.length_scale``): a learned adapter gets both clouds divided
    by it and its ``T_ref_src_pred`` and ``inlier_rmse`` multiplied back
    (:mod:`mbesreg.length_scale`); other adapters get the clouds as they are (their lengths
    are scaled in their params).
    """
    try:
        info = adapter_info(adapter)
    except ValueError as e:
        raise ValueError(f"method {method!r}: {e}") from e
    params = resolve_params(adapter, params)
    scale = float(length_scale) if info.learned else 1.0
    target = info.target
    if adapter_module:
        target = adapter_module if ":" in adapter_module else f"{adapter_module}:register"
    model_from = "checkpoint" if info.learned else ("params" if info.loads_model else None)
    tasks = pair_tasks(blocks)
    stored = None
    if stored_coarse:  # only this shard's rows of the coarse method's level files
        stored = stored_rows(stored_coarse, [pair_id for _, _, pair_id in tasks])
    cache = None
    if stored_descriptors:
        cache = open_descriptors(stored_descriptors, [pair_id for _, _, pair_id in tasks],
                                 adapter=adapter, params=params, model_path=model_path)  # fmt: skip
    rows = []
    worker = PairWorker(adapter, target, model_from, params, threads, model_path, device,
                        pair_timeout_s, adapter_import_root(adapter))  # fmt: skip
    with worker:
        for data, j, pair_id in tqdm(tasks, desc=f"{method} {desc}".strip(), unit="pair",
                                     disable=not progress):  # fmt: skip
            if stored is not None and pair_id not in stored:
                names = ", ".join(str(f) for f in stored_coarse)
                rows.append(_row(pair_id, method, adapter, threads, np.eye(4),
                                 f"error: no stored coarse prediction for this pair in {names}",
                                 0.0))  # fmt: skip
                continue
            pair_stored = {"coarse": stored[pair_id]} if stored is not None else {}
            src = to_model_units(np.asarray(data.src[j]), scale)
            ref = to_model_units(np.asarray(data.ref[j]), scale)
            extra_s, timeout_s = 0.0, pair_timeout_s
            if cache is not None:
                rec = cache.record(pair_id, src, ref)
                if rec.status != "ok":
                    rows.append(_row(pair_id, method, adapter, threads, np.eye(4), rec.status,
                                     rec.seconds))  # fmt: skip
                    continue
                pair_stored["descriptors"] = {"arrays": rec.arrays, "seconds": rec.seconds}
                extra_s, timeout_s = rec.seconds, pair_timeout_s - rec.seconds
            T_gt = data.T_ref_src_gt(j) if info.needs_gt else None
            task = (src, ref, T_gt, pair_seed(pair_id, method), pair_id, pair_stored or None,
                    pair_seed(pair_id, adapter))  # fmt: skip
            kind, payload, seconds = worker.run(task, timeout_s)
            if kind == "ok":
                res, dt = payload
                if scale != 1.0:
                    res.T_ref_src_pred = to_survey_units(res.T_ref_src_pred, scale)
                    if res.inlier_rmse is not None:
                        res.inlier_rmse = float(res.inlier_rmse) * scale
                rows.append(_row(pair_id, method, adapter, threads, res.T_ref_src_pred,
                                 res.status, dt + extra_s, res, info.baseline))  # fmt: skip
            else:
                rows.append(_row(pair_id, method, adapter, threads, np.eye(4),
                                 failure_status(kind, payload), seconds + extra_s))  # fmt: skip
    return write_predictions(pd.DataFrame(rows, columns=list(PREDICTION_COLUMNS)), out_path)


def write_predictions(df: pd.DataFrame, out_path: str | Path) -> pd.DataFrame:
    """Write prediction rows with the fixed schema (atomic); return them as written."""
    table = pa.Table.from_pandas(df, schema=PREDICTION_SCHEMA, preserve_index=False)
    with atomic_file(out_path) as tmp:
        pq.write_table(table, tmp)
    return table.to_pandas()


def gather_predictions(
    shard_paths: list[str | Path], out_path: str | Path, pair_ids=None
) -> pd.DataFrame:
    """Concatenate shard files (in the given order) into one predictions file; with
    ``pair_ids``, exactly those rows in that order (shards may hold other levels' rows)."""
    tables = [pq.read_table(p, schema=PREDICTION_SCHEMA) for p in shard_paths]
    table = pa.concat_tables(tables) if tables else PREDICTION_SCHEMA.empty_table()
    if pair_ids is not None:
        want = [str(p) for p in pair_ids]
        index = {pid: k for k, pid in enumerate(table.column("pair_id").to_pylist())}
        missing = [p for p in want if p not in index]
        if missing:
            raise ValueError(
                f"{out_path}: the shards {', '.join(map(str, shard_paths))} have no rows for "
                f"pair(s) {', '.join(missing[:5])}"
            )
        table = table.take([index[p] for p in want])
    with atomic_file(out_path) as tmp:
        pq.write_table(table, tmp)
    return table.to_pandas()
