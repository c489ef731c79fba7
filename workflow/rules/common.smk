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

from mbesreg.config import (
    SCHEMA_PATH,
    apply_length_scale,
    check_config,
    external_methods,
    external_prediction_files,
    learned_methods,
    length_scale,
    method_params,
    pair_splits,
    reused_coarse,
    stage_methods,
)
from mbesreg.descriptors import descriptor_sets
from mbesreg.evaluate import predictions_sha256
from mbesreg.methods import adapter_source_hash
from mbesreg.pairs import count_pairs
from mbesreg.predict import shard_blocks
from mbesreg.survey_files import terrain_label

# the lengths protocol.length_scale derives, where the config does not give them, then the
# schema's defaults
apply_length_scale(config)
validate(config, schema=str(SCHEMA_PATH))  # src/mbesreg/config.schema.yaml
# weights given relative to the repository (the model zoo, models/) also work from another
# working directory (snakemake -d)
for _spec in config["methods"].values():
    _w = _spec.get("weights")
    if _w and not Path(_w).is_absolute() and not Path(_w).exists():
        if (Path(workflow.basedir) / _w).exists():
            _spec["weights"] = str(Path(workflow.basedir) / _w)
check_config(config)

SURVEY = config["survey"]["name"]
METHODS = list(config["methods"])
EVAL_SPLITS = list(config["benchmark"]["splits"])
OVERLAPS = [f"{r:.1f}" for r in config["pairs"]["overlaps"]]
PAIR_LEVELS = {s: [f"{r:.1f}" for r in rs] for s, rs in pair_splits(config).items()}
LEARNED = learned_methods(config)
# learned methods trained here, and those given user weights instead
TRAINED = [m for m in LEARNED if not config["methods"][m]["weights"]]
IMPORTED = [m for m in LEARNED if config["methods"][m]["weights"]]
# methods whose predictions come from files (no prediction jobs)
EXTERNAL = external_methods(config)
# the descriptor sets: methods of one model whose prediction jobs share its descriptors
DESCRIPTOR_SETS = descriptor_sets(config)
DESCRIPTOR_SET_OF = {m: d for d, spec in DESCRIPTOR_SETS.items() for m in spec["methods"]}
# each method's adapter, which gives its family in the figures (mbesreg.figures)
METHOD_ADAPTERS = {m: spec["adapter"] for m, spec in config["methods"].items()}
# the figures of results/{survey}/figures/: those drawn from the summary table alone
# (summary_figure), then the others (a rule each)
SUMMARY_FIGURES = ["consistency", "transformation", "correspondence", "recall"]
FIGURES = [*SUMMARY_FIGURES, "registrability", "significance", "example_pair", "trajectory"]


def one_of(names):
    """A wildcard regex matching exactly these names (none: a regex that never matches)."""
    return "|".join(re.escape(n) for n in names) or "(?!)"


wildcard_constraints:
    survey=re.escape(SURVEY),
    split="train|val|test",
    overlap=r"0\.[2468]|1\.0",
    figure=one_of(FIGURES),
    method="|".join(re.escape(m) for m in METHODS),
    descriptor_set="|".join(re.escape(d) for d in DESCRIPTOR_SETS) or "^$",
    shard=r"\d+",


def canonical(obj):
    """A params value as canonical JSON (sorted keys): reordering keys in a YAML file does
    not look like a change, so it reruns nothing."""
    return json.dumps(obj, sort_keys=True)


PAIR_PARAMS = canonical({k: v for k, v in config["pairs"].items() if k != "overlaps"})


# --- paths: the Snakefile's path grammar, one helper per kind of file -----------------------
def raw_dir(survey):
    return f"results/{survey}/raw"


def cube_path(survey):
    return f"results/{survey}/cube/pings.zarr"


def submaps_manifest(survey):
    return f"results/{survey}/submaps/manifest.parquet"


def submaps_store(survey):
    return f"results/{survey}/submaps/submaps.zarr"


def pairs_dir(survey, split, overlap):
    return f"results/{survey}/pairs/{split}/overlap~{overlap}"


def pairs_file(survey, split, overlap):
    return f"{pairs_dir(survey, split, overlap)}/pairs.parquet"


def clouds_dir(survey, split, overlap):
    return f"{pairs_dir(survey, split, overlap)}/clouds.zarr"


def model_file(survey, method, name="checkpoint.pt"):
    return f"results/{survey}/models/{method}/{name}"


def descriptor_file(survey, descriptor_set, shard):
    return f"results/{survey}/descriptors/{descriptor_set}/shard~{shard}.parquet"


def shard_file(survey, method, shard):
    return f"results/{survey}/predictions/{method}/shards/shard~{shard}.parquet"


def predictions_file(survey, method, split, overlap):
    return f"results/{survey}/predictions/{method}/{split}/overlap~{overlap}.parquet"


