"""Pairs for the learned methods: the pair files, in-memory arrays and synthetic seafloor.

The on-disk contract (written by the pairs stage):

* ``pairs.parquet``: one row per pair with ``pair_id`` (str), ``split``, ``overlap``,
  ``index``, ``src_submap``, ``ref_submap``, ``T_ref_src_gt`` (16 float64, row-major 4x4),
  ``centroid`` (3 float64) and ``seed``;
* ``clouds.zarr``: a zarr v3 group with float32 arrays ``src`` and ``ref`` of shape
  (n_pairs, 7000, 3) in the pair frame (metres); row j belongs to row j of the parquet.

Every row of the given files is used (the caller picks the split by picking the files).
Clouds are read lazily, one row at a time, and cached.

Fresh augmentation: :class:`SubmapPairs` draws the training pairs anew every epoch from the
submaps themselves (a new crop, yaw, translation, resampling and jitter per pair and epoch),
exactly as the pairs stage draws the benchmark's pairs, instead of reusing fixed pair files.

Also here: voxelisation (``floor(xyz / voxel)``, one representative point per voxel, as
MinkowskiEngine's ``sparse_quantize`` with ``return_index``) and the ground-truth matches
between two voxelised clouds.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "ArrayPairs",
    "Pair",
    "PairSet",
    "ScaledPairs",
    "SubmapPairs",
    "Voxels",
    "ZarrPairs",
    "as_pair_set",
    "ground_truth_matches",
    "make_synthetic_pair",
    "subsample",
    "voxelize",
]


@dataclass
class Pair:
    """One registration pair in the pair frame.

    Attributes:
        pair_id: identifier.
        points_src, points_ref: (N, 3) float64 clouds, metres, pair frame.
        T_ref_src_gt: 4x4 float64 ground truth mapping source points into the reference.
    """

    pair_id: str
    points_src: np.ndarray
    points_ref: np.ndarray
    T_ref_src_gt: np.ndarray


class ArrayPairs:
    """Pairs held in memory: ``src`` and ``ref`` (n, N, 3) (or lists of (N_i, 3)) and
    ``T_ref_src_gt`` (n, 4, 4)."""

    def __init__(self, src, ref, T_ref_src_gt, pair_ids: Sequence[str] | None = None):
        self._src = [np.asarray(s, dtype=np.float64) for s in src]
        self._ref = [np.asarray(r, dtype=np.float64) for r in ref]
        T = np.asarray(T_ref_src_gt, dtype=np.float64).reshape(-1, 4, 4)
        if not (len(self._src) == len(self._ref) == len(T)):
            raise ValueError("src, ref and T_ref_src_gt must have the same number of pairs")
        self._T = T
        self._ids = list(pair_ids) if pair_ids is not None else [str(i) for i in range(len(T))]
        if len(self._ids) != len(T):
            raise ValueError("pair_ids must have one entry per pair")

    @classmethod
    def from_pairs(cls, pairs: Iterable[Pair]) -> ArrayPairs:
        pairs = list(pairs)
        return cls(
            [p.points_src for p in pairs],
            [p.points_ref for p in pairs],
            np.stack([p.T_ref_src_gt for p in pairs]) if pairs else np.zeros((0, 4, 4)),
            [p.pair_id for p in pairs],
        )

    def __len__(self) -> int:
        return len(self._T)

    def __getitem__(self, i: int) -> Pair:
        return Pair(self._ids[i], self._src[i], self._ref[i], self._T[i].copy())

    def describe(self) -> str:
        return f"<in-memory: {len(self)} pairs>"


class ZarrPairs:
    """The pairs of one ``pairs.parquet`` + ``clouds.zarr`` (see the module docstring)."""

    def __init__(self, pairs_parquet: str | Path, clouds_zarr: str | Path):
        import pandas as pd

        self.pairs_parquet = Path(pairs_parquet)
        self.clouds_zarr = Path(clouds_zarr)
        table = pd.read_parquet(self.pairs_parquet, columns=["pair_id", "T_ref_src_gt"])
        self._ids = [str(v) for v in table["pair_id"].tolist()]
        self._T = np.stack([np.asarray(v, dtype=np.float64) for v in table["T_ref_src_gt"]])
        self._T = self._T.reshape(-1, 4, 4) if len(self._ids) else np.zeros((0, 4, 4))
        self._group = None
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _arrays(self):
        if self._group is None:
            import zarr

            self._group = zarr.open_group(str(self.clouds_zarr), mode="r")
            n_src = self._group["src"].shape[0]
            if n_src != len(self._ids):
                raise ValueError(
                    f"{self.clouds_zarr} holds {n_src} pairs but {self.pairs_parquet} "
                    f"has {len(self._ids)} rows"
                )
        return self._group

    def __len__(self) -> int:
        return len(self._ids)

    def __getitem__(self, j: int) -> Pair:
        if j not in self._cache:
            g = self._arrays()
            src = np.asarray(g["src"][j], dtype=np.float64)
            ref = np.asarray(g["ref"][j], dtype=np.float64)
            self._cache[j] = (src, ref)
        src, ref = self._cache[j]
        return Pair(self._ids[j], src, ref, self._T[j].copy())

    def describe(self) -> str:
        return f"{self.pairs_parquet}|{self.clouds_zarr}"


class SubmapPairs:
    """Training pairs drawn afresh each epoch from the submaps of one split.

    The pairs are those of the pairs stage (source = submap i, reference = submap i + k in
    the same block for each level's index step k, :func:`mbesreg.pairs.pair_index`), but
    every (pair, level, epoch) gets its own random streams
    (:class:`mbesreg.pairs.PairStreams` with ``draw = (epoch, k)``), so crop, yaw,
    translation, resampling and jitter differ between epochs while following the
    protocol's distributions (``pair_cfg``). The benchmark's own pairs carry no draw key,
    so no epoch repeats them.
    :meth:`set_epoch` selects the draw (the trainer calls it before each epoch); the
    voxelised submaps are read once and kept in memory.
    """

    def __init__(
        self,
        submaps_dir: str | Path,
        split: str,
        overlaps: Sequence[float],
        pair_cfg=None,
    ):
        from mbesreg.pairs import PairConfig, index_step, pair_centroid, pair_index, submap_points
        from mbesreg.submaps import open_submaps

        self.submaps_dir = Path(submaps_dir)
        self.split = split
        self.overlaps = [round(float(r), 1) for r in overlaps]
        self.cfg = pair_cfg or PairConfig()
        store = open_submaps(self.submaps_dir)
        man = store.manifest.set_index("submap_id")
        self._items: list[tuple[int, int, int, int]] = []  # (index, k, src id, ref id)
        for r in self.overlaps:
            k = index_step(r)
            self._items += [(i, k, s, t) for i, s, t in pair_index(store.manifest, split, r)]
        used = sorted({s for _, _, s, _ in self._items} | {t for _, _, _, t in self._items})
        self._points = {j: submap_points(store, man, j) for j in used}
        self._centroid = {(s, t): pair_centroid(man, s, t) for _, _, s, t in self._items}
        self.epoch = 1

    def set_epoch(self, epoch: int) -> None:
        """Draw the pairs of ``epoch`` (1-based, as the trainer counts)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, j: int) -> Pair:
        from mbesreg.pairs import PairStreams, make_pair

        i, k, s, t = self._items[j]
        streams = PairStreams(self.cfg.seed, self.split, i, draw=(self.epoch, k))
        pair = make_pair(
            self._points[s], self._points[t], self._centroid[(s, t)], streams, self.cfg
        )
        pair_id = f"{self.split}-k{k}-{i:05d}-e{self.epoch}"
        return Pair(pair_id, pair["src"], pair["ref"], pair["T_ref_src_gt"])

    def describe(self) -> str:
        levels = ",".join(f"{r:.1f}" for r in self.overlaps)
        return f"{self.submaps_dir}|{self.split}|levels {levels}|fresh draw per epoch"


