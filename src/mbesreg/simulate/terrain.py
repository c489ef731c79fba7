"""Seafloor models for the survey simulator.

:class:`TiledTerrain` is the machinery every procedural seafloor shares: heights on a global
lattice (0.5 m by default) generated in fixed tiles, so every tile is a pure function of
(seed, tile index) and neighbouring tiles agree; between lattice nodes heights are bilinear.
The presets built on it are :class:`ProceduralTerrain` (``glacial``, below) and those of
:mod:`mbesreg.simulate.presets` (``sediment_plain``, ``sand_waves``, ``rocky``, ``canyon``).

:class:`ProceduralTerrain` is a stand-in for the seafloor in front of the Dotson ice shelf:
a base depth with a regional slope, spectral (fBm) roughness, mega-scale glacial lineations
(long parallel ridges along an ice-flow direction), curvilinear iceberg ploughmarks with
berms, a few escarpments and scattered mounds.

:class:`GridTerrain` samples a real gridded surface instead (a BAG file); its no-data cells
are not surveyable (a beam that lands there has no return).

Coordinates are local survey metres (x east, y north); heights are elevations (m, up).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .noise import fbm, gradient_noise

__all__ = [
    "GridTerrain",
    "Mounds",
    "ProceduralTerrain",
    "SeafloorConfig",
    "TerrainConfig",
    "TiledTerrain",
    "curve_points",
    "load_bag",
]


@dataclass(frozen=True)
class SeafloorConfig:
    """What every procedural seafloor has: its lattice, a base elevation and a regional
    slope (deepening towards ``slope_azimuth_deg``, clockwise from north), fBm roughness
    (:meth:`TiledTerrain._add_fbm`) and its tiles (lengths in metres)."""

    resolution_m: float = 0.5
    base_elevation_m: float = -850.0
    slope_percent: float = 0.5
    slope_azimuth_deg: float = 200.0
    roughness_amplitude_m: float = 1.0
    roughness_wavelength_max_m: float = 2000.0
    roughness_wavelength_min_m: float = 4.0
    roughness_hurst: float = 1.0
    tile_size_m: float = 256.0


@dataclass(frozen=True)
class TerrainConfig(SeafloorConfig):
    """Parameters of the ``glacial`` seafloor (lengths in metres, angles in degrees)."""

    slope_percent: float = 6.0
    roughness_amplitude_m: float = 20.0
    roughness_wavelength_min_m: float = 2.0
    roughness_hurst: float = 0.7
    msgl_amplitude_m: float = 4.0
    msgl_wavelength_m: float = 180.0
    msgl_azimuth_deg: float = 35.0
    ploughmarks_per_km2: float = 12.0
    ploughmark_width_m: tuple[float, float] = (20.0, 70.0)
    ploughmark_depth_m: tuple[float, float] = (2.0, 8.0)
    escarpments_per_km2: float = 0.6
    escarpment_height_m: tuple[float, float] = (4.0, 14.0)
    mounds_per_km2: float = 60.0
    mound_height_m: tuple[float, float] = (1.0, 4.0)
    mound_radius_m: tuple[float, float] = (3.0, 12.0)


def curve_points(rng, bounds, n_curves, length_range, step_m, heading_mean, heading_spread):
    """Random smooth curvilinear paths, sampled every ``step_m``.

    Returns ``(points (M, 2), curve id (M,), arclength (M,), unit tangent (M, 2))``;
    ``heading_mean`` is an ENU angle (radians from +x, counter-clockwise), each curve's
    initial heading drawn within ``heading_spread`` of it.
    """
    x0, x1, y0, y1 = bounds
    pts, ids, arcs, tangents = [], [], [], []
    for k in range(n_curves):
        length = rng.uniform(*length_range)
        n = max(int(length / step_m), 2)
        start = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        h0 = heading_mean + rng.uniform(-heading_spread, heading_spread)
        # smooth random walk of the heading: curvature as integrated low-pass noise
        kappa = np.cumsum(rng.normal(0.0, 1.0, n)) * (0.004 * step_m / np.sqrt(n))
        kappa -= np.linspace(0.0, kappa[-1], n) * 0.5
        heading = h0 + np.cumsum(kappa) * step_m / 50.0
        d = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        p = start + np.cumsum(d * step_m, axis=0) - d[0] * step_m
        pts.append(p)
        tangents.append(d)
        ids.append(np.full(n, k))
        arcs.append(np.arange(n) * step_m)
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), np.zeros((0, 2))
    return np.concatenate(pts), np.concatenate(ids), np.concatenate(arcs), np.concatenate(tangents)


class Mounds:
    """Scattered Gaussian mounds (or boulders): ``h exp(-(d / r)^2)`` around random centres.

    ``per_km2`` centres are drawn uniformly over ``bounds`` (a Poisson count), each with a
    height in ``height_m`` and a radius in ``radius_m`` (uniform ranges).
    """

    def __init__(self, rng, bounds, per_km2: float, height_m, radius_m):
        x0, x1, y0, y1 = bounds
        area_km2 = (x1 - x0) * (y1 - y0) / 1e6
        n = rng.poisson(per_km2 * area_km2)
        self.xy = np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], axis=1)
        self.tree = cKDTree(self.xy) if n else None
        self.h = rng.uniform(*height_m, size=max(n, 1))
        self.r = rng.uniform(*radius_m, size=max(n, 1))

    def on_nodes(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Summed mound heights (m) at the nodes ``x``, ``y`` (any shape; zeros if none)."""
        h = self.heights(np.stack([x.ravel(), y.ravel()], axis=1))
        return np.zeros(x.shape) if h is None else h.reshape(x.shape)

    def heights(self, q: np.ndarray) -> np.ndarray | None:
        """Summed mound heights (m) at the points ``q`` (M, 2); None when there are none."""
        if self.tree is None:
            return None
        # the few nearest mounds of each node (they are sparse: k = 4 is plenty)
        k = min(4, len(self.xy))
        d, i = self.tree.query(q, k=k, distance_upper_bound=3.0 * self.r.max())
        d = d.reshape(len(q), k)
        i = i.reshape(len(q), k)
        ok = np.isfinite(d)
        j = np.where(ok, i, 0)
        bump = self.h[j] * np.exp(-((d / self.r[j]) ** 2))
        return np.where(ok, bump, 0.0).sum(axis=1)