def metrics_file(survey, method, split=None, overlap=None):
    """One level's metrics, or (no split) the method's file of every level."""
    if split is None:
        return f"results/{survey}/metrics/{method}.parquet"
    return f"results/{survey}/metrics/{method}/{split}/overlap~{overlap}.parquet"


def table_file(survey, name):
    return f"results/{survey}/tables/{name}"


def figure_file(survey, figure, ext):
    return f"results/{survey}/figures/{figure}.{ext}"


# --- raw data and cube ---------------------------------------------------------------------
DOTSON = config["survey"]["source"] == "dotson"


def submaps_inputs(wildcards):
    """The ping cube, or the released DotsonEast folder (already submaps)."""
    if DOTSON:
        return {"dotson": config["survey"]["dotson_root"]}
    return {"cube": cube_path(wildcards.survey)}


def trajectory_inputs(wildcards):
    """The cube (the vehicle's track), or the submaps' manifest where there is no cube."""
    if DOTSON:
        return {"manifest": submaps_manifest(wildcards.survey)}
    return {"cube": cube_path(wildcards.survey)}


def raw_inputs(wildcards):
    """The simulator's folder, or the user's raw files."""
    if config["survey"]["source"] == "simulator":
        return {"raw": raw_dir(wildcards.survey)}
    from mbesreg.survey_files import resolve_files

    return {"raw": [str(f) for f in resolve_files(config["survey"]).files]}


# --- pairs and predictions -----------------------------------------------------------------
def n_pairs(survey, split, overlap):
    """Pairs of a (split, level), from the submaps checkpoint's manifest."""
    manifest = checkpoints.submaps.get(survey=survey).output.manifest
    return count_pairs(pd.read_parquet(manifest), split, float(overlap))


def eval_levels():
    """The evaluated (split, level) pairs in shard order: splits, then levels."""
    return [(s, r) for s in EVAL_SPLITS for r in OVERLAPS]


def shard_layout(survey):
    """``[[(split, level, start, stop), ...] per shard]``: the evaluated levels' pairs laid
    end to end and cut every ``benchmark.shard_size`` pairs (known once the submaps exist)."""
    levels = eval_levels()
    sizes = [n_pairs(survey, s, r) for s, r in levels]
    size = config["benchmark"]["shard_size"]
    n = max(math.ceil(sum(sizes) / size), 1)
    return [[(*levels[k], a, b) for k, a, b in shard_blocks(sizes, i, size)] for i in range(n)]


def prediction_shards(survey, method, split, overlap):
    """The shard files holding one (method, split, level)'s pairs."""
    return [
        shard_file(survey, method, i)
        for i, blocks in enumerate(shard_layout(survey))
        if any(b[0] == split and b[1] == overlap for b in blocks)
    ]


def shard_blocks_of(wildcards):
    """The (split, level, start, stop) row ranges of one shard."""
    return shard_layout(wildcards.survey)[int(wildcards.shard)]


def shard_pairs(survey, blocks):
    """The pairs tables and clouds one shard reads, in the order of its blocks."""
    return {
        "pairs": [pairs_file(survey, s, r) for s, r, _, _ in blocks],
        "clouds": [clouds_dir(survey, s, r) for s, r, _, _ in blocks],
    }


def model_of(method):
    return model_file(SURVEY, method)


def _pairs_at(survey, split, levels):
    return [pairs_file(survey, split, r) for r in levels], [
        clouds_dir(survey, split, r) for r in levels
    ]


def train_inputs(wildcards):
    """Training and validation pairs (and, for DGR, the FCGF whose features it uses)."""
    vp, vc = _pairs_at(wildcards.survey, "val", PAIR_LEVELS.get("val", []))
    inputs = {"val_pairs": vp, "val_clouds": vc}
    if config["training"]["augment"] == "fresh":
        inputs["train_submaps"] = submaps_manifest(wildcards.survey)
        inputs["train_store"] = submaps_store(wildcards.survey)
    else:
        tp, tc = _pairs_at(wildcards.survey, "train", PAIR_LEVELS.get("train", []))
        inputs.update({"train_pairs": tp, "train_clouds": tc})
    spec = config["methods"][wildcards.method]
    if spec["adapter"] == "dgr":
        inputs["fcgf"] = model_of(spec["features_from"])
    if spec.get("init_weights"):  # fine-tuning: the starting checkpoint
        inputs["init"] = spec["init_weights"]
    return inputs


