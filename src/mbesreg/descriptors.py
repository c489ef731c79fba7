"""The descriptor cache: a learned model's descriptors of each pair, computed once and read
by every method that uses the model.

Methods of one trained model differ only after the network: ``predator`` and
``predator_4dof`` run the same network on a pair and then estimate the pose with Open3D's
RANSAC or with the 4-DoF RANSAC. The adapters with a ``describe`` function
(:attr:`mbesreg.methods.AdapterInfo.descriptors`: ``fcgf``, ``predator``, ``bathynn``)
split their work in two: ``describe`` (the network: keypoints, descriptors, scores) and
``register`` (the pose from them). In the workflow:

* A *descriptor set* (:func:`descriptor_sets`) is the methods of one adapter that use the
  same model and the same descriptor parameters (the adapter's ``DESCRIPTOR_PARAMS``, e.g.
  BathyNN's ``max_points``): the same ``weights`` file, or a trained method on its own. It
  is named after its alphabetically first method, whose checkpoint it loads.
* The ``descriptors`` rule computes a set's descriptors for one prediction shard (the same
  pairs as that shard of every method) with :func:`compute_descriptors`: each pair in the
  worker process of :mod:`mbesreg.predict` (the same pair timeout, the same isolation from
  crashes), timed around the ``describe`` call. It writes
  ``results/{survey}/descriptors/{set}/shard~{i}.parquet``.
* Each method's ``predict_shard`` job reads that file (:func:`open_descriptors`) and hands
  each pair's arrays to ``register`` as ``context.stored["descriptors"]``; the method's
  ``runtime_s`` for the pair is the descriptors' recorded seconds plus its own registration
  call, so every method of the set is charged the descriptors in full, as if it had
  computed them itself. A pair whose descriptors failed (``timeout``, ``error: ...``) is
  that method's failed row with the same status; the pair timeout covers the descriptors
  and the registration together. A two-stage method that reuses its coarse method's
  predictions (``reuse_coarse``) reads no descriptors: it already pays them through the
  coarse method's recorded runtime.

The cache file is a parquet table (zstd; about 1.7 MB per pair of two 7000-point
clouds), one row per pair, in shard order: ``pair_id``, ``status`` (``ok``, ``timeout`` or
``error: <message>``), ``seconds`` (the wall time of ``describe``, or until the failure),
``points_sha256`` (of the two clouds' float32 bytes, source then reference), and for each
array ``name`` of the adapter's ``DESCRIPTOR_ARRAYS`` (sorted by name) two columns:
``name`` (the values, flattened, of its dtype) and ``name_shape`` (int64; both null when
the status is not ``ok``). The file's key-value metadata ``mbesreg.descriptors`` is a JSON
header: ``format``, ``version``, ``set``, ``adapter``, ``params`` (the descriptor
parameters), ``model_sha256`` (of the checkpoint that computed them), ``arrays`` and
``seed``. The same rows and header give the same bytes; two runs differ only in
``seconds``. :func:`open_descriptors` refuses, naming the file, a file that is not such a
table, a header of another adapter, model or parameters, missing pairs and corrupt arrays;
:meth:`DescriptorCache.record` refuses a pair whose clouds have another sha256.

Seeds: ``describe`` gets ``pair_seed(pair_id, adapter)`` (:func:`mbesreg.methods.base.pair_seed`)
as ``context.descriptor_seed``, cached or not, so every method of a set sees the same
descriptors; only BathyNN draws random numbers there (its point order and the start of its
farthest-point sampling). The RANSAC of each method keeps its own per-method seed. Design notes:
docs/decisions/descriptor-cache.md.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm.auto import tqdm

from ._atomic import atomic_file, sha256_file
from .length_scale import to_model_units
from .methods import adapter_info, get_adapter, resolve_params
from .methods.base import pair_seed
from .pair_worker import PairWorker, failure_status, pair_tasks

__all__ = [
    "FORMAT",
    "META_KEY",
    "VERSION",
    "DescriptorCache",
    "DescriptorRecord",
    "compute_descriptors",
    "descriptor_params",
    "descriptor_schema",
    "descriptor_sets",
    "open_descriptors",
    "points_sha256",
    "write_descriptors",
]

FORMAT = "mbesreg descriptors"
VERSION = 1
META_KEY = b"mbesreg.descriptors"
_BASE_FIELDS = [
    ("pair_id", pa.string()),
    ("status", pa.string()),
    ("seconds", pa.float64()),
    ("points_sha256", pa.string()),
]


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True)


def descriptor_params(adapter: str, params: dict | None) -> dict:
    """The parameters ``adapter``'s descriptors depend on (its ``DESCRIPTOR_PARAMS``),
    resolved with its defaults. ``ValueError`` for an adapter without ``describe``."""
    if not adapter_info(adapter).descriptors:
        raise ValueError(f"adapter {adapter!r} has no shared descriptors (no describe())")
    p = resolve_params(adapter, params)
    return {k: p[k] for k in get_adapter(adapter).DESCRIPTOR_PARAMS}


def descriptor_sets(config: dict) -> dict[str, dict]:
    """The descriptor sets of a (checked) config: ``name -> {adapter, params, methods,
    model_method}`` (see the module docstring), sorted by name; ``methods`` sorted, the
    set's ``name`` and ``model_method`` its first."""
    groups: dict[str, list[str]] = {}
    for name, spec in config.get("methods", {}).items():
        adapter = spec["adapter"]
        if not adapter_info(adapter).descriptors:
            continue
        params = descriptor_params(adapter, spec.get("params"))
        if spec.get("weights"):
            model = ["weights", str(spec["weights"]), spec.get("weights_sha256"),
                     spec.get("profile")]  # fmt: skip
        else:
            model = ["trained", name]
        groups.setdefault(_canonical([adapter, model, params]), []).append(name)
    out = {}
    for key, methods in groups.items():
        adapter, _, params = json.loads(key)
        first = min(methods)
        out[first] = {"adapter": adapter, "params": params, "methods": sorted(methods),
                      "model_method": first}  # fmt: skip
    return dict(sorted(out.items()))


