"""AUV trajectories: lawnmower lines with turns, terrain following, attitude and wander.

Local survey coordinates: x east, y north (m), z up. Heading in degrees clockwise from
north (compass convention, as in the NaviEdit export); roll positive starboard-down, pitch
positive bow-up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

__all__ = ["BlockPlan", "VehicleConfig", "lawnmower", "simulate_block_nav"]


@dataclass(frozen=True)
class VehicleConfig:
    """AUV motion (speeds in m/s, lengths in m, angles in degrees, rates in Hz)."""

    speed_m_s: float = 2.0
    altitude_m: float = 100.0
    ping_rate_hz: float = 2.5
    terrain_follow_smoothing_m: float = 60.0
    cross_track_sigma_m: float = 2.0
    cross_track_correlation_m: float = 150.0
    heading_wander_deg: float = 1.0
    roll_amplitude_deg: float = 1.0
    roll_period_s: float = 7.0
    pitch_amplitude_deg: float = 0.5
    pitch_period_s: float = 11.0
    heave_amplitude_m: float = 0.15
    heave_period_s: float = 9.0
    attitude_noise_deg: float = 0.1


@dataclass(frozen=True)
class BlockPlan:
    """One survey block: ``n_pings`` pings along lawnmower lines.

    Lines are ``line_length_m`` long, run along ``heading_deg`` and alternate direction,
    ``line_spacing_m`` apart (to starboard of the first line); U-turns are semicircles.
    ``origin_m`` is the local start of the first line.
    """

    split: str
    n_pings: int
    origin_m: tuple[float, float]
    heading_deg: float
    line_length_m: float
    line_spacing_m: float


def lawnmower(s: np.ndarray, plan: BlockPlan):
    """Position, path heading and line index at arclengths ``s`` (m) along the block's path.

    Returns ``(x, y, heading_rad_enu, line_index, in_turn)``; ``heading_rad_enu`` is the
    path tangent's angle from +x, counter-clockwise.
    """
    s = np.asarray(s, dtype=np.float64)
    L = plan.line_length_m
    radius = plan.line_spacing_m / 2.0
    turn = np.pi * radius
    period = L + turn
    k = np.floor(s / period).astype(np.int64)
    u = s - k * period
    a = np.radians(90.0 - plan.heading_deg)  # ENU angle of the first line
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([np.sin(a), -np.cos(a)])  # starboard of the first line
    sign = np.where(k % 2 == 0, 1.0, -1.0)  # line direction alternates
    start = np.asarray(plan.origin_m) + (k * plan.line_spacing_m)[:, None] * n
    start = start + np.where(k % 2 == 0, 0.0, L)[:, None] * d
    on_line = u < L
    along = np.where(on_line, u, L)
    pos = start + (sign * along)[:, None] * d
    heading = np.where(sign > 0, a, a + np.pi)
    # the turn: a semicircle to starboard of the first line's direction, centre at the end
    phi = np.where(on_line, 0.0, (u - L) / radius)
    end = start + (sign * L)[:, None] * d
    centre = end + radius * n
    rel0 = -n  # from the centre back to the line's end
    # rotate rel0 by +-phi: the turn towards +n proceeds counter- or clockwise with sign
    rot = -sign * phi if d[0] * n[1] - d[1] * n[0] < 0 else sign * phi
    c, si = np.cos(rot), np.sin(rot)
    rel = np.stack([c * rel0[0] - si * rel0[1], si * rel0[0] + c * rel0[1]], axis=1)
    turn_pos = centre + radius * rel
    turn_heading = heading + rot
    x = np.where(on_line, pos[:, 0], turn_pos[:, 0])
    y = np.where(on_line, pos[:, 1], turn_pos[:, 1])
    h = np.where(on_line, heading, turn_heading)
    return x, y, h, k, ~on_line


def _smooth_noise(rng, n: int, sigma: float, corr_samples: float) -> np.ndarray:
    """Smooth zero-mean noise: Gaussian-filtered white noise scaled to std ``sigma``.

    Unlike an Ornstein-Uhlenbeck series it is differentiable, so the heading derived from a
    cross-track offset stays realistic.
    """
    if n == 0 or sigma == 0:
        return np.zeros(n)
    pad = int(4 * corr_samples) + 1
    w = gaussian_filter1d(rng.normal(0.0, 1.0, n + 2 * pad), corr_samples, mode="wrap")
    w = w[pad : pad + n]
    return sigma * w / max(float(np.std(w)), 1e-12) if n > 1 else np.zeros(n)


def simulate_block_nav(plan: BlockPlan, cfg: VehicleConfig, terrain, rng, t0_s: float):
    """True navigation of every ping of a block.

    Returns a dict of (n_pings,) arrays: ``time`` (s), ``x``, ``y``, ``z`` (m, local, z up),
    ``roll``, ``pitch``, ``heading`` (deg), ``heave`` (m), ``line`` (index), ``in_turn``.
    """
    n = plan.n_pings
    dt = 1.0 / cfg.ping_rate_hz
    time = t0_s + np.arange(n) * dt
    s = np.arange(n) * cfg.speed_m_s * dt
    x, y, h_enu, line, in_turn = lawnmower(s, plan)
    ds = cfg.speed_m_s * dt
    # cross-track wander: an OU offset normal to the path, and the matching heading change
    e = _smooth_noise(rng, n, cfg.cross_track_sigma_m, cfg.cross_track_correlation_m / ds)
    x = x + e * np.sin(h_enu)
    y = y - e * np.cos(h_enu)
    de = np.gradient(e, ds) if n > 1 else np.zeros(n)
    h_enu = h_enu - np.arctan(de)
    heading = (90.0 - np.degrees(h_enu)) % 360.0
    heading = (heading + _smooth_noise(rng, n, cfg.heading_wander_deg, 50.0)) % 360.0
    # terrain following: smoothed seafloor under the vehicle plus the altitude
    floor = terrain.height(x, y)
    if np.isnan(floor).any():
        good = np.isfinite(floor)
        if not good.any():
            raise ValueError("the vehicle path lies entirely outside the terrain")
        floor = np.interp(np.arange(n), np.flatnonzero(good), floor[good])
    sigma = cfg.terrain_follow_smoothing_m / ds
    z = gaussian_filter1d(floor, sigma, mode="nearest") + cfg.altitude_m if n > 1 else floor
    p0, p1, p2 = rng.uniform(0, 2 * np.pi, 3)
    heave = cfg.heave_amplitude_m * np.sin(2 * np.pi * time / cfg.heave_period_s + p2)
    dz = np.gradient(z, ds) if n > 1 else np.zeros(n)  # pitch follows the track, not heave
    z = z + heave
    roll = cfg.roll_amplitude_deg * np.sin(2 * np.pi * time / cfg.roll_period_s + p0)
    pitch = np.degrees(np.arctan(dz)) + cfg.pitch_amplitude_deg * np.sin(
        2 * np.pi * time / cfg.pitch_period_s + p1
    )
    roll = roll + rng.normal(0, cfg.attitude_noise_deg, n)
    pitch = pitch + rng.normal(0, cfg.attitude_noise_deg, n)
    return {
        "time": time,
        "x": x,
        "y": y,
        "z": z,
        "roll": roll,
        "pitch": pitch,
        "heading": heading,
        "heave": heave,
        "line": line,
        "in_turn": in_turn,
    }
