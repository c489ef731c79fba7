"""The 4-DoF (yaw + translation) estimator: closed-form fit and RANSAC."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from mbesreg.geometry import apply_transform, make_transform, rot_z, rotation_angle_deg
from mbesreg.registration4dof import Ransac4DofParams, fit_4dof, ransac_4dof, yaw_deg_of

T_TRUE = make_transform(rot_z(np.radians(7.3)), [12.5, -31.0, 1.25])


def _seafloor_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) points on a sloping, bumpy 150 x 80 m patch about the origin (metres)."""
    xy = rng.uniform([-75.0, -40.0], [75.0, 40.0], (n, 2))
    z = -60.0 + 0.05 * xy[:, 0] + 3.0 * np.sin(xy[:, 0] / 9.0) * np.cos(xy[:, 1] / 7.0)
    return np.c_[xy, z]


def _putative(rng, n_corr: int, inlier_ratio: float, T=T_TRUE, sigma=(0.3, 0.3, 0.1)):
    """Clouds and correspondences: a fraction are true matches (jittered), the rest random.

    Returns ``(src, ref, corr_src, corr_ref, is_inlier)``; the reference cloud is the source
    mapped by ``T`` plus Gaussian jitter ``sigma`` (m); an outlier pairs a source point with
    a random reference point.
    """
    src = _seafloor_points(rng, n_corr)
    ref = apply_transform(T, src) + rng.normal(0.0, sigma, src.shape)
    corr_src = np.arange(n_corr)
    corr_ref = np.arange(n_corr)
    n_in = round(inlier_ratio * n_corr)
    out = rng.permutation(n_corr)[n_in:]
    corr_ref[out] = rng.integers(0, n_corr, len(out))
    is_inlier = np.ones(n_corr, dtype=bool)
    is_inlier[out] = corr_ref[out] == out
    return src, ref, corr_src, corr_ref, is_inlier


def _errors(T_est, T_gt=T_TRUE):
    """(rotation error in degrees, translation error in metres)."""
    rre = rotation_angle_deg(T_gt[:3, :3].T @ T_est[:3, :3])
    return rre, float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))


@pytest.mark.parametrize("yaw_deg", [7.3, -120.0, 179.5])
def test_fit_4dof_is_exact_on_noiseless_correspondences(yaw_deg):
    rng = np.random.default_rng(1)
    T = make_transform(rot_z(np.radians(yaw_deg)), [-40.0, 22.5, -1.75])
    src = _seafloor_points(rng, 50)
    T_est = fit_4dof(src, apply_transform(T, src))
    np.testing.assert_allclose(T_est, T, rtol=0, atol=1e-9)
    assert yaw_deg_of(T_est) == pytest.approx(yaw_deg, abs=1e-9)
    # two points are a minimal sample
    np.testing.assert_allclose(fit_4dof(src[:2], apply_transform(T, src[:2])), T, atol=1e-9)


def test_fit_4dof_with_noise_is_within_tolerance():
    # 500 correspondences with the pairs' jitter (0.5, 0.5, 0.2) m on both sides: the yaw's
    # standard error is about sigma / (sqrt(n) * rms radius) = 0.7 / (22 * 45) rad = 0.04 deg,
    # the translation's about 0.7 / 22 = 0.03 m horizontally.
    rng = np.random.default_rng(2)
    src = _seafloor_points(rng, 500)
    ref = apply_transform(T_TRUE, src)
    sigma = (0.5, 0.5, 0.2)
    T_est = fit_4dof(src + rng.normal(0, sigma, src.shape), ref + rng.normal(0, sigma, src.shape))
    rre, _ = _errors(T_est)
    assert rre < 0.15
    np.testing.assert_allclose(T_est[:2, 3], T_TRUE[:2, 3], atol=0.15)
    assert T_est[2, 3] == pytest.approx(T_TRUE[2, 3], abs=0.05)


