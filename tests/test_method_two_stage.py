"""The two_stage adapter: a coarse method, then a fine method from its estimate.

Synthetic pairs as in test_methods (a rough 2.5-D seafloor, the source a 75 % crop of it,
rotated about z and shifted, 5 cm jitter); stub stages (functions of this module, named as
``module:function`` adapters) return fixed transforms for the hand cases. The DAG test runs
the tiny survey with the zoo's FCGF as a learned coarse stage.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import yaml
from support import ROOT
from test_methods import _errors, _seafloor

from mbesreg.config import ConfigError, check_config, method_params, validate_schema
from mbesreg.geometry import invert_transform, make_transform, rot_z
from mbesreg.methods import MethodContext, adapter_info, get_adapter, resolve_params
from mbesreg.methods.base import MethodResult

STUB = "test_method_two_stage:stub"
EYE16 = np.eye(4).reshape(16).tolist()


def stub(points_src, points_ref, params, *, threads=1, context=None):
    """A stage returning ``params["T"]``; ``fail`` raises; records its input's centroid."""
    if params["fail"]:
        raise RuntimeError("stub failed")
    return MethodResult(
        np.asarray(params["T"], dtype=np.float64).reshape(4, 4),
        status=params["status"],
        iterations=7,
        fitness=0.5,
        diagnostics={"centroid_src": np.asarray(points_src, np.float64).mean(0).tolist()},
        corr_src=np.arange(3),
        corr_ref=np.arange(3) + 1,
    )


stub.DEFAULTS = {"T": EYE16, "fail": False, "status": "ok"}


def _run(coarse, fine, src, ref, **extra):
    params = resolve_params("two_stage", {"coarse": coarse, "fine": fine, **extra})
    adapter = get_adapter("two_stage")
    adapter.check_params(params)
    return adapter.register(src, ref, params, context=MethodContext(seed=3))


def _stub(T=None, **kw):
    T = EYE16 if T is None else np.asarray(T).reshape(16).tolist()
    return {"adapter": STUB, "params": {"T": T, **kw}}


@pytest.fixture(scope="module")
def far_pair():
    """Yaw 6 deg and a 25 m shift: too far for GICP from identity."""
    rng = np.random.default_rng(42)
    ref = _seafloor(rng, 7000)
    keep = ref[:, 0] < np.percentile(ref[:, 0], 75)
    T_pert = make_transform(rot_z(np.radians(6.0)), [25.0, -18.0, 1.0])
    src = ref[keep] @ T_pert[:3, :3].T + T_pert[:3, 3] + rng.normal(0, 0.05, (keep.sum(), 3))
    ref = ref + rng.normal(0, 0.05, ref.shape)
    return src.astype(np.float32), ref.astype(np.float32), invert_transform(T_pert)


def test_fine_stage_refines_a_coarse_estimate_metres_off(far_pair):
    src, ref, T_gt = far_pair
    # the coarse estimate: 2 deg and (2.5, -1.5, 0.4) m off the truth
    T_coarse = make_transform(rot_z(np.radians(2.0)), [2.5, -1.5, 0.4]) @ T_gt
    rre_c, rte_c = _errors(T_coarse, T_gt)
    assert rre_c > 1.9 and rte_c > 2.0
    res = _run(_stub(T_coarse), "gicp_small", src, ref)
    rre, rte = _errors(res.T_ref_src_pred, T_gt)
    assert rre < 0.1 and rte < 0.2, (rre, rte)
    assert res.status == "ok" and res.diagnostics["fine"]["adapter"] == "gicp_small"
    # the fine stage alone does not get there from identity
    alone = get_adapter("gicp_small").register(src, ref, resolve_params("gicp_small", {}))
    assert _errors(alone.T_ref_src_pred, T_gt)[1] > 10.0


