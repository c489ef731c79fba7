"""A multibeam echo sounder: equiangular beams ray-cast against a heightfield, with noise.

Body frame: x forward, y port, z up. A beam at across-track angle theta (positive to
starboard) points along ``(0, -sin theta, -cos theta)``. Body to local ENU:
``R = Rz(yaw) Ry(-pitch) Rx(roll)`` with ``yaw = 90 deg - heading``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .terrain import bilinear

__all__ = ["SonarConfig", "beam_angles_deg", "body_to_world", "cast_pings"]


@dataclass(frozen=True)
class SonarConfig:
    """Sonar geometry and error model (angles in degrees, lengths in metres)."""

    n_beams: int = 400
    swath_deg: float = 120.0
    max_range_m: float = 300.0
    range_noise_m: float = 0.02
    range_noise_per_m: float = 0.001
    range_noise_angle_gain: float = 2.0
    beam_angle_noise_deg: float = 0.05
    spike_probability: float = 5e-4
    missing_nadir: float = 0.03
    missing_edge: float = 0.55
    missing_exponent: float = 4.0
    max_incidence_deg: float = 85.0
    march_step_m: float = 0.5


def beam_angles_deg(cfg: SonarConfig) -> np.ndarray:
    """Nominal across-track beam angles, equiangular over the swath, port to starboard."""
    half = cfg.swath_deg / 2.0
    return np.linspace(-half, half, cfg.n_beams)


def body_to_world(roll_deg, pitch_deg, heading_deg) -> np.ndarray:
    """(n, 3, 3) rotations from the body frame (x fwd, y port, z up) to local ENU."""
    r = np.radians(np.asarray(roll_deg, dtype=np.float64))
    p = -np.radians(np.asarray(pitch_deg, dtype=np.float64))
    y = np.radians(90.0 - np.asarray(heading_deg, dtype=np.float64))
    cr, sr = np.cos(r), np.sin(r)
    cp, sp = np.cos(p), np.sin(p)
    cy, sy = np.cos(y), np.sin(y)
    n = r.shape[0]
    Rx = np.zeros((n, 3, 3))
    Rx[:, 0, 0] = 1
    Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = cr, -sr, sr, cr
    Ry = np.zeros((n, 3, 3))
    Ry[:, 1, 1] = 1
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 2, 0], Ry[:, 2, 2] = cp, sp, -sp, cp
    Rz = np.zeros((n, 3, 3))
    Rz[:, 2, 2] = 1
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = cy, -sy, sy, cy
    return Rz @ Ry @ Rx


def _directions(R: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """World beam directions (P, B, 3) for per-ping rotations R (P,3,3), angles (P, B)."""
    d_body = np.stack([np.zeros_like(theta_rad), -np.sin(theta_rad), -np.cos(theta_rad)], -1)
    return np.einsum("pij,pbj->pbi", R, d_body)


def _march(grid, o: np.ndarray, d: np.ndarray, max_range: float, step: float) -> np.ndarray:
    """Range (m) to the first crossing of each ray o + s d with the heightfield; NaN if none.

    Vectorised over rays: march from where the ray can first reach the highest node of the
    grid, in ``step`` metres, then bisect the bracketing interval.
    """
    Z = grid[3]
    zmax = float(np.nanmax(Z))
    zmin = float(np.nanmin(Z))
    n = o.shape[0]
    out = np.full(n, np.nan)
    down = d[:, 2] < -1e-6
    s_lo = np.where(down, np.maximum((o[:, 2] - zmax) / np.maximum(-d[:, 2], 1e-6), 0.0), 0.0)
    s_hi = np.where(down, np.minimum((o[:, 2] - zmin) / np.maximum(-d[:, 2], 1e-6), max_range), 0.0)
    active = np.flatnonzero(down & (s_hi > s_lo))
    s = s_lo[active].copy()
    prev = s.copy()
    while active.size:
        p = o[active] + s[:, None] * d[active]
        h = bilinear(grid, p[:, 0], p[:, 1])
        below = p[:, 2] <= h
        hit = below & np.isfinite(h)
        if hit.any():
            a = prev[hit]
            b = s[hit]
            oi, di = o[active[hit]], d[active[hit]]
            for _ in range(12):  # bisection to ~step / 4096
                m = 0.5 * (a + b)
                pm = oi + m[:, None] * di
                hm = bilinear(grid, pm[:, 0], pm[:, 1])
                under = ~(pm[:, 2] > hm)  # NaN heights count as under: stay bracketed
                b = np.where(under, m, b)
                a = np.where(under, a, m)
            out[active[hit]] = 0.5 * (a + b)
        # rays that left the grid (NaN height) or passed their bound have no return
        keep = ~hit & np.isfinite(h) & (s + step <= s_hi[active])
        active = active[keep]
        prev = s[keep]
        s = s[keep] + step
    return out


def cast_pings(terrain, nav: dict, idx: np.ndarray, cfg: SonarConfig, rng) -> np.ndarray:
    """Soundings (P, B, 3) in local ENU (m, z up) for the pings ``idx`` of ``nav``.

    NaN where a beam has no return (missing detection, beyond range, no-data terrain, or
    grazing incidence). Each beam is cast along its true (noisy) pointing angle and
    georeferenced along its nominal angle with a noisy range, as a real sonar's processing
    would do; rare spikes corrupt the range grossly.
    """
    P = idx.size
    theta = np.radians(beam_angles_deg(cfg))[None, :].repeat(P, 0)
    R = body_to_world(nav["roll"][idx], nav["pitch"][idx], nav["heading"][idx])
    o = np.stack([nav["x"][idx], nav["y"][idx], nav["z"][idx]], axis=1)
    true_theta = theta + np.radians(rng.normal(0.0, cfg.beam_angle_noise_deg, theta.shape))
    d_true = _directions(R, true_theta)
    reach = cfg.max_range_m * np.sin(np.radians(min(cfg.swath_deg / 2 + 10.0, 89.0)))
    grid = terrain.grid(
        float(o[:, 0].min() - reach),
        float(o[:, 0].max() + reach),
        float(o[:, 1].min() - reach),
        float(o[:, 1].max() + reach),
    )
    o_rep = np.repeat(o, theta.shape[1], axis=0)
    rng_m = _march(grid, o_rep, d_true.reshape(-1, 3), cfg.max_range_m, cfg.march_step_m)
    rng_m = rng_m.reshape(P, -1)
    # grazing incidence: the local slope against the ray; drop near-parallel returns
    hit = o[:, None, :] + rng_m[..., None] * d_true
    e = 0.5
    hx = (
        bilinear(grid, hit[..., 0] + e, hit[..., 1]) - bilinear(grid, hit[..., 0] - e, hit[..., 1])
    ) / (2 * e)
    hy = (
        bilinear(grid, hit[..., 0], hit[..., 1] + e) - bilinear(grid, hit[..., 0], hit[..., 1] - e)
    ) / (2 * e)
    normal = np.stack([-hx, -hy, np.ones_like(hx)], -1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    cos_inc = -(normal * d_true).sum(-1)
    grazing = cos_inc < np.cos(np.radians(cfg.max_incidence_deg))
    # measured range: noise growing with range and angle, plus rare gross spikes
    frac = (np.abs(theta) / np.radians(cfg.swath_deg / 2)) ** 2
    sigma = cfg.range_noise_m + cfg.range_noise_per_m * rng_m * (
        1.0 + cfg.range_noise_angle_gain * frac
    )
    meas = rng_m + rng.normal(0.0, 1.0, rng_m.shape) * np.nan_to_num(sigma)
    spikes = rng.random(rng_m.shape) < cfg.spike_probability
    meas = np.where(spikes, rng_m * rng.uniform(0.6, 1.3, rng_m.shape), meas)
    # missing detections, more at the outer beams
    x = np.abs(theta) / np.radians(cfg.swath_deg / 2)
    p_miss = cfg.missing_nadir + (cfg.missing_edge - cfg.missing_nadir) * x**cfg.missing_exponent
    missing = rng.random(rng_m.shape) < p_miss
    d_nominal = _directions(R, theta)
    sound = o[:, None, :] + meas[..., None] * d_nominal
    bad = missing | grazing | ~np.isfinite(rng_m)
    sound[bad] = np.nan
    return sound
