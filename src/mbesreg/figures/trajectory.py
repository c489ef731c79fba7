"""The survey-track figure: the track coloured by depth, the test area outlined.

:func:`survey_track` reads a ping cube's track (:func:`ping_positions`), :func:`submap_track`
the submaps' origins where there is no cube (the released DotsonEast patches);
:func:`plot_trajectory` draws either.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from .. import plotstyle
from ..cube import Cube, open_cube
from ._common import save_figure

__all__ = [
    "SurveyTrack",
    "ping_positions",
    "plot_trajectory",
    "submap_track",
    "survey_track",
    "write_submap_trajectory_figure",
    "write_trajectory_figure",
]


def ping_positions(cube: Cube, pings: np.ndarray) -> pd.DataFrame:
    """Position and depths of the given pings of a cube.

    Returns one row per ping (in the given order): ``ping``, ``x``, ``y`` (m, the cube's
    CRS: the vehicle position from ``nav`` where known, else the mean of the ping's
    soundings), ``position_from_nav`` (bool), ``vehicle_depth`` (``-nav z``, m, positive
    down; NaN where unknown) and ``seafloor_depth`` (minus the mean sounding elevation, m;
    NaN for a ping without soundings). Only the cube chunks holding the given pings are read.
    """
    pings = np.asarray(pings, dtype=np.int64)
    nav = cube.array("nav")[pings] if len(pings) else np.empty((0, 6))
    mean = np.full((len(pings), 3), np.nan)
    step = int(cube.xyz.chunks[0])
    chunk_of = pings // step
    for c in np.unique(chunk_of):
        sel = np.flatnonzero(chunk_of == c)
        a = int(c) * step
        b = min(a + step, cube.n_pings)
        block = cube.xyz[a:b][pings[sel] - a]  # (k, beams, 3)
        ok = np.isfinite(block).all(axis=2)
        count = ok.sum(axis=1)
        sums = np.where(ok[..., None], block, 0.0).sum(axis=1)
        has = count > 0
        mean[sel[has]] = sums[has] / count[has, None]
    from_nav = np.isfinite(nav[:, 0]) & np.isfinite(nav[:, 1])
    return pd.DataFrame(
        {
            "ping": pings,
            "x": np.where(from_nav, nav[:, 0], mean[:, 0]),
            "y": np.where(from_nav, nav[:, 1], mean[:, 1]),
            "position_from_nav": from_nav,
            "vehicle_depth": -nav[:, 2],
            "seafloor_depth": -mean[:, 2],
        }
    )


@dataclass
class SurveyTrack:
    """The track of a survey for :func:`plot_trajectory`.

    ``track``: :func:`ping_positions` of every ``every``-th ping plus ``split`` and ``depth``
    (m, positive down: the vehicle depth or the mean seafloor depth, see ``depth_source``).
    ``area``: ``(x_min, x_max, y_min, y_max)`` (m) of the outlined split's pings +- margin,
    None if that split has no pings. ``crs``: the cube's CRS (e.g. ``EPSG:32712``) or None.
    """

    survey: str
    track: pd.DataFrame
    depth_source: str
    area: tuple[float, float, float, float] | None
    area_split: str
    margin_m: float
    every: int
    crs: str | None = None


def survey_track(
    cube: Cube | str | Path,
    *,
    every: int | None = None,
    area_split: str = "test",
    margin_m: float = 100.0,
    depth: str = "auto",
) -> SurveyTrack:
    """Every ``every``-th ping's position and depth, and the outlined area of ``area_split``.

    Args:
        cube: a :class:`~mbesreg.cube.Cube` or its path.
        every: ping stride of the track (the authors plotted every 100th nav record); None
            picks a stride giving about 3000 plotted pings (every ping of a short survey).
        area_split: the split whose area is outlined (the test split, as the authors did).
        margin_m: margin around that split's bounding box (m; 100 m as the authors).
        depth: ``"vehicle"`` (``-nav z``), ``"seafloor"`` (mean sounding depth) or ``"auto"``
            (vehicle where the nav holds a depth for every plotted ping, else seafloor).

    The area is the bounding box of the positions of **all** pings of ``area_split`` (nav,
    else the soundings' mean), enlarged by ``margin_m`` on each side.
    """
    if not isinstance(cube, Cube):
        cube = open_cube(cube)
    if every is None:
        every = max(1, cube.n_pings // 3000)
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if depth not in ("auto", "vehicle", "seafloor"):
        raise ValueError(f"depth must be auto, vehicle or seafloor, got {depth!r}")
    track = ping_positions(cube, np.arange(0, cube.n_pings, every, dtype=np.int64))
    codes = cube.array("split")[track["ping"].to_numpy()]
    names = np.array(["none", *cube.attrs.get("split_names", ["train", "val", "test"])])
    track["split"] = names[codes.astype(np.int64) + 1]
    if depth == "auto":
        depth = "vehicle" if np.isfinite(track["vehicle_depth"]).all() else "seafloor"
    track["depth"] = track[f"{depth}_depth"]
    area = None
    ranges = cube.split_ranges()
    if area_split in ranges:
        a, b = ranges[area_split]
        pos = ping_positions(cube, np.arange(a, b, dtype=np.int64))
        x, y = pos["x"].to_numpy(), pos["y"].to_numpy()
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.any():
            area = (
                float(x[ok].min()) - margin_m,
                float(x[ok].max()) + margin_m,
                float(y[ok].min()) - margin_m,
                float(y[ok].max()) + margin_m,
            )
    return SurveyTrack(
        survey=str(cube.attrs.get("survey", "")),
        track=track,
        depth_source=depth,
        area=area,
        area_split=area_split,
        margin_m=float(margin_m),
        every=int(every),
        crs=cube.attrs.get("crs"),
    )


def _round_offset(values: np.ndarray) -> float:
    """A round number (multiple of 1000 m) at or below the minimum of ``values``."""
    finite = values[np.isfinite(values)]
    if not len(finite):
        return 0.0
    return float(np.floor(finite.min() / 1000.0) * 1000.0)


def plot_trajectory(track: SurveyTrack) -> Figure:
    """The survey track coloured by depth (``viridis_r``, m), the split's area outlined.

    Axes are easting / northing in metres minus a round offset (stated in the axis labels),
    with equal aspect. Pings without a position are left out.
    """
    t = track.track
    ok = np.isfinite(t["x"]) & np.isfinite(t["y"])
    x = t["x"].to_numpy()[ok]
    y = t["y"].to_numpy()[ok]
    d = t["depth"].to_numpy()[ok]
    xs = np.r_[x, [track.area[0]] if track.area else []]
    ys = np.r_[y, [track.area[2]] if track.area else []]
    x0, y0 = _round_offset(xs), _round_offset(ys)
    crs = f", {track.crs}" if track.crs else ""
    with plotstyle.rc_context():
        fig = Figure(figsize=(6.4, 5.6), layout="constrained")
        ax = fig.subplots()
        finite_d = d[np.isfinite(d)]
        norm = (
            Normalize(float(finite_d.min()), float(finite_d.max()))
            if len(finite_d)
            else Normalize(0.0, 1.0)
        )
        sc = ax.scatter(
            x - x0, y - y0, c=d, cmap=plotstyle.DEPTH_CMAP, norm=norm, s=4, linewidths=0
        )
        cb = fig.colorbar(sc, ax=ax, shrink=0.85)
        cb.set_label(f"{'Vehicle' if track.depth_source == 'vehicle' else 'Seafloor'} depth (m)")
        if track.area is not None:
            xa, xb, ya, yb = track.area
            ax.add_patch(
                Rectangle(
                    (xa - x0, ya - y0),
                    xb - xa,
                    yb - ya,
                    fill=False,
                    edgecolor="tab:orange",
                    linewidth=1.5,
                    label=f"{track.area_split} area (± {track.margin_m:g} m)",
                )
            )
            ax.legend(loc="best")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"Easting − {x0:.0f} (m{crs})")
        ax.set_ylabel(f"Northing − {y0:.0f} (m{crs})")
        name = f"{track.survey} " if track.survey else ""
        stride = "every ping" if track.every == 1 else f"1 ping in {track.every}"
        ax.set_title(f"{name}survey track ({stride})")
    return fig


def write_trajectory_figure(
    cube_path: str | Path,
    png_path: str | Path,
    pdf_path: str | Path,
    *,
    every: int | None = None,
    area_split: str = "test",
    margin_m: float = 100.0,
    depth: str = "auto",
) -> None:
    """Read the cube's track (:func:`survey_track`) and write :func:`plot_trajectory`."""
    track = survey_track(
        cube_path, every=every, area_split=area_split, margin_m=margin_m, depth=depth
    )
    save_figure(plot_trajectory(track), png_path, pdf_path)


def submap_track(
    manifest: pd.DataFrame | str | Path,
    *,
    area_split: str = "test",
    margin_m: float = 100.0,
    crs: str | None = None,
    survey: str = "",
) -> SurveyTrack:
    """The survey track from the submaps' origins, for surveys without a ping cube (the
    released DotsonEast patches): one point per submap at the mean of its soundings,
    coloured by seafloor depth; the area of ``area_split``'s submaps +- ``margin_m``."""
    m = manifest if isinstance(manifest, pd.DataFrame) else pd.read_parquet(manifest)
    m = m.sort_values("ping_start")
    track = pd.DataFrame(
        {
            "ping": m["ping_start"].to_numpy(),
            "x": m["origin_x"].to_numpy(),
            "y": m["origin_y"].to_numpy(),
            "position_from_nav": False,
            "vehicle_depth": np.nan,
            "seafloor_depth": -m["origin_z"].to_numpy(),
            "split": m["split"].to_numpy(),
        }
    )
    track["depth"] = track["seafloor_depth"]
    sel = m[m["split"] == area_split]
    area = None
    if len(sel):
        area = (
            float(sel["min_x"].min()) - margin_m,
            float(sel["max_x"].max()) + margin_m,
            float(sel["min_y"].min()) - margin_m,
            float(sel["max_y"].max()) + margin_m,
        )
    step = int(np.median(np.diff(m["ping_start"]))) if len(m) > 1 else 1
    return SurveyTrack(
        survey=survey,
        track=track,
        depth_source="seafloor",
        area=area,
        area_split=area_split,
        margin_m=float(margin_m),
        every=max(step, 1),
        crs=crs,
    )


def write_submap_trajectory_figure(
    manifest_path: str | Path,
    png_path: str | Path,
    pdf_path: str | Path,
    *,
    area_split: str = "test",
    crs: str | None = None,
    survey: str = "",
) -> None:
    """:func:`submap_track` of a manifest, drawn by :func:`plot_trajectory`."""
    track = submap_track(manifest_path, area_split=area_split, crs=crs, survey=survey)
    save_figure(plot_trajectory(track), png_path, pdf_path)