def test_fpfh_4dof_then_gicp_small(far_pair):
    src, ref, T_gt = far_pair
    res = _run("fpfh_4dof", "gicp_small", src, ref)
    rre, rte = _errors(res.T_ref_src_pred, T_gt)
    assert rre < 0.1 and rte < 0.2, (rre, rte)
    coarse = np.asarray(res.diagnostics["T_coarse"]).reshape(4, 4)
    assert _errors(coarse, T_gt)[1] < 3.0  # the coarse stage gets within a few metres
    # the coarse stage's descriptors come back for IR/FMR (mutual NN in the runner)
    res.with_correspondences()
    assert res.corr_src is not None and res.corr_src.size > 0
    assert res.corr_src.max() < len(src) and res.corr_ref.max() < len(ref)
    for stage in ("coarse", "fine"):
        d = res.diagnostics[stage]
        assert d["status"] == "ok" and d["success"] and d["runtime_s"] > 0, (stage, d)
    assert res.diagnostics["coarse"]["adapter"] == "fpfh_4dof"
    assert res.iterations == res.diagnostics["fine"]["iterations"]
    json.dumps(res.diagnostics)  # serialisable as the runner writes it


def test_stored_coarse_stage_gives_the_inline_result(far_pair, tmp_path):
    """A stored coarse prediction row (as the workflow reads it back from the coarse
    method's predictions file) stands in for running the coarse stage: the same final
    transform bit for bit, the coarse matches kept, its recorded runtime added through
    ``runtime_extra_s``; a row of another method is refused."""
    from mbesreg.predict import _row, stored_rows

    src, ref, _ = far_pair
    params = resolve_params("two_stage", {"coarse": "fpfh_4dof", "fine": "gicp_small"})
    adapter = get_adapter("two_stage")
    inline = adapter.register(src, ref, params, context=MethodContext(seed=3))
    coarse = (
        get_adapter("fpfh_4dof")
        .register(src, ref, resolve_params("fpfh_4dof", {}), context=MethodContext(seed=3))
        .with_correspondences()
    )
    row = _row("p-0", "fpfh_4dof", "fpfh_4dof", 1, coarse.T_ref_src_pred, coarse.status, 1.25,
               coarse)  # fmt: skip
    pd.DataFrame([row]).to_parquet(tmp_path / "coarse.parquet")
    stored = stored_rows([tmp_path / "coarse.parquet"])["p-0"]
    spec = {**params, "coarse": {"adapter": "fpfh_4dof", "method": "fpfh_4dof"}}
    ctx = MethodContext(seed=3, pair_id="", stored={"coarse": stored})
    res = adapter.register(src, ref, spec, context=ctx)
    np.testing.assert_array_equal(res.T_ref_src_pred, inline.T_ref_src_pred)
    assert res.runtime_extra_s == 1.25 and inline.runtime_extra_s == 0.0
    assert res.diagnostics["coarse"]["stored"] is True
    assert res.diagnostics["coarse"]["runtime_s"] == 1.25
    np.testing.assert_array_equal(res.corr_src, coarse.corr_src)
    assert _row("p-0", "m", "two_stage", 1, res.T_ref_src_pred, res.status, 0.5,
                res)["runtime_s"] == 1.75  # fmt: skip
    other = {**spec, "coarse": {"adapter": "fpfh_4dof", "method": "fcgf_4dof"}}
    with pytest.raises(ValueError, match=r"is method 'fpfh_4dof'.s, not 'fcgf_4dof'.s"):
        adapter.register(src, ref, other, context=ctx)


def test_stored_rows_rejects_a_file_that_is_not_predictions(tmp_path):
    from mbesreg.predict import stored_rows

    pd.DataFrame({"pair_id": ["a"]}).to_parquet(tmp_path / "x.parquet")
    with pytest.raises(ValueError, match=r"x\.parquet: not a predictions file \(missing"):
        stored_rows([tmp_path / "x.parquet"])


