rule metrics:
    input:
        unpack(metrics_inputs),
    output:
        "results/{survey}/metrics/{method}/{split}/overlap~{overlap}.parquet",
    log:
        "logs/metrics/{survey}/{method}/{split}/overlap~{overlap}.log",
    benchmark:
        "results/{survey}/benchmarks/metrics/{method}/{split}/overlap~{overlap}.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        resolution_m=config["metrics"]["resolution_m"],
        distance_scale=config["metrics"]["distance_scale"],
    script:
        "../scripts/compute_metrics.py"


rule method_metrics:
    input:
        unpack(method_metrics_inputs),
    output:
        "results/{survey}/metrics/{method}.parquet",
    log:
        "logs/method_metrics/{survey}/{method}.log",
    conda:
        "../../envs/mbesreg.yaml"
    params:
        entries=method_metrics_entries,
    script:
        "../scripts/method_metrics.py"
