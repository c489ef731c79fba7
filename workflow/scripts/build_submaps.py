"""Shim: cut the cube into voxelised submaps (mbesreg.submaps.build_submaps)."""

from typing import TYPE_CHECKING

from _bootstrap import run

if TYPE_CHECKING:
    from snakemake.iocontainers import snakemake


def main():
    import json

    from mbesreg.submaps import build_submaps

    p = json.loads(snakemake.params.submaps)
    build_submaps(
        snakemake.input.cube,
        snakemake.output.manifest,
        snakemake.output.store,
        pings_per_submap=p["pings_per_submap"],
        ping_step=p["ping_step"],
        voxel_size=p["voxel_size_m"],
    )


run(snakemake, main)
