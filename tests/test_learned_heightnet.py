"""HeightNet: rasterisation, network, loss, training (determinism, resume), the shipped
model and the whole registration pipeline on a known transform."""

import json
import math

import numpy as np
import pytest
import torch
from support import ROOT

from mbesreg.learned import train as train_mod
from mbesreg.learned import trainer as trainer_mod
from mbesreg.learned.checkpoint import load_checkpoint, sha256_file
from mbesreg.learned.data import ArrayPairs, make_synthetic_pair
from mbesreg.learned.heightnet import build_heightnet, count_parameters
from mbesreg.learned.heightnet.loss import cell_correspondences, info_nce, pair_loss
from mbesreg.learned.heightnet.pose import match_cells
from mbesreg.learned.heightnet.raster import fit_plane, rasterize
from mbesreg.learned.heightnet.recipe import rotate_pair
from mbesreg.learned.weights import load_model
from mbesreg.methods import MethodContext, adapter_info
from mbesreg.methods import heightnet as adapter
from mbesreg.zoo import check_profile, read_index

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ZOO = ROOT / "models"


def _errors(T, T_gt):
    c = (np.trace(T[:3, :3].T @ T_gt[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1)))), float(
        np.linalg.norm(T[:3, 3] - T_gt[:3, 3])
    )


# --- rasterisation ------------------------------------------------------------------------


def test_fit_plane_recovers_a_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-50, 50, (200, 2))
    z = 0.1 * xy[:, 0] - 0.25 * xy[:, 1] + 7.0
    assert np.allclose(fit_plane(np.c_[xy, z]), [0.1, -0.25, 7.0], atol=1e-9)


def test_rasterize_hand_computed_case():
    # four corners at z = 0 and two points at z = 5 in the middle cell; symmetric about
    # (1.5, 1.5), so the plane is flat at the mean height 10/6 = 5/3
    pts = np.array([[0, 0, 0], [3, 0, 0], [0, 3, 0], [3, 3, 0],
                    [1.2, 1.5, 5], [1.8, 1.5, 5]], dtype=float)  # fmt: skip
    pts[:, :2] += [10.0, 20.0]  # the grid is anchored at the cloud's own minimum
    hm = rasterize(pts, cell_m=1.0, height_scale_m=2.0, height_clip=6.0, multiple=3)
    assert np.allclose(hm.plane[:2], 0.0, atol=1e-12)
    assert math.isclose(hm.plane[2], 5 / 3, abs_tol=1e-12)
    assert np.allclose(hm.origin_xy_m, [10.0, 20.0])
    assert hm.shape == (6, 6)  # 4 x 4 cells, padded to a multiple of 3
    # cells (iy, ix): corners (0,0) (0,3) (3,0) (3,3), middle (1,1) holding two points
    assert hm.cell_flat.tolist() == [0, 3, 7, 18, 21]
    assert hm.cell_count.tolist() == [1, 1, 2, 1, 1]
    occ = np.zeros((6, 6))
    occ[[0, 0, 1, 3, 3], [0, 3, 1, 0, 3]] = 1
    assert np.array_equal(hm.image[1], occ)
    height = np.zeros((6, 6))
    height[[0, 0, 3, 3], [0, 3, 0, 3]] = -5 / 3 / 2.0
    height[1, 1] = 10 / 3 / 2.0
    assert np.allclose(hm.image[0], height, atol=1e-6)
    # keypoints: cell centre xy, mean z; representative point: nearest the cell's mean xy
    assert np.allclose(hm.cell_xyz_m[2], [11.5, 21.5, 5.0])
    assert np.allclose(hm.cell_xyz_m[1], [13.5, 20.5, 0.0])
    assert hm.cell_point.tolist() == [0, 1, 4, 2, 3]
    assert hm.point_cell.tolist() == [0, 1, 3, 4, 2, 2]
    got = hm.cell_of_xy(np.array([[13.2, 20.1], [12.5, 22.5], [9.9, 20.0], [11.99, 21.0]]))
    assert got.tolist() == [1, -1, -1, 2]
    # clipping: a residual of 10/3 m with a 0.5 m scale is clipped at 6
    assert hm.image[0].max() < 6
    clipped = rasterize(pts, cell_m=1.0, height_scale_m=0.5, height_clip=6.0)
    assert math.isclose(float(clipped.image[0].max()), 6.0)


def test_rasterize_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        rasterize(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="NaN"):
        rasterize(np.array([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], dtype=float))


