"""Shim: the example-pair figure (mbesreg.pipeline.example_pair_figure)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.pipeline import example_pair_figure

    example_pair_figure(
        snakemake.input.pairs,
        snakemake.input.clouds,
        json.loads(snakemake.params.methods),
        snakemake.output.png,
        snakemake.output.pdf,
        index=snakemake.params.example_index,
        tsne_points=snakemake.params.tsne_points,
        seed=snakemake.params.seed,
        resolution_m=snakemake.params.resolution_m,
        threads=snakemake.threads,
        length_scale=snakemake.params.length_scale,
    )


run(snakemake, main)
