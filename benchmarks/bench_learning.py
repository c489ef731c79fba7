"""Learning curves of the learned methods on 2 CPU cores, and the trained models' test scores.

Each *variant* (a method and its training parameters) trains from scratch on the training
survey's train split (pairs drawn afresh every epoch from the submaps, or the fixed pair
files) with one torch thread; two variants run at a time, one per core. After every epoch
the trainer logs the validation inlier ratio (IR, mutual-NN feature matches within 2 m) and
feature match recall (FMR, IR > 5 %) of the val split (DGR also its validation registration
success and inlier precision); the curves are drawn against the wall-clock training time in
``docs/figures/learning_curves.png`` (one panel per method, FPFH's IR on the same val pairs
as a reference line). At the end each trained model registers the default survey's test
pairs (``results/dotson-sim``, every level) through the benchmark's own runner and metrics:
test IR, FMR and recall per level, printed as a markdown table (the README's), with the
learned methods' targets as one line each (FPFH's and GICP's figures from the default run's
metrics).

    python benchmarks/bench_learning.py                       # the recipes (cpu profiles)
    python benchmarks/bench_learning.py --variant 'fcgf-1m:fcgf:{"voxel_size_m": 1.0}' ...
    python benchmarks/bench_learning.py --from-results results/train-cpu/models  # no training
    python benchmarks/bench_learning.py --generalisation   # the zoo on two unseen surveys
    python benchmarks/bench_learning.py --targets          # the targets, from `make benchmark`

Needs the training survey (``snakemake --cores 2 --configfile config/train-cpu.yaml
train_data``) and the default run's test pairs and metrics (``make benchmark``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "results" / "train-cpu"
TEST = ROOT / "results" / "dotson-sim"
OUT = ROOT / "results" / "bench_learning"
FIGURE = ROOT / "docs" / "figures" / "learning_curves.png"
LEVELS = ("0.2", "0.4", "0.6", "0.8", "1.0")
TRAIN_LEVELS = (0.4, 0.6, 0.8, 1.0)
#: The recipes: the ``cpu`` profiles, trained for the epochs the profile gives.
RECIPES = (
    "fcgf-cpu:fcgf:{}",
    "dgr-cpu:dgr:{}",
    "predator-cpu:predator:{}",
    "bathynn-cpu:bathynn:{}",
)


def parse_variant(text: str) -> dict:
    """``name:method:json-params`` -> ``{name, method, params}`` (profile ``cpu`` unless
    given; ``augment`` = ``fresh``/``fixed``, ``fcgf`` = the FCGF variant a DGR uses, and an
    FCGF width (``channels``, ``tr_channels``: a profile of its own, based on ``cpu``) are
    taken out of the params)."""
    name, method, params = text.split(":", 2)
    params = {"profile": "cpu", **json.loads(params or "{}")}
    augment = params.pop("augment", "fresh")
    fcgf = params.pop("fcgf", "fcgf-cpu")
    arch = {k: params.pop(k) for k in ("channels", "tr_channels") if k in params}
    return {"name": name, "method": method, "params": params, "augment": augment, "fcgf": fcgf,
            "arch": arch}  # fmt: skip


def _val_sources():
    base = TRAIN / "pairs" / "val"
    return [
        (
            str(base / f"overlap~{r:.1f}" / "pairs.parquet"),
            str(base / f"overlap~{r:.1f}" / "clouds.zarr"),
        )
        for r in TRAIN_LEVELS
    ]


def train_one(v: dict, time_limit_s: float | None) -> dict:
    """Train one variant in this process (one torch thread); returns its summary."""
    import torch

    from mbesreg.learned.data import SubmapPairs
    from mbesreg.learned.train import train
    from mbesreg.pairs import pair_config

    torch.set_num_threads(1)
    if v.get("arch"):
        from mbesreg.learned import fcgf as fcgf_mod
        from mbesreg.learned.train import TRAIN_DEFAULTS

        base = v["params"].get("profile", "cpu")
        fcgf_mod.FCGF_PROFILES[v["name"]] = {**fcgf_mod.FCGF_PROFILES[base], **v["arch"]}
        TRAIN_DEFAULTS["fcgf"][v["name"]] = TRAIN_DEFAULTS["fcgf"][base]
        v["params"]["profile"] = v["name"]
    if v["augment"] == "fresh":
        train_src = [SubmapPairs(TRAIN / "submaps", "train", TRAIN_LEVELS, pair_config({}))]
    else:
        base = TRAIN / "pairs" / "train"
        train_src = [
            (
                str(base / f"overlap~{r:.1f}" / "pairs.parquet"),
                str(base / f"overlap~{r:.1f}" / "clouds.zarr"),
            )
            for r in TRAIN_LEVELS
        ]
    fcgf = OUT / v["fcgf"] / "checkpoint.pt" if v["method"] == "dgr" else None
    s = train(v["method"], train_src, _val_sources(), OUT / v["name"], v["params"],
              device="cpu", seed=0, fcgf_checkpoint=fcgf, progress=False, threads=1,
              time_limit_s=time_limit_s)  # fmt: skip
    return {"name": v["name"], "seconds": s["seconds"], "epochs": len(s["log"])}


def score_pairs(
    name: str,
    adapter: str,
    checkpoint: Path | None,
    *,
    params: dict | None = None,
    pairs_of=None,
    out: Path | None = None,
) -> pd.DataFrame:
    """One method on test pairs of every level, through the benchmark's runner and metrics:
    per-pair metrics. ``pairs_of(level)`` gives ``(pairs.parquet, clouds.zarr)``; by default
    the default survey's test pairs."""
    os.environ["TQDM_DISABLE"] = "1"
    from mbesreg.pipeline import compute_metrics
    from mbesreg.predict import run_shard

    def default_pairs(r):
        base = TEST / "pairs" / "test" / f"overlap~{r}"
        return base / "pairs.parquet", base / "clouds.zarr"

    pairs_of = pairs_of or default_pairs
    out = out or OUT / name / "test"
    out.mkdir(parents=True, exist_ok=True)
    frames = []
    for r in LEVELS:
        pairs, clouds = pairs_of(r)
        n = len(pd.read_parquet(pairs, columns=["pair_id"]))
        pred, metrics = out / f"pred-{r}.parquet", out / f"metrics-{r}.parquet"
        run_shard(pairs, clouds, pred, method=name, adapter=adapter, params=params or {},
                  shard=0, shard_size=n, threads=1, model_path=checkpoint, device="cpu",
                  progress=False)  # fmt: skip
        m = compute_metrics(pairs, clouds, pred, metrics)
        m.insert(0, "overlap", float(r))
        frames.append(m)
    return pd.concat(frames, ignore_index=True)


