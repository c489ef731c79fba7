"""Consistency error and predicted overlap on an XY grid (protocol section 5, reference notes 4.1).

This is an exact, vectorised re-implementation of the authors' ``compute_consistency_metrics``,
which loops in Python over every grid cell and runs four ball queries plus two distance
matrices per cell. Here the grid is regular, so for each point the few cell centres within a
radius are enumerated arithmetically (a small window of index offsets, then the same
``dx*dx + dy*dy <= r*r`` test that scipy's ``query_ball_point`` applies), which gives flat,
cell-sorted ``(cell, point)`` membership arrays. The per-cell nearest-neighbour searches become
one join of the ``0.5 res`` members of one cloud with the ``1.5 res`` members of the other,
a segment minimum per (cell, point) and a segment maximum per cell. No per-cell Python loop;
only cells touched by points are ever materialised, so even a wildly wrong transform (a huge
bounding box) costs memory proportional to the points, not to the grid.

Definition (all distances in metres, ``res = resolution``):

* Source points are mapped by ``T_ref_src`` (float64); the reference stays as it is.
* Grid over the joint XY bounding box of both clouds: ``rows = int((max_x - min_x) / res) + 1``
  (row index along x), ``cols`` likewise along y, cell centres ``min + (k + 0.5) res``.
* For each cell centre q: ``S1``, ``R1`` = source / reference points whose XY lies within
  ``0.5 res`` of q (a closed disc, ``<=``), ``S3``, ``R3`` = within ``1.5 res``.
* ref->src = max over p in ``R1`` of the 3-D distance from p to its nearest point of ``S3``
  (0 unless both are non-empty); src->ref likewise with ``S1`` and ``R3``. The cell's
  consistency is the larger of the two (a Hausdorff-like max-min distance, not an RMS).
* ``std_of_points`` per cell: population standard deviation (ddof 0) of z over ``S1`` and
  ``R1`` together (cells with any hit); ``std_of_mean``: standard deviation of the two means
  ``[mean z(S1), mean z(R1)]``, i.e. ``|difference| / 2`` (cells hit by both).
* Per pair, ``consistency``, ``std_of_points`` and ``std_of_mean`` are each the mean over the
  cells where that metric is **> 0** (0 if there is none); ``hit_by_both`` / ``hit_by_one``
  are the fractions of **all** grid cells whose ``0.5 res`` disc holds points of both / of at
  least one cloud; ``hit_ratio = hit_by_both / hit_by_one`` (NaN if ``hit_by_one`` is 0).

Numerical notes: the membership tests and the 3-D distances use the same floating-point
operations as scipy, so the result equals the per-cell reference
(``benchmarks/baselines/consistency_percell.py``) to rounding (tested to 1e-9). One deliberate
difference: a cell whose z values are all identical gets a standard deviation of exactly 0 (and
so does not count among the positive cells), where ``numpy.std`` can return rounding noise of
about 1e-17 for repeated values such as 0.3; with measured, jittered depths this never happens.
"""

from __future__ import annotations

import numpy as np

from mbesreg.geometry import apply_transform

__all__ = ["DEFAULT_RESOLUTION_M", "consistency_metrics"]

#: Grid resolution of the paper and the code: 2 x the 1 m voxel size.
DEFAULT_RESOLUTION_M = 2.0

#: ``return_grid=True`` refuses grids larger than this many cells (about 800 MB of float64).
MAX_GRID_CELLS = 100_000_000

_EMPTY_I = np.empty(0, dtype=np.int64)
_EMPTY_F = np.empty(0, dtype=np.float64)


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} holds non-finite coordinates")
    return p


def _argsort_cells(cell: np.ndarray, n_cells: int) -> np.ndarray:
    """Stable argsort of non-negative cell indices (LSD radix passes on 16-bit digits)."""
    if n_cells <= 1 << 16:
        return np.argsort(cell.astype(np.uint16), kind="stable")
    if n_cells <= 1 << 32:
        low = np.argsort((cell & 0xFFFF).astype(np.uint16), kind="stable")
        high = np.argsort((cell[low] >> 16).astype(np.uint16), kind="stable")
        return low[high]
    return np.argsort(cell, kind="stable")