class ScaledPairs:
    """A pair source seen at the model's size: every cloud divided by ``length_scale`` and
    the translation of ``T_ref_src_gt`` with it (rotations unchanged), so a survey at
    ``protocol.length_scale`` s trains a model at the size of the paper's pairs, as the
    runner shows that model the survey's clouds at prediction time."""

    def __init__(self, source, length_scale: float):
        scale = float(length_scale)
        if not scale > 0:
            raise ValueError(f"length_scale must be > 0, got {length_scale}")
        self.source = source
        self.length_scale = scale

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, j: int) -> Pair:
        from mbesreg.length_scale import to_model_units

        pair, s = self.source[j], self.length_scale
        T = np.array(pair.T_ref_src_gt, dtype=np.float64, copy=True)
        T[:3, 3] = to_model_units(T[:3, 3], s)
        return Pair(
            pair.pair_id, to_model_units(pair.points_src, s), to_model_units(pair.points_ref, s), T
        )

    def describe(self) -> str:
        return f"{self.source.describe()}|length scale {self.length_scale:g}"

    def set_epoch(self, epoch: int) -> None:
        if hasattr(self.source, "set_epoch"):
            self.source.set_epoch(epoch)


class PairSet:
    """Several pair sources concatenated (indices run over all of them in order)."""

    def __init__(self, sources: Sequence):
        self.sources = list(sources)
        self._offsets = np.cumsum([0] + [len(s) for s in self.sources])

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def __getitem__(self, i: int) -> Pair:
        if not 0 <= i < len(self):
            raise IndexError(i)
        s = int(np.searchsorted(self._offsets, i, side="right") - 1)
        return self.sources[s][int(i - self._offsets[s])]

    def describe(self) -> list[str]:
        return [s.describe() for s in self.sources]

    def set_epoch(self, epoch: int) -> None:
        """Pass the epoch to the sources that draw their pairs per epoch."""
        for s in self.sources:
            if hasattr(s, "set_epoch"):
                s.set_epoch(epoch)


