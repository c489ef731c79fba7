rule build_cube:
    input:
        unpack(raw_inputs),
    output:
        cube=directory("results/{survey}/cube/pings.zarr"),
    log:
        "logs/build_cube/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/build_cube.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        survey=canonical(config["survey"]),
    script:
        "../scripts/build_cube.py"