class TiledTerrain:
    """A procedural seafloor on a global lattice, generated and cached in fixed tiles.

    Subclasses set ``config`` (with ``resolution_m`` and ``tile_size_m``) and ``seed`` and
    implement ``_surface(xs, ys)``: the elevation (m) on the lattice ``xs`` x ``ys``.
    """

    config: SeafloorConfig
    seed: int

    def _init_tiles(self) -> None:
        self._tiles: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self._max_tiles = 64

    def _setup(self, config: SeafloorConfig, seed: int, bounds, margin_m: float) -> None:
        """Keep the parameters and the seed; ``bounds`` widened by ``margin_m``."""
        self.config = config
        self.seed = int(seed)
        x0, x1, y0, y1 = bounds
        self.bounds = (x0 - margin_m, x1 + margin_m, y0 - margin_m, y1 + margin_m)
        self._init_tiles()

    def _base(self, xs: np.ndarray, ys: np.ndarray, seed_offset: int) -> np.ndarray:
        """The regional slope plus the fBm roughness of :class:`SeafloorConfig`'s keys
        (roughness octaves seeded from ``seed + seed_offset``)."""
        c = self.config
        z = self._slope_plane(xs, ys, c.base_elevation_m, c.slope_percent, c.slope_azimuth_deg)
        return self._add_fbm(z, xs, ys, c.roughness_amplitude_m, c.roughness_wavelength_max_m,
                             c.roughness_wavelength_min_m, c.roughness_hurst,
                             self.seed + seed_offset)  # fmt: skip

    def _surface(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    # -- components, each evaluated on a globally aligned lattice of its own spacing ---------
    @staticmethod
    def _on_lattice(fn, xs: np.ndarray, ys: np.ndarray, spacing: float) -> np.ndarray:
        """``fn`` on a coarse lattice at multiples of ``spacing``, bilinear onto xs x ys.

        Coarse nodes sit at global multiples of ``spacing``, so two tiles sharing an edge
        interpolate the same coarse values there and agree exactly.
        """
        if spacing <= xs[1] - xs[0] + 1e-9:
            X, Y = np.meshgrid(xs, ys, indexing="ij")
            return fn(X, Y)
        i0 = int(np.floor(xs[0] / spacing))
        i1 = int(np.ceil(xs[-1] / spacing))
        j0 = int(np.floor(ys[0] / spacing))
        j1 = int(np.ceil(ys[-1] / spacing))
        cx = np.arange(i0, i1 + 1) * spacing
        cy = np.arange(j0, j1 + 1) * spacing
        CX, CY = np.meshgrid(cx, cy, indexing="ij")
        coarse = fn(CX, CY)
        fx = xs / spacing - i0
        fy = ys / spacing - j0
        ia = np.minimum(np.floor(fx).astype(np.int64), coarse.shape[0] - 2)
        ja = np.minimum(np.floor(fy).astype(np.int64), coarse.shape[1] - 2)
        u = (fx - ia)[:, None]
        v = (fy - ja)[None, :]
        c00 = coarse[np.ix_(ia, ja)]
        c10 = coarse[np.ix_(ia + 1, ja)]
        c01 = coarse[np.ix_(ia, ja + 1)]
        c11 = coarse[np.ix_(ia + 1, ja + 1)]
        return (c00 * (1 - u) + c10 * u) * (1 - v) + (c01 * (1 - u) + c11 * u) * v

    def _slope_plane(self, xs, ys, base_m: float, slope_percent: float, azimuth_deg: float):
        """``base_m`` deepening by ``slope_percent`` towards ``azimuth_deg`` (from north)."""
        az = np.radians(azimuth_deg)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        return base_m - slope_percent / 100.0 * (np.sin(az) * X + np.cos(az) * Y)

    def _add_fbm(self, z, xs, ys, amplitude_m, wavelength_max_m, wavelength_min_m, hurst, seed):
        """Add fBm roughness to ``z`` in place, octave by octave from the longest wavelength.

        Each octave is gradient noise on a lattice of an eighth of its wavelength (seed
        ``seed + 7919 octave``, rotated by the golden angle so lattice artefacts do not line
        up), its amplitude ``amplitude_m 2^(-hurst octave)``.
        """
        res = xs[1] - xs[0]
        lam = float(wavelength_max_m)
        amp = amplitude_m
        gain = 2.0 ** (-hurst)
        octave = 0
        while lam >= wavelength_min_m:
            oseed = seed + 7919 * octave
            ang = 2.39996323 * octave  # the golden angle
            ca, sa = np.cos(ang), np.sin(ang)

            def octave_fn(x, y, lam=lam, seed=oseed, ca=ca, sa=sa):
                return gradient_noise((ca * x - sa * y) / lam, (sa * x + ca * y) / lam, seed)

            z += amp * self._on_lattice(octave_fn, xs, ys, max(res, lam / 8.0))
            lam *= 0.5
            amp *= gain
            octave += 1
        return z

    # -- the lattice ---------------------------------------------------------------------------
    def _tile(self, tx: int, ty: int) -> np.ndarray:
        key = (tx, ty)
        if key in self._tiles:
            self._tiles.move_to_end(key)
            return self._tiles[key]
        c = self.config
        n = round(c.tile_size_m / c.resolution_m)
        xs = (tx * n + np.arange(n + 1)) * c.resolution_m
        ys = (ty * n + np.arange(n + 1)) * c.resolution_m
        t = self._surface(xs, ys).astype(np.float32)
        self._tiles[key] = t
        if len(self._tiles) > self._max_tiles:
            self._tiles.popitem(last=False)
        return t

    def grid(self, x_min: float, x_max: float, y_min: float, y_max: float):
        """The lattice over a box: ``(x0, y0, res, Z)`` with Z[i, j] at (x0 + i res, y0 + j res)."""
        c = self.config
        res = c.resolution_m
        n = round(c.tile_size_m / res)
        i0 = int(np.floor(x_min / res)) - 1
        i1 = int(np.ceil(x_max / res)) + 1
        j0 = int(np.floor(y_min / res)) - 1
        j1 = int(np.ceil(y_max / res)) + 1
        Z = np.empty((i1 - i0 + 1, j1 - j0 + 1), dtype=np.float32)
        for tx in range(i0 // n, i1 // n + 1):
            for ty in range(j0 // n, j1 // n + 1):
                tile = self._tile(tx, ty)
                a0, a1 = max(i0, tx * n), min(i1, tx * n + n)
                b0, b1 = max(j0, ty * n), min(j1, ty * n + n)
                if a0 > a1 or b0 > b1:
                    continue
                Z[a0 - i0 : a1 - i0 + 1, b0 - j0 : b1 - j0 + 1] = tile[
                    a0 - tx * n : a1 - tx * n + 1, b0 - ty * n : b1 - ty * n + 1
                ]
        return i0 * res, j0 * res, res, Z

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Elevation (m) at arbitrary points, bilinear between lattice nodes."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if x.size == 0:
            return np.zeros(x.shape)
        g = self.grid(float(x.min()), float(x.max()), float(y.min()), float(y.max()))
        return bilinear(g, x, y)


class ProceduralTerrain(TiledTerrain):
    """The ``glacial`` seafloor, deterministic from ``seed``.

    Physical analogue: the glaciated inner shelf in front of the Dotson ice shelf (Amundsen
    Sea): a sediment-draped floor at ~850 m depth with mega-scale glacial lineations left by
    fast ice flow, iceberg ploughmarks, small escarpments and mounds.

    ``bounds`` (x_min, x_max, y_min, y_max, local metres) is the area in which discrete
    landforms (ploughmarks, escarpments, mounds) are placed; the continuous components
    extend everywhere.
    """

    def __init__(self, config: TerrainConfig, seed: int, bounds: tuple[float, float, float, float]):
        self.config = config
        self.seed = int(seed)
        x0, x1, y0, y1 = bounds
        margin = 500.0
        self.bounds = (x0 - margin, x1 + margin, y0 - margin, y1 + margin)
        area_km2 = (self.bounds[1] - self.bounds[0]) * (self.bounds[3] - self.bounds[2]) / 1e6
        rng = np.random.default_rng([self.seed, 0x7E44A1])
        c = config
        # iceberg ploughmarks: curvilinear furrows with berms, mostly along one drift direction
        n_pm = rng.poisson(c.ploughmarks_per_km2 * area_km2)
        p, ids, arc, tan = curve_points(
            rng, self.bounds, n_pm, (400.0, 3000.0), 4.0, np.radians(c.msgl_azimuth_deg + 60), 1.2
        )
        self._pm_tree = cKDTree(p) if len(p) else None
        self._pm_id = ids
        self._pm_arc = arc
        self._pm_width = rng.uniform(*c.ploughmark_width_m, size=max(n_pm, 1))
        self._pm_depth = rng.uniform(*c.ploughmark_depth_m, size=max(n_pm, 1))
        self._pm_phase = rng.uniform(0, 2 * np.pi, size=max(n_pm, 1))
        # escarpments: smooth steps across curved lines, fading away from the line
        n_es = rng.poisson(c.escarpments_per_km2 * area_km2)
        p, ids, _, tan = curve_points(rng, self.bounds, n_es, (300.0, 1500.0), 5.0, 0.0, np.pi)
        self._es_tree = cKDTree(p) if len(p) else None
        self._es_pts = p
        self._es_tan = tan
        self._es_id = ids
        self._es_height = rng.uniform(*c.escarpment_height_m, size=max(n_es, 1))
        self._es_width = rng.uniform(3.0, 12.0, size=max(n_es, 1))
        # mounds and boulders
        self._mounds = Mounds(
            rng, self.bounds, c.mounds_per_km2, c.mound_height_m, c.mound_radius_m
        )
        self._init_tiles()

    def _surface(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Elevation (m) on the lattice xs x ys (1-D node coordinates, local metres)."""
        c = self.config
        res = xs[1] - xs[0]
        # regional slope (deepening towards slope_azimuth, clockwise from north) and fBm
        z = self._base(xs, ys, 1)
        if c.msgl_amplitude_m > 0:
            z += c.msgl_amplitude_m * self._on_lattice(self._msgl, xs, ys, max(res, 2.0))
        z += self._on_lattice(self._landforms, xs, ys, max(res, 1.0))
        return z

    def _msgl(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Mega-scale glacial lineations: sharpened parallel ridges along the flow azimuth."""
        c = self.config
        fa = np.radians(c.msgl_azimuth_deg)
        u = np.sin(fa) * x + np.cos(fa) * y  # along flow
        v = np.cos(fa) * x - np.sin(fa) * y  # across flow
        wander = 60.0 * fbm(u, v, self.seed + 2, wavelength_max_m=3000, wavelength_min_m=400)
        ridge = np.cos(2 * np.pi * (v + wander) / c.msgl_wavelength_m)
        ridge = np.sign(ridge) * np.abs(ridge) ** 0.6
        strength = 0.6 + 1.2 * fbm(
            u / 4.0, v, self.seed + 3, wavelength_max_m=800, wavelength_min_m=200
        )
        return np.clip(strength, 0.0, 1.5) * ridge

    # -- discrete landforms ------------------------------------------------------------------
    def _landforms(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        q = np.stack([x.ravel(), y.ravel()], axis=1)
        z = np.zeros(len(q))
        if self._pm_tree is not None:
            wmax = float(self._pm_width.max())
            d, i = self._pm_tree.query(q, distance_upper_bound=2.0 * wmax)
            ok = np.isfinite(d)
            k = self._pm_id[i[ok]]
            w = self._pm_width[k]
            depth = self._pm_depth[k] * (
                0.7 + 0.3 * np.cos(self._pm_arc[i[ok]] / 300.0 + self._pm_phase[k])
            )
            r = d[ok]
            trough = -depth * np.exp(-((r / (0.45 * w)) ** 2))
            berm = 0.35 * depth * np.exp(-(((r - 0.85 * w) / (0.25 * w)) ** 2))
            z[ok] += trough + berm
        if self._es_tree is not None:
            d, i = self._es_tree.query(q, distance_upper_bound=400.0)
            ok = np.isfinite(d)
            j = i[ok]
            k = self._es_id[j]
            rel = q[ok] - self._es_pts[j]
            side = self._es_tan[j, 0] * rel[:, 1] - self._es_tan[j, 1] * rel[:, 0]
            fade = np.exp(-((d[ok] / 250.0) ** 2))
            z[ok] += 0.5 * self._es_height[k] * np.tanh(side / self._es_width[k]) * fade
        mounds = self._mounds.heights(q)
        if mounds is not None:
            z += mounds
        return z.reshape(x.shape)


def bilinear(grid, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation in a ``(x0, y0, res, Z)`` grid; NaN outside it or next to NaN."""
    x0, y0, res, Z = grid
    fx = (np.asarray(x) - x0) / res
    fy = (np.asarray(y) - y0) / res
    i = np.floor(fx).astype(np.int64)
    j = np.floor(fy).astype(np.int64)
    inside = (i >= 0) & (j >= 0) & (i < Z.shape[0] - 1) & (j < Z.shape[1] - 1)
    ic = np.clip(i, 0, Z.shape[0] - 2)
    jc = np.clip(j, 0, Z.shape[1] - 2)
    u = fx - ic
    v = fy - jc
    z00 = Z[ic, jc]
    z10 = Z[ic + 1, jc]
    z01 = Z[ic, jc + 1]
    z11 = Z[ic + 1, jc + 1]
    out = (z00 * (1 - u) + z10 * u) * (1 - v) + (z01 * (1 - u) + z11 * u) * v
    return np.where(inside, out, np.nan)


class GridTerrain:
    """A real gridded surface (elevation up, NaN = no data), bilinear between cells.

    ``x0, y0`` is the local position of cell [0, 0]'s centre; rows run along x.
    """

    def __init__(self, Z: np.ndarray, resolution_m: float, x0: float = 0.0, y0: float = 0.0):
        self.Z = np.asarray(Z, dtype=np.float32)
        self.resolution_m = float(resolution_m)
        self.x0 = float(x0)
        self.y0 = float(y0)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        r = self.resolution_m
        return (
            self.x0,
            self.x0 + (self.Z.shape[0] - 1) * r,
            self.y0,
            self.y0 + (self.Z.shape[1] - 1) * r,
        )

    def grid(self, x_min, x_max, y_min, y_max):
        return self.x0, self.y0, self.resolution_m, self.Z

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return bilinear(self.grid(0, 0, 0, 0), x, y)


def load_bag(path: str | Path) -> GridTerrain:
    """Read a BAG (HDF5) surface: ``BAG_root/elevation``, 1.0e6 = no data.

    The grid is placed with cell [0, 0] at the local origin (x east along the BAG's
    columns, y north along its rows); the resolution is read from the BAG metadata's
    ``resolution`` element when present, else 1 m is assumed and recorded in the error.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: BAG file not found")
    try:
        with h5py.File(path, "r") as f:
            elev = f["BAG_root/elevation"][...].astype(np.float64)
            meta = f["BAG_root/metadata"][...] if "BAG_root/metadata" in f else None
    except (OSError, KeyError) as e:
        raise ValueError(f"{path}: not a readable BAG file ({e})") from e
    elev[elev >= 1.0e6 - 1] = np.nan
    res = _bag_resolution(meta)
    if res is None:
        raise ValueError(f"{path}: cannot find the grid resolution in the BAG metadata")
    # BAG rows run south -> north (y), columns west -> east (x): transpose to [x, y]
    return GridTerrain(elev.T, res)


def _bag_resolution(meta) -> float | None:
    import re

    if meta is None:
        return None
    text = b"".join(np.asarray(meta).ravel().tolist()).decode("utf-8", "replace")
    m = re.search(r"<gmd:resolution>\s*<gco:Measure[^>]*>\s*([0-9.eE+-]+)", text)
    if m:
        return float(m.group(1))
    m = re.search(r"resolution[^0-9]{0,200}?([0-9]+\.?[0-9]*)", text)
    return float(m.group(1)) if m else None
