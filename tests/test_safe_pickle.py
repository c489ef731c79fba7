"""Pickled files from elsewhere run no code (mbesreg.safe_pickle and every loader using it).

Each crafted file touches a marker file when a plain unpickler loads it (checked first, so
that the marker's absence afterwards means something); through our loaders it must fail
with ``<file>: refused to load global '<name>'`` and leave no marker.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pickle
import re
import subprocess
import sys
import types
import zipfile
from collections import OrderedDict

import numpy as np
import pytest
import torch
import yaml
from support import ROOT, authors_pair, save_results, write_dotson_release

from mbesreg.authors import AuthorsResultsError, read_authors_results
from mbesreg.cli import main as cli
from mbesreg.learned.checkpoint import load_checkpoint, sha256_file
from mbesreg.learned.weights import load_model
from mbesreg.safe_pickle import (
    ALLOWED_GLOBALS,
    AttrDict,
    RefusedGlobalError,
    RestrictedUnpickler,
    load_npz_entry,
)

#: Each payload and the global it is refused for.
PAYLOADS = {
    "os.system": "os.system",  # written by hand: Python itself pickles os.system as posix
    "posix.system": "posix.system",
    "subprocess.Popen": "subprocess.Popen",
    "builtins.eval": "builtins.eval",
    "builtins.exec": "builtins.exec",
    "nested": "posix.system",  # a call deep inside allowed containers
}


class _Call:
    """Pickles as the call ``func(*args)``, as a crafted file does."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def payload(kind: str, marker):
    """The object that touches ``marker`` when unpickled (``os.system``: protocol-0 bytes)."""
    touch = f"touch {marker}"
    code = f"open({str(marker)!r}, 'w').close()"
    if kind == "os.system":
        return b"cos\nsystem\n(V" + touch.encode() + b"\ntR."
    if kind == "posix.system":
        return _Call(os.system, touch)
    if kind == "subprocess.Popen":
        return _Call(subprocess.Popen, ["touch", str(marker)])
    if kind == "builtins.eval":
        return _Call(eval, code)
    if kind == "builtins.exec":
        return _Call(exec, code)
    assert kind == "nested"
    # allowed globals before the call: an OrderedDict, a numpy array, a set
    return OrderedDict(w=np.arange(3.0), cfg=[{1, 2}, {"a": (2, {"b": _Call(os.system, touch)})}])


def torch_file(path, p):
    """A ``torch.save`` archive of ``p`` (for bytes: an archive whose data.pkl is ``p``)."""
    if not isinstance(p, bytes):
        torch.save(p, path)
        return path
    buf = io.BytesIO()
    torch.save({}, buf)
    with zipfile.ZipFile(buf) as zin, zipfile.ZipFile(path, "w") as zout:
        for name in zin.namelist():
            zout.writestr(name, p if name.endswith("/data.pkl") else zin.read(name))
    return path


