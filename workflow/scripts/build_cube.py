"""Shim: read the survey's raw files into the ping cube (mbesreg.pipeline.build_cube)."""

from _bootstrap import run


def main():
    from mbesreg.pipeline import build_cube

    build_cube(snakemake.params.survey, snakemake.params.raw_dir, snakemake.output.cube)


run(snakemake, main)
