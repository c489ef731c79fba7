rule predict_shard:
    input:
        unpack(predict_inputs),
    output:
        temp(
            "results/{survey}/predictions/{method}/{split}/overlap~{overlap}/shard~{shard}.parquet"
        ),
    log:
        "logs/predict_shard/{survey}/{method}/{split}/overlap~{overlap}/shard~{shard}.log",
    benchmark:
        "results/{survey}/benchmarks/predict_shard/{method}/{split}/overlap~{overlap}/shard~{shard}.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    threads: 1
    resources:
        gpu=gpu_of,
    params:
        spec=method_spec,
        shard_size=config["benchmark"]["shard_size"],
        pair_timeout_s=config["benchmark"]["pair_timeout_s"],
        device=config["benchmark"]["device"],
    script:
        "../scripts/predict_shard.py"
