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
        block_submaps=BLOCK_SUBMAPS,
    script:
        "../scripts/summary.py"


rule comparisons:
    input:
        unpack(comparisons_inputs),
    output:
        csv=report(
            "results/{survey}/tables/comparisons.csv",
            caption="../report/comparisons.rst",
            category="Tables",
            labels={"table": "comparisons", "format": "csv"},
        ),
    log:
        "logs/comparisons/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/comparisons.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        entries=summary_entries,
        methods=METHODS,
    script:
        "../scripts/comparisons.py"
