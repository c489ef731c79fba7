"""The benchmark scripts' bookkeeping (their measurements run under ``make bench``)."""

import os
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

_env = dict(os.environ)
import bench_fcgf_step  # noqa: E402
import bench_fpfh_4dof  # noqa: E402  (sets OMP_NUM_THREADS=1 for its own runs: undone below)
import bench_memory  # noqa: E402

os.environ.clear()
os.environ.update(_env)

HEADER = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"


def _record(path: Path, seconds: float, rss: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(HEADER + f"{seconds}\t0:00:01\t{rss}\t1\t1\t1\t0\t0\t0\t1\n")


def test_memory_from_results_takes_each_rules_largest_job(tmp_path):
    b = tmp_path / "benchmarks"
    _record(b / "build_cube.tsv", 4.0, "373.27")
    _record(b / "metrics" / "gicp.tsv", 2.0, "182.7")
    _record(b / "metrics" / "null.tsv", 2.0, "512.5")
    _record(b / "predict_shard" / "gicp" / "test" / "overlap~1.0" / "shard~0.tsv", 9.0, "150")
    _record(b / "predict_shard" / "fpfh" / "test" / "overlap~0.2" / "shard~3.tsv", 1.0, "-")
    rows = bench_memory.from_results(tmp_path)
    assert [r["max_rss_mb"] for r in rows] == [373.27, 512.5, 150.0]
    assert rows[0]["case"] == "build_cube (largest: build_cube)"
    assert rows[1]["case"] == "metrics (largest: metrics/null)"
    assert rows[2]["case"].startswith("predict_shard (largest: predict_shard/gicp/test/")


def test_memory_main_rejects_a_folder_without_records(tmp_path):
    with pytest.raises(SystemExit, match="no benchmarks/ folder"):
        bench_memory.main(["--results", str(tmp_path)])


def test_fpfh_4dof_summary_ratios():
    rows = []
    for j, (t_fpfh, t_4dof) in enumerate([(0.30, 0.10), (0.32, 0.20), (0.40, 0.12)]):
        common = {"pair_id": f"p{j}", "features_s": 0.2, "iterations": 10, "n_inliers": 5}
        rows.append({**common, "method": "fpfh", "runtime_s": t_fpfh, "stage_s": 0.1,
                     "recalled": False})  # fmt: skip
        rows.append({**common, "method": "fpfh_4dof", "runtime_s": t_4dof, "stage_s": 0.05,
                     "recalled": j > 0})  # fmt: skip
    s = bench_fpfh_4dof.summarize(rows)
    assert s["speedup"] == pytest.approx(0.32 / 0.12)
    assert s["stage_speedup"] == pytest.approx(2.0)
    assert s["speedup_bound"] == pytest.approx(0.32 / 0.2)
    assert s["fpfh_4dof"]["recall"] == pytest.approx(2 / 3)
    assert s["fpfh"]["n_recalled"] == 0


def test_learning_variants_summary_and_targets():
    import bench_learning
    import pandas as pd

    v = bench_learning.parse_variant(
        'fcgf-w16:fcgf:{"lr": 0.003, "augment": "fixed", "channels": [16, 32, 64, 128]}'
    )
    assert v["params"] == {"profile": "cpu", "lr": 0.003}
    assert v["augment"] == "fixed" and v["arch"] == {"channels": [16, 32, 64, 128]}
    assert bench_learning.parse_variant("dgr-cpu:dgr:{}")["fcgf"] == "fcgf-cpu"

    def per_pair(ir, recalled):  # two pairs at r = 1.0 (50 %), two at r = 0.6 (30 %)
        return pd.DataFrame({"overlap": [1.0, 1.0, 0.6, 0.6], "ir": ir,
                             "fmr": [x > 0.05 for x in ir], "recalled": recalled})  # fmt: skip

    table = bench_learning.summarize({"fcgf": per_pair([0.08, 0.02, 0.01, 0.0],
                                                       [True, False, True, True])})  # fmt: skip
    row = table[table["effective_overlap"] == 0.5].iloc[0]
    assert (row["ir_pct"], row["fmr_pct"], row["recall_pct"]) == (5.0, 50.0, 50.0)
    ref = bench_learning.summarize({
        "fpfh": per_pair([0.004, 0.004, 0.002, 0.0], [False] * 4),
        "gicp": per_pair([0.0] * 4, [True, True, False, True]),
    })  # fmt: skip
    got = {t["target"]: (round(t["value"], 6), t["ok"])
           for t in bench_learning.targets(table, ref)}  # fmt: skip
    assert got["fcgf IR at 50 % vs FPFH"] == (12.5, True)  # 5 % vs 0.4 %
    assert got["fcgf FMR at 50 %"] == (50.0, True)
    assert got["best learned recall at 50 % vs GICP"] == (50.0, False)  # GICP 100 %
    assert got["best learned recall at 30 % vs GICP"] == (100.0, True)  # GICP 50 %
    # a learned method above every classical one at every level (level only at 100 %)
    classical = bench_learning.summarize({
        "gicp": per_pair([0.0] * 4, [True, False, False, True]),  # 50 % / 50 %
        "fpfh_4dof": per_pair([0.0] * 4, [True, True, False, False]),  # 100 % / 0 %
    })  # fmt: skip
    learned = bench_learning.summarize({
        "a": per_pair([0.0] * 4, [True, True, True, True]),  # 100 / 100: level at 100, above
        "b": per_pair([0.0] * 4, [True, False, True, True]),  # 50 / 100: below at 50 %
    })  # fmt: skip
    above = bench_learning.above_every_classical(learned, classical)
    assert above["ok"] and above["value"] == 0.0 and above["detail"].startswith("a minus")
    assert "30 %: +50.0" in above["detail"] and "50 %: +0.0" in above["detail"]
    only_b = learned[learned["method"] == "b"]
    assert not bench_learning.above_every_classical(only_b, classical)["ok"]


def test_fcgf_step_baseline_and_new_convolution_agree():
    # a small cloud and two timed steps each: the bookkeeping and the agreement check
    res = bench_fcgf_step.compare("tiny", n_points=600, rounds=2, threads=1)
    assert res["agree"]
    assert res["loss"][0] == pytest.approx(res["loss"][1], rel=bench_fcgf_step.LOSS_RTOL)
    assert res["grad_rel"] <= bench_fcgf_step.GRAD_RTOL
    assert [len(v) for v in res["times"].values()] == [2, 2]
    s = bench_fcgf_step.summarize(res)
    assert s["ratio"] == pytest.approx(s["baseline"]["median"] / s["new"]["median"])
    assert not torch.are_deterministic_algorithms_enabled()  # restored


def test_run_all_runs_every_benchmark_script():
    """``make bench`` runs every ``bench_*.py`` script of the folder (each has a target), and
    names no script that is not there."""
    import run_all

    here = Path(run_all.__file__).parent
    scripts = sorted(p.stem for p in here.glob("bench_*.py"))
    assert sorted(run_all.BENCHES) == scripts
    assert set(run_all.ARGS) <= set(run_all.BENCHES)


def test_learned_inference_bookkeeping():
    import json

    import bench_learned_inference as bench
    import numpy as np
    import pandas as pd

    s = bench.summarize([{"wall": 1.0, "cpu": 0.5}, {"wall": 3.0, "cpu": 0.7},
                         {"wall": 2.0, "cpu": 0.9}])  # fmt: skip
    assert s["wall"] == {"mean": 2.0, "median": 2.0, "total": 6.0}
    assert s["cpu"]["mean"] == pytest.approx(0.7) and s["cpu"]["total"] == pytest.approx(2.1)
    a = {"f": np.array([[1.0, 2.0]], np.float32), "i": np.array([3, 4])}
    assert bench.compare_arrays(a, {k: v.copy() for k, v in a.items()}) == (True, 0.0)
    b = {"f": np.array([[1.0, 2.5]], np.float32), "i": np.array([3, 4])}
    assert bench.compare_arrays(a, b) == (False, 0.5)
    assert bench.compare_arrays(a, {"f": a["f"][:, :1], "i": a["i"]}) == (False, float("inf"))

    def rows(rt, ransac_s, status="ok"):
        d = {"n": 3, "seconds_ransac": ransac_s, "coarse": {"runtime_s": rt, "iterations": 5}}
        return pd.DataFrame({"pair_id": ["p"], "status": [status], "runtime_s": [rt],
                             "diagnostics": [json.dumps(d)]})  # fmt: skip

    assert bench._same_rows(rows(1.0, 0.2), rows(9.0, 0.7))  # timers left out at any depth
    assert not bench._same_rows(rows(1.0, 0.2), rows(1.0, 0.2, status="timeout"))
