"""Shim: per-pair metrics of one (method, split, level) (mbesreg.pipeline.compute_metrics)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.pipeline import compute_metrics

    compute_metrics(
        snakemake.input.pairs,
        snakemake.input.clouds,
        snakemake.input.predictions,
        snakemake.output[0],
        resolution_m=snakemake.params.resolution_m,
        distance_scale=snakemake.params.distance_scale,
    )


run(snakemake, main)
