"""The descriptor cache (mbesreg.descriptors): the file's schema and determinism, the
refusal of bad or mismatched files, predictions with the cache equal to those without, the
runtime charged to each method, and the descriptor sets of a config."""

from __future__ import annotations

import json
import re
import textwrap

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml
from support import ROOT

from mbesreg.config import validate_schema
from mbesreg.descriptors import (
    META_KEY,
    DescriptorRecord,
    compute_descriptors,
    descriptor_sets,
    open_descriptors,
    points_sha256,
    write_descriptors,
)
from mbesreg.methods import predator
from mbesreg.pairs import open_pairs
from mbesreg.predict import run_pairs

ZOO = ROOT / "models"
ARRAYS = dict(predator.DESCRIPTOR_ARRAYS)
NO_POINTS = np.zeros((0, 3))


def _header(model_file, **over):
    h = {"set": "predator", "adapter": "predator", "params": {"voxel_size_m": None},
         "model_sha256": _sha(model_file), "arrays": ARRAYS,
         "seed": "pair_seed(pair_id, adapter)"}  # fmt: skip
    return {**h, **over}


def _sha(path):
    from mbesreg._atomic import sha256_file

    return sha256_file(path)


def _record(pair_id, n=5, seconds=0.25, status="ok", sha=None, seed=0):
    rng = np.random.default_rng(seed)
    arrays = None
    if status == "ok":
        arrays = {
            "features": rng.standard_normal((n, 32)).astype(np.float32),
            "overlap": rng.random(n).astype(np.float32),
            "saliency": rng.random(n).astype(np.float32),
        }
    sha = sha or points_sha256(NO_POINTS, NO_POINTS)
    return DescriptorRecord(pair_id, status, seconds, sha, arrays)


@pytest.fixture
def model_file(tmp_path):
    f = tmp_path / "model.pt"
    f.write_bytes(b"weights of some model")
    return f


def test_cache_file_schema_and_round_trip(tmp_path, model_file):
    failed = _record("b", status="error: ValueError: too small", seconds=1.5)
    recs = [_record("a", n=4, seed=1), failed, _record("c", n=7, seed=2)]
    out = tmp_path / "shard~0.parquet"
    write_descriptors(recs, out, _header(model_file))
    schema = pq.read_schema(out)
    assert schema.names == ["pair_id", "status", "seconds", "points_sha256", "features",
                            "features_shape", "overlap", "overlap_shape", "saliency",
                            "saliency_shape"]  # fmt: skip
    assert str(schema.field("features").type) == "list<element: float>"
    assert str(schema.field("features_shape").type) == "list<element: int64>"
    header = json.loads(schema.metadata[META_KEY])
    assert header["format"] == "mbesreg descriptors" and header["version"] == 1
    assert header["model_sha256"] == _sha(model_file) and header["arrays"] == ARRAYS
    t = pq.read_table(out).to_pandas()
    assert t["pair_id"].tolist() == ["a", "b", "c"]
    assert t["seconds"].tolist() == [0.25, 1.5, 0.25]
    assert t["features_shape"].iloc[2].tolist() == [7, 32]
    assert t["features"].iloc[1] is None  # a failed pair has no arrays
    cache = open_descriptors([out], ["c", "a", "b"], adapter="predator", params={},
                             model_path=model_file)  # fmt: skip
    for want in (recs[0], recs[2]):
        got = cache.record(want.pair_id, NO_POINTS, NO_POINTS)
        assert got.status == "ok" and got.seconds == 0.25
        for k, v in want.arrays.items():
            assert got.arrays[k].dtype == v.dtype and np.array_equal(got.arrays[k], v), k
    failed = cache.record("b", NO_POINTS, NO_POINTS)
    assert failed.status == "error: ValueError: too small" and failed.arrays is None


