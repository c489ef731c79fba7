"""Georeferencing helpers shared by the sonar-file readers.

Frames and units used here (protocol section 0):

* **Geographic**: longitude / latitude in degrees on WGS 84 (EPSG:4326), as sonar files
  record them.
* **Grid**: a projected CRS, by default the UTM zone of the data (EPSG 326zz north,
  327zz south); x = easting, y = northing, metres.
* **Vessel-level frame** of one ping: origin at the ping's position (the vessel reference
  point), ``along`` positive forward along the heading, ``across`` positive to starboard,
  ``down`` positive down, all in metres and levelled (roll and pitch already removed).
* **Attitude**: roll positive starboard down, pitch positive bow up, heading clockwise from
  true north, degrees (:data:`mbesreg.io.base.NAV_FIELDS`).

The grid heading of a ping is its true heading minus the meridian convergence at the ping's
position, and offsets are scaled by the projection's point scale factor, so a 4 km swath lands
where a geodesic computation would put it (to centimetres) without projecting every beam.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pyproj

__all__ = [
    "beam_offsets_from_twtt",
    "check_projected_epsg",
    "grid_convergence_scale",
    "interp_angle_deg",
    "interp_linear",
    "lonlat_to_grid",
    "offsets_to_grid",
    "utm_epsg",
]


def utm_epsg(lon_deg: float, lat_deg: float) -> int:
    """EPSG code of the WGS 84 UTM zone holding a position (326zz north, 327zz south).

    Follows the standard zone rules, including the Norway (32V) and Svalbard (31X-37X)
    exceptions. Raises ValueError for a position that is not finite or out of range.
    """
    lon = float(lon_deg)
    lat = float(lat_deg)
    if not (np.isfinite(lon) and np.isfinite(lat)) or abs(lat) > 90 or abs(lon) > 360:
        raise ValueError(f"invalid position lon={lon_deg} lat={lat_deg}")
    lon = (lon + 180.0) % 360.0 - 180.0
    zone = int((lon + 180.0) // 6.0) + 1
    zone = min(zone, 60)
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    elif 72.0 <= lat < 84.0 and 0.0 <= lon < 42.0:
        if lon < 9.0:
            zone = 31
        elif lon < 21.0:
            zone = 33
        elif lon < 33.0:
            zone = 35
        else:
            zone = 37
    return (32600 if lat >= 0 else 32700) + zone


@lru_cache(maxsize=16)
def _crs(epsg: int) -> pyproj.CRS:
    return pyproj.CRS.from_epsg(int(epsg))


def check_projected_epsg(epsg: int) -> int:
    """Return ``epsg`` as int if it names a projected CRS in metres, else raise ValueError."""
    try:
        crs = _crs(int(epsg))
    except (pyproj.exceptions.CRSError, TypeError, ValueError) as e:
        raise ValueError(f"EPSG:{epsg} is not a known CRS") from e
    if not crs.is_projected:
        raise ValueError(f"EPSG:{epsg} ({crs.name}) is not a projected CRS")
    unit = crs.axis_info[0].unit_name if crs.axis_info else "metre"
    if unit not in ("metre", "meter"):
        raise ValueError(f"EPSG:{epsg} ({crs.name}) is not in metres ({unit})")
    return int(epsg)


@lru_cache(maxsize=16)
def _transformer(epsg: int) -> pyproj.Transformer:
    return pyproj.Transformer.from_crs(4326, int(epsg), always_xy=True)


@lru_cache(maxsize=16)
def _proj(epsg: int) -> pyproj.Proj:
    return pyproj.Proj(_crs(int(epsg)))


def lonlat_to_grid(lon_deg, lat_deg, epsg: int) -> tuple[np.ndarray, np.ndarray]:
    """Project WGS 84 longitude / latitude (degrees) to grid x, y (metres) of ``epsg``."""
    x, y = _transformer(int(epsg)).transform(
        np.asarray(lon_deg, dtype=np.float64), np.asarray(lat_deg, dtype=np.float64)
    )
    return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)


def grid_convergence_scale(lon_deg, lat_deg, epsg: int) -> tuple[np.ndarray, np.ndarray]:
    """Meridian convergence (degrees) and point scale factor of ``epsg`` at positions.

    The grid azimuth of a direction is its true azimuth minus the convergence
    (checked against geodesic forward computations in the tests).
    """
    f = _proj(int(epsg)).get_factors(
        np.asarray(lon_deg, dtype=np.float64), np.asarray(lat_deg, dtype=np.float64)
    )
    return (
        np.asarray(f.meridian_convergence, dtype=np.float64),
        np.asarray(f.meridional_scale, dtype=np.float64),
    )


def offsets_to_grid(
    lon_deg: np.ndarray,
    lat_deg: np.ndarray,
    heading_deg: np.ndarray,
    along_m: np.ndarray,
    across_m: np.ndarray,
    epsg: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Grid coordinates of beams given as offsets from each ping's position.

    Args:
        lon_deg, lat_deg: (pings,) WGS 84 position of each ping's reference point.
        heading_deg: (pings,) true heading, degrees clockwise from true north.
        along_m, across_m: (pings, beams) offsets in the vessel-level frame (m; along
            positive forward, across positive to starboard).
        epsg: the projected grid CRS.

    Returns:
        ``(x, y, x0, y0)``: beam easting / northing (pings, beams) and the ping positions
        (pings,), all in metres in ``epsg``. NaN propagates (a ping without a position gives
        NaN beams).
    """
    lon = np.asarray(lon_deg, dtype=np.float64)
    lat = np.asarray(lat_deg, dtype=np.float64)
    x0, y0 = lonlat_to_grid(lon, lat, epsg)
    ok = np.isfinite(lon) & np.isfinite(lat)
    gamma = np.full(lon.shape, np.nan)
    k = np.full(lon.shape, np.nan)
    if ok.any():
        gamma[ok], k[ok] = grid_convergence_scale(lon[ok], lat[ok], epsg)
    x0 = np.where(ok, x0, np.nan)
    y0 = np.where(ok, y0, np.nan)
    a = np.radians(np.asarray(heading_deg, dtype=np.float64) - gamma)[:, None]
    along = np.asarray(along_m, dtype=np.float64)
    across = np.asarray(across_m, dtype=np.float64)
    sa, ca = np.sin(a), np.cos(a)
    kk = k[:, None]
    x = x0[:, None] + kk * (along * sa + across * ca)
    y = y0[:, None] + kk * (along * ca - across * sa)
    return x, y, x0, y0


