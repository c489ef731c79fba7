"""Registrability: hand-computed surfaces, robustness, and the simulated seafloors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from support import TERRAIN_LEVELS

from mbesreg.registrability import REGISTRABILITY_COLUMNS, registrability

CELL = 2.0


def _clouds(fn, half_m=60.0, spacing_m=CELL, overlap_m=40.0):
    """Two clouds of points ``spacing_m`` apart on the surface ``z = fn(x, y)``: the source
    over x in [-half, overlap / 2], the reference over [-overlap / 2, half], both over
    y in [-half, half] (an overlap ``overlap_m`` wide). The points sit at the centres of
    cells of ``spacing_m`` (one point per cell when it is the registrability's cell)."""
    g = np.arange(-half_m, half_m, spacing_m) + spacing_m / 2
    X, Y = np.meshgrid(g, g, indexing="ij")
    p = np.column_stack([X.ravel(), Y.ravel(), fn(X, Y).ravel()])
    src = p[p[:, 0] <= overlap_m / 2]
    ref = p[p[:, 0] >= -overlap_m / 2]
    return src, ref


def test_a_plane_has_none():
    r = registrability(*_clouds(lambda x, y: 0.07 * x - 0.03 * y - 850.0))
    assert r["registrability"] == 0.0
    assert r["registrability_xy"] == 0.0 and r["registrability_yaw"] == 0.0
    # 40 m x 120 m of overlap, in 2 m cells
    assert r["registrability_area_m2"] == pytest.approx(40 * 120, rel=0.05)


def test_a_sinusoid_along_x_pins_x_not_y():
    lam, amp = 30.0, 1.0
    r = registrability(*_clouds(lambda x, y: amp * np.sin(2 * np.pi * x / lam) + 0.02 * x))
    # nothing varies along y: a shift along the crests is free (zero to rounding)
    assert r["registrability"] < 1e-12 and r["registrability_xy"] < 1e-12
    # a yaw turns the crests: that is seen
    assert r["registrability_yaw"] > 1e-3


def test_crossed_sinusoids_give_the_hand_computed_eigenvalue():
    # z = A cos(kx) + A cos(ky) (even about the overlap's centre: the plane fit removes only
    # the mean): after the 2 m Gaussian and central differences over 2 m cells, each
    # gradient component is A k sin(.) damped by exp(-(k s)^2 / 2) and sin(k c) / (k c);
    # its mean square is half the square: the structure tensor is diag(m, m), m below
    lam, amp, s = 40.0, 1.0, 2.0
    k = 2 * np.pi / lam
    m = 0.5 * (amp * k) ** 2 * np.exp(-((k * s) ** 2)) * (np.sin(k * CELL) / (k * CELL)) ** 2
    fn = lambda x, y: amp * np.cos(k * x) + amp * np.cos(k * y)  # noqa: E731
    r = registrability(*_clouds(fn, half_m=100.0, overlap_m=80.0))
    # (the sampled, truncated Gaussian differs from the continuous one by ~0.04 %)
    assert r["registrability_xy"] == pytest.approx(m, rel=0.005)
    assert 0.0 < r["registrability"] <= r["registrability_xy"] + 1e-15


def test_no_smoothing_and_another_cell():
    lam, amp = 40.0, 1.0
    k = 2 * np.pi / lam
    fn = lambda x, y: amp * np.cos(k * x) + amp * np.cos(k * y)  # noqa: E731
    for cell in (1.0, 4.0):
        m = 0.5 * (amp * k) ** 2 * (np.sin(k * cell) / (k * cell)) ** 2
        r = registrability(*_clouds(fn, half_m=100.0, overlap_m=80.0, spacing_m=cell),
                           cell_m=cell, smoothing_m=0.0)  # fmt: skip
        assert r["registrability_xy"] == pytest.approx(m, rel=1e-9), cell


def test_rough_beats_smooth_and_spikes_do_not_count():
    rng = np.random.default_rng(0)
    bumps = rng.uniform(-60, 60, (80, 2))

    def rough(x, y):
        d2 = (x[..., None] - bumps[:, 0]) ** 2 + (y[..., None] - bumps[:, 1]) ** 2
        return (2.0 * np.exp(-d2 / 25.0)).sum(axis=-1)

    src, ref = _clouds(rough, spacing_m=0.5)
    r = registrability(src, ref)
    smooth = registrability(*_clouds(lambda x, y: 0.3 * np.sin(x / 50.0) * np.cos(y / 70.0)))
    assert r["registrability"] > 100 * smooth["registrability"]
    # gross sonar spikes (a few points 40 m off) hardly move the median height map
    spiky = src.copy()
    idx = rng.choice(len(spiky), 20, replace=False)
    spiky[idx, 2] -= 40.0
    assert registrability(spiky, ref)["registrability"] == pytest.approx(
        r["registrability"], rel=0.05
    )


def test_no_overlap_gives_zero():
    src, ref = _clouds(lambda x, y: np.sin(x) * np.cos(y))
    far = ref + np.array([500.0, 0.0, 0.0])
    r = registrability(src, far)
    assert r == dict.fromkeys(REGISTRABILITY_COLUMNS, 0.0)
    assert registrability(src[:0], ref) == dict.fromkeys(REGISTRABILITY_COLUMNS, 0.0)


def test_it_does_not_depend_on_where_the_pair_lies():
    fn = lambda x, y: np.sin(x / 7.0) * np.cos(y / 5.0)  # noqa: E731
    src, ref = _clouds(fn)
    a = registrability(src, ref)
    shift = np.array([1000.0, -2000.0, -850.0])
    # the same pair, moved by a multiple of the cell: the same cells, the same numbers
    b = registrability(src + shift, ref + shift)
    assert b == pytest.approx(a, rel=1e-9)


def test_simulated_seafloors(terrain_survey):
    """On the pairs of the four-seafloor survey: the plain and the sand waves are far less
    registrable than the glacial floor, the rocky floor far more."""
    df = pd.concat([pd.read_parquet(terrain_survey.pairs("test", r)[0]) for r in TERRAIN_LEVELS])
    med = df.groupby("terrain")["registrability"].median()
    assert len(df) == 36 and set(med.index) == {"glacial", "sediment_plain", "sand_waves",
                                                 "rocky"}  # fmt: skip
    assert med["sediment_plain"] < 0.5 * med["glacial"]
    assert med["sand_waves"] < 0.5 * med["glacial"]
    assert med["rocky"] > 2.0 * med["glacial"]
    waves = df[df["terrain"] == "sand_waves"]
    # along straight crests translation is the weak direction; yaw is still pinned
    assert (waves["registrability_yaw"] > 5 * waves["registrability_xy"]).all()
    for c in REGISTRABILITY_COLUMNS:
        assert (df[c] >= 0).all() and df[c].notna().all()
    assert (df["registrability"] <= df["registrability_xy"] + 1e-15).all()
