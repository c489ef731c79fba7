"""Shim: run one method over one shard of pairs (mbesreg.predict.run_pairs)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.predict import run_pairs

    spec = json.loads(snakemake.params.spec)
    blocks = [
        (p, c, a, b)
        for p, c, (_, _, a, b) in zip(
            snakemake.input.pairs, snakemake.input.clouds, snakemake.params.blocks, strict=True
        )
    ]
    stored = snakemake.input.get("coarse_predictions")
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
    )


run(snakemake, main)
