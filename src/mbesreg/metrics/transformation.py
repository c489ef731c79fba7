"""Transformation errors and registration recall (protocol section 5, reference notes 4.2, 4.3).

All errors compare a predicted ``T_ref_src_pred`` with the ground truth ``T_ref_src_gt`` (4x4,
maps source points into the reference frame).

Deviation from the authors, on purpose: they computed these errors in torch **float32**, so the
ground truth scored an RRE of about 0.0x degrees instead of 0. We work in float64 and evaluate
the geodesic angle of ``E = T_gt^-1 T_pred`` in the numerically stable form
``atan2(||vee(R_E - R_E^T)|| / 2, (trace(R_E) - 1) / 2)``, which is mathematically the same
number as the authors' ``arccos(clip((trace(R_E) - 1) / 2, -1, 1))`` but does not lose
precision near 0 and 180 degrees (arccos of a value next to 1 cannot resolve angles below
about 1e-6 degrees). Because ``R_E`` is formed so that it is exactly symmetric when
``R_pred == R_gt``, the ground truth scores **exactly 0** for both RRE and RTE.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "DEFAULT_MAX_RRE_DEG",
    "DEFAULT_MAX_RTE_M",
    "is_recalled",
    "relative_rotation_error_deg",
    "transformation_errors",
]

#: Registration recall thresholds of the paper and the code (strict inequalities).
DEFAULT_MAX_RRE_DEG = 5.0
DEFAULT_MAX_RTE_M = 10.0


def _as_transforms(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must be a 4x4 transform (or a stack of them), got {T.shape}")
    return T


def relative_rotation_error_deg(R_pred: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """Geodesic angle (degrees) of ``R_E = R_gt^T R_pred``, for (..., 3, 3) stacks.

    Equal to ``degrees(arccos(clip((trace(R_E) - 1) / 2, -1, 1)))`` (the authors' formula),
    evaluated as ``atan2(sin, cos)`` for float64 precision at all angles; exactly 0 when
    ``R_pred`` equals ``R_gt``. Non-finite input gives NaN.
    """
    R_pred = np.asarray(R_pred, dtype=np.float64)
    R_gt = np.asarray(R_gt, dtype=np.float64)
    # R_E[i, j] = sum_k R_gt[k, i] R_pred[k, j], summed in the same order for (i, j) and (j, i),
    # so R_E is bitwise symmetric when R_pred == R_gt and the sine below is exactly 0.
    R_E = (R_gt[..., :, :, None] * R_pred[..., :, None, :]).sum(axis=-3)
    cos = (np.trace(R_E, axis1=-2, axis2=-1) - 1.0) / 2.0
    vee = np.stack(
        [
            R_E[..., 2, 1] - R_E[..., 1, 2],
            R_E[..., 0, 2] - R_E[..., 2, 0],
            R_E[..., 1, 0] - R_E[..., 0, 1],
        ],
        axis=-1,
    )
    sin = np.linalg.norm(vee, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, np.clip(cos, -1.0, 1.0)))


def _euler_xyz_deg(R: np.ndarray) -> np.ndarray:
    """scipy ``as_euler('xyz', degrees=True)`` of (..., 3, 3) rotations; NaN where not finite."""
    flat = R.reshape(-1, 3, 3)
    out = np.full((flat.shape[0], 3), np.nan)
    finite = np.isfinite(flat).all(axis=(1, 2))
    # scipy orthonormalises any non-singular matrix; a (near-)singular one has no rotation.
    ok = finite & (np.abs(np.linalg.det(np.where(finite[:, None, None], flat, 0.0))) > 1e-12)
    if ok.any():
        with warnings.catch_warnings():
            # At +-90 degrees pitch the decomposition is not unique; scipy picks one and warns.
            warnings.filterwarnings("ignore", message=".*[Gg]imbal lock.*", category=UserWarning)
            out[ok] = Rotation.from_matrix(flat[ok]).as_euler("xyz", degrees=True)
    return out.reshape((*R.shape[:-2], 3))


def transformation_errors(T_ref_src_pred: np.ndarray, T_ref_src_gt: np.ndarray) -> dict:
    """Rotation and translation errors of a predicted transform (float64).

    Args:
        T_ref_src_pred: predicted 4x4 transform (or an (n, 4, 4) stack).
        T_ref_src_gt: ground-truth 4x4 transform (or a stack broadcastable to the prediction).

    Returns:
        A dict of floats (arrays for stacks):

        * ``rre_deg``: relative rotation error, the geodesic angle of ``R_E`` where
          ``E = T_gt^-1 T_pred``, i.e. ``R_E = R_gt^T R_pred``, in degrees (see the module
          docstring for the evaluation; exactly 0 for the ground truth).
        * ``rte_m``: relative translation error ``||t_pred - t_gt||`` in metres (the authors'
          ``||Δt|| = ||R_gt^T (t_pred - t_gt)||``, which has the same norm). It depends on the
          origin of the frame, here the pair frame's joint centroid.
        * ``r_mse`` / ``r_mae`` (degrees^2 / degrees): mean over the 3 components of the squared
          / absolute differences of the scipy ``as_euler('xyz', degrees=True)`` angles of
          ``R_gt`` and ``R_pred`` (DCP style; no angle wrapping, as in the authors' code).
        * ``t_mse`` / ``t_mae`` (m^2 / m): mean over the 3 components of the squared / absolute
          differences of ``t_pred`` and ``t_gt``.

        A non-finite prediction gives NaN everywhere.
    """
    T_pred = _as_transforms(T_ref_src_pred, "T_ref_src_pred")
    T_gt = _as_transforms(T_ref_src_gt, "T_ref_src_gt")
    T_pred, T_gt = np.broadcast_arrays(T_pred, T_gt)
    R_pred, R_gt = T_pred[..., :3, :3], T_gt[..., :3, :3]
    dt = T_pred[..., :3, 3] - T_gt[..., :3, 3]
    rre_deg = relative_rotation_error_deg(R_pred, R_gt)
    rte_m = np.linalg.norm(dt, axis=-1)
    d_euler = _euler_xyz_deg(R_gt) - _euler_xyz_deg(R_pred)
    out = {
        "rre_deg": rre_deg,
        "rte_m": rte_m,
        "r_mse": np.mean(d_euler**2, axis=-1),
        "r_mae": np.mean(np.abs(d_euler), axis=-1),
        "t_mse": np.mean(dt**2, axis=-1),
        "t_mae": np.mean(np.abs(dt), axis=-1),
    }
    bad = ~np.isfinite(T_pred).all(axis=(-2, -1))
    if np.any(bad):
        out = {k: np.where(bad, np.nan, v) for k, v in out.items()}
    if T_pred.ndim == 2:
        return {k: float(v) for k, v in out.items()}
    return out


def is_recalled(
    rre_deg,
    rte_m,
    max_rre_deg: float = DEFAULT_MAX_RRE_DEG,
    max_rte_m: float = DEFAULT_MAX_RTE_M,
):
    """Registration recall test: ``rre_deg < max_rre_deg and rte_m < max_rte_m``.

    The inequalities are **strict**, as in the authors' code (the paper writes <=), so an RRE of
    exactly 5 degrees is not recalled. NaN errors are never recalled. Vectorised: scalars give
    a Python bool, arrays a boolean array.
    """
    rre = np.asarray(rre_deg, dtype=np.float64)
    rte = np.asarray(rte_m, dtype=np.float64)
    out = (rre < max_rre_deg) & (rte < max_rte_m)
    if out.ndim == 0:
        return bool(out)
    return out
