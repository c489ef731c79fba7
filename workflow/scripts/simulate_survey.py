"""Shim: simulate the built-in survey (mbesreg.simulate.survey.simulate_survey)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.simulate.survey import simulate_survey

    simulate_survey(json.loads(snakemake.params.simulator), snakemake.output.raw)


run(snakemake, main)
