"""Registration pairs (protocol section 3): crop, transform, resample, jitter, shuffle.

For overlap level ``r`` the index step is ``k = round(5 (1 - r))`` (4, 3, 2, 1, 0) and pair
``i`` is (source = submap i, reference = submap i + k) within one split, both in the same
survey block (:func:`pair_index`: a split of several blocks pairs no submaps across two;
``i`` still counts over the whole split). Per pair, in the
authors' order: (1) the pair frame, the float64 joint mean of both raw submaps subtracted;
(2) each cloud cropped to 70 % on one side of a vertical plane through its own centroid,
whose normal is never within arccos(0.9) = 25.84 deg of the along-track axis; (3) the
source rotated about +z by U[0, 10) deg and translated by U[-40, 40] x U[-40, 40] x U[-2, 2]
m, about the pair-frame origin; (4) each cloud resampled to exactly 7000 points; (5) clipped
Gaussian jitter on both; then a shuffle.

Randomness: every pair is a pure function of (seed, split, i, the two submaps): independent
``numpy.random.Generator`` streams derived from ``SeedSequence([seed, split, i, stream])``.
The transform stream does not involve the data or the level, so pair i carries the same
transform at every overlap level, as in the authors' test set.

Outputs of :func:`build_pairs` for one (split, level): ``pairs.parquet`` (one row per
pair, see :data:`PAIR_COLUMNS`: each pair's block and terrain, from the submaps manifest,
and its :func:`mbesreg.registrability.registrability`, computed on the two cropped clouds
at their true position) and ``clouds.zarr`` with ``src`` and ``ref``, float32
(n_pairs, 7000, 3), row j belonging to row j of the table, in the pair frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import zarr
from tqdm.auto import tqdm

from ._atomic import atomic_dir, atomic_file
from .cube import SPLIT_NAMES
from .geometry import invert_transform, make_transform, rot_z
from .registrability import REGISTRABILITY_COLUMNS, registrability
from .submaps import open_submaps

__all__ = [
    "PAIR_COLUMNS",
    "PAIR_COLUMNS_IN_METRICS",
    "PairConfig",
    "PairStreams",
    "PairsData",
    "build_pairs",
    "count_pairs",
    "crop_cloud",
    "index_step",
    "make_pair",
    "open_pairs",
    "pair_centroid",
    "pair_config",
    "pair_index",
    "random_transform",
    "submap_points",
]

#: Columns of pairs.parquet (a contract; more may follow).
PAIR_COLUMNS = (
    "pair_id",
    "split",
    "overlap",
    "index",
    "src_submap",
    "ref_submap",
    "T_ref_src_gt",
    "centroid",
    "crop_dir_src",
    "crop_dir_ref",
    "yaw_deg",
    "seed",
    "n_src_voxels",
    "n_ref_voxels",
    "n_src_cropped",
    "n_ref_cropped",
    "block",
    "terrain",
    *REGISTRABILITY_COLUMNS,
)

#: Columns of pairs.parquet every per-pair metrics row carries (after ``pair_id``).
PAIR_COLUMNS_IN_METRICS = ("terrain", "block", "registrability")

_ZSTD = zarr.codecs.ZstdCodec(level=3)


@dataclass(frozen=True)
class PairConfig:
    """Pair construction parameters (protocol section 3 defaults; lengths in metres)."""

    seed: int = 0
    crop_keep: float = 0.7
    num_points: int = 10000
    forbidden_cos: float = 0.9
    enforce_forbidden_direction: bool = True
    rot_max_z_deg: float = 10.0
    trans_max_m: tuple[float, float, float] = (40.0, 40.0, 2.0)
    jitter_sigma_m: tuple[float, float, float] = (0.5, 0.5, 0.2)
    jitter_clip_m: tuple[float, float, float] = (2.5, 2.5, 1.0)
    registrability_cell_m: float = 2.0
    registrability_smoothing_m: float = 2.0

    @property
    def n_points(self) -> int:
        """Points per cloud: ``round(num_points * crop_keep)`` = 7000."""
        return round(self.num_points * self.crop_keep)


def index_step(overlap: float) -> int:
    """Submap index step of an overlap level, ``round(5 (1 - r))``, exactly (no ceil)."""
    k = round(5 * (1 - float(overlap)))
    if not 0 <= k <= 4 or abs(5 * (1 - float(overlap)) - k) > 1e-9:
        raise ValueError(f"overlap {overlap} is not one of 0.2, 0.4, 0.6, 0.8, 1.0")
    return k


def pair_index(manifest: pd.DataFrame, split: str, overlap: float) -> list[tuple[int, int, int]]:
    """The pairs of one (split, level): ``[(i, src submap id, ref submap id), ...]``.

    The split's submaps in ping order, ``i`` the source's position among them; the
    reference is ``k = index_step(overlap)`` positions on, in the same block (the
    manifest's ``block`` column; a manifest without one is one block per split).
    """
    k = index_step(overlap)
    m = manifest.loc[manifest["split"] == split].sort_values("ping_start")
    ids = m["submap_id"].to_numpy()
    block = m["block"].to_numpy() if "block" in m.columns else np.zeros(len(m))
    return [
        (i, int(ids[i]), int(ids[i + k]))
        for i in range(len(ids) - k)
        if len(set(block[i : i + k + 1])) == 1
    ]


def count_pairs(manifest: pd.DataFrame, split: str, overlap: float) -> int:
    """How many pairs one (split, level) has (:func:`pair_index`)."""
    return len(pair_index(manifest, split, overlap))


class PairStreams:
    """The independent random streams of one pair, keyed by (seed, split, i)."""

    NAMES = (
        "transform",
        "crop_src",
        "crop_ref",
        "resample_src",
        "resample_ref",
        "jitter",
        "shuffle",
    )

    def __init__(self, seed: int, split: str, index: int, draw: tuple[int, ...] = ()):
        self.key = [int(seed), SPLIT_NAMES.index(split), int(index)]
        # a fresh draw of the same pair (training augmentation): extra entropy, appended
        # after the stream name so that ``draw=()`` gives the benchmark's streams exactly
        self.draw = [int(d) for d in draw]

    def __getitem__(self, name: str) -> np.random.Generator:
        entropy = [*self.key, self.NAMES.index(name), *self.draw]
        return np.random.default_rng(np.random.SeedSequence(entropy))


def along_track_axis(points: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the XY covariance with the smallest eigenvalue (2,)."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    w, v = np.linalg.eigh(np.cov(xy.T))
    return v[:, int(np.argmin(w))]


def crop_cloud(points: np.ndarray, rng: np.random.Generator, cfg: PairConfig):
    """Keep ``crop_keep`` of the cloud on one side of a vertical plane through its centroid.

    The plane's normal ``u = (cos phi, sin phi, 0)``, phi ~ U[0, 2 pi), is redrawn while
    ``|u . a| >= forbidden_cos`` (a = the along-track axis), so the cut never runs across
    the track. Points with ``(p - c) . u`` above the ``(1 - keep)`` percentile survive.
    Returns ``(kept_points, u_xy)``.
    """
    p = np.asarray(points, dtype=np.float64)
    a = along_track_axis(p) if cfg.enforce_forbidden_direction else None
    for _ in range(10_000):
        phi = rng.uniform(0.0, 2.0 * np.pi)
        u = np.array([np.cos(phi), np.sin(phi)])
        if a is None or abs(float(u @ a)) < cfg.forbidden_cos:
            break
    else:  # pragma: no cover - the accepted arc is ~71 % of the circle
        raise RuntimeError("no admissible crop direction found")
    c = p[:, :2].mean(axis=0)
    d = (p[:, :2] - c) @ u
    keep = d > np.percentile(d, (1.0 - cfg.crop_keep) * 100.0)
    return p[keep], u


def random_transform(rng: np.random.Generator, cfg: PairConfig) -> np.ndarray:
    """The source perturbation ``T_pert`` (4x4): yaw U[0, rot_max), t U[-max, max] per axis."""
    yaw = rng.uniform(0.0, np.radians(cfg.rot_max_z_deg))
    t = np.array([rng.uniform(-m, m) for m in cfg.trans_max_m])
    return make_transform(rot_z(yaw), t)


def _resample(p: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    if p.shape[0] >= n:
        return p[rng.choice(p.shape[0], n, replace=False)]
    extra = rng.integers(0, p.shape[0], n - p.shape[0])
    return p[np.concatenate([rng.permutation(p.shape[0]), extra])]


def _jitter(p: np.ndarray, rng: np.random.Generator, cfg: PairConfig) -> np.ndarray:
    out = p.copy()
    for k in range(3):
        noise = rng.normal(0.0, cfg.jitter_sigma_m[k], p.shape[0])
        out[:, k] += np.clip(noise, -cfg.jitter_clip_m[k], cfg.jitter_clip_m[k])
    return out


def make_pair(
    src_abs_voxels: np.ndarray,
    ref_abs_voxels: np.ndarray,
    centroid: np.ndarray,
    streams: PairStreams,
    cfg: PairConfig,
    *,
    jitter: bool = True,
) -> dict:
    """One pair from two voxelised submaps (absolute float64 coordinates).

    ``centroid`` is the joint float64 mean of the two submaps' RAW soundings (the pair
    frame's origin). Returns ``src``, ``ref`` (float64, pair frame), ``T_ref_src_gt``, the
    crop directions, the yaw, the crop sizes and the cropped clouds at their true position
    (``src_cropped``, ``ref_cropped``: before the perturbation, resampling and jitter).
    ``jitter=False`` skips the noise (for checking that ``T_ref_src_gt`` maps the
    transformed source back exactly).
    """
    src = src_abs_voxels - centroid
    ref = ref_abs_voxels - centroid
    src_c, u_src = crop_cloud(src, streams["crop_src"], cfg)
    ref_c, u_ref = crop_cloud(ref, streams["crop_ref"], cfg)
    T_pert = random_transform(streams["transform"], cfg)
    src_t = src_c @ T_pert[:3, :3].T + T_pert[:3, 3]
    n = cfg.n_points
    src_s = _resample(src_t, n, streams["resample_src"])
    ref_s = _resample(ref_c, n, streams["resample_ref"])
    if jitter:
        jr = streams["jitter"]
        src_s = _jitter(src_s, jr, cfg)
        ref_s = _jitter(ref_s, jr, cfg)
    sh = streams["shuffle"]
    src_s = src_s[sh.permutation(n)]
    ref_s = ref_s[sh.permutation(n)]
    return {
        "src": src_s,
        "ref": ref_s,
        "T_ref_src_gt": invert_transform(T_pert),
        "crop_dir_src": u_src,
        "crop_dir_ref": u_ref,
        "yaw_deg": float(np.degrees(np.arctan2(T_pert[1, 0], T_pert[0, 0]))),
        "n_src_voxels": int(src.shape[0]),
        "n_ref_voxels": int(ref.shape[0]),
        "n_src_cropped": int(src_c.shape[0]),
        "n_ref_cropped": int(ref_c.shape[0]),
        "src_cropped": src_c,
        "ref_cropped": ref_c,
    }


def pair_centroid(manifest: pd.DataFrame, src_id: int, ref_id: int) -> np.ndarray:
    """The pair frame's origin: the joint float64 mean of both submaps' raw soundings.

    ``manifest`` is the submaps' manifest indexed by ``submap_id``.
    """
    ms, mr = manifest.loc[src_id], manifest.loc[ref_id]
    o_s = np.array([ms.origin_x, ms.origin_y, ms.origin_z])
    o_r = np.array([mr.origin_x, mr.origin_y, mr.origin_z])
    return (ms.n_soundings * o_s + mr.n_soundings * o_r) / (ms.n_soundings + mr.n_soundings)


def submap_points(store, manifest: pd.DataFrame, submap_id: int) -> np.ndarray:
    """A submap's voxels in absolute float64 coordinates: the local float32 voxels plus the
    manifest's float64 origin (no absolute coordinate ever passes through float32)."""
    m = manifest.loc[submap_id]
    origin = np.array([m.origin_x, m.origin_y, m.origin_z])
    return store.local_points(submap_id).astype(np.float64) + origin


def build_pairs(
    submaps_dir: str | Path,
    split: str,
    overlap: float,
    pairs_path: str | Path,
    clouds_path: str | Path,
    cfg: PairConfig | None = None,
    *,
    progress: bool = True,
    write_chunk: int = 64,
) -> pd.DataFrame:
    """All pairs of one (split, level), written atomically (table and clouds)."""
    cfg = cfg or PairConfig()
    k = index_step(overlap)
    store = open_submaps(submaps_dir)
    ids = store.split_ids(split)
    if len(ids) == 0:
        raise ValueError(f"{store.path}: split {split!r} has no submaps")
    index = pair_index(store.manifest, split, overlap)
    if not index:
        m = store.manifest[store.manifest["split"] == split]
        sizes = m.groupby("block", sort=True).size() if "block" in m.columns else {}
        if len(sizes) > 1:
            listed = ", ".join(f"{b} {n}" for b, n in sizes.items())
            raise ValueError(
                f"{store.path}: no block of split {split!r} has more than {k} submaps "
                f"({listed}); overlap {overlap:.1f} pairs submaps {k} apart in one block"
            )
        raise ValueError(
            f"{store.path}: split {split!r} has {len(ids)} submaps; overlap {overlap:.1f} "
            f"pairs submaps {k} apart and needs at least {k + 1}"
        )
    man = store.manifest.set_index("submap_id")
    default_terrain = str(store.group.attrs.get("cube_attrs", {}).get("survey") or "survey")
    n_pairs = len(index)
    n = cfg.n_points
    rows = []
    with atomic_dir(clouds_path) as tmp:
        g = zarr.open_group(tmp, mode="w", zarr_format=3)
        arrays = {
            name: g.create_array(
                name,
                shape=(n_pairs, n, 3),
                dtype="f4",
                chunks=(min(write_chunk, n_pairs), n, 3),
                compressors=[_ZSTD],
                dimension_names=["pair", "point", "xyz"],
            )
            for name in ("src", "ref")
        }
        buf = {"src": [], "ref": []}
        start = 0
        bar = tqdm(index, desc=f"pairs {split} {overlap:.1f}", unit="pair", disable=not progress)
        for row_no, (i, s_id, r_id) in enumerate(bar):
            centroid = pair_centroid(man, s_id, r_id)
            src_abs = submap_points(store, man, s_id)
            ref_abs = submap_points(store, man, r_id)
            pair = make_pair(src_abs, ref_abs, centroid, PairStreams(cfg.seed, split, i), cfg)
            buf["src"].append(pair["src"].astype(np.float32))
            buf["ref"].append(pair["ref"].astype(np.float32))
            src_row = man.loc[s_id]
            reg = registrability(
                pair["src_cropped"],
                pair["ref_cropped"],
                cell_m=cfg.registrability_cell_m,
                smoothing_m=cfg.registrability_smoothing_m,
            )
            rows.append(
                {
                    "pair_id": f"{split}-{overlap:.1f}-{i:05d}",
                    "split": split,
                    "overlap": round(float(overlap), 1),
                    "index": i,
                    "src_submap": s_id,
                    "ref_submap": r_id,
                    "T_ref_src_gt": pair["T_ref_src_gt"].reshape(16).tolist(),
                    "centroid": centroid.tolist(),
                    "crop_dir_src": pair["crop_dir_src"].tolist(),
                    "crop_dir_ref": pair["crop_dir_ref"].tolist(),
                    "yaw_deg": pair["yaw_deg"],
                    "seed": cfg.seed,
                    "n_src_voxels": pair["n_src_voxels"],
                    "n_ref_voxels": pair["n_ref_voxels"],
                    "n_src_cropped": pair["n_src_cropped"],
                    "n_ref_cropped": pair["n_ref_cropped"],
                    "block": str(src_row["block"]) if "block" in man.columns else split,
                    "terrain": (
                        str(src_row["terrain"]) if "terrain" in man.columns else default_terrain
                    ),
                    **reg,
                }
            )
            if len(buf["src"]) == write_chunk or row_no == n_pairs - 1:
                end = start + len(buf["src"])
                for name in ("src", "ref"):
                    arrays[name][start:end] = np.stack(buf[name])
                    buf[name] = []
                start = end
        g.attrs.update({"n_points": n, "frame": "pair (joint raw centroid subtracted)"})
        table = pd.DataFrame(rows, columns=list(PAIR_COLUMNS))
        with atomic_file(pairs_path) as ptmp:
            table.to_parquet(ptmp, index=False)
    return table


@dataclass
class PairsData:
    """One (split, level) of pairs: the table and the clouds (zarr arrays, lazily read)."""

    table: pd.DataFrame
    src: zarr.Array
    ref: zarr.Array

    def __len__(self) -> int:
        return len(self.table)

    def T_ref_src_gt(self, j: int) -> np.ndarray:
        return np.asarray(self.table["T_ref_src_gt"].iloc[j], dtype=np.float64).reshape(4, 4)


def open_pairs(pairs_path: str | Path, clouds_path: str | Path) -> PairsData:
    """Open one (split, level) of pairs; checks the table and clouds agree."""
    table = pd.read_parquet(pairs_path)
    g = zarr.open_group(clouds_path, mode="r")
    src, ref = g["src"], g["ref"]
    if src.shape[0] != len(table) or ref.shape[0] != len(table):
        raise ValueError(
            f"{clouds_path}: {src.shape[0]} clouds for {len(table)} pairs in {pairs_path}"
        )
    return PairsData(table=table, src=src, ref=ref)


def pair_config(section: dict) -> PairConfig:
    """A :class:`PairConfig` from the config's ``pairs`` section (``overlaps`` is ignored)."""
    known = {f for f in PairConfig.__dataclass_fields__}
    values = {k: v for k, v in section.items() if k in known}
    for k in ("trans_max_m", "jitter_sigma_m", "jitter_clip_m"):
        if k in values:
            values[k] = tuple(float(x) for x in values[k])
    return PairConfig(**values)
