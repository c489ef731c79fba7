"""Shim: per-pair metrics of one method, every level (mbesreg.pipeline.compute_method_metrics)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.pipeline import compute_method_metrics

    compute_method_metrics(
        snakemake.wildcards.method,
        json.loads(snakemake.params.entries),
        snakemake.output.method,
        resolution_m=snakemake.params.resolution_m,
        distance_scale=snakemake.params.distance_scale,
    )


run(snakemake, main)
