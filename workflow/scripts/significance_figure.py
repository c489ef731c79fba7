"""Shim: the significance matrices of the paired recall tests (mbesreg.significance)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.significance import write_significance_figure

    write_significance_figure(
        snakemake.input.comparisons,
        snakemake.output.png,
        snakemake.output.pdf,
        split=snakemake.params.split,
        methods=snakemake.params.methods,
    )


run(snakemake, main)