def test_composition_is_fine_after_coarse(far_pair):
    src, ref, _ = far_pair
    T_c = make_transform(rot_z(np.radians(3.0)), [10.0, -4.0, 1.0])
    T_f = make_transform(rot_z(np.radians(-1.0)), [0.5, 0.25, -0.1])
    res = _run(_stub(T_c), _stub(T_f), src, ref)
    np.testing.assert_array_equal(res.T_ref_src_pred, T_f @ T_c)
    # the fine stage saw the source moved by the coarse estimate
    moved = np.asarray(src, np.float64) @ T_c[:3, :3].T + T_c[:3, 3]
    np.testing.assert_allclose(res.diagnostics["fine"]["diagnostics"]["centroid_src"],
                               moved.mean(0), atol=1e-3)  # fmt: skip
    np.testing.assert_allclose(res.diagnostics["coarse"]["diagnostics"]["centroid_src"],
                               np.asarray(src, np.float64).mean(0), atol=1e-3)  # fmt: skip
    np.testing.assert_array_equal(res.diagnostics["T_coarse"], T_c.reshape(16))
    # the coarse stage's correspondences, not the fine one's
    np.testing.assert_array_equal(res.corr_ref, [1, 2, 3])
    assert res.diagnostics["coarse_failed"] is False


def test_coarse_failure_runs_the_fine_stage_from_identity(far_pair):
    src, ref, _ = far_pair
    T_f = make_transform(rot_z(np.radians(1.0)), [1.0, 2.0, 0.0])
    res = _run(_stub(status="no_consensus"), _stub(T_f), src, ref)  # identity: a failure
    np.testing.assert_array_equal(res.T_ref_src_pred, T_f)
    assert res.status == "coarse_failed: no_consensus; fine: ok"
    assert res.diagnostics["coarse_failed"] is True
    raised = _run(_stub(fail=True), _stub(T_f), src, ref)
    np.testing.assert_array_equal(raised.T_ref_src_pred, T_f)
    assert raised.status.startswith("coarse_failed: error: RuntimeError: stub failed")
    assert raised.corr_src is None
    # on_coarse_failure: fail returns identity without running the fine stage
    res = _run(_stub(), _stub(T_f), src, ref, on_coarse_failure="fail")
    np.testing.assert_array_equal(res.T_ref_src_pred, np.eye(4))
    assert res.status == "coarse_failed: ok" and "fine" not in res.diagnostics


def test_fine_failure_keeps_the_coarse_estimate(far_pair):
    src, ref, _ = far_pair
    T_c = make_transform(rot_z(np.radians(3.0)), [10.0, -4.0, 1.0])
    res = _run(_stub(T_c), _stub(fail=True), src, ref)
    np.testing.assert_array_equal(res.T_ref_src_pred, T_c)
    assert res.status == "fine_failed: RuntimeError: stub failed"
    assert res.diagnostics["fine"]["status"].startswith("error: ")
    assert res.iterations == 7  # the coarse stage's
    # a fine stage returning identity keeps the coarse estimate ("no change")
    res = _run(_stub(T_c), _stub(status="no_correspondences"), src, ref)
    np.testing.assert_array_equal(res.T_ref_src_pred, T_c)
    assert res.status == "no_correspondences"


def test_adapter_flags():
    info = adapter_info("two_stage")
    assert info.loads_model and not info.learned and not info.feature_based
    models = get_adapter("two_stage").load_model(
        resolve_params("two_stage", {"coarse": "fpfh_4dof", "fine": "gicp_small"}), "cpu"
    )
    assert models == {"coarse": None, "fine": None}
    # a learned stage's model is loaded at its first run (a stored coarse stage never runs)
    zoo = str(ROOT / "models" / "fcgf-cpu.pt")
    params = resolve_params("two_stage", {"coarse": {"adapter": "fcgf", "model": zoo},
                                          "fine": "gicp_small"})  # fmt: skip
    lazy = get_adapter("two_stage").load_model(params, "cpu")["coarse"]
    assert not lazy._loaded and lazy.get() is lazy.get() and lazy._loaded
    missing = {**params, "coarse": {"adapter": "fcgf", "model": "/no/such.pt"}}
    with pytest.raises(FileNotFoundError, match=r"two_stage coarse: no model file /no/such\.pt"):
        get_adapter("two_stage").load_model(missing, "cpu")


