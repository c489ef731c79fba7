checkpoint submaps:
    input:
        unpack(submaps_inputs),
    output:
        manifest="results/{survey}/submaps/manifest.parquet",
        store=directory("results/{survey}/submaps/submaps.zarr"),
    log:
        "logs/submaps/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/submaps.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        submaps=canonical(config["submaps"]),
        splits=sorted(PAIR_LEVELS),
        terrain=terrain_label(config["survey"]) if DOTSON else None,
    script:
        "../scripts/build_submaps.py"
