"""Shim: run one method over one shard of pairs (mbesreg.predict.run_shard)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.predict import run_shard

    spec = json.loads(snakemake.params.spec)
    run_shard(
        snakemake.input.pairs,
        snakemake.input.clouds,
        snakemake.output[0],
        method=snakemake.wildcards.method,
        adapter=spec["adapter"],
        params=spec["params"],
        shard=int(snakemake.wildcards.shard),
        shard_size=snakemake.params.shard_size,
        threads=snakemake.threads,
        pair_timeout_s=snakemake.params.pair_timeout_s,
        model_path=snakemake.input.get("model"),
        device=snakemake.params.device,
    )


run(snakemake, main)
