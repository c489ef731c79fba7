"""Shim: build one (split, level) of pairs (mbesreg.pairs.build_pairs)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json
    from pathlib import Path

    from mbesreg.pairs import build_pairs, pair_config

    build_pairs(
        Path(snakemake.input.manifest).parent,
        snakemake.wildcards.split,
        float(snakemake.wildcards.overlap),
        snakemake.output.pairs,
        snakemake.output.clouds,
        pair_config(json.loads(snakemake.params.pairs)),
    )


run(snakemake, main)
