# mbesreg: the multibeam (MBES) point-cloud registration benchmark as a Snakemake workflow.
#
# Path grammar (one survey per config, {r} = the pair-overlap ratio with one decimal):
#   results/{survey}/raw/                                    simulator's raw ping files
#   results/{survey}/cube/pings.zarr                         the ping cube
#   results/{survey}/submaps/{manifest.parquet,submaps.zarr} voxelised submaps
#   results/{survey}/pairs/{split}/overlap~{r}/{pairs.parquet,clouds.zarr}
#   results/{survey}/models/{method}/checkpoint.pt           trained learned methods
#   results/{survey}/descriptors/{set}/shard~{i}.parquet     a model's descriptors, shared
#   results/{survey}/predictions/{method}/{split}/overlap~{r}.parquet
#   results/{survey}/metrics/{method}/{split}/overlap~{r}.parquet, metrics/{method}.parquet
#   results/{survey}/tables/{summary.{csv,md,tex},comparisons.csv}
#   results/{survey}/figures/{figure}.{png,pdf}
#   results/{survey}/benchmarks/<rule>/...tsv                time and memory of each job
#   logs/<rule>/<wildcards>.log                              every job's log

from snakemake.utils import min_version

min_version("9.0")


# The default config, unless --configfile names another: every file in config/ is complete
# in itself, so a --configfile REPLACES config/config.yaml instead of being merged into it
# (--config key=value still overrides single keys of whichever file is used).
if not workflow.overwrite_configfiles:

    configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/simulate.smk"
include: "workflow/rules/cube.smk"
include: "workflow/rules/submaps.smk"
include: "workflow/rules/pairs.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/predict.smk"
include: "workflow/rules/metrics.smk"
include: "workflow/rules/tables.smk"
include: "workflow/rules/figures.smk"


rule all:
    default_target: True
    input:
        final_outputs(),


# `snakemake models`: train the learned methods only (config/train-cpu.yaml: the model zoo).
rule models:
    input:
        trained_models(),


# `snakemake train_data`: the submaps and validation pairs that training reads.
rule train_data:
    input:
        training_data(),