def train_spec(wildcards):
    spec = config["methods"][wildcards.method]
    data = {"augment": config["training"]["augment"]}
    if data["augment"] == "fresh":
        data["levels"] = [float(r) for r in PAIR_LEVELS.get("train", [])]
        data["pairs"] = json.loads(PAIR_PARAMS)
    out = {"adapter": spec["adapter"], "train": spec["train"], "data": data}
    for key in ("init_weights_sha256", "max_minutes"):
        if spec.get(key) is not None:
            out[key] = spec[key]
    if length_scale(config) != 1.0:  # the training pairs are divided by it
        out["length_scale"] = length_scale(config)
    return canonical(out)


def weights_of(wildcards):
    return config["methods"][wildcards.method]["weights"]


def weights_sha256_of(wildcards):
    return config["methods"][wildcards.method]["weights_sha256"]


def predict_inputs(wildcards):
    """The pairs folders one shard reads (in the order of its blocks), and the model."""
    blocks = shard_blocks_of(wildcards)
    inputs = shard_pairs(wildcards.survey, blocks)
    if wildcards.method in LEARNED:
        inputs["model"] = model_of(wildcards.method)
    stage_models = [model_of(m) for m in stage_methods(config, wildcards.method) if m in LEARNED]
    if stage_models:  # a two_stage method's learned stages (their paths are in its params)
        inputs["stage_models"] = stage_models
    coarse = reused_coarse(config, wildcards.method)
    if coarse:  # a two_stage method reads its coarse method's own predictions
        inputs["coarse_predictions"] = [
            predictions_file(wildcards.survey, coarse, s, r) for s, r, _, _ in blocks
        ]
    if wildcards.method in DESCRIPTOR_SET_OF:  # its model's descriptors of these pairs
        inputs["descriptors"] = descriptor_file(
            wildcards.survey, DESCRIPTOR_SET_OF[wildcards.method], wildcards.shard
        )
    return inputs


def descriptors_inputs(wildcards):
    """The pairs folders of one shard (as its prediction jobs read them) and the
    checkpoint of the descriptor set's model."""
    spec = DESCRIPTOR_SETS[wildcards.descriptor_set]
    inputs = shard_pairs(wildcards.survey, shard_blocks_of(wildcards))
    inputs["model"] = model_of(spec["model_method"])
    return inputs


def descriptors_spec(wildcards):
    """Adapter, descriptor parameters and adapter code hash of a descriptor set (its
    model is an input)."""
    spec = DESCRIPTOR_SETS[wildcards.descriptor_set]
    out = {
        "adapter": spec["adapter"],
        "params": spec["params"],
        "code": adapter_source_hash(spec["adapter"]),
    }
    if length_scale(config) != 1.0:  # the model sees the clouds divided by it
        out["length_scale"] = length_scale(config)
    return canonical(out)


def descriptors_gpu(wildcards):
    return 0 if config["benchmark"]["device"] == "cpu" else 1


def method_spec(wildcards):
    """Adapter, resolved parameters and adapter code hash: a change reruns this method only."""
    spec = config["methods"][wildcards.method]
    params = method_params(config, wildcards.method)
    out = {
        "adapter": spec["adapter"],
        "params": params,
        "code": adapter_source_hash(spec["adapter"]),
    }
    if spec["adapter"] == "two_stage":  # the stages' adapter code too
        out["stages"] = [adapter_source_hash(params[s]["adapter"]) for s in ("coarse", "fine")]
    if wildcards.method in LEARNED and length_scale(config) != 1.0:
        out["length_scale"] = length_scale(config)  # the model sees the clouds divided by it
    return canonical(out)


def gpu_of(wildcards):
    stored = reused_coarse(config, wildcards.method)  # read from its predictions, not run
    learned = wildcards.method in LEARNED or any(
        m in LEARNED and m != stored for m in stage_methods(config, wildcards.method)
    )
    return 1 if learned and config["benchmark"]["device"] != "cpu" else 0


def metric_entries(method, survey=None):
    """Every evaluated (split, level) of one method: its pairs, predictions and metrics."""
    survey = survey or SURVEY
    out = []
    for s in EVAL_SPLITS:
        for r in OVERLAPS:
            out.append(
                {
                    "split": s,
                    "overlap": r,
                    "pairs": pairs_file(survey, s, r),
                    "clouds": clouds_dir(survey, s, r),
                    "predictions": predictions_file(survey, method, s, r),
                    "metrics": metrics_file(survey, method, s, r),
                }
            )
    return out


def prediction_entries(wildcards):
    """Each evaluated level's entry with where its predictions come from: the prediction
    ``shards`` of a method run here, or an external method's ``external`` file (and, for
    the authors' format, the submaps ``manifest``)."""
    entries = metric_entries(wildcards.method, wildcards.survey)
    if wildcards.method not in EXTERNAL:
        for e in entries:
            e["shards"] = prediction_shards(wildcards.survey, wildcards.method, e["split"],
                                            e["overlap"])  # fmt: skip
        return entries
    files = external_prediction_files(config, wildcards.method)
    fmt = config["methods"][wildcards.method].get("format", "auto")
    for e in entries:
        e["external"] = files[(e["split"], e["overlap"])]
        e["external_format"] = fmt
        if fmt == "authors":
            e["manifest"] = submaps_manifest(wildcards.survey)
    return entries


