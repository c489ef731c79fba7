"""One length scale for a survey of another size than the paper's (``protocol.length_scale``).

The protocol's numbers are DotsonEast's: an AUV ~100 m above the seafloor, a ~350 m wide
swath, 1 m voxels, a +-40 m crop perturbation, a 10 m recall threshold. A survey ``s`` times
that size (``s = 0.1`` for a 40 m swath) gets every length times ``s`` and keeps every angle
and count:

* the protocol's lengths (:data:`PROTOCOL_LENGTHS`) that its config does not give;
* every parameter of a classical method (an adapter that loads no trained model) whose name
  ends in ``_m``, where the method's ``params`` do not give it (:func:`scale_defaults`);
* a learned method sees its input at the scale it was trained at: the runner divides both
  clouds by ``s`` before the call (:func:`to_model_units`) and multiplies the predicted
  translation and ``inlier_rmse`` by ``s`` after it (:func:`to_survey_units`); its
  diagnostics stay in the model's units.

Scaled values are rounded to 12 significant digits (``0.2 * 0.1`` is ``0.02``, not
``0.020000000000000004``), so a config that writes the scaled numbers by hand and one that
gives the scale resolve to the same parameters.

Choosing ``s`` (:func:`suggest_length_scale`): the median swath width of the survey's pings
over the paper's 350 m; ``mbesreg info CUBE`` prints it with the median altitude over 100 m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

__all__ = [
    "PAPER_ALTITUDE_M",
    "PAPER_SWATH_M",
    "PROTOCOL_LENGTHS",
    "is_length_key",
    "scale_defaults",
    "scaled_length",
    "suggest_length_scale",
    "swath_statistics",
    "to_model_units",
    "to_survey_units",
]

#: The paper's survey geometry (DotsonEast): AUV altitude and swath width, m.
PAPER_ALTITUDE_M = 100.0
PAPER_SWATH_M = 350.0

#: ``(section, key)`` of every protocol length the scale derives (``metrics.distance_scale``
#: is itself the metrics' length factor: 1 at the paper's scale).
PROTOCOL_LENGTHS: tuple[tuple[str, str], ...] = (
    ("submaps", "voxel_size_m"),
    ("pairs", "trans_max_m"),
    ("pairs", "jitter_sigma_m"),
    ("pairs", "jitter_clip_m"),
    ("pairs", "registrability_cell_m"),
    ("pairs", "registrability_smoothing_m"),
    ("metrics", "resolution_m"),
    ("metrics", "distance_scale"),
)


def is_length_key(name: str) -> bool:
    """A parameter name that is a length in m (ends in ``_m``)."""
    return name.endswith("_m")


def scaled_length(value, s: float):
    """``value`` (a number, a list of numbers, or None) times ``s``, rounded to 12
    significant digits; booleans and None unchanged."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, list | tuple):
        return [scaled_length(v, s) for v in value]
    if isinstance(value, int | float):
        x = float(value) * float(s)
        return float(f"{x:.12g}") if math.isfinite(x) else x
    raise TypeError(f"not a length: {value!r}")


def scale_defaults(defaults: Mapping, given: Mapping | None, s: float) -> dict:
    """The ``_m`` entries of ``defaults`` that ``given`` lacks, times ``s`` (empty at
    ``s == 1``: nothing to add)."""
    if s == 1.0:
        return {}
    given = given or {}
    return {
        k: scaled_length(v, s)
        for k, v in defaults.items()
        if is_length_key(k) and k not in given and v is not None
    }


def to_model_units(points: np.ndarray, s: float) -> np.ndarray:
    """Survey points (N, 3) in m as a model trained at the paper's scale sees them:
    divided by ``s`` (the same array at ``s == 1``)."""
    return points if s == 1.0 else np.asarray(points) / s


def to_survey_units(T_ref_src: np.ndarray, s: float) -> np.ndarray:
    """A transform predicted in model units back in the survey's m: translation times ``s``
    (rotation unchanged; the same array at ``s == 1``)."""
    if s == 1.0:
        return T_ref_src
    T = np.array(T_ref_src, dtype=np.float64, copy=True)
    T[:3, 3] *= s
    return T


def swath_statistics(xyz: np.ndarray, nav_z: np.ndarray | None = None) -> dict:
    """Per-ping swath widths and altitudes of a block of pings.

    Args:
        xyz: (pings, beams, 3) soundings (NaN where a beam has none), beams in across-track
            order.
        nav_z: (pings,) the sonar's z (m, up), or None.

    Returns:
        ``{"swath_m": (pings,), "altitude_m": (pings,)}``: the horizontal distance between
        the ping's outermost valid beams (NaN with fewer than two) and the sonar's height
        above the ping's median sounding (NaN without ``nav_z`` or soundings).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    ok = np.isfinite(xyz).all(axis=-1)
    n, beams = ok.shape
    count = ok.sum(axis=1)
    rows = np.arange(n)
    first = np.argmax(ok, axis=1)
    last = beams - 1 - np.argmax(ok[:, ::-1], axis=1)
    d = xyz[rows, last, :2] - xyz[rows, first, :2]
    swath = np.where(count >= 2, np.hypot(d[:, 0], d[:, 1]), np.nan)
    alt = np.full(n, np.nan)
    if nav_z is not None:
        nav = np.asarray(nav_z, dtype=np.float64)
        has = (count > 0) & np.isfinite(nav)
        z = np.sort(np.where(ok[has], xyz[has, :, 2], np.nan), axis=1)  # NaN sort last
        c, r = count[has], np.arange(int(has.sum()))
        median = 0.5 * (z[r, (c - 1) // 2] + z[r, c // 2])  # as np.median of the valid
        alt[has] = nav[has] - median
    return {"swath_m": swath, "altitude_m": alt}


def suggest_length_scale(swath_m: float, altitude_m: float | None = None) -> dict:
    """The length scale for a survey of median swath ``swath_m`` (m): ``swath_m / 350``
    rounded to two significant digits, and, where the altitude is known, the ratio
    ``altitude_m / 100`` beside it (a check: the two agree where the swath's opening angle
    is the paper's ~120 deg).

    Returns ``{"length_scale", "from_swath", "from_altitude"}`` (None where unknown).
    """

    def two_digits(x):
        if x is None or not math.isfinite(x) or x <= 0:
            return None
        return float(f"{x:.2g}")

    from_swath = two_digits(swath_m / PAPER_SWATH_M) if swath_m is not None else None
    from_alt = two_digits(altitude_m / PAPER_ALTITUDE_M) if altitude_m is not None else None
    return {"length_scale": from_swath or from_alt, "from_swath": from_swath,
            "from_altitude": from_alt}  # fmt: skip
