"""Shim: one method's metrics of every split and level in one file (mbesreg.pipeline)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    from mbesreg.pipeline import collect_method_metrics

    collect_method_metrics(
        snakemake.wildcards.method,
        snakemake.params.entries,
        snakemake.output[0],
    )


run(snakemake, main)
