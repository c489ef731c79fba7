rule pairs:
    input:
        manifest="results/{survey}/submaps/manifest.parquet",
        store="results/{survey}/submaps/submaps.zarr",
    output:
        pairs="results/{survey}/pairs/{split}/overlap~{overlap}/pairs.parquet",
        clouds=directory("results/{survey}/pairs/{split}/overlap~{overlap}/clouds.zarr"),
    log:
        "logs/pairs/{survey}/{split}/overlap~{overlap}.log",
    benchmark:
        "results/{survey}/benchmarks/pairs/{split}/overlap~{overlap}.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        pairs=PAIR_PARAMS,
    script:
        "../scripts/build_pairs.py"