#: Methods scored on the generalisation surveys: name -> (adapter, params, zoo file or None).
GENERALISATION_METHODS = {
    "fcgf": ("fcgf", {}, "fcgf-cpu.pt"),
    "fcgf_4dof": ("fcgf", {"ransac_method": "4dof"}, "fcgf-cpu.pt"),
    "dgr": ("dgr", {}, "dgr-cpu.pt"),
    "predator": ("predator", {}, "predator-cpu.pt"),
    "bathynn": ("bathynn", {}, "bathynn-cpu.pt"),
    "fpfh": ("fpfh", {}, None),
    "fpfh_4dof": ("fpfh_4dof", {}, None),
    "gicp_small": ("gicp_small", {}, None),
}


def generalisation_surveys() -> dict[str, dict]:
    """Test blocks the zoo never saw: the default survey with another seed, and the real
    terrain option (the shared NAVO BAG, a flat 52 m deep bay: 40 m altitude, 140 m swath)."""
    import yaml

    from mbesreg.config import validate_schema

    cfg = validate_schema(yaml.safe_load((ROOT / "config" / "config.yaml").read_text()))
    sim = dict(cfg["simulator"])
    test = sim["blocks"]["test"]
    out = {"seed 1": {**sim, "seed": 1, "blocks": {"test": test}}}
    bag = ROOT.parent / "shared" / "real-mbes" / "NAVO_JD211_2m_UTM.bag"
    if bag.is_file():
        from mbesreg.simulate.terrain import load_bag

        t = load_bag(bag)
        ii, jj = np.nonzero(np.isfinite(t.Z))
        x0, y0 = float(np.median(ii)) * t.resolution_m, float(np.median(jj)) * t.resolution_m
        out["bag terrain"] = {
            **sim, "terrain": "bag", "bag_path": str(bag), "vehicle": {"altitude_m": 40.0},
            "blocks": {"test": {**test, "origin_m": [x0 - 150.0, y0], "line_length_m": 300.0}},
        }  # fmt: skip
    else:
        print(f"skipping the bag-terrain survey: {bag} not found")
    return out


