"""The Snakemake workflow: lint, formatting, DAG dry runs, a tiny end-to-end run and
partial reruns.

The end-to-end run uses config/tiny.yaml in a temporary working directory; it is the
slowest test of the suite (about 2 minutes on 2 cores) and part of the default run.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from support import ROOT

from mbesreg.tables import read_summary

SNAKEMAKE = [sys.executable, "-m", "snakemake"]
SNAKEFILE = str(ROOT / "Snakefile")
TINY = ROOT / "config" / "tiny.yaml"
#: Prediction shards per method in the tiny run: 2 + 4 + 6 = 12 test pairs laid end to end
#: over the three levels, cut every 10 pairs (benchmark.shard_size).
N_SHARDS = 2


def _snakemake(*args, cwd=ROOT, check=True, env=None):
    p = subprocess.run([*SNAKEMAKE, *args], cwd=cwd, capture_output=True, text=True,
                       check=False, env=env)  # fmt: skip
    if check and p.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{p.stdout}\n{p.stderr}")
    return p


def _job_counts(output: str) -> dict[str, int]:
    """The 'Job stats' table of a dry run as {rule: count}."""
    m = re.search(r"Job stats:\njob\s+count\n[- ]+\n(.*?)\n\s*total\s+(\d+)", output, re.S)
    if not m:
        return {}
    return {r: int(c) for r, c in re.findall(r"^(\S+)\s+(\d+)$", m.group(1), re.M)}


@pytest.mark.slow
def test_lint_is_clean():
    p = _snakemake("--lint", "--cores", "1")
    assert "Congratulations" in p.stdout + p.stderr


def test_snakefmt_is_clean():
    p = subprocess.run([sys.executable, "-m", "snakefmt", "--check", "."], cwd=ROOT,
                       capture_output=True, text=True, check=False)  # fmt: skip
    assert p.returncode == 0, p.stderr


def test_ruff_is_clean():
    for args in (["check", "."], ["format", "--check", "."]):
        p = subprocess.run([sys.executable, "-m", "ruff", *args], cwd=ROOT,
                           capture_output=True, text=True, check=False)  # fmt: skip
        assert p.returncode == 0, p.stdout + p.stderr


def test_import_contract_is_kept():
    # the package's layers and acyclic siblings (pyproject.toml, [tool.importlinter])
    lint_imports = Path(sys.executable).with_name("lint-imports")
    p = subprocess.run([str(lint_imports)], cwd=ROOT, capture_output=True, text=True,
                       check=False)  # fmt: skip
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "0 broken" in p.stdout


@pytest.mark.parametrize("config", ["config.yaml", "tiny.yaml"])
def test_dag_dry_run(config, tmp_path):
    p = _snakemake("-s", SNAKEFILE, "-d", str(tmp_path), "-n", "--cores", "2",
                   "--configfile", str(ROOT / "config" / config))  # fmt: skip
    jobs = _job_counts(p.stdout)
    cfg = yaml.safe_load((ROOT / "config" / config).read_text())
    n_methods = len(cfg["methods"])
    assert jobs["simulate_survey"] == 1
    assert jobs["build_cube"] == 1
    assert jobs["submaps"] == 1
    assert jobs["metrics"] == n_methods  # one job per method, every level
    n_external = sum(m.get("adapter") == "external" for m in cfg["methods"].values())
    assert jobs["gather_predictions"] == n_methods - n_external
    assert jobs.get("import_predictions", 0) == n_external
    assert jobs["summary"] == 1
    assert jobs["comparisons"] == 1
    assert jobs["summary_figure"] == 4  # consistency, transformation, correspondence, recall
    assert jobs["registrability_figure"] == 1
    assert jobs["significance_figure"] == 1
    assert jobs["example_pair_figure"] == 1
    assert jobs["trajectory_figure"] == 1
    # the prediction shards become known once the submaps checkpoint has run
    assert "predict_shard" not in jobs
    assert not list(tmp_path.glob("results/*"))


def test_one_descriptors_job_per_shard_serves_every_method_of_a_model(tmp_path):
    # Predator with Open3D's and with the 4-DoF RANSAC (the model zoo's weights, shared) and
    # the two-stage method on the 4-DoF one: once the submaps exist, the dry run has one
    # descriptors job per shard, an input of both methods' prediction jobs of that shard;
    # the two-stage method reads the 4-DoF method's predictions instead
    cfg = yaml.safe_load(TINY.read_text())
    zoo = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())["methods"]
    names = ("gicp_small", "predator", "predator_4dof", "predator_4dof_gicp")
    cfg["methods"] = {m: zoo[m] for m in names}
    for m in ("predator", "predator_4dof"):
        cfg["methods"][m]["weights"] = str(ROOT / zoo[m]["weights"])
    config = tmp_path / "shared.yaml"
    config.write_text(yaml.safe_dump(cfg))
    args = ("-s", SNAKEFILE, "-d", str(tmp_path), "--cores", "2", "--configfile", str(config))
    _snakemake(*args, "--", "results/tiny-sim/submaps/manifest.parquet")
    p = _snakemake(*args, "-n")
    jobs = _job_counts(p.stdout)
    assert jobs["import_weights"] == 2
    assert jobs["descriptors"] == N_SHARDS
    assert jobs["predict_shard"] == len(names) * N_SHARDS
    outputs = re.findall(r"rule descriptors:\n\s+input: .*\n\s+output: (\S+)", p.stdout)
    want = [f"results/tiny-sim/descriptors/predator/shard~{i}.parquet" for i in range(N_SHARDS)]
    assert sorted(outputs) == want
    jobs_in = dict(
        (out, inp.split(", "))
        for inp, out in re.findall(
            r"rule predict_shard:\n\s+input: (.*)\n\s+output: results/tiny-sim/predictions/"
            r"(\w+/shards/shard~\d+)\.parquet",
            p.stdout,
        )
    )
    for i in range(N_SHARDS):
        for m in ("predator", "predator_4dof"):
            assert want[i] in jobs_in[f"{m}/shards/shard~{i}"], m
        two_stage = jobs_in[f"predator_4dof_gicp/shards/shard~{i}"]
        assert not any("/descriptors/" in f for f in two_stage)
        assert any("/predictions/predator_4dof/test/" in f for f in two_stage)
        assert not any("/descriptors/" in f for f in jobs_in[f"gicp_small/shards/shard~{i}"])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("tiny_run")
    shutil.copy(TINY, work / "tiny.yaml")
    _snakemake("-s", SNAKEFILE, "-d", str(work), "--cores", "2", "--configfile",
               str(work / "tiny.yaml"))  # fmt: skip
    return work


@pytest.mark.slow
def test_tiny_run_outputs(tiny_run):
    res = tiny_run / "results" / "tiny-sim"
    for stage in ("cube/pings.zarr", "submaps/manifest.parquet", "submaps/submaps.zarr"):
        assert (res / stage).exists(), stage
    for r in ("0.2", "0.6", "1.0"):  # the tiny config's three levels
        assert (res / "pairs" / "test" / f"overlap~{r}" / "pairs.parquet").is_file()
    for r in ("0.4", "1.0"):  # the learned methods' validation pairs
        assert (res / "pairs" / "val" / f"overlap~{r}" / "pairs.parquet").is_file()
    # training draws its pairs afresh from the submaps (training.augment: fresh)
    assert not (res / "pairs" / "train").exists()
    for m in ("fcgf", "dgr", "predator", "bathynn", "heightnet"):
        for f in ("checkpoint.pt", "config.json", "train_log.csv", "train_log.png",
                  "provenance.json"):  # fmt: skip
            assert (res / "models" / m / f).is_file(), (m, f)
        prov = json.loads((res / "models" / m / "provenance.json").read_text())
        assert prov["train_pairs"] == [
            "results/tiny-sim/submaps|train|levels 0.4,0.6,0.8,1.0|fresh draw per epoch"
        ]
    for f in ("consistency", "transformation", "correspondence", "recall", "registrability",
              "example_pair", "trajectory", "significance"):  # fmt: skip
        for ext in ("png", "pdf"):
            path = res / "figures" / f"{f}.{ext}"
            assert path.is_file() and path.stat().st_size > 10_000, path
    for ext in ("csv", "md", "tex"):
        assert (res / "tables" / f"summary.{ext}").is_file()
    assert (res / "tables" / "comparisons.csv").is_file()
    assert (tiny_run / "logs" / "summary" / "tiny-sim.log").is_file()
    # the shards are temporary: only the gathered predictions remain
    assert not list(res.glob("predictions/*/shards/shard~*.parquet"))


@pytest.mark.slow
def test_tiny_run_summary_values(tiny_run):
    cfg = yaml.safe_load(TINY.read_text())
    summary = read_summary(tiny_run / "results" / "tiny-sim" / "tables" / "summary.csv")
    assert len(summary) == len(cfg["methods"]) * 3
    assert set(summary["method"]) == set(cfg["methods"])
    for col in ("method", "split", "overlap", "effective_overlap", "n_pairs", "success_rate",
                "recall", "recall_all", "rre_deg_mean", "rre_deg_rmse", "rte_m_mean",
                "rte_m_rmse", "consistency", "predicted_overlap", "fmr", "ir",
                "runtime_s_median"):  # fmt: skip
        assert col in summary.columns, col
    # terrain, a key right after split: the pairs' one terrain ("all" where they have none)
    assert list(summary.columns[:3]) == ["method", "split", "terrain"]
    pairs = pd.read_parquet(tiny_run / "results" / "tiny-sim" / "pairs" / "test" / "overlap~1.0"
                            / "pairs.parquet")  # fmt: skip
    terrains = set(pairs["terrain"]) if "terrain" in pairs.columns else {"all"}
    assert len(terrains) == 1 and set(summary["terrain"]) == terrains
    # every rate and mean has its interval, a rate's at least as wide as Wilson's
    from mbesreg.metrics.intervals import interval_columns, wilson_interval

    for col in interval_columns():
        lo, hi = summary[f"{col}_ci_low"], summary[f"{col}_ci_high"]
        ok = lo.notna()
        assert (lo[ok] <= summary[col][ok] + 1e-9).all() and (
            hi[ok] >= summary[col][ok] - 1e-9
        ).all(), col
    for col, k, n in (("recall_all", "n_recalled", "n_pairs"),
                      ("success_rate", "n_success", "n_pairs"),
                      ("recall", "n_recalled", "n_success")):  # fmt: skip
        for _, row in summary[summary[n] > 0].iterrows():
            w_lo, w_hi = wilson_interval(int(row[k]), int(row[n]))
            assert row[f"{col}_ci_low"] <= w_lo + 1e-12 and row[f"{col}_ci_high"] >= w_hi - 1e-12
    # 6 test submaps, blocks of 5: the 6 pairs at 1.0 (sources 0..5) are two blocks, means
    # get an interval; the 2 pairs at 0.2 (sources 0, 1) are one block, means get none
    cons = summary.set_index(["method", "overlap"])
    assert cons.loc[("gicp", 1.0), "consistency_ci_low"] < cons.loc[("gicp", 1.0), "consistency"]
    assert np.isnan(cons.loc[("gicp", 0.2), "consistency_ci_low"])
    assert "] |" in (tiny_run / "results" / "tiny-sim" / "tables" / "summary.md").read_text()
    # the paired tests: every two methods, per level and pooled, three metrics
    from mbesreg.comparisons import COMPARISON_COLUMNS, mcnemar_exact, read_comparisons

    comp = read_comparisons(tiny_run / "results" / "tiny-sim" / "tables" / "comparisons.csv")
    assert list(comp.columns) == list(COMPARISON_COLUMNS)
    n_m = len(cfg["methods"])
    assert len(comp) == n_m * (n_m - 1) // 2 * 3 * (3 + 1)
    rec = comp[comp["metric"] == "recall"]
    assert sorted(set(rec["n_pairs"])) == [2, 4, 6, 12]
    for a, b, p in zip(rec["a_only"], rec["b_only"], rec["p_value"], strict=True):
        assert p == pytest.approx(mcnemar_exact(a, b))
    assert set(comp["verdict"]) <= {"a better", "b better", "no detectable difference"}
    assert (comp["p_adjusted"] >= comp["p_value"] - 1e-12).all()
    # 6 submaps in the tiny test split: 2, 4, 6 pairs at 0.2, 0.6, 1.0
    gt = summary[summary["method"] == "gt"].set_index("overlap")
    assert gt.loc[[0.2, 0.6, 1.0], "n_pairs"].tolist() == [2, 4, 6]
    assert np.allclose(gt["recall"], 1.0)
    assert np.allclose(gt["rre_deg_mean"], 0.0, atol=1e-9)
    assert np.allclose(gt["effective_overlap"], 0.5 * gt.index)
    null = summary[summary["method"] == "null"]
    assert np.allclose(null["success_rate"], 1.0)
    # the null baseline is misaligned, the ground truth aligned: consistency tells them apart
    assert (null.set_index("overlap")["consistency"] > gt["consistency"] + 0.5).all()
    # feature methods are scored on IR/FMR
    for m in ("fpfh", "fpfh_4dof", "fcgf", "dgr", "predator", "bathynn", "heightnet"):
        assert summary[summary["method"] == m]["fmr"].notna().all(), m
    assert summary[summary["method"] == "gicp"]["fmr"].isna().all()
    gicp = summary[summary["method"] == "gicp"].set_index("overlap")
    assert gicp.loc[1.0, "recall"] >= 0.5  # GICP aligns most full-overlap pairs


@pytest.mark.slow
def test_tiny_run_metrics_files(tiny_run):
    m = pd.read_parquet(tiny_run / "results" / "tiny-sim" / "metrics" / "gicp.parquet")
    assert len(m) == 12
    for col in ("pair_id", "method", "split", "overlap", "success", "rre_deg", "rte_m",
                "recalled", "consistency", "runtime_s", "status"):  # fmt: skip
        assert col in m.columns, col


@pytest.mark.slow
def test_nothing_to_do_after_a_run(tiny_run):
    p = _snakemake("-s", SNAKEFILE, "-d", str(tiny_run), "-n", "--cores", "2",
                   "--configfile", str(tiny_run / "tiny.yaml"))  # fmt: skip
    assert "Nothing to be done" in p.stdout + p.stderr


@pytest.mark.slow
def test_changing_one_method_reruns_only_that_method(tiny_run):
    cfg = yaml.safe_load((tiny_run / "tiny.yaml").read_text())
    cfg["methods"]["gicp"]["params"]["max_iterations"] = 50
    changed = tiny_run / "changed.yaml"
    changed.write_text(yaml.safe_dump(cfg))
    p = _snakemake("-s", SNAKEFILE, "-d", str(tiny_run), "-n", "--cores", "2",
                   "--configfile", str(changed))  # fmt: skip
    jobs = _job_counts(p.stdout)
    assert jobs["predict_shard"] == N_SHARDS
    assert jobs["metrics"] == 1
    assert jobs["summary"] == 1
    assert jobs["comparisons"] == 1
    assert jobs["summary_figure"] == 4
    assert jobs["registrability_figure"] == 1  # the changed method's metrics feed it
    assert jobs["significance_figure"] == 1
    assert jobs["example_pair_figure"] == 1
    for rule in ("simulate_survey", "build_cube", "submaps", "pairs", "train_model",
                 "trajectory_figure"):  # fmt: skip
        assert rule not in jobs
    shards = re.findall(r"predictions/(\w+)/shards/shard~\d+\.parquet", p.stdout)
    assert set(shards) == {"gicp"}


@pytest.mark.slow
def test_forcing_one_method_by_target(tiny_run):
    p = _snakemake("-s", SNAKEFILE, "-d", str(tiny_run), "-n", "--cores", "2",
                   "--configfile", str(tiny_run / "tiny.yaml"), "--forcerun", "predict_shard",
                   "--", "results/tiny-sim/metrics/fpfh.parquet")  # fmt: skip
    jobs = _job_counts(p.stdout)
    assert jobs["predict_shard"] == N_SHARDS
    assert jobs["metrics"] == 1
    assert "summary" not in jobs
    shards = re.findall(r"predictions/(\w+)/shards/shard~\d+\.parquet", p.stdout)
    assert set(shards) == {"fpfh"}


@pytest.mark.slow
def test_slurm_profile_groups_after_the_submaps(tiny_run, tmp_path):
    # the SLURM profile's job groups over the whole DAG below the submaps checkpoint (every
    # prediction shard known), the two-stage method's shards reading its coarse method's
    # gathered predictions: no group may wait on a job that waits on it
    work = tmp_path / "run"
    for stage in ("raw", "cube", "submaps"):
        shutil.copytree(tiny_run / "results" / "tiny-sim" / stage,
                        work / "results" / "tiny-sim" / stage)  # fmt: skip
    env = {**os.environ, "MBESREG_SLURM_ACCOUNT": "a", "MBESREG_SLURM_PARTITION": "p"}
    p = _snakemake("-s", SNAKEFILE, "-d", str(work), "-n", "--workflow-profile",
                   str(ROOT / "profiles" / "slurm"), "--configfile", str(tiny_run / "tiny.yaml"),
                   "--config", "benchmark={device: cpu}", env=env)  # fmt: skip
    out = p.stdout + p.stderr
    cfg = yaml.safe_load((tiny_run / "tiny.yaml").read_text())
    two_stage = [m for m, spec in cfg["methods"].items() if spec["adapter"] == "two_stage"]
    assert two_stage, "tiny.yaml has a two-stage method"
    run_here = [m for m, spec in cfg["methods"].items() if spec["adapter"] != "external"]
    for m in run_here:
        assert f"Group job predict-{m} " in out, m
    assert "depends on itself" not in out
    assert _job_counts(p.stdout)["predict_shard"] == N_SHARDS * len(run_here)


@pytest.mark.slow
def test_snakemake_report(tiny_run):
    report = tiny_run / "report.html"
    _snakemake("-s", SNAKEFILE, "-d", str(tiny_run), "--cores", "1", "--configfile",
               str(tiny_run / "tiny.yaml"), "--report", str(report))  # fmt: skip
    html = report.read_text(errors="replace")
    assert report.stat().st_size > 100_000  # the figures are embedded
    for caption in ("Consistency", "summary", "trajectory"):
        assert caption.lower() in html.lower(), caption


@pytest.mark.slow
def test_external_predictions_join_the_tables(tiny_run, tmp_path):
    # a copy of the finished tiny run, plus a method whose predictions come from CSV files
    # (the ground truth, with pair 0 of level 0.6 moved by 20 m)
    work = tmp_path / "run"
    shutil.copytree(tiny_run, work, symlinks=True)
    cfg = yaml.safe_load((work / "tiny.yaml").read_text())
    levels = [f"{r:.1f}" for r in cfg["pairs"]["overlaps"]]
    (work / "ext" / "test").mkdir(parents=True)
    for r in levels:
        gt = pd.read_parquet(work / "results" / "tiny-sim" / "predictions" / "gt" / "test"
                             / f"overlap~{r}.parquet")  # fmt: skip
        T = np.stack([np.asarray(t, dtype=float) for t in gt["T_ref_src_pred"]])
        if r == "0.6":
            T[0, 3] += 20.0  # t03: the x translation
        cols = {f"t{i}{j}": T[:, 4 * i + j] for i in range(4) for j in range(4)}
        pd.DataFrame({"pair_id": gt["pair_id"], **cols}).to_csv(
            work / "ext" / "test" / f"{r}.csv", index=False
        )
    cfg["methods"]["mine"] = {"adapter": "external", "predictions": "ext/{split}/{overlap}.csv"}
    conf = work / "with-external.yaml"
    conf.write_text(yaml.safe_dump(cfg))
    args = ("-s", SNAKEFILE, "-d", str(work), "--cores", "2", "--configfile", str(conf))
    jobs = _job_counts(_snakemake(*args, "-n").stdout)
    assert jobs["metrics"] == jobs["import_predictions"] == 1
    assert "predict_shard" not in jobs and "gather_predictions" not in jobs
    assert "train_model" not in jobs
    _snakemake(*args)
    res = work / "results" / "tiny-sim"
    pred = pd.read_parquet(res / "predictions" / "mine" / "test" / "overlap~0.6.parquet")
    assert set(pred["adapter"]) == {"external"} and set(pred["method"]) == {"mine"}
    summary = pd.read_csv(res / "tables" / "summary.csv", keep_default_na=False,
                          na_values=[""]).set_index(["method", "overlap"])  # fmt: skip
    n06 = summary.loc[("mine", 0.6), "n_pairs"]
    assert summary.loc[("mine", 0.6), "recall_all"] == pytest.approx((n06 - 1) / n06)
    for r in (0.2, 1.0):
        assert summary.loc[("mine", r), "recall_all"] == 1.0
    assert "mine" in (res / "tables" / "summary.md").read_text()
    # a changed prediction file reruns that method's metrics (its sha256 is a parameter)
    f = work / "ext" / "test" / "1.0.csv"
    df = pd.read_csv(f, dtype={"pair_id": str})
    df.loc[0, "t03"] += 1.0
    df.to_csv(f, index=False)
    jobs = _job_counts(_snakemake(*args, "-n").stdout)
    assert jobs["metrics"] == jobs["import_predictions"] == 1 and "predict_shard" not in jobs


@pytest.mark.slow
def test_the_trained_methods_do_not_decide_the_submaps(tiny_run, tmp_path):
    # without its trained methods the tiny benchmark needs no train or val pairs; the
    # submaps (all of the cube's, whatever the pairs need) stay, and so does every result
    # of the methods that remain
    work = tmp_path / "run"
    shutil.copytree(tiny_run, work, symlinks=True)
    cfg = yaml.safe_load((work / "tiny.yaml").read_text())
    trained = [m for m, spec in cfg["methods"].items() if "train" in spec]
    cfg["methods"] = {m: s for m, s in cfg["methods"].items()
                      if m not in trained and m != "fcgf_gicp"}  # fmt: skip
    conf = work / "untrained.yaml"
    conf.write_text(yaml.safe_dump(cfg))
    p = _snakemake("-s", SNAKEFILE, "-d", str(work), "--cores", "2", "--configfile", str(conf),
                   "-n")  # fmt: skip
    jobs = _job_counts(p.stdout)
    assert trained and "submaps" not in jobs and "pairs" not in jobs, jobs
    assert "predict_shard" not in jobs and "metrics" not in jobs, jobs


@pytest.mark.slow
def test_fine_tuned_method_joins_the_benchmark(tiny_run, tmp_path):
    # a copy of the finished tiny run plus heightnet_ft: the tiny run's HeightNet trained on
    # for one more epoch on the same survey's train split, within a 5-minute budget
    work = tmp_path / "run"
    shutil.copytree(tiny_run, work, symlinks=True)
    res = work / "results" / "tiny-sim"
    start = res / "models" / "heightnet" / "checkpoint.pt"
    cfg = yaml.safe_load((work / "tiny.yaml").read_text())
    cfg["methods"]["heightnet_ft"] = {
        "adapter": "heightnet",
        "train": {"profile": "tiny", "epochs": 1},
        "init_weights": str(start),
        "max_minutes": 5,
    }
    conf = work / "with-ft.yaml"
    conf.write_text(yaml.safe_dump(cfg))
    args = ("-s", SNAKEFILE, "-d", str(work), "--cores", "2", "--configfile", str(conf))
    p = _snakemake(*args, "-n")
    jobs = _job_counts(p.stdout)
    assert jobs["train_model"] == 1 and jobs["metrics"] == 1
    assert re.search(r"rule train_model:\n\s+input: [^\n]*" + re.escape(str(start)), p.stdout)
    _snakemake(*args)
    log = pd.read_csv(res / "models" / "heightnet_ft" / "train_log.csv")
    assert log["epoch"].tolist() == [0, 1]  # epoch 0: the starting weights, validated
    start_log = pd.read_csv(res / "models" / "heightnet" / "train_log.csv")
    assert log["val_ir"][0] == start_log["val_ir"].iloc[-1]
    prov = json.loads((res / "models" / "heightnet_ft" / "provenance.json").read_text())
    assert prov["init_checkpoint"].startswith(f"{start}|sha256:")
    summary = read_summary(res / "tables" / "summary.csv").set_index(["method", "overlap"])
    assert (
        summary.loc[("heightnet_ft", 1.0), "n_pairs"] == summary.loc[("heightnet", 1.0), "n_pairs"]
    )
    # another budget retrains it (a parameter of the training job), nothing else
    cfg["methods"]["heightnet_ft"]["max_minutes"] = 4
    conf.write_text(yaml.safe_dump(cfg))
    jobs = _job_counts(_snakemake(*args, "-n").stdout)
    assert jobs["train_model"] == 1 and jobs["metrics"] == 1


@pytest.mark.slow
def test_example_method_package_joins_the_benchmark(tiny_run, tmp_path):
    # the worked example as a user runs it: pip-install examples/grid-gicp (here into a
    # target folder on PYTHONPATH, so the test environment stays as it was), then add it
    # to the tiny benchmark by its entry point's name with the example's config
    src = tmp_path / "grid-gicp"
    shutil.copytree(ROOT / "examples" / "grid-gicp", src)
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--target", str(site), str(src)],
                   check=True, capture_output=True)  # fmt: skip
    assert (site / "grid_gicp.py").is_file()
    # the site folder first; an existing PYTHONPATH (a checkout's src/) stays behind it
    paths = [str(site), os.environ.get("PYTHONPATH", "")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in paths if p)}
    work = tmp_path / "run"
    shutil.copytree(tiny_run, work, symlinks=True)
    extra = src / "tiny-with-grid-gicp.yaml"
    args = ("-s", SNAKEFILE, "-d", str(work), "--cores", "2", "--configfile",
            str(work / "tiny.yaml"), str(extra))  # fmt: skip
    jobs = _job_counts(_snakemake(*args, "-n", env=env).stdout)
    assert jobs["predict_shard"] == N_SHARDS and jobs["metrics"] == 1
    assert "train_model" not in jobs
    _snakemake(*args, env=env)
    res = work / "results" / "tiny-sim"
    pred = pd.read_parquet(res / "predictions" / "grid_gicp" / "test" / "overlap~1.0.parquet")
    assert set(pred["adapter"]) == {"grid_gicp"} and (pred["runtime_s"] > 0).all()
    summary = read_summary(res / "tables" / "summary.csv").set_index(["method", "overlap"])
    assert summary.loc[("grid_gicp", 1.0), "recall_all"] >= 0.5
    assert summary.loc[("grid_gicp", 1.0), "n_pairs"] == summary.loc[("gicp", 1.0), "n_pairs"]
    assert "grid_gicp" in (res / "tables" / "summary.md").read_text()
    assert _job_counts(_snakemake(*args, "-n", env=env).stdout) == {}
    # editing the installed adapter's source reruns its predictions, and only those
    (site / "grid_gicp.py").write_text((site / "grid_gicp.py").read_text() + "\n# edited\n")
    jobs = _job_counts(_snakemake(*args, "-n", env=env).stdout)
    assert jobs["predict_shard"] == N_SHARDS and "train_model" not in jobs
    # a parameter it does not have fails at parse time, naming method, adapter and key
    bad = tmp_path / "bad.yaml"
    bad.write_text("methods:\n  grid_gicp: {adapter: grid_gicp, params: {yaw_stp_deg: 1.0}}\n")
    p = _snakemake(*args[:-1], str(bad), "-n", env=env, check=False)
    assert p.returncode != 0
    assert "config key methods.grid_gicp.params: adapter 'grid_gicp' has no parameter(s) " \
           "yaw_stp_deg" in p.stdout + p.stderr  # fmt: skip


@pytest.mark.slow
def test_a_hard_killed_run_resumes_to_the_same_tables(tiny_run, tmp_path):
    # kill -9 of snakemake and its jobs while the predictions are being made, then what a
    # user does (README): rerun (the default profile sets rerun-incomplete), after
    # --unlock if the run says the directory is locked; the tables come out as before but
    # for the runtimes
    work = tmp_path / "run"
    shutil.copytree(tiny_run, work, symlinks=True)
    args = [*SNAKEMAKE, "-s", SNAKEFILE, "-d", str(work), "--cores", "2", "--configfile",
            str(work / "tiny.yaml")]  # fmt: skip
    res = work / "results" / "tiny-sim"
    before = read_summary(res / "tables" / "summary.csv")
    for stage in ("predictions", "metrics", "tables"):  # the run has to redo these
        shutil.rmtree(res / stage)
    p = subprocess.Popen(args, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)  # fmt: skip
    log = work / "logs" / "predict_shard" / "tiny-sim"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(log.glob("*/shard~*.log")):
        time.sleep(0.5)
    time.sleep(3.0)
    assert p.poll() is None, "the run ended before it could be killed"
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert not (res / "tables" / "summary.csv").exists()
    resumed = _snakemake(*args[3:], check=False)
    if resumed.returncode != 0:  # the one acceptable failure: the killed run's lock
        assert "--unlock" in resumed.stdout + resumed.stderr, resumed.stdout + resumed.stderr
        _snakemake(*args[3:], "--unlock")
        _snakemake(*args[3:])
    after = read_summary(res / "tables" / "summary.csv")
    keep = [c for c in before.columns if not c.startswith("runtime_s")]
    pd.testing.assert_frame_equal(before[keep], after[keep])
