"""Shim: one of the summary figures (mbesreg.figures.write_<figure>_figure)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg import figures

    write = getattr(figures, f"write_{snakemake.wildcards.figure}_figure")
    write(
        snakemake.input.summary,
        snakemake.output.png,
        snakemake.output.pdf,
        split=snakemake.params.split,
        methods=snakemake.params.methods,
        adapters=snakemake.params.adapters,
    )


run(snakemake, main)
