"""The built-in simulated AUV survey: a stand-in for the DotsonEast mission.

``simulate_survey(config, out_dir)`` writes, per survey line, a NaviEdit per-beam XYZ export
(the format the authors started from) and its navigation sidecar, plus ``survey.json``
describing the files and which split each belongs to. The cube stage then reads the exports
with the same reader a real NaviEdit user needs.

Blocks are surveyed in the order train, test, val (as in DotsonEast, whose file ids run
train 12-76, test 77-84, val 85-95), each a lawnmower of its own, physically apart.
Everything is a pure function of the config and its seed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .. import __version__
from .._atomic import atomic_dir
from ..io.xyz import XYZWriter, write_nav_sidecar
from .sonar import SonarConfig, cast_pings
from .terrain import GridTerrain, ProceduralTerrain, TerrainConfig, load_bag
from .vehicle import BlockPlan, VehicleConfig, lawnmower, simulate_block_nav

__all__ = ["BLOCK_ORDER", "SimulatorConfig", "simulate_survey"]

BLOCK_ORDER = ("train", "test", "val")


@dataclass(frozen=True)
class BlockConfig:
    """A survey block (see :class:`mbesreg.simulate.vehicle.BlockPlan`)."""

    n_pings: int
    origin_m: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = 90.0
    line_length_m: float = 600.0
    line_spacing_m: float = 250.0


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything the simulator needs; ``from_dict`` rejects unknown keys."""

    seed: int = 0
    terrain: str = "procedural"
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
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    sonar: SonarConfig = field(default_factory=SonarConfig)

    @classmethod
    def from_dict(cls, d: dict) -> SimulatorConfig:
        d = dict(d)
        sub = {"procedural": TerrainConfig, "vehicle": VehicleConfig, "sonar": SonarConfig}
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown simulator keys: {', '.join(sorted(unknown))}")
        for key, typ in sub.items():
            if key in d:
                d[key] = _build(typ, d[key], f"simulator.{key}")
        blocks = {}
        for name, b in (d.get("blocks") or {}).items():
            if name not in BLOCK_ORDER:
                raise ValueError(f"simulator.blocks: unknown split {name!r}")
            blocks[name] = _build(BlockConfig, b, f"simulator.blocks.{name}")
        d["blocks"] = blocks
        return cls(**d)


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


def _plans(cfg: SimulatorConfig) -> list[BlockPlan]:
    plans = []
    for name in BLOCK_ORDER:
        b = cfg.blocks.get(name)
        if b is None or b.n_pings <= 0:
            continue
        plans.append(
            BlockPlan(
                split=name,
                n_pings=int(b.n_pings),
                origin_m=tuple(b.origin_m),
                heading_deg=b.heading_deg,
                line_length_m=b.line_length_m,
                line_spacing_m=b.line_spacing_m,
            )
        )
    if not plans:
        raise ValueError("the simulator config has no survey blocks with pings")
    return plans


def _extent(plans: list[BlockPlan], cfg: SimulatorConfig):
    """Local bounding box of all tracks, widened by a swath."""
    xs, ys = [], []
    for p in plans:
        s = np.linspace(0, p.n_pings * cfg.vehicle.speed_m_s / cfg.vehicle.ping_rate_hz, 2000)
        x, y, *_ = lawnmower(s, p)
        xs.append(x)
        ys.append(y)
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    m = 3.0 * cfg.vehicle.altitude_m
    return float(x.min() - m), float(x.max() + m), float(y.min() - m), float(y.max() + m)


def _terrain(cfg: SimulatorConfig, plans):
    if cfg.terrain == "procedural":
        return ProceduralTerrain(cfg.procedural, cfg.seed, _extent(plans, cfg))
    if cfg.terrain == "bag":
        if not cfg.bag_path:
            raise ValueError("simulator.terrain is 'bag' but simulator.bag_path is not set")
        return load_bag(cfg.bag_path)
    raise ValueError(f"unknown simulator.terrain {cfg.terrain!r} (procedural or bag)")


def _file_name(file_id: int, line: int, t: float, gz: bool) -> str:
    stamp = datetime.fromtimestamp(t, tz=UTC).strftime("%Y%m%d-%H%M%S")
    return f"EM2040-{file_id:04d}-L{line + 1:02d}S01-{stamp}.xyz" + (".gz" if gz else "")


def simulate_survey(config: SimulatorConfig | dict, out_dir: str | Path, *, progress=True) -> dict:
    """Simulate the survey into ``out_dir`` (written atomically) and return its description.

    The description (also saved as ``survey.json``) lists every file with its id, split,
    line and ping count, plus the CRS, the sonar and the local-to-projected origin.
    """
    cfg = config if isinstance(config, SimulatorConfig) else SimulatorConfig.from_dict(config)
    plans = _plans(cfg)
    terrain = _terrain(cfg, plans)
    t0 = datetime.fromisoformat(cfg.start_time.replace("Z", "+00:00")).timestamp()
    files = []
    file_id = cfg.first_file_id
    total = sum(p.n_pings for p in plans)
    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        tmp.mkdir(parents=True)
        bar = tqdm(total=total, desc="simulate survey", unit="ping", disable=not progress)
        for b, plan in enumerate(plans):
            rng = np.random.default_rng([cfg.seed, 1 + b])
            nav = simulate_block_nav(plan, cfg.vehicle, terrain, rng, t0)
            if isinstance(terrain, GridTerrain) and np.all(
                np.isnan(terrain.height(nav["x"], nav["y"]))
            ):
                raise ValueError(f"block {plan.split!r} lies outside the BAG's data")
            ping0 = int(rng.integers(0, 65536))
            for line in np.unique(nav["line"]):
                idx_line = np.flatnonzero(nav["line"] == line)
                name = _file_name(file_id, int(line), nav["time"][idx_line[0]], cfg.gzip)
                ping_no = (ping0 + idx_line) % 65536
                with XYZWriter(tmp / name) as w:
                    for c0 in range(0, idx_line.size, cfg.chunk_pings):
                        idx = idx_line[c0 : c0 + cfg.chunk_pings]
                        crng = np.random.default_rng([cfg.seed, 1 + b, int(idx[0])])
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
                        "line": int(line),
                        "pings": int(idx_line.size),
                        "in_turn_pings": int(nav["in_turn"][idx_line].sum()),
                    }
                )
                file_id += 1
            t0 = float(nav["time"][-1]) + 600.0  # a transit between blocks, not logged
        bar.close()
        desc = {
            "survey_format": "naviedit-xyz",
            "sonar": "Kongsberg EM2040 (simulated)",
            "epsg": cfg.epsg,
            "origin_easting_m": cfg.origin_easting_m,
            "origin_northing_m": cfg.origin_northing_m,
            "n_beams": cfg.sonar.n_beams,
            "splits": {p.split: int(p.n_pings) for p in plans},
            "files": files,
            "config": _jsonable(asdict(cfg)),
            "mbesreg_version": __version__,
        }
        (tmp / "survey.json").write_text(json.dumps(desc, indent=2, sort_keys=True) + "\n")
    return desc


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x