def test_fit_4dof_weights():
    rng = np.random.default_rng(3)
    src = _seafloor_points(rng, 40)
    ref = apply_transform(T_TRUE, src)
    ref[30:] += rng.normal(0.0, 20.0, (10, 3))  # gross outliers, weighted out
    w = np.r_[np.ones(30), np.zeros(10)]
    np.testing.assert_allclose(fit_4dof(src, ref, w), T_TRUE, atol=1e-9)
    # integer weights act as repeated correspondences
    w = rng.integers(1, 4, 40)
    np.testing.assert_allclose(
        fit_4dof(src, ref, w), fit_4dof(np.repeat(src, w, 0), np.repeat(ref, w, 0)), atol=1e-9
    )


def test_fit_4dof_cannot_represent_roll_and_pitch():
    # A rotation with 2 deg roll and -1.5 deg pitch: the 4-DoF model returns the best yaw-only
    # transform in the least-squares sense; its rotation is a pure R_z and the residuals keep
    # the tilt (about tan(2 deg) * 40 m = 1.4 m at the patch edges).
    rng = np.random.default_rng(4)
    R = Rotation.from_euler("xyz", [2.0, -1.5, 10.0], degrees=True).as_matrix()
    T = make_transform(R, [5.0, -3.0, 0.5])
    src = _seafloor_points(rng, 400)
    ref = apply_transform(T, src)
    T_est = fit_4dof(src, ref)
    np.testing.assert_allclose(T_est[2, :3], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(T_est[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    assert yaw_deg_of(T_est) == pytest.approx(10.0, abs=0.1)

    def sse(T_):
        return float(np.sum((apply_transform(T_, src) - ref) ** 2))

    rms = np.sqrt(sse(T_est) / len(src))
    assert 0.3 < rms < 2.0
    # a stationary point: small yaw / translation changes only make it worse
    for dyaw in (-0.01, 0.01):
        T_p = T_est.copy()
        T_p[:3, :3] = rot_z(np.radians(dyaw)) @ T_est[:3, :3]
        T_p[:3, 3] = rot_z(np.radians(dyaw)) @ T_est[:3, 3]
        assert sse(T_p) > sse(T_est)
    for axis in range(3):
        T_p = T_est.copy()
        T_p[axis, 3] += 0.01
        assert sse(T_p) > sse(T_est)


def test_fit_4dof_rejects_bad_input():
    p = np.zeros((3, 3))
    with pytest.raises(ValueError, match="at least 2"):
        fit_4dof(p[:1], p[:1])
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        fit_4dof(p, p[:2])
    with pytest.raises(ValueError, match="weights"):
        fit_4dof(p, p, weights=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="non-finite"):
        fit_4dof(np.full((3, 3), np.nan), p)


@pytest.mark.parametrize("guided", [True, False])
@pytest.mark.parametrize("inlier_ratio", [0.10, 0.03])
def test_ransac_4dof_recovers_the_transform_among_outliers(inlier_ratio, guided):
    rng = np.random.default_rng(5)
    src, ref, cs, cr, is_inlier = _putative(rng, 3000, inlier_ratio)
    T_est, mask, n_iter = ransac_4dof(src, ref, cs, cr, rng=7, guided=guided)
    rre, rte = _errors(T_est)
    assert rre < 0.5
    assert rte < 0.3
    assert 0 < n_iter < 200_000  # stopped by the adaptive bound, not the cap
    # the inlier set: nearly all true matches (3-sigma jitter is below 1.5 m), few others
    assert mask[is_inlier].mean() > 0.98
    assert (mask & ~is_inlier).sum() <= 0.05 * is_inlier.sum()


@pytest.mark.parametrize("guided", [True, False])
def test_ransac_4dof_stops_early_at_a_high_inlier_ratio(guided):
    # w = 0.6: the plain bound log(0.001) / log(1 - 0.36) is 16 samples; both samplers stop
    # after their first small batches, far below the cap.
    rng = np.random.default_rng(6)
    src, ref, cs, cr, _ = _putative(rng, 2000, 0.6)
    T_est, _, n_iter = ransac_4dof(src, ref, cs, cr, rng=1, guided=guided)
    rre, rte = _errors(T_est)
    assert rre < 0.2
    assert rte < 0.2
    assert n_iter <= 200
    # a stricter confidence needs at least as many samples; confidence 1 runs to the cap
    n_strict = ransac_4dof(src, ref, cs, cr, rng=1, guided=guided, confidence=0.999999)[2]
    assert n_strict >= n_iter
    kw = {"rng": 1, "guided": guided, "confidence": 1.0, "max_iterations": 777}
    n_all = ransac_4dof(src, ref, cs, cr, **kw)[2]
    assert n_all == 777


@pytest.mark.parametrize("guided", [True, False])
def test_ransac_4dof_is_deterministic_for_a_seed(guided):
    rng = np.random.default_rng(8)
    src, ref, cs, cr, _ = _putative(rng, 2000, 0.05)
    a = ransac_4dof(src, ref, cs, cr, rng=11, guided=guided)
    b = ransac_4dof(src, ref, cs, cr, rng=np.random.default_rng(11), guided=guided)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2]
    c = ransac_4dof(src, ref, cs, cr, rng=12, guided=guided)
    assert _errors(c[0])[0] < 0.5  # another seed: another run, the same answer


def test_the_checker_rejects_pairs_before_scoring():
    # Correspondences that are each exact under *some* transform but pairwise inconsistent:
    # every pair differs in depth offset by 1 m (vertical check) -> no hypothesis at all.
    rng = np.random.default_rng(9)
    src = _seafloor_points(rng, 50)
    ref = apply_transform(T_TRUE, src)
    ref[:, 2] += np.arange(50) * 1.0
    for guided in (True, False):
        T_est, mask, n_iter = ransac_4dof(
            src, ref, np.arange(50), np.arange(50), rng=0, guided=guided, max_iterations=500
        )
        np.testing.assert_array_equal(T_est, np.eye(4))
        assert not mask.any()
        assert n_iter == 500
    # horizontal distances scaled by 1.5 (no rigid motion): all pairs >= 5 m apart disagree
    # by at least 2.5 m -> rejected as well
    ref = apply_transform(T_TRUE, src * [1.5, 1.5, 1.0])
    T_est, mask, _ = ransac_4dof(src, ref, np.arange(50), np.arange(50), rng=0, max_iterations=500)
    np.testing.assert_array_equal(T_est, np.eye(4))


def test_spread_score_beats_a_cluster_of_consistent_wrong_matches():
    # 30 wrong matches from one 8 m wide source patch, all consistent with one wrong transform,
    # against 20 true matches spread over the patch. Counting inliers once per 3 m reference
    # cell prefers the spread set; the plain count (inlier_cell_m=0) takes the cluster.
    rng = np.random.default_rng(10)
    src = _seafloor_points(rng, 400)
    ref = apply_transform(T_TRUE, src) + rng.normal(0, (0.2, 0.2, 0.05), src.shape)
    true_idx = rng.choice(400, 20, replace=False)
    patch = rng.uniform([16.0, 6.0], [24.0, 14.0], (30, 2))
    patch_src = np.c_[patch, -60.0 + 0.05 * patch[:, 0]]
    T_wrong = make_transform(rot_z(np.radians(-25.0)), [-30.0, 15.0, 1.25])
    src_all = np.r_[src, patch_src]
    ref_all = np.r_[ref, apply_transform(T_wrong, patch_src)]
    cs = np.r_[true_idx, 400 + np.arange(30), rng.integers(0, 430, 500)]
    cr = np.r_[true_idx, 400 + np.arange(30), rng.integers(0, 430, 500)]
    T_spread = ransac_4dof(src_all, ref_all, cs, cr, rng=3)[0]
    assert _errors(T_spread) < (0.5, 0.3)
    T_count = ransac_4dof(src_all, ref_all, cs, cr, rng=3, inlier_cell_m=0.0)[0]
    assert _errors(T_count, T_wrong) < (0.5, 0.3)


def test_ransac_4dof_edge_cases_and_validation():
    p = np.zeros((5, 3))
    T, mask, n = ransac_4dof(p, p, [0], [0], rng=0)
    np.testing.assert_array_equal(T, np.eye(4))
    assert mask.shape == (1,)
    assert n == 0
    with pytest.raises(ValueError, match="differ in length"):
        ransac_4dof(p, p, [0, 1], [0], rng=0)
    with pytest.raises(IndexError):
        ransac_4dof(p, p, [0, 5], [0, 1], rng=0)
    with pytest.raises(ValueError, match="confidence"):
        ransac_4dof(p, p, [0, 1], [0, 1], rng=0, confidence=1.5)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        ransac_4dof(np.zeros((5, 2)), p, [0, 1], [0, 1], rng=0)


def _documented(adapter: str) -> dict[str, str]:
    """``{key: value}`` of an adapter's row in config/README.md (``key`` value pairs)."""
    from support import ROOT

    text = (ROOT / "config" / "README.md").read_text()
    row = re.search(rf"^\| `{adapter}` \|.*$", text, re.M).group(0)
    return dict(re.findall(r"`(\w+)` `?([\w.]+)`?", row))


def test_params_defaults_are_the_documented_ones_and_fpfh_4dof_uses_them():
    from mbesreg.methods import fpfh_4dof

    documented = _documented("fpfh_4dof")
    expected = {
        "inlier_distance_m": 1.5,
        "confidence": 0.999,
        "max_iterations": 200000,
        "refine_iterations": 10,
        "checker_horizontal_m": 1.5,
        "checker_vertical_m": 0.5,
        "min_separation_m": 5.0,
        "inlier_cell_m": 3.0,
        "guided": True,
        "partners_per_sample": 8,
        "partner_candidates": 256,
    }
    p = Ransac4DofParams()
    for key, value in expected.items():
        assert getattr(p, key) == value, key
        assert type(getattr(p, key)) is type(value), key
        assert yaml.safe_load(documented[key]) == value, key
        assert fpfh_4dof.DEFAULTS[key] == value, key
    # the two settings no method configures
    assert (p.batch_size, p.n_candidates) == (256, 64)
    assert not {"batch_size", "n_candidates"} & set(fpfh_4dof.DEFAULTS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.confidence = 0.5


def test_heightnet_sets_its_own_tolerances_the_rest_are_the_defaults():
    from mbesreg.learned.heightnet.params import POSE_DEFAULTS

    documented = _documented("heightnet")
    p = Ransac4DofParams.from_params(POSE_DEFAULTS)
    own = {"inlier_distance_m": 2.0, "checker_horizontal_m": 2.0, "checker_vertical_m": 1.0,
           "min_separation_m": 10.0, "inlier_cell_m": 4.0, "max_iterations": 100000,
           "confidence": 0.999}  # fmt: skip
    for key, value in own.items():
        assert getattr(p, key) == value, key
        assert yaml.safe_load(documented[key]) == value, key
    rest = {f.name for f in dataclasses.fields(Ransac4DofParams)} - set(own)
    assert {k: getattr(p, k) for k in rest} == {k: getattr(Ransac4DofParams(), k) for k in rest}


def test_from_params_converts_types_and_ignores_other_keys():
    p = Ransac4DofParams.from_params(
        {"max_iterations": 500.0, "inlier_distance_m": 2, "guided": 0, "min_inliers": 6}
    )
    assert p == Ransac4DofParams(max_iterations=500, inlier_distance_m=2.0, guided=False)
    assert type(p.max_iterations) is int and type(p.inlier_distance_m) is float


def test_params_and_keyword_overrides_give_the_same_result():
    rng = np.random.default_rng(4)
    src, ref, cs, cr, _ = _putative(rng, 600, 0.3)
    settings = Ransac4DofParams(inlier_distance_m=1.0, partner_candidates=0, n_candidates=8)
    a = ransac_4dof(src, ref, cs, cr, settings, rng=5)
    b = ransac_4dof(src, ref, cs, cr, rng=5, inlier_distance_m=1.0, partner_candidates=0,
                    n_candidates=8)  # fmt: skip
    c = ransac_4dof(src, ref, cs, cr, Ransac4DofParams(inlier_distance_m=1.0), rng=5,
                    partner_candidates=0, n_candidates=8)  # fmt: skip
    for x in (b, c):
        np.testing.assert_array_equal(a[0], x[0])
        np.testing.assert_array_equal(a[1], x[1])
        assert a[2] == x[2]
    with pytest.raises(TypeError):
        ransac_4dof(src, ref, cs, cr, rng=5, inlier_distance=1.0)
    with pytest.raises(TypeError):  # an unknown name is refused before the inputs are read
        ransac_4dof(src, ref, [0, len(src)], [0, 1], rng=5, inlier_distance=1.0)