def as_pair_set(items) -> PairSet:
    """A :class:`PairSet` from a list of ``(pairs_parquet, clouds_zarr)`` tuples and/or
    pair sources (:class:`ArrayPairs`, :class:`ZarrPairs`, :class:`Pair`)."""
    if isinstance(items, PairSet):
        return items
    sources = []
    loose: list[Pair] = []
    for item in items or []:
        if isinstance(item, Pair):
            loose.append(item)
            continue
        if loose:
            sources.append(ArrayPairs.from_pairs(loose))
            loose = []
        if isinstance(item, tuple | list) and len(item) == 2:
            sources.append(ZarrPairs(item[0], item[1]))
        elif hasattr(item, "__getitem__") and hasattr(item, "__len__"):
            sources.append(item)
        else:
            raise TypeError(f"cannot read pairs from {item!r}")
    if loose:
        sources.append(ArrayPairs.from_pairs(loose))
    return PairSet(sources)


@dataclass
class Voxels:
    """A cloud voxelised at ``voxel_size`` metres.

    Attributes:
        coords: (M, 3) int64 voxel indices ``floor(xyz / voxel_size)``.
        index: (M,) row of the representative input point of each voxel (its first point).
        inverse: (N,) voxel row of every input point.
        points: (M, 3) float64 representative points (metres, the input frame).
    """

    coords: np.ndarray
    index: np.ndarray
    inverse: np.ndarray
    points: np.ndarray

    def __len__(self) -> int:
        return len(self.coords)


