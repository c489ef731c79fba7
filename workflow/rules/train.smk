rule train_model:
    input:
        unpack(train_inputs),
    output:
        model="results/{survey}/models/{method}/checkpoint.pt",
        config="results/{survey}/models/{method}/config.json",
        table="results/{survey}/models/{method}/train_log.csv",
        provenance="results/{survey}/models/{method}/provenance.json",
        plot=report(
            "results/{survey}/models/{method}/train_log.png",
            caption="../report/train_log.rst",
            category="Training",
            labels={"method": "{method}"},
        ),
    log:
        "logs/train_model/{survey}/{method}.log",
    benchmark:
        "results/{survey}/benchmarks/train_model/{method}.tsv"
    wildcard_constraints:
        method="|".join(TRAINED) if TRAINED else "^$",
    conda:
        "../../envs/mbesreg.yaml"
    threads: 1
    resources:
        gpu=gpu_of,
    params:
        spec=train_spec,
        seed=config["training"]["seed"],
        device=config["benchmark"]["device"],
    script:
        "../scripts/train_model.py"


rule import_weights:
    input:
        weights=weights_of,
    output:
        model="results/{survey}/models/{method}/checkpoint.pt",
    log:
        "logs/import_weights/{survey}/{method}.log",
    wildcard_constraints:
        method="|".join(IMPORTED) if IMPORTED else "^$",
    conda:
        "../../envs/mbesreg.yaml"
    params:
        sha256=weights_sha256_of,
        profile=lambda wc: config["methods"][wc.method]["profile"],
    script:
        "../scripts/import_weights.py"
