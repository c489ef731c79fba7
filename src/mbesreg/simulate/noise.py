"""Deterministic, vectorised 2-D gradient noise and fractional Brownian motion.

The value at a point depends only on (seed, x, y): no state, no evaluation order, so any
tile of the seafloor can be generated on its own and neighbouring tiles agree exactly.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fbm", "gradient_noise", "hash_uniform"]

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * _M1
        z = (z ^ (z >> np.uint64(27))) * _M2
        return z ^ (z >> np.uint64(31))


def hash_uniform(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """A uniform [0, 1) value per integer lattice point (ix, iy), fixed by ``seed``."""
    ix = np.asarray(ix, dtype=np.int64).astype(np.uint64)
    iy = np.asarray(iy, dtype=np.int64).astype(np.uint64)
    with np.errstate(over="ignore"):
        s = _mix(np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * _GOLDEN + _GOLDEN)
        h = _mix(ix * _GOLDEN ^ s)
        h = _mix(h ^ (iy * _M1))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def gradient_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Perlin-style gradient noise on the unit lattice, roughly in [-0.7, 0.7], zero at nodes."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    ix = x0.astype(np.int64)
    iy = y0.astype(np.int64)

    def corner(dx: int, dy: int) -> np.ndarray:
        a = 2.0 * np.pi * hash_uniform(ix + dx, iy + dy, seed)
        return np.cos(a) * (fx - dx) + np.sin(a) * (fy - dy)

    u = _fade(fx)
    v = _fade(fy)
    n00, n10, n01, n11 = corner(0, 0), corner(1, 0), corner(0, 1), corner(1, 1)
    nx0 = n00 + u * (n10 - n00)
    nx1 = n01 + u * (n11 - n01)
    return nx0 + v * (nx1 - nx0)


def fbm(
    x: np.ndarray,
    y: np.ndarray,
    seed: int,
    *,
    wavelength_max_m: float,
    wavelength_min_m: float,
    hurst: float = 0.8,
) -> np.ndarray:
    """Fractional Brownian motion: octaves of gradient noise from the longest wavelength down.

    Each octave halves the wavelength and scales the amplitude by ``2 ** -hurst``; the first
    octave has unit amplitude. Coordinates and wavelengths in metres. The result has zero
    mean and a standard deviation of roughly 0.3 for ``hurst`` near 0.8.
    """
    out = np.zeros(np.broadcast(x, y).shape)
    lam = float(wavelength_max_m)
    amp = 1.0
    gain = 2.0 ** (-hurst)
    octave = 0
    while lam >= wavelength_min_m:
        # rotate each octave by the golden angle so lattice artefacts do not line up
        c, s = np.cos(2.39996323 * octave), np.sin(2.39996323 * octave)
        xr = (c * x - s * y) / lam
        yr = (s * x + c * y) / lam
        out += amp * gradient_noise(xr, yr, seed + 7919 * octave)
        lam *= 0.5
        amp *= gain
        octave += 1
    return out
