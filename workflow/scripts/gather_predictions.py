"""Shim: one method's prediction shards, gathered per level
(mbesreg.pipeline.gather_method_predictions)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.pipeline import gather_method_predictions

    gather_method_predictions(json.loads(snakemake.params.entries))


run(snakemake, main)
