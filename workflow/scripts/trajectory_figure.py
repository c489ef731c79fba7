"""Shim: the survey-track figure (mbesreg.figures.write_trajectory_figure), from the
submaps' manifest where the survey has no ping cube (the DotsonEast patches)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg import figures
    from mbesreg.io.dotson import DOTSON_EPSG

    if "manifest" in snakemake.input.keys():
        figures.write_submap_trajectory_figure(
            snakemake.input.manifest,
            snakemake.output.png,
            snakemake.output.pdf,
            area_split=snakemake.params.area_split,
            crs=f"EPSG:{DOTSON_EPSG}",
            survey=snakemake.wildcards.survey,
        )
        return
    figures.write_trajectory_figure(
        snakemake.input.cube,
        snakemake.output.png,
        snakemake.output.pdf,
        area_split=snakemake.params.area_split,
    )


run(snakemake, main)
