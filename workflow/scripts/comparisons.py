"""Shim: the paired tests between every two methods (mbesreg.comparisons)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.comparisons import write_comparisons

    write_comparisons(
        [tuple(e) for e in snakemake.params.entries],
        snakemake.output.csv,
        methods=snakemake.params.methods,
    )


run(snakemake, main)