def test_points_sha256_is_of_the_float32_bytes():
    a = np.arange(12, dtype=np.float64).reshape(4, 3)
    assert points_sha256(a, a[:2]) == points_sha256(a.astype(np.float32), a[:2])
    assert points_sha256(a, a[:2]) != points_sha256(a[:2], a)
    import hashlib

    want = hashlib.sha256(a.astype(np.float32).tobytes() + a[:2].astype(np.float32).tobytes())
    assert points_sha256(a, a[:2]) == want.hexdigest()


def test_the_same_records_give_the_same_bytes(tmp_path, model_file):
    recs = [_record("a", seed=3), _record("b", status="timeout", seconds=300.0)]
    write_descriptors(recs, tmp_path / "1.parquet", _header(model_file))
    write_descriptors(recs, tmp_path / "2.parquet", _header(model_file))
    assert (tmp_path / "1.parquet").read_bytes() == (tmp_path / "2.parquet").read_bytes()
    recs[0].seconds = 0.5  # the one field two runs do not share
    write_descriptors(recs, tmp_path / "3.parquet", _header(model_file))
    assert (tmp_path / "1.parquet").read_bytes() != (tmp_path / "3.parquet").read_bytes()


def test_computing_twice_gives_the_same_descriptors(small_survey, tmp_path):
    pairs, clouds = small_survey.pairs("test", 0.6)
    blocks = [(pairs, clouds, 0, 2)]
    model = ZOO / "bathynn-cpu.pt"
    kw = {"set_name": "bathynn", "adapter": "bathynn", "params": {}, "model_path": model,
          "progress": False}  # fmt: skip
    a = compute_descriptors(blocks, tmp_path / "a.parquet", **kw)
    b = compute_descriptors(blocks, tmp_path / "b.parquet", **kw)
    assert [r.status for r in a] == ["ok", "ok"] and all(r.seconds > 0 for r in a)
    for ra, rb in zip(a, b, strict=True):
        assert ra.points_sha256 == rb.points_sha256
        assert ra.arrays.keys() == rb.arrays.keys()
        for k in ra.arrays:
            assert np.array_equal(ra.arrays[k], rb.arrays[k]), k
        rb.seconds = ra.seconds
    header = json.loads(pq.read_schema(tmp_path / "a.parquet").metadata[META_KEY])
    header = {k: v for k, v in header.items() if k not in ("format", "version")}
    write_descriptors(b, tmp_path / "b2.parquet", header)
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b2.parquet").read_bytes()
    data = open_pairs(pairs, clouds)
    assert a[1].points_sha256 == points_sha256(np.asarray(data.src[1]), np.asarray(data.ref[1]))
    assert a[0].arrays["features_src"].shape == (len(data.src[0]), 32)


def _bad_files(tmp_path, model_file):
    """(name, path, reader overrides, message) of every refused file."""
    good = [_record("a"), _record("b")]
    out = []

    def write(name, recs=good, **header):
        f = tmp_path / f"{name}.parquet"
        write_descriptors(recs, f, _header(model_file, **header))
        return f

    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"not a parquet file at all")
    out.append(("junk", junk, {}, "not a descriptor cache file"))
    plain = tmp_path / "plain.parquet"
    pd.DataFrame({"pair_id": ["a"]}).to_parquet(plain)
    out.append(("no header", plain, {}, "no mbesreg.descriptors header"))
    other = tmp_path / "other-model.pt"
    other.write_bytes(b"other weights")
    out.append(("weights", write("weights", model_sha256=_sha(other)), {},
                f"but {model_file} has sha256 {_sha(model_file)}"))  # fmt: skip
    out.append(("pairs", write("pairs", recs=[_record("x"), _record("y")]), {},
                "no descriptors for pair(s) a, b"))  # fmt: skip
    out.append(("params", write("params"), {"params": {"voxel_size_m": 2.0}},
                "this method's descriptor parameters are"))  # fmt: skip
    out.append(("adapter", write("adapter", adapter="fcgf"), {},
                "descriptors of adapter 'fcgf', not 'predator'"))  # fmt: skip
    f = write("corrupt")
    t = pq.read_table(f)
    shapes = t.column("overlap_shape").to_pylist()
    shapes[1] = [99]
    t = t.set_column(t.schema.get_field_index("overlap_shape"), "overlap_shape",
                     [shapes])  # fmt: skip
    pq.write_table(t, f)
    out.append(("corrupt", f, {}, "pair b: descriptor array 'overlap' is corrupt"))
    return out


