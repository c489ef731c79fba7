rule summary:
    input:
        unpack(summary_inputs),
    output:
        csv=report(
            "results/{survey}/tables/summary.csv",
            caption="../report/summary.rst",
            category="Tables",
            labels={"table": "summary", "format": "csv"},
        ),
        md="results/{survey}/tables/summary.md",
        tex="results/{survey}/tables/summary.tex",
    log:
        "logs/summary/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/summary.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        entries=summary_entries,
        methods=METHODS,
    script:
        "../scripts/summary.py"
