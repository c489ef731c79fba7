"""Shim: cut the cube into voxelised submaps (mbesreg.submaps.build_submaps), or read the
released DotsonEast patches as submaps (mbesreg.submaps.build_submaps_from_dotson)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    p = json.loads(snakemake.params.submaps)
    if "dotson" in snakemake.input.keys():
        from mbesreg.submaps import build_submaps_from_dotson

        build_submaps_from_dotson(
            snakemake.input.dotson,
            snakemake.output.manifest,
            snakemake.output.store,
            voxel_size=p["voxel_size_m"],
            splits=snakemake.params.splits,
            terrain=snakemake.params.terrain,
        )
        return
    from mbesreg.submaps import build_submaps

    build_submaps(
        snakemake.input.cube,
        snakemake.output.manifest,
        snakemake.output.store,
        pings_per_submap=p["pings_per_submap"],
        ping_step=p["ping_step"],
        voxel_size=p["voxel_size_m"],
    )


run(snakemake, main)