def points_sha256(points_src, points_ref) -> str:
    """sha256 of the two clouds' float32 bytes (C order), source then reference."""
    h = hashlib.sha256()
    for p in (points_src, points_ref):
        h.update(np.ascontiguousarray(p, dtype=np.float32).tobytes())
    return h.hexdigest()


def descriptor_schema(arrays: dict[str, str]) -> pa.Schema:
    """The cache table's schema for ``arrays`` (name -> numpy dtype name; by name)."""
    fields = list(_BASE_FIELDS)
    for name, dtype in sorted(arrays.items()):
        fields.append((name, pa.list_(pa.from_numpy_dtype(np.dtype(dtype)))))
        fields.append((f"{name}_shape", pa.list_(pa.int64())))
    return pa.schema(fields)


@dataclass
class DescriptorRecord:
    """One pair's row of a cache file: ``arrays`` (name -> array) is None unless ``status``
    is ``"ok"``; ``seconds`` the wall time of computing them (or until the failure)."""

    pair_id: str
    status: str
    seconds: float
    points_sha256: str
    arrays: dict[str, np.ndarray] | None = None


def _list_column(values: list, dtype) -> pa.Array:
    """A list column from per-row 1-d arrays (None: a null row)."""
    valid = [v is not None for v in values]
    lengths = [len(v) if v is not None else 0 for v in values]
    offsets = np.zeros(len(values) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    if offsets[-1] >= 2**31:
        raise ValueError("a descriptor cache file holds at most 2**31 values per array")
    offsets = offsets.astype(np.int32)
    parts = [np.asarray(v, dtype=dtype) for v in values if v is not None]
    flat = np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)
    mask = pa.array([not v for v in valid], type=pa.bool_())
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat), mask=mask)


def write_descriptors(records: list[DescriptorRecord], out_path: str | Path, header: dict) -> None:
    """Write ``records`` (in order) and ``header`` (``header["arrays"]``: name -> dtype,
    the arrays every ``ok`` record holds) as one cache file, atomically. ``ValueError`` for
    a record whose arrays do not match ``header["arrays"]``."""
    arrays = dict(header["arrays"])
    schema = descriptor_schema(arrays)
    cols = {
        "pair_id": pa.array([r.pair_id for r in records], pa.string()),
        "status": pa.array([r.status for r in records], pa.string()),
        "seconds": pa.array([float(r.seconds) for r in records], pa.float64()),
        "points_sha256": pa.array([r.points_sha256 for r in records], pa.string()),
    }
    for name, dtype in sorted(arrays.items()):
        values, shapes = [], []
        for r in records:
            a = None if r.arrays is None else r.arrays.get(name)
            if r.status == "ok" and (a is None or np.asarray(a).dtype != np.dtype(dtype)):
                got = "missing" if a is None else f"dtype {np.asarray(a).dtype}"
                raise ValueError(
                    f"{out_path}: pair {r.pair_id}: descriptor array {name!r} is {got}, "
                    f"expected {dtype}"
                )
            a = None if r.status != "ok" else np.asarray(a)
            values.append(None if a is None else a.reshape(-1))
            shapes.append(None if a is None else np.asarray(a.shape, dtype=np.int64))
        cols[name] = _list_column(values, dtype)
        cols[f"{name}_shape"] = _list_column(shapes, np.int64)
    meta = {META_KEY: _canonical({**header, "format": FORMAT, "version": VERSION}).encode()}
    table = pa.table([cols[f.name] for f in schema], schema=schema.with_metadata(meta))
    with atomic_file(out_path) as tmp:  # no dictionaries of float values: half the size
        pq.write_table(table, tmp, compression="zstd", use_dictionary=["pair_id", "status"])


