"""Shim: the summary tables of every method, split and level (mbesreg.tables)."""

from _bootstrap import run


def main():
    from mbesreg.tables import write_summary

    write_summary(
        list(snakemake.input.metrics),
        snakemake.params.methods,
        csv_path=snakemake.output.csv,
        md_path=snakemake.output.md,
        tex_path=snakemake.output.tex,
    )


run(snakemake, main)
