"""Shim: the survey-track figure (mbesreg.figures.write_trajectory_figure)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.figures import write_trajectory_figure

    write_trajectory_figure(
        snakemake.input.cube,
        snakemake.output.png,
        snakemake.output.pdf,
        area_split=snakemake.params.area_split,
    )


run(snakemake, main)