def _rows_of(table: pa.Table, name: str) -> list[np.ndarray | None]:
    col = table.column(name).combine_chunks()
    values = col.values.to_numpy(zero_copy_only=False)
    offsets = col.offsets.to_numpy()
    valid = col.is_valid().to_numpy(zero_copy_only=False)
    return [values[offsets[i] : offsets[i + 1]] if valid[i] else None for i in range(len(col))]


def _read_header(path: Path) -> dict:
    try:
        schema = pq.read_schema(path)
    except Exception as e:
        raise ValueError(f"{path}: not a descriptor cache file ({type(e).__name__}: {e})") from e
    raw = (schema.metadata or {}).get(META_KEY)
    try:
        header = json.loads(raw) if raw is not None else None
    except ValueError:
        header = None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ValueError(f"{path}: not a descriptor cache file (no {META_KEY.decode()} header)")
    if header.get("version") != VERSION:
        raise ValueError(
            f"{path}: descriptor cache version {header.get('version')!r}, this mbesreg reads "
            f"version {VERSION}"
        )
    expected = descriptor_schema(header.get("arrays") or {})
    for field in expected:
        if schema.get_field_index(field.name) < 0 or schema.field(field.name).type != field.type:
            raise ValueError(
                f"{path}: not a descriptor cache file (column {field.name!r} missing or not "
                f"{field.type})"
            )
    return header


class DescriptorCache:
    """The records of one job's pairs, read by :func:`open_descriptors`."""

    def __init__(self, records: dict[str, tuple[Path, DescriptorRecord]]):
        self._records = records

    def record(self, pair_id: str, points_src, points_ref) -> DescriptorRecord:
        """The pair's record; ``ValueError`` naming the file if its clouds' sha256 is not
        that of ``points_src`` / ``points_ref`` (descriptors of other clouds)."""
        path, rec = self._records[pair_id]
        sha = points_sha256(points_src, points_ref)
        if rec.points_sha256 != sha:
            raise ValueError(
                f"{path}: the descriptors of pair {pair_id} were computed from other clouds "
                f"(points sha256 {rec.points_sha256[:12]}..., these are {sha[:12]}...); "
                "rerun the descriptors"
            )
        return rec


