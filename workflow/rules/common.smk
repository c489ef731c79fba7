# Shared set-up of the workflow: config validation, wildcard constraints and every input
# function. All Python of the workflow lives here; rule files hold rules only.

import json
import math
import re
import sys
from pathlib import Path

import pandas as pd
from snakemake.utils import validate

# the workflow runs from a checkout: import mbesreg from src/ even where it is not installed
sys.path.insert(0, str(Path(workflow.basedir) / "src"))

from mbesreg.config import check_config, learned_methods, method_params, pair_splits
from mbesreg.methods import ADAPTERS, adapter_source_hash
from mbesreg.pairs import index_step

validate(config, schema="../schemas/config.schema.yaml")
check_config(config)

SURVEY = config["survey"]["name"]
METHODS = list(config["methods"])
EVAL_SPLITS = list(config["benchmark"]["splits"])
OVERLAPS = [f"{r:.1f}" for r in config["pairs"]["overlaps"]]
PAIR_LEVELS = {s: [f"{r:.1f}" for r in rs] for s, rs in pair_splits(config).items()}
LEARNED = learned_methods(config)


wildcard_constraints:
    survey=re.escape(SURVEY),
    split="train|val|test",
    overlap=r"0\.[2468]|1\.0",
    figure="|".join(
        ["consistency", "transformation", "correspondence", "example_pair", "trajectory"]
    ),
    method="|".join(re.escape(m) for m in METHODS),
    shard=r"\d+",


def canonical(obj):
    """A params value as canonical JSON (sorted keys): reordering keys in a YAML file does
    not look like a change, so it reruns nothing."""
    return json.dumps(obj, sort_keys=True)


PAIR_PARAMS = canonical({k: v for k, v in config["pairs"].items() if k != "overlaps"})


# --- raw data and cube ---------------------------------------------------------------------
def raw_inputs(wildcards):
    """The simulator's folder, or the user's raw files."""
    if config["survey"]["source"] == "simulator":
        return {"raw": f"results/{wildcards.survey}/raw"}
    from mbesreg.survey_files import resolve_files

    return {"raw": [str(f) for f in resolve_files(config["survey"]).files]}


# --- pairs and predictions -----------------------------------------------------------------
def pairs_of(wildcards):
    base = f"results/{wildcards.survey}/pairs/{wildcards.split}/overlap~{wildcards.overlap}"
    return {"pairs": f"{base}/pairs.parquet", "clouds": f"{base}/clouds.zarr"}


def n_pairs(wildcards):
    """Pairs of a (split, level), from the submaps checkpoint's manifest."""
    manifest = checkpoints.submaps.get(survey=wildcards.survey).output.manifest
    splits = pd.read_parquet(manifest, columns=["split"])["split"]
    return int((splits == wildcards.split).sum()) - index_step(float(wildcards.overlap))


def prediction_shards(wildcards):
    size = config["benchmark"]["shard_size"]
    n = max(math.ceil(n_pairs(wildcards) / size), 1)
    base = (
        f"results/{wildcards.survey}/predictions/{wildcards.method}/{wildcards.split}/"
        f"overlap~{wildcards.overlap}"
    )
    return {"shards": [f"{base}/shard~{k}.parquet" for k in range(n)]}


def model_of(method):
    return f"results/{SURVEY}/models/{method}/checkpoint.pt"


def predict_inputs(wildcards):
    inputs = pairs_of(wildcards)
    if wildcards.method in LEARNED:
        inputs["model"] = model_of(wildcards.method)
    return inputs


def method_spec(wildcards):
    """Adapter, resolved parameters and adapter code hash: a change reruns this method only."""
    spec = config["methods"][wildcards.method]
    return canonical(
        {
            "adapter": spec["adapter"],
            "params": method_params(config, wildcards.method),
            "code": adapter_source_hash(spec["adapter"]),
        }
    )


def gpu_of(wildcards):
    return 1 if wildcards.method in LEARNED and config["benchmark"]["device"] != "cpu" else 0


def metrics_inputs(wildcards):
    inputs = pairs_of(wildcards)
    inputs["predictions"] = (
        f"results/{wildcards.survey}/predictions/{wildcards.method}/{wildcards.split}/"
        f"overlap~{wildcards.overlap}.parquet"
    )
    return inputs


def metric_entries(method):
    """(split, level) metric and prediction files of one method."""
    return [
        {
            "split": s,
            "overlap": r,
            "metrics": f"results/{SURVEY}/metrics/{method}/{s}/overlap~{r}.parquet",
            "predictions": f"results/{SURVEY}/predictions/{method}/{s}/overlap~{r}.parquet",
        }
        for s in EVAL_SPLITS
        for r in OVERLAPS
    ]


def method_metrics_inputs(wildcards):
    entries = metric_entries(wildcards.method)
    return {
        "metrics": [e["metrics"] for e in entries],
        "predictions": [e["predictions"] for e in entries],
    }


def method_metrics_entries(wildcards):
    return metric_entries(wildcards.method)


# --- tables and figures ---------------------------------------------------------------------
def summary_entries(wildcards):
    """(method, split, overlap, metrics, predictions) of every evaluated level."""
    return [
        [m, e["split"], float(e["overlap"]), e["metrics"], e["predictions"]]
        for m in METHODS
        for e in metric_entries(m)
    ]


def summary_inputs(wildcards):
    entries = summary_entries(wildcards)
    return {"metrics": [e[3] for e in entries], "predictions": [e[4] for e in entries]}


EXAMPLE = config["figures"]["example_pair"]


def example_pair_spec(wildcards):
    return canonical(example_pair_methods(wildcards))


def example_pair_methods(wildcards):
    """Method -> adapter, parameters, prediction file and model (learned) of the example."""
    r = f"{EXAMPLE['overlap']:.1f}"
    out = {}
    for m in METHODS:
        spec = config["methods"][m]
        out[m] = {
            "adapter": spec["adapter"],
            "params": method_params(config, m),
            "predictions": f"results/{SURVEY}/predictions/{m}/{EXAMPLE['split']}/overlap~{r}.parquet",
            "model": model_of(m) if m in LEARNED else None,
        }
    return out


def example_pair_inputs(wildcards):
    r = f"{EXAMPLE['overlap']:.1f}"
    base = f"results/{wildcards.survey}/pairs/{EXAMPLE['split']}/overlap~{r}"
    methods = example_pair_methods(wildcards)
    inputs = {
        "pairs": f"{base}/pairs.parquet",
        "clouds": f"{base}/clouds.zarr",
        "predictions": [v["predictions"] for v in methods.values()],
    }
    models = [v["model"] for v in methods.values() if v["model"]]
    if models:
        inputs["models"] = models
    return inputs


FIGURES = ["consistency", "transformation", "correspondence", "example_pair", "trajectory"]


# --- targets ---------------------------------------------------------------------------------
def all_method_metrics(wildcards=None):
    return [f"results/{SURVEY}/metrics/{m}.parquet" for m in METHODS]


def final_outputs():
    return [
        *all_method_metrics(),
        *[f"results/{SURVEY}/tables/summary.{ext}" for ext in ("csv", "md", "tex")],
        *[f"results/{SURVEY}/figures/{f}.{ext}" for f in FIGURES for ext in ("png", "pdf")],
    ]
