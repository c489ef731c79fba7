rule simulate_survey:
    output:
        raw=directory("results/{survey}/raw"),
    log:
        "logs/simulate_survey/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/simulate_survey.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        simulator=canonical(config["simulator"]),
    script:
        "../scripts/simulate_survey.py"
