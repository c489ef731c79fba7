"""The benchmark scripts' bookkeeping (their measurements run under ``make bench``)."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

_env = dict(os.environ)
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
