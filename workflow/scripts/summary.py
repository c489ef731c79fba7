"""Shim: the summary tables of every method, split and level (mbesreg.tables)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.tables import write_summary

    write_summary(
        [tuple(e) for e in snakemake.params.entries],
        snakemake.output.csv,
        snakemake.output.md,
        snakemake.output.tex,
        methods=snakemake.params.methods,
        block_submaps=snakemake.params.block_submaps,
    )


run(snakemake, main)
