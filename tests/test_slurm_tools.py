"""tools/local-slurm and profiles/slurm without a cluster: the scripts' usage and refusals,
the profile's placeholders, and the run comparison on small hand-made results.
(`make test-slurm` runs the real thing.)"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from support import ROOT

TOOLS = ROOT / "tools" / "local-slurm"
SCRIPTS = ["start", "stop", "test"]
PROFILE = ROOT / "profiles" / "slurm" / "profile.yaml"
PLACEHOLDERS = ("MBESREG_SLURM_ACCOUNT", "MBESREG_SLURM_PARTITION", "MBESREG_SLURM_GPU_PARTITION")


def _run(args, **kw):
    return subprocess.run(args, capture_output=True, text=True, timeout=60, **kw)


@pytest.mark.parametrize("script", SCRIPTS)
def test_scripts_are_valid_bash(script):
    assert os.access(TOOLS / script, os.X_OK), script
    r = _run(["bash", "-n", str(TOOLS / script)])
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("script", SCRIPTS)
def test_scripts_print_usage(script):
    r = _run([str(TOOLS / script), "--help"])
    assert r.returncode == 0, r.stderr
    assert f"tools/local-slurm/{script}" in r.stdout or "make test-slurm" in r.stdout
    r = _run([str(TOOLS / script), "--no-such-option"])
    assert r.returncode != 0 and "unknown argument" in r.stderr


def _as_nobody():
    """A command prefix that runs as an unprivileged user, or None."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        return None
    return [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]


@pytest.fixture
def open_copy_of_tools():
    """A copy of tools/local-slurm in a folder every user can read, and beside it a state
    folder every user can write (the checkout itself may sit in a folder only its owner can
    enter, as root's home or any ``mktemp -d`` folder does)."""
    top = Path(tempfile.mkdtemp(prefix="mbesreg-slurm-tools-"))
    try:
        tools = top / "tools"
        shutil.copytree(TOOLS, tools)
        writable = top / "writable"
        writable.mkdir()
        for d in (top, tools):
            d.chmod(0o755)
        writable.chmod(0o777)
        yield tools, writable
    finally:
        shutil.rmtree(top)


@pytest.mark.parametrize("script", SCRIPTS)
def test_scripts_refuse_to_run_without_root(script, open_copy_of_tools):
    prefix = _as_nobody()
    if prefix is None:
        pytest.skip("no setpriv to drop root")
    tools, writable = open_copy_of_tools
    state = writable / "state"
    env = {**os.environ, "MBESREG_SLURM_STATE": str(state)}
    # the script itself is reachable and readable by the unprivileged user ...
    r = _run([*prefix, "test", "-r", str(tools / script)], env=env, cwd="/")
    assert r.returncode == 0, f"{tools / script} not readable after dropping root"
    # ... who could create the state folder, so its absence below is the script's doing
    r = _run([*prefix, str(tools / script)], env=env, cwd="/")
    assert r.returncode != 0
    assert "must run as root" in r.stderr, r.stderr
    assert not state.exists()


def _parse_profile(env):
    code = (
        "import sys\n"
        "from snakemake.profiles import ProfileConfigFileParser\n"
        "d = ProfileConfigFileParser().parse(open(sys.argv[1]))\n"
        "import json; print(json.dumps(d))\n"
    )
    return _run([sys.executable, "-c", code, str(PROFILE)], env=env)


def test_profile_refuses_unset_placeholders():
    env = {k: v for k, v in os.environ.items() if k not in PLACEHOLDERS}
    r = _parse_profile(env)
    assert r.returncode != 0
    assert "set MBESREG_SLURM_ACCOUNT to your SLURM account" in r.stderr


