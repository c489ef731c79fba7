"""Shim: train one learned method (mbesreg.pipeline.train_model)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.pipeline import train_model

    spec = json.loads(snakemake.params.spec)
    i = snakemake.input
    if i.get("train_submaps"):
        train = {"submaps": i.train_submaps, **spec["data"]}
    else:
        train = list(zip(i.train_pairs, i.train_clouds, strict=True))
    train_model(
        spec["adapter"],
        train,
        list(zip(i.val_pairs, i.val_clouds, strict=True)),
        snakemake.output.model,
        spec["train"],
        device=snakemake.params.device,
        seed=snakemake.params.seed,
        fcgf_checkpoint=i.get("fcgf"),
        threads=snakemake.threads,
        init_checkpoint=i.get("init"),
        init_sha256=spec.get("init_weights_sha256"),
        length_scale=spec.get("length_scale", 1.0),
        max_minutes=spec.get("max_minutes"),
    )


run(snakemake, main)