# --- network --------------------------------------------------------------------------------


def test_network_shapes_unit_norms_and_sizes():
    torch.manual_seed(0)
    tiny = build_heightnet("tiny")
    assert tiny.multiple == 4
    out = tiny(torch.randn(2, 2, 16, 24))
    assert out.shape == (2, 32, 16, 24)
    assert torch.allclose(out.norm(dim=1), torch.ones(2, 16, 24), atol=1e-5)
    cpu = build_heightnet("cpu")
    assert count_parameters(cpu) == 487_680 and cpu.multiple == 8
    assert cpu.raster_params == {"cell_m": 2.0, "height_scale_m": 2.0, "height_clip": 6.0,
                                 "multiple": 8}  # fmt: skip
    with pytest.raises(ValueError, match="unknown heightnet architecture keys"):
        build_heightnet("cpu", depth=3)


# --- loss -----------------------------------------------------------------------------------


def test_info_nce_hand_computed():
    e = torch.eye(3)
    anchors, cands = e[:2], e  # anchor k's positive is candidate k
    pos = torch.tensor([0, 1])
    # logits per anchor (tau 1): 1 for the positive, 0 for the two others
    want = -math.log(math.e / (math.e + 2))
    assert math.isclose(float(info_nce(anchors, cands, pos, None, 1.0)), want, rel_tol=1e-6)
    # leaving out one negative of anchor 0 (and, ignored, its own positive)
    ex = torch.tensor([[True, False, True], [False, False, False]])
    want2 = 0.5 * (-math.log(math.e / (math.e + 1)) - math.log(math.e / (math.e + 2)))
    assert math.isclose(float(info_nce(anchors, cands, pos, ex, 1.0)), want2, rel_tol=1e-6)
    # temperature 0.5 doubles the logits
    want3 = -math.log(math.e**2 / (math.e**2 + 2))
    assert math.isclose(float(info_nce(anchors, cands, pos, None, 0.5)), want3, rel_tol=1e-6)


def test_cell_correspondences_of_a_shifted_copy():
    rng = np.random.default_rng(1)
    src = np.c_[rng.uniform(0, 40, (3000, 2)), rng.normal(0, 1, 3000)]
    T = np.eye(4)
    T[:3, 3] = [6.0, -4.0, 1.0]  # exactly 3 and -2 cells of 2 m
    ref = src @ T[:3, :3].T + T[:3, 3]
    hs, hr = rasterize(src, cell_m=2.0), rasterize(ref, cell_m=2.0)
    corr = cell_correspondences(hs, hr, T)
    assert len(corr) == len(hs) == len(hr)  # every cell maps onto its copy
    assert np.allclose(hs.cell_xyz_m[corr[:, 0]] + T[:3, 3], hr.cell_xyz_m[corr[:, 1]])


def test_pair_loss_of_an_untrained_network_is_about_log_of_the_cells():
    torch.manual_seed(0)
    model = build_heightnet("tiny")
    pair = make_synthetic_pair(2, n_points=2000)
    p = {"n_positives": 64, "temperature": 0.1, "safe_radius_m": 3.0}
    loss, info = pair_loss(model, pair.points_src, pair.points_ref, pair.T_ref_src_gt, p,
                           np.random.default_rng(0))  # fmt: skip
    loss = loss.item()
    assert info["n_positives"] == 64 and math.isfinite(loss)
    # an untrained network's loss is about log(#reference cells)
    n_ref = len(rasterize(pair.points_ref, **model.raster_params))
    assert abs(loss - math.log(n_ref)) < 1.0, (loss, math.log(n_ref))