def generalisation(zoo: Path) -> pd.DataFrame:
    """Recall, IR and FMR of the zoo models and the classical references on each survey."""
    from _common import _survey_to_pairs

    rows = []
    for label, sim in generalisation_surveys().items():
        d = OUT / "generalisation" / label.replace(" ", "-")
        d.mkdir(parents=True, exist_ok=True)
        if not all((d / f"pairs-{r}.parquet").is_file() for r in LEVELS):
            _survey_to_pairs(d, sim, {}, LEVELS)

        def pairs_of(r, d=d):
            return d / f"pairs-{r}.parquet", d / f"clouds-{r}.zarr"

        for name, (adapter, params, file) in GENERALISATION_METHODS.items():
            ckpt = zoo / file if file else None
            df = score_pairs(name, adapter, ckpt, params=params, pairs_of=pairs_of,
                             out=d / name)  # fmt: skip
            t = summarize({name: df})
            t.insert(0, "survey", label)
            rows.append(t)
    return pd.concat(rows, ignore_index=True)


def fpfh_val_ir() -> float:
    """FPFH's mean IR on the val pairs of the training survey (the curves' reference)."""
    from mbesreg.methods import get_adapter, resolve_params
    from mbesreg.metrics.features import mutual_nearest_neighbours
    from mbesreg.pairs import open_pairs

    fpfh, params = get_adapter("fpfh"), resolve_params("fpfh", {})
    irs = []
    for pairs, clouds in _val_sources():
        d = open_pairs(pairs, clouds)
        for j in range(len(d)):
            src, ref = np.asarray(d.src[j], float), np.asarray(d.ref[j], float)
            fs, fr = fpfh.features(src, params), fpfh.features(ref, params)
            i, k = mutual_nearest_neighbours(fs, fr)
            T = d.T_ref_src_gt(j)
            dist = np.linalg.norm(src[i] @ T[:3, :3].T + T[:3, 3] - ref[k], axis=1)
            irs.append(float(np.mean(dist < 2.0)) if len(dist) else 0.0)
    return float(np.mean(irs))


def read_log(path: Path) -> list[dict]:
    with open(path) as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def plot(curves: dict[str, list[dict]], fpfh_ir: float) -> None:
    """``learning_curves.png``: a column per method, against the training time: the val IR
    of its feature matches (log; FPFH's as a line) above and the val FMR below; for DGR its
    val inlier precision and the putative (k = 1) inlier ratio above, its val registration
    success below."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    methods = sorted({n.split("-")[0] for n in curves})
    fig = Figure(figsize=(5.0 * len(methods), 6.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(methods), squeeze=False, sharex="col")
    for col, m in enumerate(methods):
        top, bottom = axes[0][col], axes[1][col]
        for name, rows in curves.items():
            if name.split("-")[0] != m:
                continue
            t = np.cumsum([r["seconds"] for r in rows]) / 60.0
            if "val_inlier_precision" in rows[0]:  # DGR: its inlier network, not FCGF's IR
                (line,) = top.plot(t, [100 * r["val_inlier_precision"] for r in rows],
                                   marker="o", ms=3, label=f"{name} inlier precision")  # fmt: skip
                top.plot(t, [100 * r["val_putative_inlier_ratio"] for r in rows], ls="--",
                         color=line.get_color(), label=f"{name} putative inlier ratio")  # fmt: skip
            else:
                (line,) = top.plot(t, [100 * r["val_ir"] for r in rows], marker="o", ms=3,
                                   label=name)  # fmt: skip
            bottom.plot(t, [100 * r["val_fmr"] for r in rows], marker="o", ms=3,
                        color=line.get_color(), label=f"{name} FMR")  # fmt: skip
            if "val_succ_rate" in rows[0]:
                bottom.plot(t, [100 * r["val_succ_rate"] for r in rows], ls=":", marker="^",
                            ms=3, color=line.get_color(), label=f"{name} success")  # fmt: skip
        if m != "dgr":
            top.axhline(100 * fpfh_ir, color="k", lw=1, ls="--", label="FPFH")
            top.set_ylabel("val inlier ratio at 2 m (%)")
        else:
            top.set_ylabel("val correspondences (%)")
        top.set_yscale("log")
        top.set_title(m.upper())
        top.legend(fontsize="x-small", loc="lower right")
        bottom.set_ylim(-3, 103)
        bottom.set_ylabel("val FMR / success (%)")
        bottom.set_xlabel("training time, one thread (min)")
        bottom.legend(fontsize="x-small", loc="upper left")
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=100, metadata={"Software": None})


def summarize(scores: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Mean IR (%), FMR (%) and recall (%) per (method, level) of per-pair metrics."""
    rows = []
    for name, df in scores.items():
        for r, g in df.groupby("overlap"):
            rows.append({"method": name, "effective_overlap": round(0.5 * r, 2),
                         "ir_pct": 100 * g["ir"].mean(), "fmr_pct": 100 * g["fmr"].mean(),
                         "recall_pct": 100 * g["recalled"].mean(), "n": len(g)})  # fmt: skip
    return pd.DataFrame(rows)


