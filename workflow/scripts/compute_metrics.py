"""Shim: per-pair metrics of one (method, split, level) (mbesreg.pipeline.compute_metrics)."""

from _bootstrap import run


def main():
    from mbesreg.pipeline import compute_metrics

    compute_metrics(
        snakemake.input.pairs,
        snakemake.input.clouds,
        snakemake.input.predictions,
        snakemake.output[0],
        resolution_m=snakemake.params.resolution_m,
    )


run(snakemake, main)
