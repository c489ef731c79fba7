"""Every adapter recovers a known transform on a synthetic bathymetric pair.

The pair: a rough 2.5-D seafloor (slope, bumps of 4-15 m radius and 1-4 m height, ripples)
sampled irregularly at ~1 point/m^2 over 140 x 90 m; the source a 75 % crop of it, rotated
about z and shifted, with 5 cm jitter on both clouds. Tolerances are stated per method.
"""

from __future__ import annotations

import numpy as np
import pytest

from mbesreg.geometry import (
    StallTest,
    invert_transform,
    make_transform,
    rot_z,
    rotation_angle_deg,
)
from mbesreg.methods import ADAPTERS, get_adapter, resolve_params
from mbesreg.methods.base import MethodContext, MethodResult, protocol_success


def _seafloor(rng, n, size=(140.0, 90.0)):
    xy = rng.uniform(0, 1, (n, 2)) * size
    z = 0.05 * xy[:, 0] + 0.02 * xy[:, 1]
    for _ in range(40):
        c = rng.uniform(0, 1, 2) * size
        r = rng.uniform(4, 15)
        z += rng.uniform(1, 4) * np.exp(-((xy - c) ** 2).sum(1) / r**2)
    z += 0.5 * np.sin(xy[:, 0] / 7.0) * np.cos(xy[:, 1] / 9.0)
    return np.column_stack([xy - np.array(size) / 2, z - z.mean()])


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(42)
    ref = _seafloor(rng, 7000)
    keep = ref[:, 0] < np.percentile(ref[:, 0], 75)
    T_pert = make_transform(rot_z(np.radians(6.0)), [4.0, -3.0, 0.5])
    src = ref[keep] @ T_pert[:3, :3].T + T_pert[:3, 3]
    src = src + rng.normal(0, 0.05, src.shape)
    ref = ref + rng.normal(0, 0.05, ref.shape)
    return src, ref, invert_transform(T_pert)


def _errors(T_pred, T_gt):
    E = invert_transform(T_gt) @ T_pred
    return rotation_angle_deg(E[:3, :3]), float(np.linalg.norm(T_pred[:3, 3] - T_gt[:3, 3]))


