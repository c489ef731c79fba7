"""Shim: read the survey's raw files into the ping cube (mbesreg.pipeline.build_cube)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.pipeline import build_cube

    survey = json.loads(snakemake.params.survey)
    raw_dir = snakemake.input.raw if survey["source"] == "simulator" else None
    build_cube(survey, raw_dir, snakemake.output.cube)


run(snakemake, main)
