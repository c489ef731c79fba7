"""Transformation errors and registration recall (protocol 5, reference notes 4.2-4.3)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mbesreg.geometry import invert_transform, make_transform, rot_z
from mbesreg.metrics import is_recalled, relative_rotation_error_deg, transformation_errors


def _rot_x(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@pytest.mark.parametrize("R", [rot_z(np.pi / 2), _rot_x(-np.pi / 2)])
def test_ninety_degree_rotation_gives_rre_90(R):
    T_gt = make_transform(np.eye(3), [5.0, -3.0, 1.0])
    T_pred = make_transform(R, [5.0, -3.0, 1.0])
    err = transformation_errors(T_pred, T_gt)
    assert err["rre_deg"] == pytest.approx(90.0, abs=1e-9)
    assert err["rte_m"] == 0.0


def test_rte_of_a_known_translation():
    err = transformation_errors(make_transform(np.eye(3), [3.0, 4.0, 12.0]), np.eye(4))
    assert err["rte_m"] == pytest.approx(13.0, abs=1e-12)
    assert err["rre_deg"] == 0.0
    assert err["t_mse"] == pytest.approx((9 + 16 + 144) / 3, abs=1e-12)
    assert err["t_mae"] == pytest.approx((3 + 4 + 12) / 3, abs=1e-12)


def test_rte_is_the_norm_of_the_authors_delta_t():
    # ||Δt|| of E = T_gt^-1 T_pred equals ||t_pred - t_gt|| even with a rotated ground truth.
    T_gt = make_transform(rot_z(0.7), [10.0, -20.0, 1.5])
    T_pred = make_transform(rot_z(0.75), [11.0, -18.0, 1.0])
    E = invert_transform(T_gt) @ T_pred
    err = transformation_errors(T_pred, T_gt)
    assert err["rte_m"] == pytest.approx(np.linalg.norm(E[:3, 3]), abs=1e-12)
    assert err["rte_m"] == pytest.approx(np.sqrt(1 + 4 + 0.25), abs=1e-12)
    assert err["rre_deg"] == pytest.approx(np.degrees(0.05), abs=1e-9)


def test_ground_truth_scores_exactly_zero():
    rng = np.random.default_rng(3)
    for _ in range(200):
        yaw = rng.uniform(0, np.radians(10))
        R = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix() @ rot_z(yaw)
        T_gt = make_transform(R, rng.uniform(-40, 40, 3))
        err = transformation_errors(T_gt.copy(), T_gt)
        assert err["rre_deg"] == 0.0
        assert err["rte_m"] == 0.0
        assert err["r_mse"] == 0.0
        assert err["t_mae"] == 0.0


def test_rre_equals_the_arccos_definition():
    rng = np.random.default_rng(4)
    R_gt = Rotation.random(50, random_state=rng).as_matrix()
    R_pred = Rotation.random(50, random_state=rng).as_matrix()
    R_E = np.einsum("nki,nkj->nij", R_gt, R_pred)
    cos = np.clip((np.trace(R_E, axis1=1, axis2=2) - 1) / 2, -1, 1)
    expected = np.degrees(np.arccos(cos))
    np.testing.assert_allclose(relative_rotation_error_deg(R_pred, R_gt), expected, atol=1e-6)


def test_euler_extras_of_a_yaw_error():
    err = transformation_errors(make_transform(rot_z(np.radians(30.0)), [0, 0, 0]), np.eye(4))
    # Euler 'xyz' angles differ by (0, 0, 30) degrees.
    assert err["r_mse"] == pytest.approx(900.0 / 3, abs=1e-9)
    assert err["r_mae"] == pytest.approx(10.0, abs=1e-12)


def test_gimbal_lock_does_not_warn():
    # 90 degrees of pitch: scipy's Euler decomposition warns; pytest turns warnings into errors.
    R = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    err = transformation_errors(make_transform(R, [0, 0, 0]), np.eye(4))
    assert err["rre_deg"] == pytest.approx(90.0, abs=1e-9)
    assert np.isfinite(err["r_mae"])


def test_stack_of_transforms_matches_single_calls():
    rng = np.random.default_rng(5)
    T_pred = np.stack([make_transform(rot_z(a), rng.normal(size=3)) for a in (0.1, 0.2, 1.0)])
    T_gt = make_transform(rot_z(0.15), [0.5, 0.0, 0.0])
    batch = transformation_errors(T_pred, T_gt)
    for k, T in enumerate(T_pred):
        single = transformation_errors(T, T_gt)
        for key, value in single.items():
            assert batch[key][k] == pytest.approx(value, abs=1e-12)


def test_non_finite_prediction_gives_nan():
    T = np.full((4, 4), np.nan)
    err = transformation_errors(T, np.eye(4))
    assert all(np.isnan(v) for v in err.values())
    assert not is_recalled(err["rre_deg"], err["rte_m"])


def test_recall_thresholds_are_strict():
    assert not is_recalled(5.0, 1.0)
    assert not is_recalled(1.0, 10.0)
    assert is_recalled(np.nextafter(5.0, 0), np.nextafter(10.0, 0))
    assert is_recalled(4.0, 9.0, max_rre_deg=4.5, max_rte_m=9.5)
    assert not is_recalled(4.0, 9.0, max_rre_deg=4.0)
    got = is_recalled(np.array([0.0, 5.0, 4.9, np.nan]), np.array([0.0, 1.0, 10.0, 1.0]))
    np.testing.assert_array_equal(got, [True, False, False, False])