#: The default config's learned methods (the zoo's models) in the default run's metrics.
ZOO_METHODS = (
    "fcgf",
    "fcgf_4dof",
    "dgr",
    "predator",
    "predator_4dof",
    "bathynn",
    "bathynn_4dof",
)
#: The default config's classical methods (the references of :func:`above_every_classical`).
CLASSICAL_METHODS = ("icp_p2p", "icp_p2plane", "gicp", "gicp_small", "fpfh", "fpfh_4dof")


def reference_scores(methods=("fpfh", "gicp")) -> pd.DataFrame:
    """Per-level scores of ``methods`` from the default run's metrics (FPFH and GICP: the
    targets' references)."""
    frames = {}
    for m in methods:
        f = TEST / "metrics" / f"{m}.parquet"
        if f.is_file():
            df = pd.read_parquet(f)
            frames[m] = df[df["split"] == "test"]
    return summarize(frames)


def targets(table: pd.DataFrame, ref: pd.DataFrame, classical: pd.DataFrame | None = None):
    """The learned methods' targets, measured on the default test pairs (``classical``:
    every classical method's scores, for the :func:`above_every_classical` line; none: no
    such line)."""
    out = []

    if ref.empty:
        raise SystemExit(f"no FPFH / GICP metrics in {TEST}/metrics: run `make benchmark` first")

    def val(df, m, eo, col):
        g = df[(df["method"] == m) & (df["effective_overlap"] == eo)]
        return float(g[col].iloc[0]) if len(g) else float("nan")

    fpfh_ir = val(ref, "fpfh", 0.5, "ir_pct")
    for m in sorted(table["method"].unique()):
        ir, fmr = val(table, m, 0.5, "ir_pct"), val(table, m, 0.5, "fmr_pct")
        ratio = ir / fpfh_ir if fpfh_ir > 0 else float("nan")
        out.append({"target": f"{m} IR at 50 % vs FPFH", "value": ratio, "unit": "x",
                    "goal": ">= 10x", "ok": ratio >= 10,
                    "detail": f"IR {ir:.2f} % vs FPFH {fpfh_ir:.2f} %"})  # fmt: skip
        out.append({"target": f"{m} FMR at 50 %", "value": fmr, "unit": "%", "goal": ">= 50 %",
                    "ok": fmr >= 50, "detail": "IR > 5 % at 2 m"})  # fmt: skip
    for eo in (0.3, 0.4, 0.5):
        best = max(val(table, m, eo, "recall_pct") for m in table["method"].unique())
        g = val(ref, "gicp", eo, "recall_pct")
        out.append({"target": f"best learned recall at {int(eo * 100)} % vs GICP", "value": best,
                    "unit": "%", "goal": f">= GICP's {g:.1f} %", "ok": best >= g,
                    "detail": "recall over all test pairs of the level"})  # fmt: skip
    if classical is not None and not classical.empty:
        out.append(above_every_classical(table, classical))
    return out


def above_every_classical(table: pd.DataFrame, classical: pd.DataFrame) -> dict:
    """A learned method whose recall is above every classical method's at every level
    (level counts where the best classical method already recalls 100 %): the learned
    method with the largest smallest margin, and that margin (points)."""
    levels = sorted(classical["effective_overlap"].unique())
    best = classical.groupby("effective_overlap")["recall_pct"].max()
    margins = {}
    for m, g in table.groupby("method"):
        r = g.set_index("effective_overlap")["recall_pct"]
        margins[m] = [
            (float(r.get(eo, float("nan"))) - float(best[eo]), float(best[eo])) for eo in levels
        ]

    def ok(ms):
        return all(d > 0 or (d == 0 and b >= 100.0) for d, b in ms)

    name = max(margins, key=lambda m: (ok(margins[m]), min(d for d, _ in margins[m])))
    ms = margins[name]
    detail = ", ".join(
        f"{int(eo * 100)} %: {d:+.1f}" for eo, (d, _) in zip(levels, ms, strict=True)
    )
    return {
        "target": "a learned method above every classical one at every level",
        "value": min(d for d, _ in ms),
        "unit": "points",
        "goal": "> 0 (or level at 100 %)",
        "ok": ok(ms),
        "detail": f"{name} minus the best classical recall: {detail}",
    }


