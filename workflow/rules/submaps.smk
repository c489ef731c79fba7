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
        # the released patches are read per split; a cube's submaps are all built at once
        # (so adding a trained method, which needs train and val pairs, reruns nothing here)
        splits=sorted(PAIR_LEVELS) if DOTSON else None,
        terrain=terrain_label(config["survey"]) if DOTSON else None,
    script:
        "../scripts/build_submaps.py"