def test_rotate_pair_keeps_the_relative_pose():
    pair = make_synthetic_pair(0, n_points=500)
    src, ref, T = rotate_pair(pair.points_src, pair.points_ref, pair.T_ref_src_gt, 37.0)
    before = pair.points_src @ pair.T_ref_src_gt[:3, :3].T + pair.T_ref_src_gt[:3, 3]
    after = src @ T[:3, :3].T + T[:3, 3]
    a = np.deg2rad(37.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    assert np.allclose(after, before @ R.T, atol=1e-9)
    assert np.allclose(ref, pair.points_ref @ R.T)


# --- training ------------------------------------------------------------------------------

SMALL = {"profile": "tiny", "epochs": 2, "batch_size": 2, "max_pairs_per_epoch": None,
         "max_points": 1500, "max_val_pairs": 1, "n_positives": 32}  # fmt: skip


def _pairs(n, seed0=0):
    return [make_synthetic_pair(seed0 + s, n_points=1500) for s in range(n)]


class _Interrupted(Exception):
    pass


def _interrupt_after_epoch_1(epoch):
    if epoch == 1:
        raise _Interrupted


def test_training_is_deterministic_and_resumes(tmp_path, monkeypatch):
    train_pairs, val = ArrayPairs.from_pairs(_pairs(3)), _pairs(1, seed0=50)
    ref = train_mod.train("heightnet", [train_pairs], val, tmp_path / "ref", SMALL,
                          device="cpu", progress=False)  # fmt: skip
    log = ref["log"]
    assert [r["epoch"] for r in log] == [1, 2]
    assert all(math.isfinite(r["train_loss"]) and 0 <= r["val_ir"] <= 1 for r in log)
    assert {"val_fmr", "val_succ_rate"} <= set(log[0])
    out = tmp_path / "interrupted"
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", _interrupt_after_epoch_1)
    with pytest.raises(_Interrupted):
        train_mod.train("heightnet", [train_pairs], val, out, SMALL, device="cpu",
                        progress=False)  # fmt: skip
    assert load_checkpoint(out / "checkpoint.partial.pt")["epoch"] == 1
    monkeypatch.setattr(trainer_mod, "_on_epoch_saved", lambda epoch: None)
    resumed = train_mod.train("heightnet", [train_pairs], val, out, SMALL, device="cpu",
                              progress=False)  # fmt: skip
    assert resumed["resumed_from_epoch"] == 1
    a, b = load_checkpoint(ref["checkpoint"]), load_checkpoint(resumed["checkpoint"])
    for key in ("model_state", "last_model_state"):
        assert a[key].keys() == b[key].keys()
        assert all(torch.equal(a[key][k], b[key][k]) for k in a[key])
    assert [r["train_loss"] for r in a["log"]] == [r["train_loss"] for r in b["log"]]
    other = train_mod.train("heightnet", [train_pairs], val, tmp_path / "seed1", SMALL,
                            device="cpu", seed=1, progress=False)  # fmt: skip
    c = load_checkpoint(other["checkpoint"])["last_model_state"]
    assert not all(torch.equal(a["last_model_state"][k], c[k]) for k in c)
    model = load_model(ref["checkpoint"])
    assert model.method == "heightnet" and model.profile == "tiny"


# --- the shipped model and the pipeline ------------------------------------------------------


@pytest.fixture(scope="module")
def zoo_model():
    e = read_index(ZOO).get("heightnet-cpu")
    if e is None:
        pytest.fail("models/zoo.json has no heightnet-cpu entry")
    path = ZOO / e["file"]
    assert sha256_file(path) == e["sha256"]
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    model = load_model(path, "cpu", sha256=e["sha256"])
    torch.set_num_threads(prev)
    return model, path


def test_zoo_model_loads_into_the_cpu_architecture(zoo_model):
    model, path = zoo_model
    check_profile(model, "cpu", path)
    pair = make_synthetic_pair(1, n_points=7000)
    f = adapter.features(pair.points_src, None, MethodContext(model=model))
    assert f.shape == (7000, 32) and np.isfinite(f).all()
    assert np.allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-4)


def test_adapter_is_registered_as_a_learned_feature_method():
    info = adapter_info("heightnet")
    assert info.learned and info.feature_based
    with pytest.raises(ValueError, match="fine must be"):
        adapter.check_params({**adapter.DEFAULTS, "fine": "icp"})
    with pytest.raises(TypeError, match="HeightNet model"):
        adapter.register(np.zeros((10, 3)), np.zeros((10, 3)), {}, context=MethodContext())


@pytest.fixture(scope="module")
def survey_pair(small_survey):
    """Pair 0 of the small simulated survey at 40 % effective overlap (the protocol's
    crop, yaw in [0, 10) deg, translation up to 40 m, 0.5 m jitter)."""
    from mbesreg.learned.data import ZarrPairs

    return ZarrPairs(*small_survey.pairs("test", 0.8))[0]