def open_descriptors(
    paths, pair_ids, *, adapter: str, params: dict | None, model_path
) -> DescriptorCache:
    """The records of ``pair_ids`` in the cache files ``paths``, checked against the
    reader's adapter, (resolved) parameters and model checkpoint ``model_path`` (its
    sha256). Raises ``ValueError`` naming the file: not a cache file, another adapter,
    model or descriptor parameters, a pair missing or held twice, a corrupt array."""
    want = descriptor_params(adapter, params)
    arrays = dict(get_adapter(adapter).DESCRIPTOR_ARRAYS)
    if model_path is None:
        raise ValueError("stored descriptors need the method's model file to check them against")
    model_sha = sha256_file(model_path)
    ids = [str(p) for p in pair_ids]
    out: dict[str, tuple[Path, DescriptorRecord]] = {}
    for f in map(Path, paths):
        h = _read_header(f)
        if h.get("adapter") != adapter:
            raise ValueError(f"{f}: descriptors of adapter {h.get('adapter')!r}, not {adapter!r}")
        if h.get("model_sha256") != model_sha:
            raise ValueError(
                f"{f}: descriptors of the model with sha256 {h.get('model_sha256')}, but "
                f"{model_path} has sha256 {model_sha}; rerun the descriptors"
            )
        if _canonical(h.get("params")) != _canonical(want):
            raise ValueError(
                f"{f}: descriptors computed with {_canonical(h.get('params'))}, this method's "
                f"descriptor parameters are {_canonical(want)}"
            )
        if h.get("arrays") != arrays:
            raise ValueError(f"{f}: arrays {h.get('arrays')}, {adapter} describes {arrays}")
        if not ids:
            continue
        try:
            table = pq.read_table(f, filters=[("pair_id", "in", ids)])
        except Exception as e:
            raise ValueError(f"{f}: corrupt descriptor cache file ({type(e).__name__}: {e})") from e
        lists = {n: _rows_of(table, n) for n in arrays}
        shapes = {n: _rows_of(table, f"{n}_shape") for n in arrays}
        for i, row in enumerate(table.select([n for n, _ in _BASE_FIELDS]).to_pylist()):
            pid = row["pair_id"]
            if pid in out:
                raise ValueError(f"{f}: pair {pid} is also in {out[pid][0]}")
            rec_arrays = None
            if row["status"] == "ok":
                rec_arrays = {}
                for n, dtype in arrays.items():
                    v, s = lists[n][i], shapes[n][i]
                    if v is None or s is None or int(np.prod(s)) != len(v):
                        raise ValueError(f"{f}: pair {pid}: descriptor array {n!r} is corrupt")
                    rec_arrays[n] = v.astype(dtype, copy=False).reshape(tuple(int(x) for x in s))
            out[pid] = (f, DescriptorRecord(pid, row["status"], float(row["seconds"]),
                                            row["points_sha256"], rec_arrays))  # fmt: skip
    missing = [p for p in ids if p not in out]
    if missing:
        names = ", ".join(str(f) for f in paths)
        raise ValueError(
            f"{names}: no descriptors for pair(s) {', '.join(missing[:5])}"
            f"{' ...' if len(missing) > 5 else ''} (descriptors of other pairs; rerun them)"
        )
    return DescriptorCache(out)


def compute_descriptors(
    blocks,
    out_path: str | Path,
    *,
    set_name: str,
    adapter: str,
    params: dict | None,
    model_path: str | Path,
    threads: int = 1,
    pair_timeout_s: float = 300.0,
    device: str = "cpu",
    progress: bool = True,
    desc: str = "",
    length_scale: float = 1.0,
) -> list[DescriptorRecord]:
    """Compute the descriptors of every pair of ``blocks`` (as in
    :func:`mbesreg.predict.run_pairs`) with ``adapter``'s ``describe`` and the checkpoint
    ``model_path`` in one worker process, and write them as one cache file (atomically).
    A pair that raises, times out or crashes the worker is recorded with the status a
    prediction would get (``error: ...``, ``timeout``). ``length_scale``: the clouds are
    divided by it first, as :func:`mbesreg.predict.run_pairs` does for a learned method
    (the cached clouds' sha256 is of the divided clouds)."""
    info = adapter_info(adapter)
    p = descriptor_params(adapter, params)
    arrays = dict(get_adapter(adapter).DESCRIPTOR_ARRAYS)
    tasks = pair_tasks(blocks)
    records = []
    worker = PairWorker(adapter, f"{info.module}:describe", "checkpoint", p, threads,
                        model_path, device, pair_timeout_s)  # fmt: skip
    with worker:
        for data, j, pair_id in tqdm(tasks, desc=f"descriptors {set_name} {desc}".strip(),
                                     unit="pair", disable=not progress):  # fmt: skip
            src = to_model_units(np.asarray(data.src[j]), length_scale)
            ref = to_model_units(np.asarray(data.ref[j]), length_scale)
            seed = pair_seed(pair_id, adapter)
            task = (src, ref, None, seed, pair_id, None, seed)
            kind, payload, seconds = worker.run(task, pair_timeout_s)
            sha = points_sha256(src, ref)
            if kind == "ok":
                out, dt = payload
                records.append(DescriptorRecord(pair_id, "ok", float(dt), sha, out))
            else:
                status = failure_status(kind, payload)
                records.append(DescriptorRecord(pair_id, status, float(seconds), sha))
    header = {
        "set": set_name,
        "adapter": adapter,
        "params": p,
        "model_sha256": sha256_file(model_path),
        "arrays": arrays,
        "seed": "pair_seed(pair_id, adapter)",
    }
    if length_scale != 1.0:
        header["length_scale"] = float(length_scale)
    write_descriptors(records, out_path, header)
    return records
