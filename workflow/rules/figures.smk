rule summary_figure:
    input:
        summary="results/{survey}/tables/summary.csv",
    output:
        png=report(
            "results/{survey}/figures/{figure}.png",
            caption="../report/summary_figure.rst",
            category="Figures",
            labels={"figure": "{figure}"},
        ),
        pdf="results/{survey}/figures/{figure}.pdf",
    log:
        "logs/summary_figure/{survey}/{figure}.log",
    benchmark:
        "results/{survey}/benchmarks/summary_figure/{figure}.tsv"
    wildcard_constraints:
        figure=one_of(SUMMARY_FIGURES),
    conda:
        "../../envs/mbesreg.yaml"
    params:
        methods=METHODS,
        adapters=METHOD_ADAPTERS,
        split=EVAL_SPLITS[-1],
    script:
        "../scripts/summary_figure.py"


rule registrability_figure:
    input:
        unpack(registrability_inputs),
    output:
        png=report(
            "results/{survey}/figures/registrability.png",
            caption="../report/registrability.rst",
            category="Figures",
            labels={"figure": "registrability"},
        ),
        pdf="results/{survey}/figures/registrability.pdf",
    log:
        "logs/registrability_figure/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/registrability_figure.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        methods=METHODS,
        adapters=METHOD_ADAPTERS,
        split=EVAL_SPLITS[-1],
    script:
        "../scripts/registrability_figure.py"


rule significance_figure:
    input:
        comparisons="results/{survey}/tables/comparisons.csv",
    output:
        png=report(
            "results/{survey}/figures/significance.png",
            caption="../report/significance.rst",
            category="Figures",
            labels={"figure": "significance"},
        ),
        pdf="results/{survey}/figures/significance.pdf",
    log:
        "logs/significance_figure/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/significance_figure.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        methods=METHODS,
        split=EVAL_SPLITS[-1],
    script:
        "../scripts/significance_figure.py"


rule example_pair_figure:
    input:
        unpack(example_pair_inputs),
    output:
        png=report(
            "results/{survey}/figures/example_pair.png",
            caption="../report/example_pair.rst",
            category="Figures",
            labels={"figure": "example_pair"},
        ),
        pdf="results/{survey}/figures/example_pair.pdf",
    log:
        "logs/example_pair_figure/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/example_pair_figure.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    threads: 1
    params:
        methods=example_pair_spec,
        example_index=config["figures"]["example_pair"]["index"],
        tsne_points=config["figures"]["tsne_points"],
        seed=config["figures"]["seed"],
        resolution_m=config["metrics"]["resolution_m"],
        length_scale=length_scale(config),
    script:
        "../scripts/example_pair_figure.py"


rule trajectory_figure:
    input:
        unpack(trajectory_inputs),
    output:
        png=report(
            "results/{survey}/figures/trajectory.png",
            caption="../report/trajectory.rst",
            category="Figures",
            labels={"figure": "trajectory"},
        ),
        pdf="results/{survey}/figures/trajectory.pdf",
    log:
        "logs/trajectory_figure/{survey}.log",
    benchmark:
        "results/{survey}/benchmarks/trajectory_figure.tsv"
    conda:
        "../../envs/mbesreg.yaml"
    params:
        area_split=EVAL_SPLITS[-1],
    script:
        "../scripts/trajectory_figure.py"