def voxelize(points: np.ndarray, voxel_size: float = 1.0) -> Voxels:
    """Voxelise (N, 3) points (metres): voxel = ``floor(xyz / voxel_size)``.

    Voxels are ordered by the first input point falling in them (MinkowskiEngine's
    ``sparse_quantize`` order); the representative point of a voxel is that first point.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    c = np.floor(p / float(voxel_size)).astype(np.int64)
    _, first, inv = np.unique(c, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    index = first[order]
    return Voxels(coords=c[index], index=index, inverse=rank[inv], points=p[index])


def ground_truth_matches(
    points_src: np.ndarray, points_ref: np.ndarray, T_ref_src: np.ndarray, radius_m: float
) -> np.ndarray:
    """All (i_src, j_ref) with ``||T_ref_src p_src_i - p_ref_j|| <= radius_m``, (K, 2) int64.

    Rows are sorted by source then reference index (a radius search, as the authors'
    ``get_matching_indices``).
    """
    T = np.asarray(T_ref_src, dtype=np.float64)
    src = np.asarray(points_src, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    tree_ref = cKDTree(np.asarray(points_ref, dtype=np.float64))
    tree_src = cKDTree(src)
    pairs = tree_src.query_ball_tree(tree_ref, r=float(radius_m))
    counts = np.fromiter((len(p) for p in pairs), dtype=np.int64, count=len(pairs))
    if counts.sum() == 0:
        return np.zeros((0, 2), dtype=np.int64)
    i = np.repeat(np.arange(len(pairs), dtype=np.int64), counts)
    j = np.fromiter((k for p in pairs for k in sorted(p)), dtype=np.int64, count=counts.sum())
    return np.stack([i, j], axis=1)


def subsample(points: np.ndarray, max_points: int | None, rng: np.random.Generator) -> np.ndarray:
    """A random subset of at most ``max_points`` rows (without replacement, order kept)."""
    if max_points is None or len(points) <= max_points:
        return points
    sel = np.sort(rng.choice(len(points), size=int(max_points), replace=False))
    return points[sel]


def _heightfield(rng: np.random.Generator, n_waves: int = 24):
    """A random smooth seafloor z(x, y) (metres): sum of plane waves, 4-40 m wavelengths,
    amplitudes up to 6 % of the wavelength, on a gentle random slope, 40 m deep."""
    wavelengths = rng.uniform(4.0, 40.0, n_waves)
    angles = rng.uniform(0, 2 * np.pi, n_waves)
    phases = rng.uniform(0, 2 * np.pi, n_waves)
    amps = 0.06 * wavelengths * rng.uniform(0.3, 1.0, n_waves)
    k = (2 * np.pi / wavelengths)[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    slope = rng.normal(0, 0.03, 2)

    def z(xy: np.ndarray) -> np.ndarray:
        return (np.sin(xy @ k.T + phases) * amps).sum(axis=1) + xy @ slope - 40.0

    return z


def make_synthetic_pair(
    seed: int = 0,
    *,
    size_m: tuple[float, float] = (100.0, 60.0),
    n_points: int = 7000,
    overlap_shift_m: float = 15.0,
    yaw_max_deg: float = 10.0,
    shift_max_m: float = 3.0,
    jitter_m: tuple[float, float, float] = (0.05, 0.05, 0.02),
    yaw_deg: float | None = None,
    shift_m: tuple[float, float, float] | None = None,
    pair_id: str | None = None,
) -> Pair:
    """A synthetic bathymetric pair: a smooth random 2.5-D seafloor heightfield.

    The reference samples ``n_points`` uniformly over a ``size_m`` (x, y) patch; the source
    samples the same number over the patch shifted by ``overlap_shift_m`` along x (so the
    two overlap by ``1 - overlap_shift_m / size_m[0]``), is rigidly moved by a yaw in
    ``[-yaw_max_deg, yaw_max_deg]`` and a horizontal shift of at most ``shift_max_m`` per
    axis (the ground truth undoes that move), and both get Gaussian jitter (metres, per
    axis). ``yaw_deg`` / ``shift_m`` fix the move instead of drawing it. Both clouds are
    expressed in the pair frame (the joint centroid subtracted).
    """
    rng = np.random.default_rng(seed)
    z = _heightfield(rng)
    w, h = size_m
    xy_ref = rng.uniform([0.0, 0.0], [w, h], (n_points, 2))
    xy_src = rng.uniform([overlap_shift_m, 0.0], [w + overlap_shift_m, h], (n_points, 2))
    ref = np.c_[xy_ref, z(xy_ref)]
    src_world = np.c_[xy_src, z(xy_src)]
    centroid = np.r_[ref, src_world].mean(axis=0)
    ref = ref - centroid
    src_world = src_world - centroid
    yaw_draw = rng.uniform(-yaw_max_deg, yaw_max_deg)
    yaw = np.deg2rad(yaw_draw if yaw_deg is None else yaw_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.r_[rng.uniform(-shift_max_m, shift_max_m, 2), rng.uniform(-0.5, 0.5)]
    if shift_m is not None:
        t = np.asarray(shift_m, dtype=np.float64).reshape(3)
    T_ref_src = np.eye(4)
    T_ref_src[:3, :3] = R
    T_ref_src[:3, 3] = t
    # src_world = R p_src + t  =>  p_src = R^T (src_world - t)
    src = (src_world - t) @ R
    sigma = np.asarray(jitter_m, dtype=np.float64)
    ref = ref + rng.normal(0.0, 1.0, ref.shape) * sigma
    src = src + rng.normal(0.0, 1.0, src.shape) * sigma
    return Pair(pair_id or f"synthetic-{seed}", src, ref, T_ref_src)