def test_pipeline_recovers_a_known_pose_on_a_simulated_pair(zoo_model, survey_pair):
    model, _ = zoo_model
    pair = survey_pair
    yaw_gt = math.degrees(math.atan2(pair.T_ref_src_gt[1, 0], pair.T_ref_src_gt[0, 0]))
    assert abs(yaw_gt) > 0.5 and np.linalg.norm(pair.T_ref_src_gt[:2, 3]) > 5
    res = adapter.register(pair.points_src, pair.points_ref, {}, context=MethodContext(
        model=model, seed=0))  # fmt: skip
    assert res.status == "ok"
    d = res.diagnostics
    T_coarse = np.asarray(d["T_ref_src_coarse"]).reshape(4, 4)
    rre_c, rte_c = _errors(T_coarse, pair.T_ref_src_gt)
    rre, rte = _errors(res.T_ref_src_pred, pair.T_ref_src_gt)
    assert rre_c < 1.0 and rte_c < 2.0, (rre_c, rte_c)  # coarse: within a 2 m cell
    assert rre < 0.3 and rte < 0.5, (rre, rte)  # after GICP
    assert not d["fine_rejected"]
    # the recorded correspondences are point indices and mostly correct
    assert res.corr_src.max() < len(pair.points_src) and len(res.corr_src) == d["n_matches"]
    q = pair.points_src[res.corr_src] @ pair.T_ref_src_gt[:3, :3].T + pair.T_ref_src_gt[:3, 3]
    ir = np.mean(np.linalg.norm(q - pair.points_ref[res.corr_ref], axis=1) < 2.0)
    assert ir > 0.05
    # fine: none returns the coarse estimate itself
    res0 = adapter.register(pair.points_src, pair.points_ref, {"fine": "none", "prior": "none"},
                            context=MethodContext(model=model, seed=0))  # fmt: skip
    assert np.allclose(res0.T_ref_src_pred, T_coarse)
    assert "chosen" not in res0.diagnostics and d["chosen"] in ("descriptors", "prior")
    assert {"descriptors_score", "prior_status"} <= d.keys()
    assert ("prior_score" in d) == (d["prior_status"] != "skipped")


def test_a_confident_hypothesis_ends_the_search(zoo_model, survey_pair):
    """Without ``confident_score`` all ``n_hypotheses`` RANSAC runs that find enough inliers
    are drawn; with it at the first hypothesis's score the search stops there and keeps it;
    the scores recorded are the height agreement of each hypothesis."""
    from mbesreg.learned.heightnet.pose import POSE_DEFAULTS, coarse_pose, describe

    model, _ = zoo_model
    d_src = describe(model, survey_pair.points_src)
    d_ref = describe(model, survey_pair.points_ref)
    p = {**POSE_DEFAULTS, "n_hypotheses": 4, "min_inliers": 3}
    _, _, d_all, _ = coarse_pose(d_src, d_ref, {**p, "confident_score": None}, seed=3)
    assert len(d_all["hypotheses"]) >= 2
    first = d_all["hypotheses"][0][0]
    T_one, status, d_one, _ = coarse_pose(d_src, d_ref, {**p, "confident_score": first}, seed=3)
    assert status == "ok" and d_one["hypotheses"] == d_all["hypotheses"][:1]
    assert d_one["hypothesis"] == 0 and d_one["ransac_iterations"] < d_all["ransac_iterations"]
    rre, rte = _errors(T_one, survey_pair.T_ref_src_gt)
    assert rre < 1.0 and rte < 2.0, (rre, rte)  # the first, confident hypothesis is right
    best = max(h[0] for h in d_all["hypotheses"])
    assert d_all["hypotheses"][d_all["hypothesis"]][0] == best


def _near_prior_pair(pair):
    """The pair's source moved onto the reference by the ground truth, then off it by a
    small known ``T_ref_src`` (1.5 deg of yaw, 2.0 / -1.5 / 0.3 m): GICP from the identity
    recovers such a pose."""
    from mbesreg.geometry import apply_transform, invert_transform, make_transform, rot_z

    T_small = make_transform(rot_z(math.radians(1.5)), np.array([2.0, -1.5, 0.3]))
    src = apply_transform(
        invert_transform(T_small), apply_transform(pair.T_ref_src_gt, pair.points_src)
    )
    return src, T_small