def _config(**methods):
    cfg = yaml.safe_load((ROOT / "config" / "tiny.yaml").read_text())
    cfg["methods"] = {
        "fpfh_4dof": {"adapter": "fpfh_4dof"},
        "gicp_small": {"adapter": "gicp_small", "params": {"max_iterations": 100}},
        "fcgf": {"adapter": "fcgf", "train": {"profile": "tiny"}},
        "gt": {"adapter": "gt"},
        **methods,
    }
    return validate_schema(cfg)


def test_config_expands_configured_stages():
    cfg = check_config(
        _config(
            two={"adapter": "two_stage", "params": {"coarse": "fcgf", "fine": "gicp_small"}},
            adhoc={
                "adapter": "two_stage",
                "params": {
                    "coarse": "fpfh_4dof",
                    "fine": "icp",
                    "fine_params": {"max_iterations": 30},
                },
            },
        )
    )
    p = method_params(cfg, "two")
    assert p["coarse"]["method"] == "fcgf" and p["coarse"]["adapter"] == "fcgf"
    assert p["coarse"]["model"] == "results/tiny-sim/models/fcgf/checkpoint.pt"
    assert p["fine"]["params"]["max_iterations"] == 100  # the configured method's params
    assert p["fine"]["model"] is None
    q = method_params(cfg, "adhoc")
    assert q["fine"] == {**q["fine"], "method": None, "adapter": "icp"}
    assert q["fine"]["params"]["max_iterations"] == 30 and q["fine_params"] == {}
    assert q["coarse"]["method"] == "fpfh_4dof"  # a configured method wins over the adapter


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"coarse": "nope", "fine": "gicp_small"}, r"params\.coarse: 'nope' is not a configured"),
        ({"coarse": "two", "fine": "gicp_small"}, r"params\.coarse: 'two' is itself a two_stage"),
        ({"coarse": "fpfh_4dof"}, r"params\.fine: name a configured method or an adapter"),
        ({"coarse": "gt", "fine": "gicp_small"}, r"two_stage coarse: adapter 'gt' cannot be"),
        ({"coarse": "icp", "fine": "gicp_small", "coarse_params": {"foo": 1}},
         r"two_stage coarse: adapter 'icp' has no parameter\(s\) foo"),
        ({"coarse": "fpfh_4dof", "fine": "gicp_small", "coarse_params": {"feature_knn": 2}},
         r"params\.coarse_params: coarse names the configured method 'fpfh_4dof'"),
        ({"coarse": "predator", "fine": "gicp_small"}, r"learned adapter 'predator' needs a"),
        ({"coarse": "fpfh_4dof", "fine": "gicp_small", "on_coarse_failure": "retry"},
         r"on_coarse_failure: 'retry' is not one of"),
    ],
)  # fmt: skip
def test_parse_time_errors_name_the_method(params, message):
    methods = {"two": {"adapter": "two_stage", "params": {"coarse": "fpfh_4dof",
                                                          "fine": "gicp_small"}},
               "bad": {"adapter": "two_stage", "params": params}}  # fmt: skip
    with pytest.raises(ConfigError, match=r"config key methods\.bad\.params") as e:
        check_config(_config(**methods))
    assert re.search(message, str(e.value)), str(e.value)
    assert "\n" not in str(e.value)


# --- the workflow: a learned coarse stage (the zoo's FCGF) in the tiny survey -------------
TARGET = "results/tiny-sim/metrics/fcgf_4dof_gicp.parquet"


def _snakemake(work, config, *args):
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(work),
           "--cores", "1", "--configfile", str(config), *args, "--", TARGET]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout + p.stderr


def _dag_config(path, **changes):
    cfg = yaml.safe_load((ROOT / "config" / "tiny.yaml").read_text())
    zoo = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())["methods"]["fcgf_4dof"]
    cfg["methods"] = {
        "fcgf_4dof": {**zoo, "weights": str(ROOT / zoo["weights"])},
        "gicp_small": {"adapter": "gicp_small", "params": {"max_iterations": 100}},
        "fcgf_4dof_gicp": {"adapter": "two_stage",
                           "params": {"coarse": "fcgf_4dof", "fine": "gicp_small"}},
    }  # fmt: skip
    for method, params in changes.items():
        cfg["methods"][method]["params"].update(params)
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def dag_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("two_stage_dag")
    config = _dag_config(work / "c.yaml")
    log = _snakemake(work, config)
    return work, config, log


