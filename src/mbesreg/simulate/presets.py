"""Seafloor presets beyond the glacial one: a sediment plain, sand waves, rock, a canyon.

Each preset is a :class:`~mbesreg.simulate.terrain.TiledTerrain` (heights on a global
0.5 m lattice in fixed tiles, a pure function of the seed and the tile) with its own
parameter dataclass; ``simulator.<preset>`` in the config holds its parameters and
``simulator.terrain`` (or a block's ``terrain``) picks it. :data:`TERRAINS` lists every
seafloor the simulator offers, ``glacial`` (:class:`~mbesreg.simulate.terrain.
ProceduralTerrain`) and ``bag`` (a real gridded surface) included; ``procedural`` is the
historical name of ``glacial``. :func:`tile_statistics` measures a patch of any of them.

Lengths in metres, angles in degrees (azimuths clockwise from north), slopes in percent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .noise import gradient_noise
from .terrain import Mounds, SeafloorConfig, TiledTerrain, curve_points

__all__ = [
    "PRESETS",
    "TERRAINS",
    "TERRAIN_ALIASES",
    "CanyonConfig",
    "CanyonTerrain",
    "RockyConfig",
    "RockyTerrain",
    "SandWavesConfig",
    "SandWavesTerrain",
    "SedimentPlainConfig",
    "SedimentPlainTerrain",
    "canonical_terrain",
    "tile_statistics",
]

#: Every seafloor the simulator offers (``simulator.terrain``, a block's ``terrain``).
TERRAINS = ("glacial", "sediment_plain", "sand_waves", "rocky", "canyon", "bag")
#: Other accepted names: ``procedural`` is ``glacial``.
TERRAIN_ALIASES = {"procedural": "glacial"}

_MARGIN_M = 500.0


def canonical_terrain(name: str) -> str:
    """The preset a terrain name stands for (``procedural`` -> ``glacial``); ValueError else."""
    name = TERRAIN_ALIASES.get(name, name)
    if name not in TERRAINS:
        known = ", ".join([*TERRAINS, *TERRAIN_ALIASES])
        raise ValueError(f"unknown terrain {name!r} (choose from {known})")
    return name


@dataclass(frozen=True)
class SedimentPlainConfig(SeafloorConfig):
    """Parameters of the ``sediment_plain`` seafloor (see :class:`SedimentPlainTerrain`)."""

    roughness_amplitude_m: float = 3.0
    roughness_hurst: float = 0.9
    mounds_per_km2: float = 15.0
    mound_height_m: tuple[float, float] = (0.3, 1.2)
    mound_radius_m: tuple[float, float] = (4.0, 12.0)


class SedimentPlainTerrain(TiledTerrain):
    """A low-relief plain with sparse small mounds.

    Physical analogue: a hemipelagic mud plain (a basin floor or an abyssal plain draped by
    fine sediment), nearly flat over hundreds of metres, with scattered small mounds
    (carbonate or biogenic mounds, dropstones under drape). A gentle regional slope,
    smooth fBm undulations (``hurst`` 1: relief falls off fast at short wavelengths) and
    ``mounds_per_km2`` Gaussian mounds; well under 2 m of relief within a submap.
    """

    def __init__(self, config: SedimentPlainConfig, seed: int, bounds):
        self._setup(config, seed, bounds, _MARGIN_M)
        rng = np.random.default_rng([self.seed, 0x5ED1])
        c = config
        self._mounds = Mounds(
            rng, self.bounds, c.mounds_per_km2, c.mound_height_m, c.mound_radius_m
        )

    def _surface(self, xs, ys):
        z = self._base(xs, ys, 101)
        z += self._on_lattice(self._mounds.on_nodes, xs, ys, max(xs[1] - xs[0], 1.0))
        return z


@dataclass(frozen=True)
class SandWavesConfig(SeafloorConfig):
    """Parameters of the ``sand_waves`` seafloor (see :class:`SandWavesTerrain`); the
    roughness is the smooth background (:class:`SeafloorConfig`'s defaults)."""

    wavelength_m: float = 30.0
    height_m: float = 1.5
    height_variation: float = 0.5
    asymmetry: float = 0.4
    crest_azimuth_deg: float = 150.0
    crest_warp_m: float = 40.0
    crest_warp_wavelength_m: float = 800.0
    variation_wavelength_m: float = 400.0


class SandWavesTerrain(TiledTerrain):
    """Periodic bedforms: long straight-ish crests, ``wavelength_m`` apart.

    Physical analogue: a field of large subaqueous dunes on a sandy shelf or in a tidal
    channel (wavelength 10-100 m, height 0.4-4 m), their crests normal to the dominant
    current. Crests run along ``crest_azimuth_deg``; the phase across them is the
    coordinate across the crests warped by smooth noise of amplitude ``crest_warp_m`` and
    scale ``crest_warp_wavelength_m``, so the crest direction and spacing drift slowly
    (a few degrees and percent over hundreds of metres). The profile
    ``cos(phi + asymmetry sin phi)`` steepens one flank (the lee side); the crest-to-trough
    height is ``height_m (1 + height_variation n)``, n smooth noise of scale
    ``variation_wavelength_m``. Over a gentle slope and smooth fBm undulations. Nearly
    one-dimensional: a shift along the crests changes almost nothing.
    """

    def __init__(self, config: SandWavesConfig, seed: int, bounds):
        self._setup(config, seed, bounds, _MARGIN_M)

    def _surface(self, xs, ys):
        c = self.config
        res = xs[1] - xs[0]
        z = self._base(xs, ys, 201)
        spacing = max(res, min(1.0, c.wavelength_m / 16.0))
        z += self._on_lattice(self._waves, xs, ys, spacing)
        return z

    def _waves(self, x, y):
        c = self.config
        a = np.radians(c.crest_azimuth_deg)
        u = np.sin(a) * x + np.cos(a) * y  # along the crests
        v = np.cos(a) * x - np.sin(a) * y  # across the crests
        L = c.crest_warp_wavelength_m
        warp = c.crest_warp_m * (
            gradient_noise(u / L, v / L, self.seed + 202)
            + 0.5 * gradient_noise(u / (0.5 * L), v / (0.5 * L), self.seed + 203)
        )
        phi = 2.0 * np.pi * (v + warp) / c.wavelength_m
        profile = np.cos(phi + c.asymmetry * np.sin(phi))
        Lh = c.variation_wavelength_m
        n = gradient_noise(u / Lh, v / Lh, self.seed + 204) / 0.5
        height = c.height_m * np.clip(1.0 + c.height_variation * n, 0.1, None)
        return 0.5 * height * profile


@dataclass(frozen=True)
class RockyConfig(SeafloorConfig):
    """Parameters of the ``rocky`` seafloor (see :class:`RockyTerrain`)."""

    slope_percent: float = 3.0
    roughness_amplitude_m: float = 14.0
    roughness_wavelength_max_m: float = 1000.0
    roughness_wavelength_min_m: float = 1.0
    roughness_hurst: float = 0.45
    outcrop_amplitude_m: float = 6.0
    outcrop_wavelength_m: float = 80.0
    boulders_per_km2: float = 3000.0
    boulder_height_m: tuple[float, float] = (0.5, 2.5)
    boulder_radius_m: tuple[float, float] = (0.8, 3.0)


class RockyTerrain(TiledTerrain):
    """Rough outcrops and boulders: strong relief down to metre wavelengths.

    Physical analogue: exposed crystalline bedrock of a glacially scoured inner shelf or a
    fjord sill: knobbly outcrops with sharp ridges, joints and boulder fields. fBm with a
    low ``roughness_hurst`` (0.45: amplitude falls off slowly, so metre-scale relief stays
    strong), ridged outcrops (``outcrop_amplitude_m (1 - |2 n|)^2`` over three octaves from
    ``outcrop_wavelength_m``: sharp crests, rounded hollows) and ``boulders_per_km2``
    boulders.
    """

    def __init__(self, config: RockyConfig, seed: int, bounds):
        self._setup(config, seed, bounds, _MARGIN_M)
        rng = np.random.default_rng([self.seed, 0x20C4])
        c = config
        self._boulders = Mounds(
            rng, self.bounds, c.boulders_per_km2, c.boulder_height_m, c.boulder_radius_m
        )

    def _surface(self, xs, ys):
        c = self.config
        res = xs[1] - xs[0]
        z = self._base(xs, ys, 301)
        lam, amp = c.outcrop_wavelength_m, c.outcrop_amplitude_m
        for octave in range(3):

            def ridged(x, y, lam=lam, seed=self.seed + 302 + octave):
                return (1.0 - np.abs(2.0 * gradient_noise(x / lam, y / lam, seed))) ** 2

            z += amp * self._on_lattice(ridged, xs, ys, max(res, lam / 16.0))
            lam, amp = lam / 2.0, amp / 2.0
        z += self._on_lattice(self._boulders.on_nodes, xs, ys, res)
        return z


@dataclass(frozen=True)
class CanyonConfig(SeafloorConfig):
    """Parameters of the ``canyon`` seafloor (see :class:`CanyonTerrain`)."""

    slope_percent: float = 12.0
    roughness_amplitude_m: float = 8.0
    roughness_wavelength_min_m: float = 2.0
    roughness_hurst: float = 0.7
    channels_per_km2: float = 2.0
    channel_width_m: tuple[float, float] = (80.0, 200.0)
    channel_depth_m: tuple[float, float] = (15.0, 40.0)
    gullies_per_km2: float = 60.0
    gully_width_m: tuple[float, float] = (10.0, 30.0)
    gully_depth_m: tuple[float, float] = (1.5, 5.0)


class _Incisions:
    """Curvilinear incisions running near one heading: ``-depth exp(-(r / (0.4 w))^2)``.

    ``r`` is the distance to the incision's axis (sampled every ``step_m``); where several
    are near, the deepest counts (so the surface stays continuous).
    """

    def __init__(self, rng, bounds, per_km2, length_m, step_m, heading, spread, width, depth):
        x0, x1, y0, y1 = bounds
        n = rng.poisson(per_km2 * (x1 - x0) * (y1 - y0) / 1e6)
        p, ids, _, _ = curve_points(rng, bounds, n, length_m, step_m, heading, spread)
        self.tree = cKDTree(p) if len(p) else None
        self.ids = ids
        self.width = rng.uniform(*width, size=max(n, 1))
        self.depth = rng.uniform(*depth, size=max(n, 1))

    def heights(self, x, y):
        if self.tree is None:
            return np.zeros(x.shape)
        q = np.stack([x.ravel(), y.ravel()], axis=1)
        k = min(16, self.tree.n)
        d, i = self.tree.query(q, k=k, distance_upper_bound=1.5 * float(self.width.max()))
        d = d.reshape(len(q), k)
        i = i.reshape(len(q), k)
        ok = np.isfinite(d)
        c = self.ids[np.where(ok, i, 0)]
        cut = -self.depth[c] * np.exp(-((np.where(ok, d, 0.0) / (0.4 * self.width[c])) ** 2))
        return np.where(ok, cut, 0.0).min(axis=1).reshape(x.shape)


class CanyonTerrain(TiledTerrain):
    """A steep regional slope cut by channels and gullies running downslope.

    Physical analogue: the head of a submarine canyon system on a continental slope: a
    ``slope_percent`` (12 %, ~7 deg) slope incised by channels tens of metres deep and a
    hundred or two wide, and by many small gullies (a few metres deep, 10-30 m wide), all
    running down the slope (towards ``slope_azimuth_deg``, within ~15 deg for channels and
    ~25 deg for gullies), over fBm roughness.
    """

    def __init__(self, config: CanyonConfig, seed: int, bounds):
        self._setup(config, seed, bounds, 1500.0)  # channels start well outside the survey
        c = config
        rng = np.random.default_rng([self.seed, 0xCA2A])
        down = np.pi / 2.0 - np.radians(c.slope_azimuth_deg)  # ENU angle of the downslope
        self._channels = _Incisions(
            rng, self.bounds, c.channels_per_km2, (1500.0, 4000.0), 4.0, down, 0.25,
            c.channel_width_m, c.channel_depth_m,
        )  # fmt: skip
        self._gullies = _Incisions(
            rng, self.bounds, c.gullies_per_km2, (200.0, 800.0), 2.0, down, 0.45,
            c.gully_width_m, c.gully_depth_m,
        )  # fmt: skip

    def _surface(self, xs, ys):
        res = xs[1] - xs[0]
        z = self._base(xs, ys, 401)
        z += self._on_lattice(self._channels.heights, xs, ys, max(res, 2.0))
        z += self._on_lattice(self._gullies.heights, xs, ys, max(res, 1.0))
        return z


#: Preset name -> (parameter dataclass, terrain class) of the procedural presets here.
PRESETS = {
    "sediment_plain": (SedimentPlainConfig, SedimentPlainTerrain),
    "sand_waves": (SandWavesConfig, SandWavesTerrain),
    "rocky": (RockyConfig, RockyTerrain),
    "canyon": (CanyonConfig, CanyonTerrain),
}


def tile_statistics(Z: np.ndarray, resolution_m: float) -> dict:
    """Relief statistics of one height patch ``Z`` (nodes ``resolution_m`` apart, no NaN).

    * ``slope_percent``: the gradient of the least-squares plane (the regional slope);
    * ``relief_std_m``: the standard deviation of the heights after removing that plane;
    * ``relief_range_m``: their 0.5-99.5 percentile range;
    * ``rms_slope``: the RMS gradient magnitude of the plane-removed heights (m/m);
    * ``dominant_wavelength_m``, ``dominant_azimuth_deg``: the peak of the periodogram of
      the plane-removed, Hann-windowed heights (zero-padded to 4 times the size, DC
      excluded), as a wavelength and as the
      azimuth (0-180 deg from north) of the wave vector, normal to the crests;
    * ``short_relief_std_m``: the relief at wavelengths under 10 m (the periodogram's power
      there, as a standard deviation);
    * ``gradient_azimuth_deg``, ``anisotropy``: the principal direction (0-180 deg from
      north) of the plane-removed gradients' structure tensor ``mean(g g^T)`` and
      ``1 - lambda_min / lambda_max`` (1 for a one-dimensional surface, 0 for an isotropic
      one).
    """
    Z = np.asarray(Z, dtype=np.float64)
    nx, ny = Z.shape
    x = (np.arange(nx) - (nx - 1) / 2) * resolution_m
    y = (np.arange(ny) - (ny - 1) / 2) * resolution_m
    X, Y = np.meshgrid(x, y, indexing="ij")
    A = np.column_stack([X.ravel(), Y.ravel(), np.ones(X.size)])
    coef, *_ = np.linalg.lstsq(A, Z.ravel(), rcond=None)
    R = Z - (A @ coef).reshape(Z.shape)
    gx, gy = np.gradient(R, resolution_m)
    w = np.outer(np.hanning(nx), np.hanning(ny))
    # zero-padded 4x: the peak falls between the tile's own frequency bins
    px, py = 4 * nx, 4 * ny
    P = np.abs(np.fft.fft2(R * w, s=(px, py))) ** 2
    KX, KY = np.meshgrid(np.fft.fftfreq(px, resolution_m), np.fft.fftfreq(py, resolution_m),
                         indexing="ij")  # fmt: skip
    K = np.hypot(KX, KY)
    P[0, 0] = 0.0
    j = np.unravel_index(int(np.argmax(P)), P.shape)
    short = K > 0.1
    scale = np.sum(w**2) * 16
    J = np.array([[np.mean(gx * gx), np.mean(gx * gy)], [np.mean(gx * gy), np.mean(gy * gy)]])
    lam, vec = np.linalg.eigh(J)
    return {
        "slope_percent": float(100.0 * np.hypot(coef[0], coef[1])),
        "relief_std_m": float(R.std()),
        "relief_range_m": float(np.subtract(*np.percentile(R, [99.5, 0.5]))),
        "rms_slope": float(np.sqrt(np.mean(gx**2 + gy**2))),
        "dominant_wavelength_m": float(1.0 / K[j]),
        "dominant_azimuth_deg": float(np.degrees(np.arctan2(KX[j], KY[j])) % 180.0),
        "short_relief_std_m": float(np.sqrt(P[short].sum() / scale) / np.sqrt(R.size)),
        "gradient_azimuth_deg": float(np.degrees(np.arctan2(vec[0, 1], vec[1, 1])) % 180.0),
        "anisotropy": float(1.0 - lam[0] / lam[1]) if lam[1] > 0 else 0.0,
    }
