rule descriptors:
    input:
        unpack(descriptors_inputs),
    output:
        "results/{survey}/descriptors/{descriptor_set}/shard~{shard}.parquet",
    log:
        "logs/descriptors/{survey}/{descriptor_set}/shard~{shard}.log",
    benchmark:
        "results/{survey}/benchmarks/descriptors/{descriptor_set}/shard~{shard}.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    threads: 1
    resources:
        gpu=descriptors_gpu,
    params:
        spec=descriptors_spec,
        blocks=shard_blocks_of,
        pair_timeout_s=config["benchmark"]["pair_timeout_s"],
        device=config["benchmark"]["device"],
    script:
        "../scripts/compute_descriptors.py"


rule predict_shard:
    input:
        unpack(predict_inputs),
    output:
        temp("results/{survey}/predictions/{method}/shards/shard~{shard}.parquet"),
    log:
        "logs/predict_shard/{survey}/{method}/shard~{shard}.log",
    benchmark:
        "results/{survey}/benchmarks/predict_shard/{method}/shard~{shard}.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    threads: 1
    resources:
        gpu=gpu_of,
    params:
        spec=method_spec,
        blocks=shard_blocks_of,
        pair_timeout_s=config["benchmark"]["pair_timeout_s"],
        device=config["benchmark"]["device"],
    script:
        "../scripts/predict_shard.py"


# A method run here: its shards, gathered into one predictions file per level.
rule gather_predictions:
    input:
        unpack(gather_inputs),
    output:
        predictions=expand(
            "results/{{survey}}/predictions/{{method}}/{split}/overlap~{overlap}.parquet",
            split=EVAL_SPLITS,
            overlap=OVERLAPS,
        ),
    log:
        "logs/gather_predictions/{survey}/{method}.log",
    wildcard_constraints:
        method=one_of(m for m in METHODS if m not in EXTERNAL),
    conda:
        "../../envs/mbesreg.yaml"
    params:
        entries=gather_entries,
    script:
        "../scripts/gather_predictions.py"


# An external method: its prediction files (ours, CSV, or the authors' result files),
# checked and converted into the same predictions files.
rule import_predictions:
    input:
        unpack(import_inputs),
    output:
        predictions=expand(
            "results/{{survey}}/predictions/{{method}}/{split}/overlap~{overlap}.parquet",
            split=EVAL_SPLITS,
            overlap=OVERLAPS,
        ),
    log:
        "logs/import_predictions/{survey}/{method}.log",
    wildcard_constraints:
        method=one_of(EXTERNAL),
    conda:
        "../../envs/mbesreg.yaml"
    params:
        entries=import_entries,
    script:
        "../scripts/import_predictions.py"