def gather_inputs(wildcards):
    entries = prediction_entries(wildcards)
    return {
        "pairs": [e["pairs"] for e in entries],
        "shards": [s for e in entries for s in e["shards"]],
    }


def gather_entries(wildcards):
    return canonical(prediction_entries(wildcards))


def import_inputs(wildcards):
    entries = prediction_entries(wildcards)
    return {
        "pairs": [e["pairs"] for e in entries],
        "external": [e["external"] for e in entries],
        "manifest": sorted({e["manifest"] for e in entries if e.get("manifest")}),
    }


def import_entries(wildcards):
    """The import job's parameters: its entries with the sha256 of each prediction file
    (a changed file reruns the job)."""
    entries = prediction_entries(wildcards)
    for e in entries:
        e["external_sha256"] = predictions_sha256(e["external"])
    return canonical(entries)


def metrics_inputs(wildcards):
    entries = metric_entries(wildcards.method, wildcards.survey)
    return {
        "pairs": [e["pairs"] for e in entries],
        "clouds": [e["clouds"] for e in entries],
        "predictions": [e["predictions"] for e in entries],
    }


def metrics_entries(wildcards):
    return canonical(metric_entries(wildcards.method, wildcards.survey))


# --- tables and figures ---------------------------------------------------------------------
# source submaps per bootstrap block of the summary's intervals: submaps that far apart share
# no ping (mbesreg.metrics.intervals)
BLOCK_SUBMAPS = math.ceil(config["submaps"]["pings_per_submap"] / config["submaps"]["ping_step"])


def summary_entries(wildcards):
    """(method, split, overlap, metrics, predictions, pairs) of every evaluated level."""
    return [
        [m, e["split"], float(e["overlap"]), e["metrics"], e["predictions"], e["pairs"]]
        for m in METHODS
        for e in metric_entries(m)
    ]


def summary_inputs(wildcards):
    entries = summary_entries(wildcards)
    return {
        "metrics": [e[3] for e in entries],
        "predictions": [e[4] for e in entries],
        "pairs": list(dict.fromkeys(e[5] for e in entries)),
    }


def comparisons_inputs(wildcards):
    entries = summary_entries(wildcards)
    return {
        "metrics": [e[3] for e in entries],
        "pairs": list(dict.fromkeys(e[5] for e in entries)),
    }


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
            "predictions": predictions_file(SURVEY, m, EXAMPLE["split"], r),
            "model": model_of(m) if m in LEARNED else None,
        }
    return out


def example_pair_inputs(wildcards):
    r = f"{EXAMPLE['overlap']:.1f}"
    methods = example_pair_methods(wildcards)
    inputs = {
        "pairs": pairs_file(wildcards.survey, EXAMPLE["split"], r),
        "clouds": clouds_dir(wildcards.survey, EXAMPLE["split"], r),
        "predictions": [v["predictions"] for v in methods.values()],
    }
    models = [v["model"] for v in methods.values() if v["model"]]
    if models:
        inputs["models"] = models
    return inputs


def registrability_inputs(wildcards):
    """Every method's per-pair metrics and the pairs files of the figure's split."""
    return {
        "metrics": [metrics_file(wildcards.survey, m) for m in METHODS],
        "pairs": _pairs_at(wildcards.survey, EVAL_SPLITS[-1], OVERLAPS)[0],
    }


# --- targets ---------------------------------------------------------------------------------
def all_method_metrics(wildcards=None):
    """The one-file-per-method metrics (every level of the method)."""
    return [metrics_file(SURVEY, m) for m in METHODS]


def final_outputs():
    return [
        *all_method_metrics(),
        *[table_file(SURVEY, f"summary.{ext}") for ext in ("csv", "md", "tex")],
        table_file(SURVEY, "comparisons.csv"),
        *[figure_file(SURVEY, f, ext) for f in FIGURES for ext in ("png", "pdf")],
    ]


def trained_models():
    """The checkpoints (and their provenance) of the learned methods trained here."""
    return [
        model_file(SURVEY, m, name)
        for m in TRAINED
        for name in ("checkpoint.pt", "provenance.json")
    ]


def training_data():
    """What training reads: the submaps and the validation pairs (and the train split's
    pair files when training.augment is fixed)."""
    out = [submaps_manifest(SURVEY)]
    splits = ["val"] if config["training"]["augment"] == "fresh" else ["train", "val"]
    for s in splits:
        for files in _pairs_at(SURVEY, s, PAIR_LEVELS.get(s, [])):
            out += files
    return out
