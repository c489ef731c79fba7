"""Shim: check and install user-supplied weights (mbesreg.pipeline.import_weights)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.pipeline import import_weights

    import_weights(
        snakemake.input.weights,
        snakemake.output.model,
        snakemake.params.sha256,
        profile=snakemake.params.profile,
    )


run(snakemake, main)
