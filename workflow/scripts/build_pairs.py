"""Shim: build one (split, level) of pairs (mbesreg.pairs.build_pairs)."""

from _bootstrap import run


def main():
    from mbesreg.pairs import build_pairs, pair_config

    build_pairs(
        snakemake.params.submaps_dir,
        snakemake.wildcards.split,
        float(snakemake.wildcards.overlap),
        snakemake.output.pairs,
        snakemake.output.clouds,
        pair_config(snakemake.params.pairs),
    )


run(snakemake, main)
