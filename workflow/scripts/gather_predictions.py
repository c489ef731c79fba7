"""Shim: concatenate a level's prediction shards (mbesreg.predict.gather_predictions)."""

from _bootstrap import run


def main():
    from mbesreg.predict import gather_predictions

    gather_predictions(list(snakemake.input.shards), snakemake.output[0])


run(snakemake, main)