def _predict_jobs(out):
    return set(re.findall(r"predictions/(\w+)/shards/shard~\d+\.parquet", out))


@pytest.mark.slow
def test_dag_learned_coarse_stage(dag_run):
    work, config, log = dag_run
    res = work / "results" / "tiny-sim"
    assert (res / "models" / "fcgf_4dof" / "checkpoint.pt").is_file()  # imported weights
    # the coarse stage is fcgf_4dof's own predictions (reuse_coarse), made for it first
    assert "rule import_weights" in log
    assert _predict_jobs(log) == {"fcgf_4dof", "fcgf_4dof_gicp"}

    def _preds(method):
        return pd.concat(
            pd.read_parquet(res / "predictions" / method / "test" / f"overlap~{r}.parquet")
            for r in ("0.2", "0.6", "1.0")
        ).reset_index(drop=True)

    preds, coarse = _preds("fcgf_4dof_gicp"), _preds("fcgf_4dof")
    assert len(preds) == 12 and not preds["status"].str.startswith("error").any()
    assert preds["n_correspondences"].gt(0).all()  # the FCGF stage's matches, scored
    assert preds["n_correspondences"].tolist() == coarse["n_correspondences"].tolist()
    diag = json.loads(preds["diagnostics"].iloc[-1])
    assert diag["coarse"]["method"] == "fcgf_4dof" and diag["fine"]["adapter"] == "gicp_small"
    assert diag["coarse"]["stored"] is True
    for d, T in zip(preds["diagnostics"], coarse["T_ref_src_pred"], strict=True):
        d = json.loads(d)
        if not d["coarse_failed"]:
            assert d["T_coarse"] == list(T)
    # each pair's runtime: the coarse method's recorded one plus the fine stage's
    assert (preds["runtime_s"] > coarse["runtime_s"]).all()
    metrics = pd.read_parquet(res / "metrics" / "fcgf_4dof_gicp.parquet")
    assert metrics["ir"].notna().all()
    assert metrics[metrics["overlap"] == 1.0]["recalled"].mean() >= 0.5
    assert "Nothing to be done" in _snakemake(work, config, "-n")


@pytest.mark.slow
def test_dag_reruns_on_either_stage(dag_run, tmp_path):
    work, _, _ = dag_run
    fine = _snakemake(work, _dag_config(tmp_path / "f.yaml", gicp_small={"max_iterations": 50}),
                      "-n")  # fmt: skip
    assert _predict_jobs(fine) == {"fcgf_4dof_gicp"}
    coarse = _snakemake(work, _dag_config(tmp_path / "c.yaml",
                                          fcgf_4dof={"ransac_distance_m": 2.0}), "-n")  # fmt: skip
    assert _predict_jobs(coarse) == {"fcgf_4dof", "fcgf_4dof_gicp"}
    no_reuse = _dag_config(tmp_path / "i.yaml", fcgf_4dof_gicp={"reuse_coarse": False})
    inline = _snakemake(work, no_reuse, "-n")
    assert _predict_jobs(inline) == {"fcgf_4dof_gicp"}
    # the coarse stage's checkpoint is an input: new weights rerun the two-stage method
    ckpt = work / "results" / "tiny-sim" / "models" / "fcgf_4dof" / "checkpoint.pt"
    backup = tmp_path / "checkpoint.pt"
    shutil.copy2(ckpt, backup)
    ckpt.touch()
    try:
        out = _snakemake(work, _dag_config(tmp_path / "same.yaml"), "-n")
        assert _predict_jobs(out) == {"fcgf_4dof", "fcgf_4dof_gicp"}
        assert "Updated input files: results/tiny-sim/models/fcgf_4dof/checkpoint.pt" in out
    finally:
        shutil.copy2(backup, ckpt)