def test_profile_takes_account_and_partitions_from_the_environment():
    env = {**os.environ, "MBESREG_SLURM_ACCOUNT": "all", "MBESREG_SLURM_PARTITION": "cpu"}
    env.pop("MBESREG_SLURM_GPU_PARTITION", None)
    r = _parse_profile(env)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    # quoted, so that Snakemake's evaluation keeps a name like `all` a string
    assert "slurm_account='all'" in d["default-resources"]
    assert "slurm_partition='cpu'" in d["default-resources"]
    # the GPU partition falls back to the CPU one
    assert "train_model:slurm_partition='cpu'" in d["set-resources"]
    assert d["executor"] == "slurm"
    assert "predict_shard=predict-{method}" in d["groups"] and "metrics=metrics" in d["groups"]
    assert "predict-{method}=8" in d["group-components"]
    # a model's descriptors jobs: bundled with the prediction shards that read them
    assert "descriptors=descriptors-{descriptor_set}" in d["groups"]
    assert "descriptors:mem_mb=2500" in d["set-resources"]
    env["MBESREG_SLURM_GPU_PARTITION"] = "gpu"
    d = json.loads(_parse_profile(env).stdout)
    assert "train_model:slurm_partition='gpu'" in d["set-resources"]


# --- compare_runs.py -----------------------------------------------------------------------
def _predictions(runtime=0.5, t0=0.0, seconds=0.1, fitness=0.9, diag=None):
    diag = json.dumps(diag or {"ransac_method": "open3d", "seconds_ransac": seconds})
    return pa.table(
        {
            "pair_id": ["p0", "p1"],
            "T_ref_src_pred": [[t0] + [0.0] * 15, [1.0] * 16],
            "success": [True, False],
            "runtime_s": [runtime, float("nan")],
            "fitness": [fitness, float("nan")],
            "diagnostics": [diag, "{}"],
        }
    )


def _make_run(root: Path, **kw) -> Path:
    r = root / "results" / "s"
    lvl = r / "pairs" / "test" / "overlap~0.2"
    (lvl / "clouds.zarr" / "c").mkdir(parents=True)
    (lvl / "clouds.zarr" / "zarr.json").write_text("{}")
    (lvl / "clouds.zarr" / "c" / "0").write_bytes(b"\x00\x01")
    pq.write_table(pa.table({"pair_id": ["p0", "p1"], "x": [1.0, 2.0]}), lvl / "pairs.parquet")
    (r / "predictions" / "m" / "test").mkdir(parents=True)
    pq.write_table(_predictions(**kw), r / "predictions" / "m" / "test" / "overlap~0.2.parquet")
    (r / "metrics" / "m" / "test").mkdir(parents=True)
    metrics = pa.table(
        {"pair_id": ["p0", "p1"], "rte": [0.1, 0.2], "runtime_s": [kw.get("runtime", 0.5), 1.0]}
    )
    pq.write_table(metrics, r / "metrics" / "m" / "test" / "overlap~0.2.parquet")
    pq.write_table(metrics, r / "metrics" / "m.parquet")
    return root


def _compare(a, b, *extra):
    return _run([sys.executable, str(TOOLS / "compare_runs.py"), str(a), str(b), *extra])