def test_prior_replaces_a_failed_descriptor_stage(zoo_model, survey_pair, monkeypatch):
    """With the descriptors' RANSAC made to fail (no consensus), ``prior: gicp_small``
    returns GICP from the identity, which recovers the small pose within 0.3 deg and
    0.3 m; ``prior: none`` reports the failure."""
    from mbesreg.learned.heightnet import pose

    def no_consensus(d_src, d_ref, params, seed=0):
        empty = np.zeros(0, dtype=np.int64)
        return np.eye(4), "no_consensus", {"n_matches": 0, "n_inliers_coarse": 0}, (empty, empty)

    monkeypatch.setattr(pose, "coarse_pose", no_consensus)
    model, _ = zoo_model
    src, T_small = _near_prior_pair(survey_pair)
    ctx = MethodContext(model=model, seed=0)
    res = adapter.register(src, survey_pair.points_ref, {}, context=ctx)
    assert res.status == "ok" and res.diagnostics["chosen"] == "prior"
    rre, rte = _errors(res.T_ref_src_pred, T_small)
    assert rre < 0.3 and rte < 0.3, (rre, rte)
    off = adapter.register(src, survey_pair.points_ref, {"prior": "none"}, context=ctx)
    assert off.status == "no_consensus" and np.allclose(off.T_ref_src_pred, np.eye(4))
    with pytest.raises(ValueError, match="prior must be"):
        adapter.check_params({**adapter.DEFAULTS, "prior": "icp"})


def test_prior_wins_only_on_a_higher_height_score(zoo_model, survey_pair):
    """A wrong descriptor estimate (20 m off) loses to GICP from the identity on the
    near-prior pair; the true pose, given as the descriptors' estimate, is kept."""
    from mbesreg.learned.heightnet.pose import POSE_DEFAULTS, _with_prior, describe

    model, _ = zoo_model
    src, T_small = _near_prior_pair(survey_pair)
    d_src, d_ref = describe(model, src), describe(model, survey_pair.points_ref)
    wrong = T_small.copy()
    wrong[0, 3] += 20.0
    ungated = {**POSE_DEFAULTS, "confident_score": None}
    diag = {}
    T, status = _with_prior(src, survey_pair.points_ref, d_src, d_ref, wrong, "ok",
                            ungated, 1, diag)  # fmt: skip
    assert diag["chosen"] == "prior" and diag["prior_score"] > diag["descriptors_score"]
    assert _errors(T, T_small)[1] < 0.3 and status == "ok"
    diag = {}
    T, _ = _with_prior(src, survey_pair.points_ref, d_src, d_ref, T_small, "ok",
                       {**ungated, "prior_max_iterations": 1}, 1, diag)  # fmt: skip
    assert diag["chosen"] == "descriptors" and np.array_equal(T, T_small)
    assert diag["prior_score"] < diag["descriptors_score"]


def test_prior_is_skipped_above_the_score_gate(zoo_model, survey_pair):
    """The true pose scores some hundred cells on the near-prior pair: with
    ``confident_score`` at or below that score GICP is not run (no ``prior_score``,
    ``prior_status: skipped``) and the estimate is kept; one cell above it, the prior runs
    and its score is recorded."""
    from mbesreg.learned.heightnet.pose import (
        POSE_DEFAULTS,
        _with_prior,
        describe,
        height_agreement,
    )

    model, _ = zoo_model
    src, T_small = _near_prior_pair(survey_pair)
    d_src, d_ref = describe(model, src), describe(model, survey_pair.points_ref)
    agree, disagree = height_agreement(d_src, d_ref, T_small, POSE_DEFAULTS)
    score = agree - disagree
    assert score > 100
    diag = {}
    T, status = _with_prior(src, survey_pair.points_ref, d_src, d_ref, T_small, "ok",
                            {**POSE_DEFAULTS, "confident_score": score}, 1, diag)  # fmt: skip
    assert diag == {"descriptors_score": score, "chosen": "descriptors",
                    "prior_status": "skipped"}  # fmt: skip
    assert np.array_equal(T, T_small) and status == "ok"
    diag = {}
    _with_prior(src, survey_pair.points_ref, d_src, d_ref, T_small, "ok",
                {**POSE_DEFAULTS, "confident_score": score + 1}, 1, diag)  # fmt: skip
    assert diag["prior_status"] != "skipped" and "prior_score" in diag


def test_match_cells_mutual_and_knn():
    f = np.eye(4, dtype=np.float32)
    g = np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0.9, 0.1, 0, 0]], dtype=np.float32)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    i, j = match_cells(f, g, "mutual")
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 1), (1, 0)]
    i, j = match_cells(f, g, "knn", 2)
    assert i.tolist() == [0, 0, 1, 1, 2, 2, 3, 3] and j[:2].tolist() == [1, 2]
    assert json.dumps(adapter.DEFAULTS)  # plain values (the config hashes them)
