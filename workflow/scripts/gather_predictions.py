"""Shim: concatenate a level's prediction shards (mbesreg.predict.gather_predictions)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.predict import gather_predictions

    gather_predictions(list(snakemake.input.shards), snakemake.output[0])


run(snakemake, main)