def test_compare_runs_equal(tmp_path):
    a, b = _make_run(tmp_path / "a"), _make_run(tmp_path / "b")
    r = _compare(a, b, "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stdout
    assert "compare_runs: equal" in r.stdout
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["differences"] == []
    assert rep["sections"]["predictions"]["byte_identical"] == 1


def test_compare_runs_ignores_only_the_timers(tmp_path):
    a = _make_run(tmp_path / "a")
    b = _make_run(tmp_path / "b", runtime=7.0, seconds=3.0)
    r = _compare(a, b)
    assert r.returncode == 0, r.stdout
    assert "diagnostics.seconds_ransac" in r.stdout and "runtime_s" in r.stdout
    c = _make_run(tmp_path / "c", t0=1e-6)
    r = _compare(a, c)
    assert r.returncode == 1
    assert "column T_ref_src_pred: 1/2 rows differ" in r.stdout
    d = _make_run(tmp_path / "d", fitness=0.8)
    r = _compare(a, d)
    assert r.returncode == 1 and "column fitness" in r.stdout


def _two_stage_diagnostics(seconds=0.1, runtime=0.4, coarse_iterations=100, status="ok"):
    """Diagnostics shaped as a two-stage method's: the stages' summaries nest their own."""
    return {
        "T_coarse": [1.0] * 16,
        "coarse": {
            "adapter": "fcgf",
            "runtime_s": runtime,
            "iterations": coarse_iterations,
            "diagnostics": {"seconds_features": seconds, "seconds_ransac": 2 * seconds},
        },
        "fine": {"adapter": "gicp_small", "runtime_s": runtime / 2, "status": status,
                 "diagnostics": {"rounds": [{"seconds": seconds, "points": 7}]}},
    }  # fmt: skip


def test_strip_timers_finds_timers_at_any_depth():
    sys.path.insert(0, str(TOOLS))
    try:
        from compare_runs import strip_timers
    finally:
        sys.path.remove(str(TOOLS))
    kept, timers = strip_timers(json.dumps(_two_stage_diagnostics()))
    assert timers == {
        "coarse.runtime_s": 0.4,
        "coarse.diagnostics.seconds_features": 0.1,
        "coarse.diagnostics.seconds_ransac": 0.2,
        "fine.runtime_s": 0.2,
        "fine.diagnostics.rounds.0.seconds": 0.1,
    }
    assert kept == {
        "T_coarse": [1.0] * 16,
        "coarse": {"adapter": "fcgf", "iterations": 100, "diagnostics": {}},
        "fine": {"adapter": "gicp_small", "status": "ok",
                 "diagnostics": {"rounds": [{"points": 7}]}},
    }  # fmt: skip


def test_compare_runs_ignores_nested_timers_only(tmp_path):
    a = _make_run(tmp_path / "a", diag=_two_stage_diagnostics())
    b = _make_run(tmp_path / "b", diag=_two_stage_diagnostics(seconds=3.0, runtime=9.0))
    r = _compare(a, b)
    assert r.returncode == 0, r.stdout
    for field in ("coarse.runtime_s", "coarse.diagnostics.seconds_ransac", "fine.runtime_s"):
        assert f"diagnostics.{field}" in r.stdout, r.stdout
    # every other nested field is still compared
    for kw, shown in ((dict(coarse_iterations=101), "coarse"), (dict(status="fail"), "fine")):
        c = _make_run(tmp_path / f"c-{shown}", diag=_two_stage_diagnostics(**kw))
        r = _compare(a, c)
        assert r.returncode == 1, r.stdout
        assert "column diagnostics: 1/2 rows differ" in r.stdout, r.stdout


def test_compare_runs_reports_changed_and_missing_files(tmp_path):
    a, b = _make_run(tmp_path / "a"), _make_run(tmp_path / "b")
    (b / "results/s/pairs/test/overlap~0.2/clouds.zarr/c/0").write_bytes(b"\x00\x02")
    (b / "results/s/metrics/m.parquet").unlink()
    r = _compare(a, b)
    assert r.returncode == 1
    assert "1/2 files differ" in r.stdout
    assert "metrics/m.parquet missing in the second run" in r.stdout


def test_check_slurm_run_needs_a_slurm_run(tmp_path):
    log = tmp_path / "main.log"
    log.write_text("Building DAG of jobs...\nlocalrule all:\n    jobid: 0\n")
    r = _run([sys.executable, str(TOOLS / "check_slurm_run.py"), str(tmp_path), str(log)])
    assert r.returncode == 1
    assert "no 'SLURM run ID'" in r.stdout


def test_compare_runs_tolerates_last_bits_of_floats_only(tmp_path):
    a = _make_run(tmp_path / "a")
    b = _make_run(tmp_path / "b", t0=1e-12, fitness=0.9 * (1 + 1e-15))
    r = _compare(a, b)
    assert r.returncode == 0, r.stdout
    assert "within tolerance: T_ref_src_pred (max |diff| 1e-12), fitness" in r.stdout
    r = _compare(a, b, "--exact")
    assert r.returncode == 1 and "column T_ref_src_pred: 1/2 rows differ" in r.stdout