def _ball_members(
    xy: np.ndarray,
    origin: np.ndarray,
    shape: tuple[int, int],
    resolution: float,
    radii: tuple[float, ...],
) -> list[tuple[np.ndarray, np.ndarray]]:
    """All (cell, point) pairs with the point's XY within each radius of the cell centre.

    Returns, per radius, ``(cell, point)`` int64 arrays sorted by the flat cell index
    ``row * cols + col`` (then by point index). The test is scipy's ``query_ball_point``:
    ``dx*dx + dy*dy <= radius*radius`` with ``dx = x - centre_x`` and centres computed as
    ``min + (k + 0.5) * resolution``, in the same floating-point operations.
    """
    rows, cols = shape
    if len(xy) == 0:
        return [(_EMPTY_I, _EMPTY_I) for _ in radii]
    r_max = max(radii)
    # Candidate indices per axis. Index k is inside iff a <= k <= a + 2r/res (exactly), with
    # a = (x - min)/res - 0.5 - r/res. With k0 = floor(a computed), every k passing the
    # floating-point test below lies in k0 .. k0 + floor(2r/res) + 1 as long as rounding stays
    # far below one cell; the exact test on each candidate decides.
    n_off = int(np.floor(2.0 * r_max / resolution)) + 2
    offsets = np.arange(n_off, dtype=np.int64)[:, None]
    k0 = np.floor((xy - origin) / resolution - 0.5 - r_max / resolution).astype(np.int64)
    kx = k0[:, 0] + offsets  # (n_off, n): offset-major keeps every row contiguous
    ky = k0[:, 1] + offsets
    dx = xy[:, 0] - (origin[0] + (kx + 0.5) * resolution)
    dy = xy[:, 1] - (origin[1] + (ky + 0.5) * resolution)
    dx2 = dx * dx
    dy2 = dy * dy
    # Off-grid candidates can never pass.
    dx2[(kx < 0) | (kx >= rows)] = np.inf
    dy2[(ky < 0) | (ky >= cols)] = np.inf
    n = len(xy)
    d2 = (dx2[:, None, :] + dy2[None, :, :]).reshape(-1)  # index (i * n_off + j) * n + point
    base = k0[:, 0] * cols + k0[:, 1]
    cell_offset = (offsets * cols + offsets.T).reshape(-1)  # i * cols + j
    n_cells = rows * cols
    out = []
    for radius in radii:
        flat = np.flatnonzero(d2 <= radius * radius)
        o = flat // n
        p = flat - o * n
        cell = np.take(base, p) + np.take(cell_offset, o)
        order = _argsort_cells(cell, n_cells)
        out.append((np.take(cell, order), np.take(p, order)))
    return out