def beam_offsets_from_twtt(
    twtt_s: np.ndarray,
    beam_angle_rad: np.ndarray,
    sound_speed_mps: np.ndarray,
    roll_deg: np.ndarray,
    pitch_deg: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Straight-ray beam offsets from two-way travel time, beam angle and attitude.

    The beam leaves the array at ``beam_angle_rad`` from the array's vertical, positive
    towards starboard, in the array's athwartship plane. Slant range = sound speed x two-way
    travel time / 2 (one sound speed for the whole water column: no ray bending). The beam
    vector is rotated by roll (positive starboard down) and then pitch (positive bow up) into
    the vessel-level frame.

    Args:
        twtt_s: (pings, beams) two-way travel time, seconds.
        beam_angle_rad: (pings, beams) receive angle relative to the array, radians.
        sound_speed_mps: (pings,) sound speed used for the range, m/s.
        roll_deg, pitch_deg: (pings,) attitude at ping time, degrees.

    Returns:
        ``(along, across, down)`` in metres, (pings, beams): along positive forward,
        across positive to starboard, down positive down, from the sonar head.
    """
    r = 0.5 * np.asarray(sound_speed_mps, dtype=np.float64)[:, None] * np.asarray(twtt_s)
    theta = (
        np.asarray(beam_angle_rad, dtype=np.float64)
        - np.radians(np.asarray(roll_deg, dtype=np.float64))[:, None]
    )
    p = np.radians(np.asarray(pitch_deg, dtype=np.float64))[:, None]
    vertical = r * np.cos(theta)
    across = r * np.sin(theta)
    along = vertical * np.sin(p)
    down = vertical * np.cos(p)
    return along, across, down


def interp_linear(
    t: np.ndarray,
    t_src: np.ndarray,
    values: np.ndarray,
    *,
    max_extrapolate_s: float = 2.0,
) -> np.ndarray:
    """Linear interpolation of a time series at times ``t`` (seconds).

    ``t_src`` must be non-decreasing (duplicates are dropped, keeping the first). Times
    outside the source span are extrapolated linearly from the two end samples for at most
    ``max_extrapolate_s`` seconds and NaN beyond; a single source sample is held for that
    long. Returns float64 of ``t``'s shape (NaN everywhere when there is no source sample).
    """
    t = np.asarray(t, dtype=np.float64)
    t_src = np.asarray(t_src, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(t_src) & np.isfinite(v)
    t_src, v = t_src[keep], v[keep]
    if t_src.size == 0:
        return np.full(t.shape, np.nan)
    t_src, first = np.unique(t_src, return_index=True)
    v = v[first]
    if t_src.size == 1:
        out = np.full(t.shape, v[0])
    else:
        out = np.interp(t, t_src, v)
        lo = t < t_src[0]
        hi = t > t_src[-1]
        slope0 = (v[1] - v[0]) / (t_src[1] - t_src[0])
        slope1 = (v[-1] - v[-2]) / (t_src[-1] - t_src[-2])
        out = np.where(lo, v[0] + slope0 * (t - t_src[0]), out)
        out = np.where(hi, v[-1] + slope1 * (t - t_src[-1]), out)
    far = (t < t_src[0] - max_extrapolate_s) | (t > t_src[-1] + max_extrapolate_s)
    return np.where(far | ~np.isfinite(t), np.nan, out)


def interp_angle_deg(
    t: np.ndarray, t_src: np.ndarray, angle_deg: np.ndarray, *, max_extrapolate_s: float = 2.0
) -> np.ndarray:
    """:func:`interp_linear` for an angle in degrees (unwrapped first, result in [0, 360))."""
    t_src = np.asarray(t_src, dtype=np.float64)
    a = np.asarray(angle_deg, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(t_src)
    un = np.full(a.shape, np.nan)
    un[ok] = np.degrees(np.unwrap(np.radians(a[ok])))
    out = interp_linear(t, t_src, un, max_extrapolate_s=max_extrapolate_s)
    return np.mod(out, 360.0)
