"""The fpfh_4dof adapter: FPFH features + 4-DoF RANSAC on a synthetic bathymetric pair."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z
from mbesreg.methods import ADAPTERS, MethodContext, fpfh, fpfh_4dof, get_adapter, resolve_params
from mbesreg.metrics import is_recalled, mutual_nearest_neighbours, transformation_errors

# yaw 7.5 deg, shift (31, -24, 1.3) m: within the protocol's range (yaw < 10 deg, 40 m, 2 m)
T_GT = make_transform(rot_z(np.radians(7.5)), [31.0, -24.0, 1.3])


def seafloor(rng: np.random.Generator, n_bumps: int = 60):
    """A rough 2.5-D seafloor z(x, y) (metres): a 2 % slope plus random Gaussian bumps.

    Bumps of 3-15 m radius (sigma) and 1-5 m height, centred over a 190 x 120 m area.
    """
    centre = rng.uniform([-95.0, -60.0], [95.0, 60.0], (n_bumps, 2))
    radius = rng.uniform(3.0, 15.0, n_bumps)
    height = rng.uniform(1.0, 5.0, n_bumps) * rng.choice([-1.0, 1.0], n_bumps)

    def z(xy: np.ndarray) -> np.ndarray:
        d2 = np.sum((xy[:, None, :] - centre[None]) ** 2, axis=2)
        return -55.0 + 0.02 * xy[:, 0] + (height * np.exp(-0.5 * d2 / radius**2)).sum(axis=1)

    return z


@pytest.fixture(scope="module")
def pair():
    """About 1 point per m^2 over 150 x 80 m; the source a yawed, shifted, jittered copy."""
    rng = np.random.default_rng(42)
    z = seafloor(rng)
    xy = rng.uniform([-75.0, -40.0], [75.0, 40.0], (12000, 2))
    ref = np.c_[xy, z(xy)]
    jitter = rng.normal(0.0, (0.05, 0.05, 0.02), ref.shape)
    src = apply_transform(invert_transform(T_GT), ref + jitter)[rng.permutation(len(ref))]
    return src, ref


@pytest.fixture(scope="module")
def result(pair):
    src, ref = pair
    params = resolve_params("fpfh_4dof", {})
    return fpfh_4dof.register(src, ref, params, context=MethodContext(seed=3))


def test_registered_and_defaults_follow_fpfh():
    assert ADAPTERS["fpfh_4dof"].feature_based
    assert get_adapter("fpfh_4dof") is fpfh_4dof
    params = resolve_params("fpfh_4dof", {})
    for key in ("normal_radius_m", "normal_max_nn", "feature_radius_m", "feature_max_nn"):
        assert params[key] == fpfh.DEFAULTS[key]
    assert params["inlier_distance_m"] == 1.5
    assert params["confidence"] == 0.999
    assert params["mutual_filter"] is False
    with pytest.raises(ValueError, match="no parameter"):
        resolve_params("fpfh_4dof", {"ransac_n": 3})


def test_recovers_the_transform_of_a_bathymetric_pair(pair, result):
    src, _ = pair
    err = transformation_errors(result.T_ref_src_pred, T_GT)
    assert result.status == "ok"
    assert err["rre_deg"] < 0.05
    assert err["rte_m"] < 0.1
    assert is_recalled(err["rre_deg"], err["rte_m"])
    # a pure yaw: no roll or pitch in the estimate
    np.testing.assert_allclose(result.T_ref_src_pred[2, :3], [0.0, 0.0, 1.0], atol=1e-12)
    # diagnostics: inliers a real fraction of the 3 x 12000 putative matches, residuals small
    assert result.diagnostics["n_putative"] == 3 * len(src)
    assert result.diagnostics["n_inliers"] >= 500
    assert result.fitness == pytest.approx(result.diagnostics["n_inliers"] / (3 * len(src)))
    assert 0.0 < result.inlier_rmse < 1.0
    assert 0 < result.iterations < resolve_params("fpfh_4dof", {})["max_iterations"]


def test_records_mutual_feature_correspondences(pair, result):
    src, ref = pair
    params = resolve_params("fpfh_4dof", {})
    f_src = fpfh_4dof.features(src, params)
    f_ref = fpfh_4dof.features(ref, params)
    assert f_src.shape == (len(src), 33)
    np.testing.assert_array_equal(f_src, fpfh.features(src, fpfh.DEFAULTS))
    # as fpfh: the descriptors come back, the runner derives the mutual matches untimed
    np.testing.assert_array_equal(result.features_src, f_src)
    np.testing.assert_array_equal(result.features_ref, f_ref)
    scored = dataclasses.replace(result).with_correspondences()
    cs, cr = mutual_nearest_neighbours(f_src, f_ref)
    np.testing.assert_array_equal(scored.corr_src, cs)
    np.testing.assert_array_equal(scored.corr_ref, cr)
    assert scored.features_src is None
    # on this easy pair most mutual matches are right (IR at 2 m)
    d = np.linalg.norm(apply_transform(T_GT, src[cs]) - ref[cr], axis=1)
    assert (d < 2.0).mean() > 0.3


def test_deterministic_for_a_seed_and_mutual_filter(pair, result):
    src, ref = pair
    params = resolve_params("fpfh_4dof", {})
    again = fpfh_4dof.register(src, ref, params, context=MethodContext(seed=3))
    np.testing.assert_array_equal(again.T_ref_src_pred, result.T_ref_src_pred)
    assert again.iterations == result.iterations
    mutual = fpfh_4dof.register(
        src, ref, resolve_params("fpfh_4dof", {"mutual_filter": True}), context=None
    )
    err = transformation_errors(mutual.T_ref_src_pred, T_GT)
    assert mutual.status == "ok"
    assert err["rre_deg"] < 0.05
    assert err["rte_m"] < 0.1
    assert mutual.diagnostics["n_putative"] == len(mutual.corr_src) > 1000


def test_no_consensus_returns_identity(pair):
    src, ref = pair
    params = resolve_params("fpfh_4dof", {"min_inliers": 10**6, "max_iterations": 2000})
    res = fpfh_4dof.register(src, ref, params, context=MethodContext(seed=1))
    assert res.status == "no_consensus"
    np.testing.assert_array_equal(res.T_ref_src_pred, np.eye(4))
    assert res.iterations <= 2000
    assert res.features_src is not None


def test_putative_correspondences_are_the_k_nearest_descriptors():
    rng = np.random.default_rng(5)
    f_src = rng.random((300, 33))
    f_ref = rng.random((400, 33))
    ps, pr = fpfh_4dof.putative_correspondences(f_src, f_ref, 3)
    np.testing.assert_array_equal(ps, np.repeat(np.arange(300), 3))
    dist = np.linalg.norm(f_src[:, None] - f_ref[None], axis=2)
    np.testing.assert_array_equal(pr.reshape(300, 3), np.argsort(dist, axis=1)[:, :3])
    bs, br = fpfh_4dof.putative_correspondences(f_src, f_ref, 3, search="brute")
    np.testing.assert_array_equal(bs, ps)
    np.testing.assert_array_equal(br, pr)
    with pytest.raises(ValueError, match="search must be"):
        fpfh_4dof.putative_correspondences(f_src, f_ref, 3, search="faiss")
    empty = fpfh_4dof.putative_correspondences(np.empty((0, 33)), f_ref, 3)
    assert len(empty[0]) == len(empty[1]) == 0
