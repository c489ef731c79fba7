"""What a run cost (mbesreg.run_cost): CPU and wall seconds per stage and per method from
hand-written Snakemake benchmark files, and the results page's section built from them."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from mbesreg.results_md import ResultsPageError, results_markdown
from mbesreg.run_cost import COST_COLUMNS, RunCostError, method_cost, read_job_costs, stage_cost
from mbesreg.tables import summary_table_columns

HEADER = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"

#: (path under benchmarks/, wall s, max RSS MB, CPU s); "NA" as Snakemake writes it.
JOBS = [
    ("simulate_survey.tsv", 30.0, 500.0, 28.0),
    ("predict_shard/gicp/shard~0.tsv", 100.0, 900.0, 98.0),
    ("predict_shard/gicp/shard~1.tsv", 80.0, 950.0, 79.0),
    ("predict_shard/predator/shard~0.tsv", 40.0, 2000.0, 39.0),
    ("descriptors/predator/shard~0.tsv", 60.0, 2100.0, 58.0),
    ("metrics/gicp.tsv", 12.0, 300.0, 11.0),
    ("metrics/predator.tsv", 0.4, "NA", "NA"),
    ("pairs/test/overlap~0.2.tsv", 5.0, 200.0, 4.0),
]


def _write_benchmarks(run, jobs=JOBS):
    for rel, wall, rss, cpu in jobs:
        path = run / "benchmarks" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(HEADER + f"{wall}\t0:00:{wall}\t{rss}\t1\t1\t1\t0\t0\t99\t{cpu}\n")


def test_job_costs_name_stage_and_unit_of_every_file(tmp_path):
    _write_benchmarks(tmp_path)
    jobs = read_job_costs(tmp_path)
    assert list(jobs.columns) == list(COST_COLUMNS)
    assert len(jobs) == len(JOBS)
    by = jobs.set_index("job")
    assert by.loc["predict_shard/gicp/shard~1.tsv", ["stage", "unit"]].tolist() == [
        "predict_shard",
        "gicp",
    ]
    assert by.loc["descriptors/predator/shard~0.tsv", "unit"] == "predator"
    assert by.loc["metrics/gicp.tsv", ["stage", "unit"]].tolist() == ["metrics", "gicp"]
    assert by.loc["pairs/test/overlap~0.2.tsv", ["stage", "unit"]].tolist() == ["pairs", "test"]
    assert by.loc["simulate_survey.tsv", ["stage", "unit"]].tolist() == ["simulate_survey", ""]
    assert math.isnan(by.loc["metrics/predator.tsv", "cpu_s"])
    assert by.loc["metrics/predator.tsv", "wall_s"] == 0.4


def test_stage_and_method_sums_by_hand(tmp_path):
    _write_benchmarks(tmp_path)
    jobs = read_job_costs(tmp_path)
    st = stage_cost(jobs).set_index("stage")
    # predict_shard: 98 + 79 + 39 CPU s, 100 + 80 + 40 wall s, largest RSS 2000 MB
    assert st.loc["predict_shard", ["jobs", "cpu_s", "wall_s", "max_rss_mb"]].tolist() == [
        3,
        216.0,
        220.0,
        2000.0,
    ]
    # metrics: one job without a CPU figure (NA) adds nothing to the sum
    assert st.loc["metrics", "cpu_s"] == 11.0 and st.loc["metrics", "jobs"] == 2
    assert st.index[0] == "predict_shard"  # most wall seconds first
    mc = method_cost(jobs)
    assert [(r.stage, r.unit, r.cpu_s) for r in mc.itertuples()] == [
        ("predict_shard", "gicp", 177.0),
        ("descriptors", "predator", 58.0),
        ("predict_shard", "predator", 39.0),
    ]


def test_no_benchmarks_folder_is_an_empty_table(tmp_path):
    jobs = read_job_costs(tmp_path)
    assert jobs.empty and list(jobs.columns) == list(COST_COLUMNS)
    assert stage_cost(jobs).empty


def test_a_file_that_is_not_a_benchmark_is_named(tmp_path):
    bad = tmp_path / "benchmarks" / "summary.tsv"
    bad.parent.mkdir(parents=True)
    bad.write_text("hello\tworld\n")
    with pytest.raises(RunCostError, match=r"benchmarks/summary\.tsv: not a Snakemake benchmark"):
        read_job_costs(tmp_path)


def _summary_csv(run):
    # gicp on 10 + 6 pairs, predator on 10 + 6 pairs (two levels, one terrain)
    rows = []
    for method in ("gicp", "predator"):
        for overlap, n in ((1.0, 10), (0.2, 6)):
            key = {"method": method, "split": "test", "terrain": "all", "overlap": overlap}
            rows.append({**key, "effective_overlap": overlap / 2, "n_pairs": n})
    df = pd.DataFrame(rows).reindex(columns=summary_table_columns())
    for c in df.columns:
        if c not in ("method", "split", "terrain"):
            df[c] = df[c].fillna(0.0)
    (run / "tables").mkdir(parents=True)
    df.to_csv(run / "tables" / "summary.csv", index=False)


def test_results_page_ends_with_the_cost_tables(tmp_path):
    run = tmp_path / "results" / "demo-sim"
    _summary_csv(run)
    assert "What this run cost" not in results_markdown(run)
    _write_benchmarks(run)
    text = results_markdown(run)
    cost = text[text.index("## What this run cost") :]
    # 30 + 100 + 80 + 40 + 60 + 12 + 0.4 + 5 wall s (0.09 core-hours); 28 + 98 + 79 + 39 + 58
    # + 11 + 4 CPU s over 8 jobs
    assert "8 jobs, 327 job-seconds of wall time in all (0.09 core-hours" in cost
    assert "317 s of CPU as Snakemake sampled it" in cost
    assert "| `predict_shard` | 3 | 220 | 216 | 2,000 |" in cost
    # gicp's 180 wall s over its 16 pairs; the descriptor jobs have no per-pair figure
    assert "| `gicp` | 2 | 180 | 11.25 | 177 |" in cost
    assert "| descriptors `predator` | 1 | 60 | – | 58 |" in cost


def test_results_page_names_a_bad_benchmark_file(tmp_path):
    run = tmp_path / "results" / "demo-sim"
    _summary_csv(run)
    (run / "benchmarks").mkdir()
    (run / "benchmarks" / "x.tsv").write_text("")
    with pytest.raises(ResultsPageError, match=r"x\.tsv: not a Snakemake benchmark"):
        results_markdown(run)
