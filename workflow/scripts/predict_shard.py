"""Shim: run one method over one shard of pairs (mbesreg.predict.run_pairs)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.predict import job_blocks, run_pairs

    spec = json.loads(snakemake.params.spec)
    blocks = job_blocks(snakemake.input.pairs, snakemake.input.clouds, snakemake.params.blocks)
    stored = snakemake.input.get("coarse_predictions")
    descriptors = snakemake.input.get("descriptors")
    run_pairs(
        blocks,
        snakemake.output[0],
        method=snakemake.wildcards.method,
        adapter=spec["adapter"],
        params=spec["params"],
        desc=f"shard {snakemake.wildcards.shard}",
        threads=snakemake.threads,
        pair_timeout_s=snakemake.params.pair_timeout_s,
        model_path=snakemake.input.get("model"),
        device=snakemake.params.device,
        stored_coarse=list(stored) if stored else None,
        stored_descriptors=[descriptors] if descriptors else None,
        length_scale=spec.get("length_scale", 1.0),
    )


run(snakemake, main)