# adapter -> (parameter overrides, max RRE deg, max RTE m)
CASES = {
    "icp": ({"estimation": "point_to_point"}, 0.5, 0.3),
    "icp_p2plane": ({"estimation": "point_to_plane"}, 0.5, 0.3),
    "gicp": ({}, 0.3, 0.2),
    "gicp_small": ({}, 0.3, 0.2),
    "icp_stall": ({"estimation": "point_to_plane", "stall_iterations": 10}, 0.5, 0.3),
    "gicp_stall": ({"stall_iterations": 10}, 0.3, 0.2),
    "fpfh": ({"ransac_iterations": 20000}, 1.0, 0.5),
    "fpfh_4dof": ({}, 1.0, 0.5),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_adapter_recovers_a_known_transform(case, pair):
    adapter = "icp" if case.startswith("icp") else case.removesuffix("_stall")
    params, max_rre, max_rte = CASES[case]
    src, ref, T_gt = pair
    res = get_adapter(adapter).register(src, ref, resolve_params(adapter, params), threads=1,
                                        context=MethodContext(seed=1))  # fmt: skip
    assert isinstance(res, MethodResult)
    rre, rte = _errors(res.T_ref_src_pred, T_gt)
    assert rre < max_rre, (case, rre)
    assert rte < max_rte, (case, rte)
    assert protocol_success(res.T_ref_src_pred)
    if ADAPTERS[adapter].feature_based:
        res.with_correspondences()
        assert res.corr_src is not None and len(res.corr_src) > 100


def test_baselines(pair):
    src, ref, T_gt = pair
    null = get_adapter("null").register(src, ref, {})
    assert np.array_equal(null.T_ref_src_pred, np.eye(4))
    assert protocol_success(null.T_ref_src_pred, baseline=True)
    assert not protocol_success(null.T_ref_src_pred)
    gt = get_adapter("gt").register(src, ref, {}, context=MethodContext(T_ref_src_gt=T_gt))
    assert np.array_equal(gt.T_ref_src_pred, T_gt)
    with pytest.raises(ValueError, match="needs the ground truth"):
        get_adapter("gt").register(src, ref, {}, context=MethodContext())


def test_icp_far_from_the_solution_returns_identity_and_fails(pair):
    """Local methods start from identity: with no point within 1.5 m, Open3D returns the
    initial identity, which the protocol's rule counts as a failure."""
    src, ref, _ = pair
    far = src + np.array([500.0, 0.0, 0.0])
    res = get_adapter("icp").register(far, ref, resolve_params("icp", {}))
    assert res.status == "no_correspondences"
    assert np.array_equal(res.T_ref_src_pred, np.eye(4))
    assert not protocol_success(res.T_ref_src_pred)


def test_protocol_success_rule():
    assert not protocol_success(np.eye(4))
    assert not protocol_success(np.eye(4) + 1e-10)  # allclose to identity
    T = np.eye(4)
    T[0, 3] = 1e-3
    assert protocol_success(T)
    T[1, 1] = np.nan
    assert not protocol_success(T)


def test_method_result_validation():
    with pytest.raises(ValueError, match="4x4"):
        MethodResult(T_ref_src_pred=np.eye(3))
    with pytest.raises(ValueError, match="come together"):
        MethodResult(T_ref_src_pred=np.eye(4), corr_src=np.arange(3))


@pytest.mark.parametrize(
    ("adapter", "extra"), [("gicp", {}), ("icp", {"estimation": "point_to_plane"})]
)
def test_open3d_chunked_run_equals_one_call_and_stall_stop_ends_it(adapter, extra, pair):
    """Chunks of 10 iterations that never stall give the single 40-iteration call's result
    (Open3D keeps only the transform between iterations; the points are transformed by the
    accumulated matrix instead of step by step, hence 1e-6, not bit equality); with the
    stall test on, the run ends before the cap and says so."""
    src, ref, _ = pair
    base = resolve_params(adapter, {**extra, "max_iterations": 40})
    one = get_adapter(adapter).register(src, ref, base)
    assert one.iterations is None  # Open3D does not report the count of a single call
    never = {
        **base,
        "stall_iterations": 10,
        "stall_translation_m": -1.0,
        "stall_window_translation_m": -1.0,
    }
    chunked = get_adapter(adapter).register(src, ref, never)
    np.testing.assert_allclose(chunked.T_ref_src_pred, one.T_ref_src_pred, rtol=0, atol=1e-6)
    assert chunked.iterations == 40
    assert chunked.diagnostics["stalled"] is False
    stall = resolve_params(adapter, {**extra, "stall_iterations": 10})
    stopped = get_adapter(adapter).register(src, ref, stall)
    assert stopped.diagnostics["stalled"] is True
    assert 10 <= stopped.iterations < 2000 and stopped.iterations % 10 == 0


def _pose(t_x_m: float, yaw_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    a = np.deg2rad(yaw_deg)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[0, 3] = t_x_m
    return T


def test_stall_test_fires_on_a_small_chunk_step():
    """Per-chunk test: a 5 mm step stalls at 1 cm tolerance, a 2 cm step does not, and a
    rotation above the angle tolerance keeps it running."""
    stalled = StallTest(0.01, 0.02)
    assert stalled(_pose(0.02)) is False
    assert stalled(_pose(0.025)) is True  # 5 mm from the last estimate
    assert StallTest(0.01, 0.02, T_init=_pose(1.0))(_pose(1.0, yaw_deg=0.03)) is False


def test_stall_test_window_ends_jitter_but_not_a_slide():
    """Jitter of +-3 cm per chunk about x = 5 m never passes the 1 cm chunk test; the window
    of 4 chunks at 5 cm first compares two estimates of the jitter at the 5th chunk (the
    4th is compared with the identity start, 4.97 m away), finds them equal and fires. A
    steady slide of 3 cm per chunk (12 cm per window) never fires; with the window off the
    jitter runs on."""
    jitter = [_pose(5.0 + 0.03 * (-1) ** k) for k in range(8)]
    window = StallTest(0.01, 0.02, window=4, window_translation_m=0.05, window_rotation_deg=0.05)
    fired = [window(T) for T in jitter]
    assert fired == [False, False, False, False, True, True, True, True]
    slide = StallTest(0.01, 0.02, window=4, window_translation_m=0.05, window_rotation_deg=0.05)
    assert not any(slide(_pose(0.03 * k)) for k in range(1, 40))
    off = StallTest(0.01, 0.02)
    assert not any(off(T) for T in jitter)


def test_stall_test_from_params_reads_the_window():
    params = resolve_params("gicp_small", {})
    t = StallTest.from_params(params)
    assert (t.window, t.window_translation_m, t.window_rotation_deg) == (4, 0.05, 0.05)
    bare = {"stall_translation_m": 0.01, "stall_rotation_deg": 0.02}
    assert StallTest.from_params(bare).window == 0
