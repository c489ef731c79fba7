"""Height maps of bathymetric clouds: the input of HeightNet.

A cloud (N, 3) in metres (z up) is rasterised in its **own frame** onto a regular grid of
``cell_m`` square cells anchored at the cloud's minimum x and y: point ``p`` falls in column
``ix = floor((x - x0) / cell_m)`` and row ``iy = floor((y - y0) / cell_m)`` with
``(x0, y0) = min(xy)``; cell ``(iy, ix)`` has its centre at ``(x0 + (ix + 0.5) cell_m,
y0 + (iy + 0.5) cell_m)``. Before gridding, a least-squares plane ``z = a x + b y + c`` is
fitted to all points and removed, so the map holds the seafloor's relief and not the
cloud's mean depth or regional slope (both of which differ between two crops of the same
seafloor only by a smooth term).

Channels (``(2, H, W)`` float32, rows = y, columns = x):

0. the mean plane residual of the cell's points divided by ``height_scale_m`` and clipped
   to ``+-height_clip`` (0 in empty cells);
1. occupancy: 1 where the cell holds at least one point, else 0.

The grid is padded (with empty cells, at the high-x and high-y ends) to a multiple of
``multiple`` cells per side so that a U-Net's down/up-sampling lines up. Each occupied cell
also keeps the 3-D point a descriptor is placed at for matching: the cell centre in x, y and
the mean (absolute, not plane-removed) z of its points, and the index of a representative
input point (the one nearest the mean xy of the cell's points), which correspondences for
the IR / FMR metrics use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HeightMap", "fit_plane", "rasterize"]


@dataclass
class HeightMap:
    """One cloud's height map (module docstring).

    Attributes:
        image: (C, H, W) float32 network input (channel 0 height, 1 occupancy).
        origin_xy_m: (2,) float64 ``(x0, y0)``, the low corner of cell (0, 0) (m).
        cell_m: cell side (m).
        plane: (3,) float64 ``(a, b, c)`` of the removed plane ``z = a x + b y + c``.
        cell_flat: (K,) int64 flat index ``iy * W + ix`` of each occupied cell, ascending.
        cell_xyz_m: (K, 3) float64 keypoint of each occupied cell: centre x, y and the mean
            z of its points (m, the cloud's frame).
        cell_point: (K,) int64 row of the representative input point of each occupied cell.
        cell_count: (K,) int64 number of points in each occupied cell.
        point_cell: (N,) int64 row (into the occupied cells) of every input point.
    """

    image: np.ndarray
    origin_xy_m: np.ndarray
    cell_m: float
    plane: np.ndarray
    cell_flat: np.ndarray
    cell_xyz_m: np.ndarray
    cell_point: np.ndarray
    cell_count: np.ndarray
    point_cell: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``: rows (y) and columns (x) of the padded grid."""
        return int(self.image.shape[1]), int(self.image.shape[2])

    def __len__(self) -> int:
        return len(self.cell_flat)

    def cell_of_xy(self, xy_m: np.ndarray) -> np.ndarray:
        """Row (into the occupied cells) of the cell holding each (M, 2) position (m, this
        map's frame); -1 where the position falls outside the grid or in an empty cell."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        H, W = self.shape
        ij = np.floor((xy - self.origin_xy_m) / self.cell_m).astype(np.int64)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
        if len(self.cell_flat) == 0:
            return np.full(len(xy), -1, dtype=np.int64)
        flat = np.where(inside, ij[:, 1] * W + ij[:, 0], -1)
        pos = np.clip(np.searchsorted(self.cell_flat, flat), 0, len(self.cell_flat) - 1)
        return np.where(inside & (self.cell_flat[pos] == flat), pos, -1)


def fit_plane(points: np.ndarray) -> np.ndarray:
    """Least-squares plane ``z = a x + b y + c`` of (N, 3) points (N >= 3): ``(a, b, c)``.

    The fit is made about the cloud's xy mean for conditioning, then expressed in the
    cloud's own coordinates.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"fit_plane needs (N >= 3, 3) points, got {p.shape}")
    m = p[:, :2].mean(axis=0)
    A = np.c_[p[:, :2] - m, np.ones(len(p))]
    (a, b, c0), *_ = np.linalg.lstsq(A, p[:, 2], rcond=None)
    return np.array([a, b, c0 - a * m[0] - b * m[1]])


def rasterize(
    points: np.ndarray,
    *,
    cell_m: float = 2.0,
    height_scale_m: float = 2.0,
    height_clip: float = 6.0,
    multiple: int = 1,
) -> HeightMap:
    """The :class:`HeightMap` of an (N, 3) cloud (metres); see the module docstring.

    Args:
        points: (N, 3) finite points, N >= 3.
        cell_m: grid cell side (m).
        height_scale_m: channel 0 is the plane residual divided by this (m).
        height_clip: channel 0 is clipped to +- this (in units of ``height_scale_m``).
        multiple: pad H and W up to a multiple of this many cells.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points contain NaN or inf")
    if cell_m <= 0 or height_scale_m <= 0 or multiple < 1:
        raise ValueError("cell_m and height_scale_m must be > 0, multiple >= 1")
    plane = fit_plane(p)
    resid = p[:, 2] - (plane[0] * p[:, 0] + plane[1] * p[:, 1] + plane[2])
    origin = p[:, :2].min(axis=0)
    ij = np.floor((p[:, :2] - origin) / cell_m).astype(np.int64)
    W0, H0 = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
    W = -(-W0 // multiple) * multiple
    H = -(-H0 // multiple) * multiple
    flat = ij[:, 1] * W + ij[:, 0]
    cells, point_cell, count = np.unique(flat, return_inverse=True, return_counts=True)
    point_cell = point_cell.reshape(-1)
    K = len(cells)
    mean_res = np.bincount(point_cell, weights=resid, minlength=K) / count
    mean_z = np.bincount(point_cell, weights=p[:, 2], minlength=K) / count
    mean_x = np.bincount(point_cell, weights=p[:, 0], minlength=K) / count
    mean_y = np.bincount(point_cell, weights=p[:, 1], minlength=K) / count
    # representative point: nearest the mean xy of its cell (ties: the lower row)
    d2 = (p[:, 0] - mean_x[point_cell]) ** 2 + (p[:, 1] - mean_y[point_cell]) ** 2
    order = np.lexsort((np.arange(len(p)), d2, point_cell))
    first = np.r_[True, point_cell[order][1:] != point_cell[order][:-1]]
    cell_point = order[first]
    image = np.zeros((2, H, W), dtype=np.float32)
    iy, ix = cells // W, cells % W
    image[0, iy, ix] = np.clip(mean_res / height_scale_m, -height_clip, height_clip)
    image[1, iy, ix] = 1.0
    centre = origin + (np.stack([ix, iy], axis=1) + 0.5) * cell_m
    return HeightMap(
        image=image,
        origin_xy_m=origin,
        cell_m=float(cell_m),
        plane=plane,
        cell_flat=cells.astype(np.int64),
        cell_xyz_m=np.c_[centre, mean_z],
        cell_point=cell_point.astype(np.int64),
        cell_count=count.astype(np.int64),
        point_cell=point_cell.astype(np.int64),
    )
