"""Shim: recall against registrability per method (mbesreg.figures.write_registrability_figure)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.figures import write_registrability_figure

    params = dict(snakemake.params.items())  # methods, adapters, split
    metrics = dict(zip(params["methods"], snakemake.input.metrics, strict=True))
    write_registrability_figure(
        metrics, list(snakemake.input.pairs), snakemake.output.png, snakemake.output.pdf, **params
    )


run(snakemake, main)