def _runs(sorted_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique values, start offsets and lengths of the runs of a sorted 1-D array."""
    if len(sorted_keys) == 0:
        return _EMPTY_I, _EMPTY_I, _EMPTY_I
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    counts = np.diff(np.r_[starts, len(sorted_keys)])
    return sorted_keys[starts], starts, counts


def _directed_max_min(
    cols_a: np.ndarray,
    cell_a: np.ndarray,
    idx_a: np.ndarray,
    cols_b: np.ndarray,
    cell_b: np.ndarray,
    idx_b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: max over the a-members of the 3-D distance to the nearest b-member.

    ``cols_a`` / ``cols_b`` are the clouds as (3, N) coordinate rows; ``(cell_a, idx_a)`` and
    ``(cell_b, idx_b)`` cell-sorted membership arrays. Returns the cells where both sides have
    members, and their values.
    """
    cells_b, start_b, count_b = _runs(cell_b)
    if len(cells_b) == 0 or len(cell_a) == 0:
        return _EMPTY_I, _EMPTY_F
    pos = np.minimum(np.searchsorted(cells_b, cell_a), len(cells_b) - 1)
    found = np.take(cells_b, pos) == cell_a
    if not found.any():
        return _EMPTY_I, _EMPTY_F
    ca = cell_a[found]
    pos = pos[found]
    n = np.take(count_b, pos)
    # Expand every a-member against all b-members of its cell.
    seg_start = np.cumsum(n) - n
    total = int(seg_start[-1] + n[-1])
    ia = np.repeat(idx_a[found], n)
    jb = np.take(idx_b, np.repeat(np.take(start_b, pos) - seg_start, n) + np.arange(total))
    d = np.take(cols_a, ia, axis=1) - np.take(cols_b, jb, axis=1)
    d *= d
    dist = np.sqrt(d[0] + d[1] + d[2])  # the summation order of scipy's cdist
    nearest = np.minimum.reduceat(dist, seg_start)  # per a-member
    cells, g_start, _ = _runs(ca)
    return cells, np.maximum.reduceat(nearest, g_start)


def _mean_positive(values: np.ndarray) -> float:
    pos = values[values > 0]
    return float(pos.mean()) if len(pos) else 0.0


def _nan_result(return_grid: bool, resolution: float) -> dict:
    out = {
        "consistency": np.nan,
        "std_of_mean": np.nan,
        "std_of_points": np.nan,
        "hit_by_both": np.nan,
        "hit_by_one": np.nan,
        "hit_ratio": np.nan,
    }
    if return_grid:
        out.update(grid=None, grid_min_xy=None, resolution=float(resolution))
    return out


def consistency_metrics(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    T_ref_src: np.ndarray,
    resolution: float = DEFAULT_RESOLUTION_M,
    return_grid: bool = False,
) -> dict:
    """Consistency error, z spreads and hit fractions of a pair under ``T_ref_src``.

    Args:
        points_src: (N, 3) source points in the pair frame (metres).
        points_ref: (M, 3) reference points in the pair frame (metres).
        T_ref_src: 4x4 transform applied to the source (prediction, ground truth or identity).
        resolution: grid cell size in metres (the benchmark uses 2 m = 2 x voxel size).
        return_grid: also return the per-cell consistency grid.

    Returns:
        dict with ``consistency`` (m), ``std_of_mean`` (m), ``std_of_points`` (m),
        ``hit_by_both``, ``hit_by_one`` (fractions of all grid cells), ``hit_ratio``
        (``hit_by_both / hit_by_one`` of this pair, NaN if no cell is hit); with
        ``return_grid`` also ``grid`` ((rows, cols) float64 per-cell consistency in metres,
        row index along x, column along y, 0 where a cell has no value), ``grid_min_xy``
        ((2,) float64, the XY of the grid's lower corner; cell (i, j) is centred at
        ``grid_min_xy + ((i, j) + 0.5) * resolution``) and ``resolution``. See the module
        docstring for the exact definition. A non-finite transform, or one so wild that the
        grid would exceed 2**62 cells (clouds billions of metres apart), gives NaN metrics
        (and ``grid=None``).

    Raises:
        ValueError: on malformed input, if both clouds are empty, or if ``return_grid`` would
            allocate more than ``MAX_GRID_CELLS`` cells.
    """
    resolution = float(resolution)
    if not resolution > 0:
        raise ValueError(f"resolution must be positive, got {resolution}")
    ref = _as_points(points_ref, "points_ref")
    src_raw = _as_points(points_src, "points_src")
    T = np.asarray(T_ref_src, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_ref_src must be 4x4, got {T.shape}")
    if not np.isfinite(T).all():
        return _nan_result(return_grid, resolution)
    src = apply_transform(T, src_raw)
    if len(src) + len(ref) == 0:
        raise ValueError("both clouds are empty")
    all_xy = np.concatenate([src[:, :2], ref[:, :2]])
    if not np.isfinite(all_xy).all():  # overflow of a huge but finite transform
        return _nan_result(return_grid, resolution)
    min_xy = all_xy.min(axis=0)
    max_xy = all_xy.max(axis=0)
    rows = int((max_xy[0] - min_xy[0]) / resolution) + 1
    cols = int((max_xy[1] - min_xy[1]) / resolution) + 1
    n_cells = rows * cols  # Python int: no overflow
    if n_cells >= 1 << 62:  # flat int64 cell indices would overflow: spans of ~4e9 m
        return _nan_result(return_grid, resolution)
    shape = (rows, cols)
    r1 = 0.5 * resolution
    r3 = 1.5 * resolution

    (cell_s1, idx_s1), (cell_s3, idx_s3) = _ball_members(
        src[:, :2], min_xy, shape, resolution, (r1, r3)
    )
    (cell_r1, idx_r1), (cell_r3, idx_r3) = _ball_members(
        ref[:, :2], min_xy, shape, resolution, (r1, r3)
    )

    # Consistency: max of the two directed max-min distances per cell.
    cols_src = np.ascontiguousarray(src.T)
    cols_ref = np.ascontiguousarray(ref.T)
    c_rs, v_rs = _directed_max_min(cols_ref, cell_r1, idx_r1, cols_src, cell_s3, idx_s3)
    c_sr, v_sr = _directed_max_min(cols_src, cell_s1, idx_s1, cols_ref, cell_r3, idx_r3)
    c_all = np.concatenate([c_rs, c_sr])
    v_all = np.concatenate([v_rs, v_sr])
    if len(c_all):
        order = _argsort_cells(c_all, n_cells)
        cons_cells, g_start, _ = _runs(c_all[order])
        cons_values = np.maximum.reduceat(v_all[order], g_start)
    else:
        cons_cells, cons_values = _EMPTY_I, _EMPTY_F

    # std_of_points over S1 and R1 together (two-pass, as numpy.std).
    cell_u = np.concatenate([cell_s1, cell_r1])
    z_s1 = np.take(cols_src[2], idx_s1)
    z_r1 = np.take(cols_ref[2], idx_r1)
    z_u = np.concatenate([z_s1, z_r1])
    order = _argsort_cells(cell_u, n_cells)
    cell_u, z_u = np.take(cell_u, order), np.take(z_u, order)
    hit_cells, u_start, u_count = _runs(cell_u)
    if len(hit_cells):
        mean_u = np.add.reduceat(z_u, u_start) / u_count
        dev = z_u - np.repeat(mean_u, u_count)
        std_points = np.sqrt(np.add.reduceat(dev * dev, u_start) / u_count)
        constant = np.minimum.reduceat(z_u, u_start) == np.maximum.reduceat(z_u, u_start)
        std_points[constant] = 0.0
    else:
        std_points = _EMPTY_F

    # std_of_mean over cells hit by both: std of two values = |difference| / 2.
    cells_s, s_start, s_count = _runs(cell_s1)
    cells_r, r_start, r_count = _runs(cell_r1)
    both, i_s, i_r = np.intersect1d(cells_s, cells_r, assume_unique=True, return_indices=True)
    if len(both):
        mean_s = np.add.reduceat(z_s1, s_start)[i_s] / s_count[i_s]
        mean_r = np.add.reduceat(z_r1, r_start)[i_r] / r_count[i_r]
        std_mean = np.abs(mean_s - mean_r) / 2.0
    else:
        std_mean = _EMPTY_F

    n_both = len(both)
    n_one = len(hit_cells)
    out = {
        "consistency": _mean_positive(cons_values),
        "std_of_mean": _mean_positive(std_mean),
        "std_of_points": _mean_positive(std_points),
        "hit_by_both": n_both / n_cells,
        "hit_by_one": n_one / n_cells,
        "hit_ratio": n_both / n_one if n_one else float("nan"),
    }
    if return_grid:
        if n_cells > MAX_GRID_CELLS:
            raise ValueError(
                f"the grid would have {n_cells} cells ({rows} x {cols}); the transform is "
                "probably far off (the scalar metrics work without return_grid)"
            )
        grid = np.zeros(n_cells, dtype=np.float64)
        grid[cons_cells] = cons_values
        out.update(grid=grid.reshape(shape), grid_min_xy=min_xy.copy(), resolution=resolution)
    return out