def authors_file(path, p):
    """An authors' ``pairs_*_res.npz`` whose ``results`` is ``p`` (bytes: its raw pickle)."""
    if not isinstance(p, bytes):
        save_results(path, p)
        return path
    header = {"descr": "|O", "fortran_order": False, "shape": ()}
    with zipfile.ZipFile(path, "w") as zf:
        with zf.open("results.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, header)
            f.write(p)
        with zf.open("config.npy", "w") as f:
            np.lib.format.write_array(f, np.asanyarray({"method": "x"}), allow_pickle=True)
    return path


def refused(path, kind) -> str:
    return re.escape(f"{path}: refused to load global '{PAYLOADS[kind]}'")


def _wait(obj) -> None:
    """Wait for a payload's process (``subprocess.Popen`` returns before ``touch`` ran)."""
    obj = obj.item() if isinstance(obj, np.ndarray) and obj.shape == () else obj
    if isinstance(obj, subprocess.Popen):
        obj.wait()


@pytest.fixture
def marker(tmp_path):
    """The file a payload touches; the test fails in its teardown if it exists."""
    m = tmp_path / "payload-ran"
    yield m
    assert not m.exists(), "the payload ran"


@pytest.mark.parametrize("kind", PAYLOADS)
def test_the_crafted_files_run_their_payload_under_plain_unpicklers(kind, tmp_path):
    marker = tmp_path / "ran"
    pt = torch_file(tmp_path / "w.pt", payload(kind, marker))
    _wait(torch.load(pt, weights_only=False))
    assert marker.exists()
    marker.unlink()
    npz = authors_file(tmp_path / "pairs_0_to_0_res.npz", payload(kind, marker))
    with np.load(npz, allow_pickle=True) as z:
        _wait(z["results"])
    assert marker.exists()


@pytest.mark.parametrize("kind", PAYLOADS)
def test_checkpoints_are_refused_naming_file_and_global(kind, tmp_path, marker):
    pt = torch_file(tmp_path / "weights.pt", payload(kind, marker))
    with pytest.raises(RefusedGlobalError, match=refused(pt, kind)) as e:
        load_checkpoint(pt)
    assert e.value.name == PAYLOADS[kind] and e.value.path == str(pt)
    with pytest.raises(ValueError, match=refused(pt, kind)):
        load_model(pt, "cpu", sha256=sha256_file(pt))  # a digest pins a file, no more
    # a raw pickle file takes torch's legacy path, through the same unpickler
    raw = tmp_path / "legacy.pt"
    p = payload(kind, marker)
    raw.write_bytes(p if isinstance(p, bytes) else pickle.dumps(p, protocol=2))
    with pytest.raises(RefusedGlobalError, match=refused(raw, kind)):
        load_checkpoint(raw)


@pytest.mark.parametrize("kind", PAYLOADS)
def test_authors_files_are_refused_naming_file_and_global(kind, tmp_path, marker):
    npz = authors_file(tmp_path / "pairs_0_to_0_res.npz", payload(kind, marker))
    with pytest.raises(AuthorsResultsError, match=refused(npz, kind)):
        read_authors_results(npz)
    # a bare pickle (np.load used to unpickle any file that is not an archive)
    p = payload(kind, marker)
    bare = tmp_path / "pairs_1_to_1_res.npz"
    bare.write_bytes(p if isinstance(p, bytes) else pickle.dumps(p, protocol=3))
    with pytest.raises(AuthorsResultsError, match=r"pairs_1_to_1_res\.npz: not a readable"):
        read_authors_results(bare)


@pytest.mark.parametrize("kind", PAYLOADS)
def test_cli_import_results_exits_2(kind, small_survey, tmp_path, marker, capsys):
    folder = tmp_path / "fpfh"
    folder.mkdir()
    npz = authors_file(folder / "pairs_0_to_9_res.npz", payload(kind, marker))
    pairs_path, _ = small_survey.pairs("test", 0.6)
    out = tmp_path / "p.parquet"
    rc = cli(["import-results", str(folder), "--pairs", str(pairs_path.parent), "--submaps",
              str(small_survey.submaps), "--method", "m", "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2
    assert err.splitlines() == [f"mbesreg: error: {npz}: refused to load global '{PAYLOADS[kind]}'"]
    assert not out.exists()


@pytest.mark.parametrize("kind", PAYLOADS)
def test_cli_zoo_check_exits_2(kind, tmp_path, marker, capsys):
    zoo = tmp_path / "zoo"
    zoo.mkdir()
    pt = torch_file(zoo / "fcgf-tiny.pt", payload(kind, marker))
    entry = {"name": "fcgf-tiny", "method": "fcgf", "profile": "tiny", "file": pt.name,
             "sha256": sha256_file(pt)}  # fmt: skip
    (zoo / "zoo.json").write_text(json.dumps({"models": [entry]}))
    assert cli(["zoo", "check", "--zoo", str(zoo)]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [f"mbesreg: error: {pt}: refused to load global '{PAYLOADS[kind]}'"]


def test_every_allowed_global_resolves_and_nothing_else():
    u = RestrictedUnpickler(io.BytesIO(b""), origin="f.pt")
    for name in sorted(ALLOWED_GLOBALS):
        module, _, attr = name.rpartition(".")
        assert callable(u.find_class(module, attr)), name  # no import error, no warning
    reconstruct = np.ndarray.__reduce__(np.empty(0))[0]
    assert u.find_class("numpy.core.multiarray", "_reconstruct") is reconstruct  # numpy 1
    assert u.find_class("numpy._core.multiarray", "_reconstruct") is reconstruct  # numpy 2
    assert u.find_class("__builtin__", "set") is set  # protocol 2's name
    assert u.find_class("easydict", "EasyDict") is AttrDict
    for module, name in [("collections", "OrderedDict.fromkeys"), ("builtins", "getattr"),
                         ("torch.storage", "_load_from_bytes"), ("numpy", "load"),
                         ("torch", "load"), ("copyreg", "_reconstructor")]:  # fmt: skip
        with pytest.raises(RefusedGlobalError, match=rf"^f\.pt: refused to load global "
                           rf"'{re.escape(module)}\.{re.escape(name)}'$"):  # fmt: skip
            u.find_class(module, name)
    encode = u.find_class("_codecs", "encode")
    assert encode("\x00\xff", "latin1") == b"\x00\xff"
    with pytest.raises(pickle.UnpicklingError, match="latin-1 text only"):
        encode("x", "rot13")


def test_minkowski_style_checkpoints_keep_loading(tmp_path, monkeypatch):
    # what their trainers pickle besides tensors: an EasyDict or Namespace config, numpy
    # scalars (best_val), optimiser state; protocol 2 writes bytes and sets as globals
    fake = types.ModuleType("easydict")

    class EasyDict(dict):
        pass

    EasyDict.__module__, EasyDict.__qualname__ = "easydict", "EasyDict"
    fake.EasyDict = EasyDict
    monkeypatch.setitem(sys.modules, "easydict", fake)
    state = OrderedDict([("block1.kernel", torch.arange(6.0).reshape(2, 3)),
                         ("bn.num_batches_tracked", torch.tensor(7))])  # fmt: skip
    payload_in = {
        "state_dict": state,
        "config": EasyDict(model="ResUNetBN2C", voxel_size=0.05),
        "args": argparse.Namespace(lr=0.1, tags={"a", "b"}),
        "best_val": np.float64(0.875),
        "best_val_epoch": np.int64(96),
        "flags": np.array([True, False]),
        "optimizer": {"state": {0: {"momentum_buffer": torch.ones(3)}}, "param_groups": []},
        "misc": (b"\x00\xffab", bytearray(b"xy"), frozenset({1}), 1 + 2j, b""),
        "param": torch.nn.Parameter(torch.full((2,), 3.0)),
    }
    path = tmp_path / "checkpoint_96.pth"
    torch.save(payload_in, path)
    monkeypatch.delitem(sys.modules, "easydict")
    out = load_checkpoint(path)
    assert isinstance(out["state_dict"], OrderedDict) and list(out["state_dict"]) == list(state)
    assert torch.equal(out["state_dict"]["block1.kernel"], state["block1.kernel"])
    assert int(out["state_dict"]["bn.num_batches_tracked"]) == 7
    assert isinstance(out["config"], AttrDict) and out["config"].voxel_size == 0.05
    assert out["args"] == argparse.Namespace(lr=0.1, tags={"a", "b"})
    assert out["best_val"] == 0.875 and out["best_val"].dtype == np.float64
    assert out["best_val_epoch"] == 96
    np.testing.assert_array_equal(out["flags"], [True, False])
    assert torch.equal(out["optimizer"]["state"][0]["momentum_buffer"], torch.ones(3))
    assert out["misc"] == (b"\x00\xffab", bytearray(b"xy"), frozenset({1}), 1 + 2j, b"")
    assert isinstance(out["param"], torch.nn.Parameter) and out["param"].tolist() == [3.0, 3.0]


def test_authors_files_of_numpy_1_keep_loading(tmp_path):
    # numpy 1 names its reconstruction numpy.core.multiarray; numpy 2 reads it without
    # importing the deprecated module (any warning fails the test)
    rng = np.random.default_rng(0)
    results = {0: authors_pair(0, 0, 2, np.bool_(True), rng)}
    blob = pickle.dumps(np.asanyarray(results), protocol=3)
    assert b"cnumpy._core.multiarray\n_reconstruct\n" in blob
    old = blob.replace(b"cnumpy._core.multiarray\n", b"cnumpy.core.multiarray\n")
    path = authors_file(tmp_path / "pairs_0_to_0_res.npz", old)
    with np.load(path, allow_pickle=False) as z:
        got = load_npz_entry(z, "results", origin=path).item()
        assert load_npz_entry(z, "config", origin=path).item() == {"method": "x"}
    np.testing.assert_array_equal(got[0]["transform_pred"], results[0]["transform_pred"])
    assert isinstance(got[0]["success"], np.bool_) and got[0]["success"]
    assert got[0]["src_idx"] == results[0]["src_idx"]
    df = read_authors_results(path)
    assert df["src_patch"].tolist() == [0] and df["ref_patch"].tolist() == [2]


# --- the workflow: the job fails with the line in its log and writes nothing -----------------


def _snakemake(work, config: dict, target: str) -> subprocess.CompletedProcess:
    (work / "c.yaml").write_text(yaml.safe_dump(config))
    return subprocess.run(
        [sys.executable, "-m", "snakemake", target, "-s", str(ROOT / "Snakefile"), "-d",
         str(work), "--cores", "1", "--configfile", str(work / "c.yaml")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip


@pytest.mark.slow
def test_workflow_refuses_crafted_weights(tmp_path, marker):
    # methods.<name>.weights without a sha256, in the tiny config: only the job that
    # installs the weights is run
    pt = torch_file(tmp_path / "fcgf-user.pt", payload("nested", marker))
    cfg = yaml.safe_load((ROOT / "config" / "tiny.yaml").read_text())
    cfg["methods"]["fcgf"] = {"adapter": "fcgf", "weights": str(pt)}
    target = "results/tiny-sim/models/fcgf/checkpoint.pt"
    p = _snakemake(tmp_path, cfg, target)
    assert p.returncode != 0 and "Error in rule import_weights" in p.stdout + p.stderr
    log = (tmp_path / "logs" / "import_weights" / "tiny-sim" / "fcgf.log").read_text()
    assert f"error: {pt}: refused to load global 'posix.system'\n" in log
    assert not (tmp_path / target).exists()


@pytest.mark.slow
def test_workflow_refuses_crafted_authors_results(small_survey, tmp_path, marker):
    write_dotson_release(small_survey.cube, tmp_path / "release")
    folder = tmp_path / "authors" / "test" / "1.0"
    folder.mkdir(parents=True)
    rng = np.random.default_rng(1)
    results = {0: authors_pair(0, 0, 1, True, rng), 1: authors_pair(1, 1, 2, True, rng)}
    results[1]["feat_src_points"] = payload("nested", marker)
    authors_file(folder / "pairs_0_to_1_res.npz", results)
    cfg = {
        "survey": {"name": "dotson-release", "source": "dotson",
                   "dotson_root": str(tmp_path / "release")},
        "pairs": {"overlaps": [1.0]},
        "figures": {"example_pair": {"split": "test", "overlap": 1.0, "index": 0}},
        "methods": {"theirs": {"adapter": "external", "format": "authors",
                               "predictions": "authors/{split}/{overlap}"}},
    }  # fmt: skip
    p = _snakemake(tmp_path, cfg, "results/dotson-release/metrics/theirs.parquet")
    assert p.returncode != 0 and "Error in rule import_predictions" in p.stdout + p.stderr
    log = (tmp_path / "logs" / "import_predictions" / "dotson-release" / "theirs.log").read_text()
    assert re.search(r"^error: \S*authors/test/1\.0/pairs_0_to_1_res\.npz: refused to load "
                     r"global 'posix\.system'$", log, re.M)  # fmt: skip
    res = tmp_path / "results" / "dotson-release"
    assert (res / "pairs" / "test" / "overlap~1.0" / "pairs.parquet").is_file()  # it got there
    assert not (res / "metrics").exists() and not (res / "predictions").exists()
