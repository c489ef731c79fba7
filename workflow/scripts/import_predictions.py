"""Shim: an external method's prediction files, imported per level
(mbesreg.pipeline.import_method_predictions)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.pipeline import import_method_predictions

    import_method_predictions(snakemake.wildcards.method, json.loads(snakemake.params.entries))


run(snakemake, main)