def test_bad_or_mismatched_cache_files_are_refused_naming_the_file(tmp_path, model_file):
    for name, path, over, message in _bad_files(tmp_path, model_file):
        kw = {"adapter": "predator", "params": {}, "model_path": model_file, **over}
        with pytest.raises(ValueError, match=re.escape(message)) as e:
            open_descriptors([path], ["a", "b"], **kw)
        assert str(path) in str(e.value), name


def test_descriptors_of_other_clouds_are_refused(tmp_path, model_file):
    src, ref = np.ones((4, 3)), np.zeros((5, 3))
    f = tmp_path / "d.parquet"
    write_descriptors([_record("a", sha=points_sha256(src, ref))], f, _header(model_file))
    cache = open_descriptors([f], ["a"], adapter="predator", params={}, model_path=model_file)
    assert cache.record("a", src, ref).status == "ok"
    with pytest.raises(ValueError, match=re.escape(f"{f}: the descriptors of pair a were "
                                                   "computed from other clouds")):  # fmt: skip
        cache.record("a", src + 1, ref)


def _same_predictions(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Every column but the runtime equal, diagnostics without their timers."""

    def untimed(d):
        if isinstance(d, dict):
            return {k: untimed(v) for k, v in d.items() if not k.startswith("seconds")}
        return d

    for col in a.columns:
        if col == "runtime_s":
            continue
        if col == "diagnostics":
            da = [untimed(json.loads(x)) for x in a[col]]
            db = [untimed(json.loads(x)) for x in b[col]]
            assert da == db
        else:
            assert a[col].astype(str).tolist() == b[col].astype(str).tolist(), col


@pytest.mark.parametrize(
    ("adapter", "method", "params"),
    [
        ("predator", "predator", {"ransac_iterations": 2000}),
        ("predator", "predator_4dof", {"ransac_method": "4dof"}),
        ("bathynn", "bathynn_4dof", {"keypoint_threshold": None, "ransac_method": "4dof"}),
        ("fcgf", "fcgf", {"ransac_iterations": 2000}),
    ],
)
def test_predictions_with_the_cache_equal_those_without(small_survey, tmp_path, adapter,
                                                        method, params):  # fmt: skip
    pairs, clouds = small_survey.pairs("test", 0.8)
    blocks = [(pairs, clouds, 0, 2)]
    model = ZOO / f"{adapter}-cpu.pt"
    cache = tmp_path / "descriptors.parquet"
    recs = compute_descriptors(blocks, cache, set_name=adapter, adapter=adapter,
                               params=params, model_path=model, progress=False)  # fmt: skip
    kw = {"method": method, "adapter": adapter, "params": params, "model_path": model,
          "progress": False}  # fmt: skip
    plain = run_pairs(blocks, tmp_path / "plain.parquet", **kw)
    cached = run_pairs(blocks, tmp_path / "cached.parquet", stored_descriptors=[cache], **kw)
    _same_predictions(plain, cached)
    assert (plain["n_correspondences"] > 0).all()
    # every pair is charged its descriptors' seconds, as recorded, on top of its own call
    assert (cached["runtime_s"] > np.array([r.seconds for r in recs])).all()
    diag = [json.loads(d) for d in cached["diagnostics"]]
    assert [d["seconds_features"] for d in diag] == [round(r.seconds, 4) for r in recs]


FAKE = textwrap.dedent(
    '''
    """A stand-in for the predator adapter: sleeps, then answers with a stored array."""
    import time

    import numpy as np

    from mbesreg.methods.base import MethodResult

    DEFAULTS = {}


    def load_model(path, params, device):
        return None


    def register(points_src, points_ref, params, *, threads=1, context=None):
        arrays = context.stored["descriptors"]["arrays"]
        time.sleep(0.3)
        T = np.eye(4)
        T[0, 3] = float(arrays["overlap"][0])
        return MethodResult(T_ref_src_pred=T, status="ok")
    '''
)


def test_runtime_is_the_descriptor_seconds_plus_the_methods_own(
    small_survey, tmp_path, monkeypatch, model_file
):
    (tmp_path / "fake_describing_adapter.py").write_text(FAKE)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    pairs, clouds = small_survey.pairs("test", 1.0)
    data = open_pairs(pairs, clouds)
    ids = [str(p) for p in data.table["pair_id"][:4]]
    shas = [points_sha256(np.asarray(data.src[j]), np.asarray(data.ref[j])) for j in range(4)]
    recs = [
        _record(ids[0], seconds=50.0, sha=shas[0]),
        _record(ids[1], seconds=3.25, sha=shas[1], status="error: ValueError: too few points"),
        _record(ids[2], seconds=7.0, sha=shas[2], status="timeout"),
        _record(ids[3], seconds=59.9, sha=shas[3]),  # its 60 s pair timeout: 0.1 s left
    ]
    cache = tmp_path / "d.parquet"
    write_descriptors(recs, cache, _header(model_file))
    df = run_pairs([(pairs, clouds, 0, 4)], tmp_path / "p.parquet", method="predator",
                   adapter="predator", params={}, model_path=model_file, progress=False,
                   pair_timeout_s=60.0, adapter_module="fake_describing_adapter",
                   stored_descriptors=[cache])  # fmt: skip
    assert df["status"].tolist() == ["ok", "error: ValueError: too few points", "timeout",
                                     "timeout"]  # fmt: skip
    rt = df["runtime_s"].tolist()
    assert 50.3 <= rt[0] < 50.3 + 1.5  # the stored 50 s + its own call (a 0.3 s sleep)
    assert rt[1] == 3.25 and rt[2] == 7.0  # failed descriptors: their seconds alone
    assert 60.0 <= rt[3] < 60.0 + 1.5  # 59.9 s + the 0.1 s left of the pair timeout
    T = np.asarray(df["T_ref_src_pred"].iloc[0]).reshape(4, 4)
    assert T[0, 3] == pytest.approx(float(recs[0].arrays["overlap"][0]))
    assert df["success"].tolist() == [True, False, False, False]


def _config(name):
    return validate_schema(yaml.safe_load((ROOT / "config" / name).read_text()))


def test_descriptor_sets_of_the_configs():
    sets = descriptor_sets(_config("config.yaml"))
    assert {k: v["methods"] for k, v in sets.items()} == {
        "bathynn": ["bathynn", "bathynn_4dof"],
        "fcgf": ["fcgf", "fcgf_4dof"],
        "predator": ["predator", "predator_4dof"],
    }
    assert sets["bathynn"]["params"] == {"max_points": None}
    assert sets["predator"] == {"adapter": "predator", "params": {"voxel_size_m": None},
                                "methods": ["predator", "predator_4dof"],
                                "model_method": "predator"}  # fmt: skip
    # trained methods each have their own model: one set each
    tiny = descriptor_sets(_config("tiny.yaml"))
    assert {k: v["methods"] for k, v in tiny.items()} == {
        "bathynn": ["bathynn"], "fcgf": ["fcgf"], "predator": ["predator"]}  # fmt: skip
    # other descriptor parameters, or other weights: another set
    cfg = _config("config.yaml")
    cfg["methods"]["bathynn_4dof"]["params"]["max_points"] = 6000
    cfg["methods"]["predator_4dof"]["weights"] = "models/other.pt"
    sets = descriptor_sets(cfg)
    assert sets["bathynn"]["methods"] == ["bathynn"]
    assert sets["bathynn_4dof"]["params"] == {"max_points": 6000}
    assert sets["predator"]["methods"] == ["predator"]
    assert sets["predator_4dof"]["model_method"] == "predator_4dof"
