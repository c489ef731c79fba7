"""The built-in simulated AUV survey: a stand-in for the DotsonEast mission.

``simulate_survey(config, out_dir)`` writes, per survey line, a NaviEdit per-beam XYZ export
(the format the authors started from) and its navigation sidecar, plus ``survey.json``
describing the files, the block, split and seafloor each belongs to. The cube stage then
reads the exports with the same reader a real NaviEdit user needs.

Blocks are surveyed in the order train, test, val (as in DotsonEast, whose file ids run
train 12-76, test 77-84, val 85-95), each a lawnmower of its own, physically apart. A
block is named after its split (``test``) or ``<split>-<label>`` (``test-plain``): a split
may hold several blocks, surveyed one after the other in name order, each over its own
seafloor (``terrain``, default ``simulator.terrain``). Everything is a pure function of the
config and its seed: a block named after its split draws its random streams from its
position among such blocks (as when a split had one block), a labelled block from its
name; each procedural seafloor places its landforms over the extent of the blocks
surveyed over it. So adding a labelled block over another seafloor, or inside the area
of the others, changes no other block.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .. import __version__
from .._atomic import atomic_dir
from ..io.xyz import XYZWriter, write_nav_sidecar
from .presets import (
    PRESETS,
    CanyonConfig,
    RockyConfig,
    SandWavesConfig,
    SedimentPlainConfig,
    canonical_terrain,
)
from .sonar import SonarConfig, cast_pings
from .terrain import GridTerrain, ProceduralTerrain, TerrainConfig, load_bag
from .vehicle import BlockPlan, VehicleConfig, lawnmower, simulate_block_nav

__all__ = ["BLOCK_ORDER", "SimulatorConfig", "block_split", "simulate_survey"]

BLOCK_ORDER = ("train", "test", "val")

#: Entropy word of a labelled block's random streams (never a block number).
_LABELLED_BLOCK = 0x7E57B10C


def block_split(name: str) -> str:
    """The split of a block name: ``test`` and ``test-plain`` are both in ``test``.

    ValueError for a name that is neither a split nor ``<split>-<label>``.
    """
    split, dash, label = name.partition("-")
    if split not in BLOCK_ORDER or (dash and not label):
        raise ValueError(
            f"simulator.blocks: unknown split {split!r} in block {name!r} (a block is "
            f"named {', '.join(BLOCK_ORDER)} or <split>-<label>)"
        )
    return split


@dataclass(frozen=True)
class BlockConfig:
    """A survey block (see :class:`mbesreg.simulate.vehicle.BlockPlan`).

    ``terrain``: its seafloor (None: ``simulator.terrain``); ``transit_s``: seconds from the
    previous block's last ping to this block's first (the first block starts at
    ``simulator.start_time``); ``vehicle``: overrides of ``simulator.vehicle`` here (e.g.
    a lower ``altitude_m`` over a shallow surface).
    """

    n_pings: int
    origin_m: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = 90.0
    line_length_m: float = 600.0
    line_spacing_m: float = 250.0
    terrain: str | None = None
    transit_s: float = 600.0
    vehicle: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything the simulator needs; ``from_dict`` rejects unknown keys."""

    seed: int = 0
    terrain: str = "glacial"
    bag_path: str | None = None
    origin_easting_m: float = 460000.0
    origin_northing_m: float = 1770000.0
    epsg: int = 32712
    start_time: str = "2022-01-20T04:54:51Z"
    first_file_id: int = 12
    gzip: bool = True
    chunk_pings: int = 256
    blocks: dict = field(default_factory=dict)
    procedural: TerrainConfig = field(default_factory=TerrainConfig)
    sediment_plain: SedimentPlainConfig = field(default_factory=SedimentPlainConfig)
    sand_waves: SandWavesConfig = field(default_factory=SandWavesConfig)
    rocky: RockyConfig = field(default_factory=RockyConfig)
    canyon: CanyonConfig = field(default_factory=CanyonConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    sonar: SonarConfig = field(default_factory=SonarConfig)

    @classmethod
    def from_dict(cls, d: dict) -> SimulatorConfig:
        d = dict(d)
        sub = {"procedural": TerrainConfig, "vehicle": VehicleConfig, "sonar": SonarConfig}
        sub.update({name: typ for name, (typ, _) in PRESETS.items()})
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown simulator keys: {', '.join(sorted(unknown))}")
        for key, typ in sub.items():
            if key in d:
                d[key] = _build(typ, d[key], f"simulator.{key}")
        blocks = {}
        for name, b in (d.get("blocks") or {}).items():
            block_split(name)
            where = f"simulator.blocks.{name}"
            block = _build(BlockConfig, b, where)
            _build(VehicleConfig, block.vehicle or {}, f"{where}.vehicle")
            if block.terrain is not None:
                _check_terrain(block.terrain, f"{where}.terrain")
            blocks[name] = block
        d["blocks"] = blocks
        _check_terrain(d.get("terrain", cls.terrain), "simulator.terrain")
        return cls(**d)


def _check_terrain(name: str, where: str) -> str:
    try:
        return canonical_terrain(name)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def _build(typ, values: dict, where: str):
    known = {f.name for f in fields(typ)}
    unknown = set(values) - known
    if unknown:
        raise ValueError(f"unknown keys in {where}: {', '.join(sorted(unknown))}")
    conv = {}
    for f in fields(typ):
        if f.name in values:
            v = values[f.name]
            conv[f.name] = tuple(v) if isinstance(v, list) else v
    return typ(**conv)


@dataclass(frozen=True)
class _Block:
    """A block to survey: its name, plan, seafloor, vehicle and random-stream key."""

    name: str
    plan: BlockPlan
    terrain: str
    vehicle: VehicleConfig
    transit_s: float
    stream_key: tuple[int, ...]

    def nav_rng(self, seed: int) -> np.random.Generator:
        return np.random.default_rng([seed, *self.stream_key])

    def chunk_rng(self, seed: int, first_ping: int) -> np.random.Generator:
        # a labelled block's chunk streams are offset by one so that none repeats its
        # navigation stream (entropy [..., 0] equals [...] in numpy's SeedSequence)
        offset = 1 if self.stream_key[0] == _LABELLED_BLOCK else 0
        return np.random.default_rng([seed, *self.stream_key, int(first_ping) + offset])


def _blocks(cfg: SimulatorConfig) -> list[_Block]:
    """The blocks with pings, in survey order: by split (train, test, val), then name."""
    out = []
    n_named = 0  # blocks named after their split, numbered in survey order
    for split in BLOCK_ORDER:
        for name in sorted(n for n in cfg.blocks if block_split(n) == split):
            b = cfg.blocks[name]
            if b.n_pings <= 0:
                continue
            if name == split:
                key = (1 + n_named,)
                n_named += 1
            else:
                key = (_LABELLED_BLOCK, zlib.crc32(name.encode()))
            plan = BlockPlan(
                split=split,
                n_pings=int(b.n_pings),
                origin_m=tuple(b.origin_m),
                heading_deg=b.heading_deg,
                line_length_m=b.line_length_m,
                line_spacing_m=b.line_spacing_m,
            )
            vehicle = replace(cfg.vehicle, **(b.vehicle or {}))
            terrain = canonical_terrain(b.terrain or cfg.terrain)
            out.append(_Block(name, plan, terrain, vehicle, float(b.transit_s), key))
    if not out:
        raise ValueError("the simulator config has no survey blocks with pings")
    return out


def _extent(blocks: list[_Block]):
    """Local bounding box of all tracks, widened by a swath."""
    xs, ys = [], []
    for b in blocks:
        p, v = b.plan, b.vehicle
        s = np.linspace(0, p.n_pings * v.speed_m_s / v.ping_rate_hz, 2000)
        x, y, *_ = lawnmower(s, p)
        m = 3.0 * v.altitude_m
        xs.append([x.min() - m, x.max() + m])
        ys.append([y.min() - m, y.max() + m])
    return float(np.min(xs)), float(np.max(xs)), float(np.min(ys)), float(np.max(ys))


def _terrains(cfg: SimulatorConfig, blocks: list[_Block]) -> dict:
    """One seafloor per terrain the blocks use; a procedural one places its landforms over
    the extent of the blocks it lies under (so a block over another terrain moves none)."""
    out = {}
    for name in dict.fromkeys(b.terrain for b in blocks):
        extent = _extent([b for b in blocks if b.terrain == name])
        if name == "glacial":
            out[name] = ProceduralTerrain(cfg.procedural, cfg.seed, extent)
        elif name == "bag":
            if not cfg.bag_path:
                raise ValueError("a block's terrain is 'bag' but simulator.bag_path is not set")
            out[name] = load_bag(cfg.bag_path)
        else:
            _, cls = PRESETS[name]
            out[name] = cls(getattr(cfg, name), cfg.seed, extent)
    return out


def _file_name(file_id: int, line: int, t: float, gz: bool) -> str:
    stamp = datetime.fromtimestamp(t, tz=UTC).strftime("%Y%m%d-%H%M%S")
    return f"EM2040-{file_id:04d}-L{line + 1:02d}S01-{stamp}.xyz" + (".gz" if gz else "")


def simulate_survey(config: SimulatorConfig | dict, out_dir: str | Path, *, progress=True) -> dict:
    """Simulate the survey into ``out_dir`` (written atomically) and return its description.

    The description (also saved as ``survey.json``) lists every file with its id, split,
    block, terrain, line and ping count, every block (``blocks``: name, split, terrain,
    pings), the pings per split, the CRS, the sonar and the local-to-projected origin.
    """
    cfg = config if isinstance(config, SimulatorConfig) else SimulatorConfig.from_dict(config)
    blocks = _blocks(cfg)
    terrains = _terrains(cfg, blocks)
    t0 = datetime.fromisoformat(cfg.start_time.replace("Z", "+00:00")).timestamp()
    files = []
    file_id = cfg.first_file_id
    total = sum(b.plan.n_pings for b in blocks)
    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        tmp.mkdir(parents=True)
        bar = tqdm(total=total, desc="simulate survey", unit="ping", disable=not progress)
        last_ping_s = None
        for block in blocks:
            plan, terrain = block.plan, terrains[block.terrain]
            if last_ping_s is not None:  # a transit between blocks, not logged
                t0 = last_ping_s + block.transit_s
            rng = block.nav_rng(cfg.seed)
            nav = simulate_block_nav(plan, block.vehicle, terrain, rng, t0)
            if isinstance(terrain, GridTerrain) and np.all(
                np.isnan(terrain.height(nav["x"], nav["y"]))
            ):
                raise ValueError(f"block {block.name!r} lies outside the BAG's data")
            ping0 = int(rng.integers(0, 65536))
            for line in np.unique(nav["line"]):
                idx_line = np.flatnonzero(nav["line"] == line)
                name = _file_name(file_id, int(line), nav["time"][idx_line[0]], cfg.gzip)
                ping_no = (ping0 + idx_line) % 65536
                with XYZWriter(tmp / name) as w:
                    for c0 in range(0, idx_line.size, cfg.chunk_pings):
                        idx = idx_line[c0 : c0 + cfg.chunk_pings]
                        crng = block.chunk_rng(cfg.seed, int(idx[0]))
                        snd = cast_pings(terrain, nav, idx, cfg.sonar, crng)
                        snd[..., 0] += cfg.origin_easting_m
                        snd[..., 1] += cfg.origin_northing_m
                        snd[..., 2] *= -1.0  # elevation -> depth (positive down)
                        w.write(
                            time_s=nav["time"][idx],
                            ping_no=ping_no[c0 : c0 + cfg.chunk_pings],
                            xyz_depth=snd,
                            heading_deg=nav["heading"][idx],
                            heave_m=nav["heave"][idx],
                            pitch_deg=nav["pitch"][idx],
                            roll_deg=nav["roll"][idx],
                        )
                        bar.update(idx.size)
                side = pd.DataFrame(
                    {
                        "ping_no": ping_no,
                        "time": nav["time"][idx_line],
                        "x": nav["x"][idx_line] + cfg.origin_easting_m,
                        "y": nav["y"][idx_line] + cfg.origin_northing_m,
                        "z": nav["z"][idx_line],
                        "roll": nav["roll"][idx_line],
                        "pitch": nav["pitch"][idx_line],
                        "heading": nav["heading"][idx_line],
                    }
                )
                write_nav_sidecar(
                    tmp / name.replace(".xyz.gz", ".nav.csv").replace(".xyz", ".nav.csv"), side
                )
                files.append(
                    {
                        "name": name,
                        "file_id": file_id,
                        "split": plan.split,
                        "block": block.name,
                        "terrain": block.terrain,
                        "line": int(line),
                        "pings": int(idx_line.size),
                        "in_turn_pings": int(nav["in_turn"][idx_line].sum()),
                    }
                )
                file_id += 1
            last_ping_s = float(nav["time"][-1])
        bar.close()
        splits: dict[str, int] = {}
        for b in blocks:
            splits[b.plan.split] = splits.get(b.plan.split, 0) + int(b.plan.n_pings)
        desc = {
            "survey_format": "naviedit-xyz",
            "sonar": "Kongsberg EM2040 (simulated)",
            "epsg": cfg.epsg,
            "origin_easting_m": cfg.origin_easting_m,
            "origin_northing_m": cfg.origin_northing_m,
            "n_beams": cfg.sonar.n_beams,
            "splits": splits,
            "blocks": [_block_entry(b) for b in blocks],
            "files": files,
            "config": _jsonable(asdict(cfg)),
            "mbesreg_version": __version__,
        }
        (tmp / "survey.json").write_text(json.dumps(desc, indent=2, sort_keys=True) + "\n")
    return desc


def _block_entry(b: _Block) -> dict:
    return {"name": b.name, "split": b.plan.split, "terrain": b.terrain,
            "n_pings": int(b.plan.n_pings)}  # fmt: skip


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x