def _run_variants(variants: list[dict], time_limit_s: float | None, parallel: int) -> None:
    """Each variant in its own interpreter (one thread each); DGRs last."""

    def one(v):
        cmd = [sys.executable, __file__, "--train-one", json.dumps(v)]
        if time_limit_s is not None:
            cmd += ["--time-limit-s", str(time_limit_s)]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        t0 = time.perf_counter()
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if p.returncode != 0:
            raise RuntimeError(f"variant {v['name']} failed:\n{p.stderr[-2000:]}")
        print(f"trained {v['name']} in {time.perf_counter() - t0:.0f} s", flush=True)

    # DGR learns on a trained FCGF's features: the others first
    for stage in (False, True):
        batch = [v for v in variants if (v["method"] == "dgr") == stage]
        with ThreadPoolExecutor(max_workers=parallel) as ex:
            list(ex.map(one, batch))


def main(argv=None) -> int:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _common import print_targets

    from mbesreg.tables import pivot_markdown

    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--variant", action="append", help="name:method:json (default: recipes)")
    ap.add_argument("--time-limit-s", type=float, default=None, help="per variant")
    ap.add_argument("--parallel", type=int, default=2, help="variants at a time (1 thread each)")
    ap.add_argument("--from-results", type=Path, help="score these trained models, no training")
    ap.add_argument("--no-test", action="store_true", help="curves only")
    ap.add_argument("--generalisation", action="store_true",
                    help="only: the zoo on two unseen surveys")  # fmt: skip
    ap.add_argument("--targets", action="store_true",
                    help="only: the targets on the default run")  # fmt: skip
    ap.add_argument("--train-one", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.train_one:
        print(json.dumps(train_one(json.loads(args.train_one), args.time_limit_s)))
        return 0
    if args.targets:
        # the zoo's models as the default benchmark ran them (`make benchmark`)
        table = reference_scores(ZOO_METHODS)
        if table.empty:
            raise SystemExit(f"no learned-method metrics in {TEST}/metrics: run `make benchmark`")
        classical = reference_scores(CLASSICAL_METHODS)
        return print_targets(targets(table, reference_scores(), classical))
    if args.generalisation:
        table = generalisation(ROOT / "models")
        for label, g in table.groupby("survey", sort=False):
            for col, title in (("recall_pct", "recall (%)"), ("ir_pct", "IR (%)")):
                print(f"\n{label}: test {title}")
                print(pivot_markdown(g, col, fmt="{:.1f}"))
        return 0
    if not (TRAIN / "submaps" / "manifest.parquet").is_file():
        raise SystemExit(f"no training survey at {TRAIN}: run snakemake --cores 2 "
                         "--configfile config/train-cpu.yaml train_data")  # fmt: skip
    variants = [parse_variant(t) for t in (args.variant or RECIPES)]
    src = args.from_results or OUT
    if not args.from_results:
        _run_variants(variants, args.time_limit_s, args.parallel)
    curves = {v["name"]: read_log(src / v["name"] / "train_log.csv") for v in variants}
    fpfh_ir = fpfh_val_ir()
    plot(curves, fpfh_ir)
    print(f"FPFH val IR {100 * fpfh_ir:.3f} %; figure {FIGURE.relative_to(ROOT)}")
    for name, rows in curves.items():
        t = sum(r["seconds"] for r in rows)
        keys = ("val_succ_rate", "val_inlier_precision") if "val_succ_rate" in rows[0] else (
            "val_fmr", "val_ir")  # fmt: skip
        best = max(rows, key=lambda r: tuple(r[k] for k in keys))  # the trainer's selection
        print(f"{name}: {len(rows)} epochs, {t / 60:.1f} min; best val IR "
              f"{100 * best['val_ir']:.2f} % FMR {100 * best['val_fmr']:.0f} % "
              f"(epoch {int(best['epoch'])})")  # fmt: skip
    if args.no_test:
        return 0
    scores = {v["name"]: score_pairs(v["name"], v["method"], src / v["name"] / "checkpoint.pt")
              for v in variants}  # fmt: skip
    table = summarize(scores)
    ref = reference_scores()
    both = pd.concat([table, ref], ignore_index=True)
    for col, title in (("ir_pct", "IR (%)"), ("fmr_pct", "FMR (%)"), ("recall_pct", "recall (%)")):
        print(f"\ntest {title}, mean over the pairs of each effective overlap:")
        print(pivot_markdown(both, col, fmt="{:.2f}"))
    return print_targets(targets(table, ref))


if __name__ == "__main__":
    sys.exit(main())
