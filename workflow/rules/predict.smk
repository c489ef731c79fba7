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
