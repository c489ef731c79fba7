"""Rigid-transform helpers with frame-explicit names.

Conventions (protocol section 0): a transform ``T_ref_src`` is a 4x4 float64 matrix that maps
points of the source frame into the reference frame, ``p_ref = R p_src + t``. Points are
arrays of shape (N, 3). Angles carry their unit in the name (``_deg``, ``_rad``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "StallTest",
    "apply_transform",
    "as_matrix16",
    "from_matrix16",
    "invert_transform",
    "make_transform",
    "rot_z",
    "rotation_angle_deg",
    "step_within",
]


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 float64 transform from a 3x3 rotation ``R`` and a translation ``t`` (metres)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert_transform(T_a_b: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: ``T_b_a`` from ``T_a_b`` (no general matrix inverse)."""
    T_a_b = np.asarray(T_a_b, dtype=np.float64)
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    return make_transform(R.T, -R.T @ t)


def apply_transform(T_dst_src: np.ndarray, points_src: np.ndarray) -> np.ndarray:
    """Map (N, 3) points from the ``src`` frame into the ``dst`` frame, in float64."""
    T = np.asarray(T_dst_src, dtype=np.float64)
    p = np.asarray(points_src, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def rot_z(angle_rad: float) -> np.ndarray:
    """3x3 rotation about +z by ``angle_rad`` (counter-clockwise seen from above)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_angle_deg(R: np.ndarray) -> float:
    """Geodesic angle of a 3x3 rotation in degrees (arccos of (trace - 1) / 2, clipped)."""
    c = (np.trace(np.asarray(R, dtype=np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def step_within(
    T_before: np.ndarray, T_after: np.ndarray, translation_m: float, rotation_deg: float
) -> bool:
    """Whether going from ``T_before`` to ``T_after`` (two estimates of the same
    ``T_ref_src``) moves less than ``translation_m`` and rotates less than ``rotation_deg``
    (the step ``T_before^-1 T_after``; the stall test of the iterative adapters)."""
    step = invert_transform(T_before) @ np.asarray(T_after, dtype=np.float64)
    return bool(
        np.linalg.norm(step[:3, 3]) < translation_m
        and rotation_angle_deg(step[:3, :3]) < rotation_deg
    )


class StallTest:
    """The stall stop of the iterative adapters, fed the estimate after each chunk of
    iterations (``T_ref_src``, 4x4).

    It fires when the last chunk moved the estimate by less than ``translation_m`` and
    ``rotation_deg`` (:func:`step_within`), or, with ``window`` > 0, when the estimate
    ``window`` chunks back is within ``window_translation_m`` and ``window_rotation_deg`` of
    the current one: updates that keep jittering about one pose by more than the per-chunk
    tolerances (correspondences flickering across the distance cut-off) but go nowhere.
    A steady slide moves farther than the window's tolerance and keeps running.
    """

    def __init__(
        self,
        translation_m: float,
        rotation_deg: float,
        *,
        window: int = 0,
        window_translation_m: float = 0.0,
        window_rotation_deg: float = 0.0,
        T_init: np.ndarray | None = None,
    ):
        self.translation_m = float(translation_m)
        self.rotation_deg = float(rotation_deg)
        self.window = int(window)
        self.window_translation_m = float(window_translation_m)
        self.window_rotation_deg = float(window_rotation_deg)
        self.history = [np.eye(4) if T_init is None else np.asarray(T_init, dtype=np.float64)]

    @classmethod
    def from_params(cls, params: dict, T_init: np.ndarray | None = None) -> StallTest:
        """From an adapter's ``stall_*`` parameters (``stall_window_chunks`` 0 if absent)."""
        return cls(
            params["stall_translation_m"],
            params["stall_rotation_deg"],
            window=int(params.get("stall_window_chunks", 0)),
            window_translation_m=params.get("stall_window_translation_m", 0.0),
            window_rotation_deg=params.get("stall_window_rotation_deg", 0.0),
            T_init=T_init,
        )

    def __call__(self, T: np.ndarray) -> bool:
        """Record the estimate after one more chunk; whether the run has stalled."""
        T = np.asarray(T, dtype=np.float64)
        self.history.append(T)
        if step_within(self.history[-2], T, self.translation_m, self.rotation_deg):
            return True
        if self.window > 0 and len(self.history) > self.window:
            back = self.history[-1 - self.window]
            return step_within(back, T, self.window_translation_m, self.window_rotation_deg)
        return False


def as_matrix16(T: np.ndarray) -> np.ndarray:
    """A 4x4 transform as 16 float64 values, row-major (the parquet column layout)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"expected a 4x4 transform, got shape {T.shape}")
    return T.reshape(16).copy()


def from_matrix16(values) -> np.ndarray:
    """Inverse of :func:`as_matrix16`: 16 row-major values (or an (n, 16) array) to 4x4."""
    a = np.asarray(values, dtype=np.float64)
    if a.shape[-1] != 16:
        raise ValueError(f"expected 16 values per transform, got shape {a.shape}")
    return a.reshape((*a.shape[:-1], 4, 4))
