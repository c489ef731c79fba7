"""Kernel point dispositions of KPConv ('center': one point at the origin, the rest on a
shell), generated here deterministically instead of read from KPConv's ``.ply`` files.

:func:`center_disposition` places ``K - 1`` points on the unit sphere by minimising the
Coulomb energy ``sum 1 / |p_i - p_j|`` (projected gradient steps from a seeded random start)
and scales the shell to ``ratio`` (0.66, the mean radius KPConv's optimiser rescales its
kernels to). :func:`layer_kernel_points` then applies what KPConv does per convolution: noise
(sigma 0.01, unit scale), scaling by the convolution radius and a random rotation about z,
drawn from a seeded generator.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["center_disposition", "layer_kernel_points"]


@functools.lru_cache(maxsize=8)
def _unit_shell(n: int, seed: int, steps: int = 2000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    step = 0.05
    for _ in range(steps):
        d = p[:, None, :] - p[None, :, :]
        r = np.linalg.norm(d, axis=-1) + np.eye(n)
        force = (d / r[..., None] ** 3).sum(axis=1)  # -grad of the Coulomb energy
        force -= (force * p).sum(axis=1, keepdims=True) * p  # tangent to the sphere
        p = p + step * force / max(1.0, float(np.abs(force).max()))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        step *= 0.999
    return p


def center_disposition(num_kernel_points: int = 15, *, ratio: float = 0.66, seed: int = 0):
    """(K, 3) float64: the origin, then ``K - 1`` repelled points on a sphere of ``ratio``."""
    if num_kernel_points < 2:
        raise ValueError("a 'center' kernel needs at least 2 points")
    shell = _unit_shell(int(num_kernel_points) - 1, int(seed)).copy()
    return np.concatenate([np.zeros((1, 3)), ratio * shell], axis=0)


def layer_kernel_points(
    num_kernel_points: int, radius: float, rng: np.random.Generator, *, noise: float = 0.01
) -> np.ndarray:
    """(K, 3) float32 kernel points of one convolution of radius ``radius`` (metres)."""
    kp = center_disposition(num_kernel_points)
    kp = kp + rng.normal(scale=noise, size=kp.shape)
    theta = rng.uniform(0.0, 2.0 * np.pi)
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (float(radius) * kp @ R).astype(np.float32)
