"""Shim: simulate the built-in survey (mbesreg.simulate.survey.simulate_survey)."""

from _bootstrap import run


def main():
    from mbesreg.simulate.survey import simulate_survey

    simulate_survey(snakemake.params.simulator, snakemake.output.raw)


run(snakemake, main)
