"""Shim: one descriptor set's descriptors of one shard of pairs
(mbesreg.descriptors.compute_descriptors)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.descriptors import compute_descriptors
    from mbesreg.predict import job_blocks

    spec = json.loads(snakemake.params.spec)
    blocks = job_blocks(snakemake.input.pairs, snakemake.input.clouds, snakemake.params.blocks)
    compute_descriptors(
        blocks,
        snakemake.output[0],
        set_name=snakemake.wildcards.descriptor_set,
        adapter=spec["adapter"],
        params=spec["params"],
        model_path=snakemake.input.model,
        desc=f"shard {snakemake.wildcards.shard}",
        threads=snakemake.threads,
        pair_timeout_s=snakemake.params.pair_timeout_s,
        device=snakemake.params.device,
        length_scale=spec.get("length_scale", 1.0),
    )


run(snakemake, main)
