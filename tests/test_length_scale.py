"""One length scale (protocol.length_scale, mbesreg.length_scale): derived protocol and
method lengths with hand-computed values, given values winning, learned methods fed clouds
in model units, the real R2Sonic config resolving to its hand-scaled numbers, and the
scale suggested from a survey's swath."""

from __future__ import annotations

import copy
import json
import textwrap

import numpy as np
import pytest
import yaml
from support import ROOT

from mbesreg.config import (
    ConfigError,
    apply_length_scale,
    check_config,
    method_params,
    validate_schema,
)
from mbesreg.length_scale import (
    scale_defaults,
    scaled_length,
    suggest_length_scale,
    swath_statistics,
    to_model_units,
    to_survey_units,
)
from mbesreg.predict import run_pairs

DEFAULT = ROOT / "config" / "config.yaml"
R2SONIC = ROOT / "config" / "real-r2sonic.yaml"


def _raw(path=DEFAULT) -> dict:
    return yaml.safe_load(path.read_text())


def _resolved(raw: dict) -> dict:
    return check_config(validate_schema(apply_length_scale(copy.deepcopy(raw))))


def test_scaled_lengths_are_rounded_to_12_digits():
    assert 0.2 * 0.1 != 0.02 and scaled_length(0.2, 0.1) == 0.02
    assert scaled_length([40.0, 40.0, 2.0], 0.1) == [4.0, 4.0, 0.2]
    assert scaled_length(None, 0.1) is None and scaled_length(True, 0.1) is True
    assert scaled_length(3, 0.5) == 1.5
    with pytest.raises(TypeError, match="not a length"):
        scaled_length("3 m", 0.5)
    d = {"a_m": 1.5, "b_m": 2.0, "n": 30, "c_m": None}
    assert scale_defaults(d, {"b_m": 9.0}, 0.1) == {"a_m": 0.15}
    assert scale_defaults(d, None, 1.0) == {}


def test_protocol_and_classical_lengths_follow_the_scale_and_given_values_win():
    raw = _raw()
    raw["protocol"] = {"length_scale": 0.5}
    raw["submaps"] = {"voxel_size_m": 0.7}  # given: kept
    raw["methods"]["icp_p2p"]["params"]["max_correspondence_distance_m"] = 0.9  # given: kept
    cfg = _resolved(raw)
    assert cfg["submaps"]["voxel_size_m"] == 0.7
    assert cfg["pairs"]["trans_max_m"] == [20.0, 20.0, 1.0]
    assert cfg["pairs"]["jitter_sigma_m"] == [0.25, 0.25, 0.1]
    assert cfg["pairs"]["jitter_clip_m"] == [1.25, 1.25, 0.5]
    assert cfg["pairs"]["registrability_cell_m"] == 1.0
    assert cfg["pairs"]["registrability_smoothing_m"] == 1.0
    assert cfg["metrics"]["resolution_m"] == 1.0 and cfg["metrics"]["distance_scale"] == 0.5
    icp = method_params(cfg, "icp_p2p")
    assert icp["max_correspondence_distance_m"] == 0.9 and icp["normal_radius_m"] == 1.5
    # counts and angles stay the paper's
    plain = method_params(_resolved(_raw()), "icp_p2p")
    assert {k: v for k, v in icp.items() if not k.endswith("_m")} == {
        k: v for k, v in plain.items() if not k.endswith("_m")
    }
    f4 = method_params(cfg, "fpfh_4dof")
    assert (f4["inlier_distance_m"], f4["checker_vertical_m"], f4["min_separation_m"]) == (
        0.75,
        0.25,
        2.5,
    )
    # a learned method's params stay the paper's: the runner scales its clouds instead
    assert method_params(cfg, "heightnet") == method_params(_resolved(_raw()), "heightnet")
    # a two-stage method whose fine stage is a configured method takes that method's lengths
    fine = method_params(cfg, "fpfh_4dof_gicp")["fine"]["params"]
    assert fine["max_correspondence_distance_m"] == 0.75


def test_a_two_stage_stage_named_by_adapter_gets_its_lengths_in_stage_params():
    raw = _raw()
    raw["protocol"] = {"length_scale": 0.1}
    raw["methods"]["mine"] = {"adapter": "two_stage",
                              "params": {"coarse": "fpfh_4dof", "fine": "icp",
                                         "fine_params": {"normal_radius_m": 0.4}}}  # fmt: skip
    cfg = _resolved(raw)
    assert cfg["methods"]["mine"]["params"]["fine_params"]["normal_radius_m"] == 0.4
    fine = method_params(cfg, "mine")["fine"]["params"]
    assert fine["max_correspondence_distance_m"] == 0.15 and fine["normal_radius_m"] == 0.4


def test_scale_one_changes_nothing():
    raw = _raw()
    raw["protocol"] = {"length_scale": 1.0}
    assert apply_length_scale(copy.deepcopy(raw)) == raw
    plain = _raw()
    assert apply_length_scale(copy.deepcopy(plain)) == plain


def test_learned_methods_at_another_scale_train_and_run_in_their_own_jobs():
    raw = _raw()
    raw["protocol"] = {"length_scale": 0.1}
    raw["methods"]["fcgf"].pop("weights")
    raw["methods"]["fcgf"].pop("weights_sha256", None)
    raw["methods"]["fcgf"].pop("profile", None)
    raw["methods"]["fcgf"]["train"] = {"profile": "tiny"}
    assert _resolved(raw)["methods"]["fcgf"]["train"] == {"profile": "tiny"}  # trained here
    raw = _raw()
    raw["protocol"] = {"length_scale": 0.1}
    raw["methods"]["hn_gicp"] = {"adapter": "two_stage",
                                 "params": {"coarse": "heightnet", "fine": "gicp_small",
                                            "reuse_coarse": False}}  # fmt: skip
    with pytest.raises(ConfigError, match=r"hn_gicp\.params\.coarse: the learned 'heightnet'"):
        _resolved(raw)
    raw["methods"]["hn_gicp"]["params"]["reuse_coarse"] = True  # its stored predictions: fine
    assert method_params(_resolved(raw), "hn_gicp")["coarse"]["method"] == "heightnet"


#: config/real-r2sonic.yaml as it was written by hand, every length x 0.1 (its protocol
#: sections and each method's parameters).
R2SONIC_BY_HAND = {
    "submaps": {"voxel_size_m": 0.1},
    "pairs": {
        "trans_max_m": [4.0, 4.0, 0.2],
        "jitter_sigma_m": [0.05, 0.05, 0.02],
        "jitter_clip_m": [0.25, 0.25, 0.1],
        "registrability_cell_m": 0.2,
        "registrability_smoothing_m": 0.2,
    },
    "metrics": {"resolution_m": 0.2, "distance_scale": 0.1},
    "icp_p2p": {"max_correspondence_distance_m": 0.15},
    "icp_p2plane": {"max_correspondence_distance_m": 0.15, "normal_radius_m": 0.3},
    "gicp": {"max_correspondence_distance_m": 0.15},
    "gicp_small": {
        "max_correspondence_distance_m": 0.15,
        "stall_translation_m": 0.001,
        "translation_epsilon_m": 0.0001,
        "stall_window_translation_m": 0.05,
    },
    "fpfh": {
        "normal_radius_m": 0.3,
        "feature_radius_m": 0.7,
        "max_correspondence_distance_m": 0.15,
        "distance_checker_m": 0.15,
    },
    "fpfh_4dof": {
        "normal_radius_m": 0.3,
        "feature_radius_m": 0.7,
        "inlier_distance_m": 0.15,
        "checker_horizontal_m": 0.15,
        "checker_vertical_m": 0.05,
        "min_separation_m": 0.5,
        "inlier_cell_m": 0.3,
    },
}


def test_real_r2sonic_config_resolves_to_its_hand_scaled_numbers():
    raw = _raw(R2SONIC)
    lengths = [k for sec in ("submaps", "pairs", "metrics") for k in raw.get(sec, {})
               if k.endswith("_m")]  # fmt: skip
    lengths += [k for m in raw["methods"].values() for k in (m.get("params") or {})
                if k.endswith("_m")]  # fmt: skip
    assert raw["protocol"] == {"length_scale": 0.1} and len(lengths) <= 5, lengths
    cfg = _resolved(raw)
    for section in ("submaps", "pairs", "metrics"):
        for key, value in R2SONIC_BY_HAND[section].items():
            assert cfg[section][key] == value, (section, key)
    for method in ("icp_p2p", "icp_p2plane", "gicp", "gicp_small", "fpfh", "fpfh_4dof"):
        params = method_params(cfg, method)
        for key, value in R2SONIC_BY_HAND[method].items():
            assert params[key] == value, (method, key)
        # the lengths the hand config left at the paper's size are ones these methods do not
        # read: the stall test is off for the Open3D ones, point-to-point ICP uses no normals
        if method in ("icp_p2p", "icp_p2plane", "gicp"):
            assert params["stall_iterations"] == 0
    assert method_params(cfg, "icp_p2p")["estimation"] == "point_to_point"


def test_real_r2sonic_config_runs_every_default_method_on_its_test_block():
    default, r2 = _raw(DEFAULT), _raw(R2SONIC)
    assert list(r2["methods"])[: len(default["methods"])] == list(default["methods"])
    # and two fine-tuned from the zoo on the line's train block
    for name, zoo in (("heightnet_ft", "heightnet"), ("fcgf_4dof_ft", "fcgf_4dof")):
        ft, base = r2["methods"][name], default["methods"][zoo]
        assert ft["init_weights"] == base["weights"] and "weights" not in ft
        assert ft["init_weights_sha256"] == base["weights_sha256"]
        assert ft["max_minutes"] == 15 and ft.get("params") == base.get("params")
    classical = {"null", "gt", "icp_p2p", "icp_p2plane", "gicp", "gicp_small", "fpfh", "fpfh_4dof"}
    for name, spec in default["methods"].items():
        if name not in classical:  # learned and two-stage: the default's, zoo weights included
            assert r2["methods"][name] == spec, name
    cfg = _resolved(r2)
    assert cfg["benchmark"]["splits"] == ["test"]
    # test, val and train blocks of the one file, at least a submap (100 pings) apart
    assert cfg["survey"]["ping_splits"] == {"test": [0, 300], "val": [400, 580],
                                            "train": [680, 923]}  # fmt: skip
    assert "splits" not in r2["survey"]


FAKE_LEARNED = textwrap.dedent(
    '''
    """A stand-in learned adapter: answers with the centroid shift of the clouds it sees."""
    import numpy as np

    from mbesreg.methods.base import MethodResult

    DEFAULTS = {}


    def load_model(path, params, device):
        return None


    def register(points_src, points_ref, params, *, threads=1, context=None):
        T = np.eye(4)
        T[:3, 3] = points_ref.mean(axis=0) - points_src.mean(axis=0)
        extent = float(np.ptp(points_src[:, 0]))
        return MethodResult(T_ref_src_pred=T, status="ok", inlier_rmse=2.0,
                            diagnostics={"extent_x": extent})
    '''
)


def test_a_learned_method_sees_the_clouds_in_model_units(small_survey, tmp_path, monkeypatch):
    (tmp_path / "fake_learned_adapter.py").write_text(FAKE_LEARNED)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    model = tmp_path / "model.pt"
    model.write_bytes(b"weights")
    pairs, clouds = small_survey.pairs("test", 1.0)
    kw = {"method": "heightnet", "adapter": "heightnet", "params": {}, "model_path": model,
          "progress": False, "adapter_module": "fake_learned_adapter"}  # fmt: skip
    one = run_pairs([(pairs, clouds, 0, 2)], tmp_path / "a.parquet", **kw)
    half = run_pairs([(pairs, clouds, 0, 2)], tmp_path / "b.parquet", length_scale=0.5, **kw)
    ext_one = [json.loads(d)["extent_x"] for d in one["diagnostics"]]
    ext_half = [json.loads(d)["extent_x"] for d in half["diagnostics"]]
    # the model saw the clouds divided by 0.5 (twice as large); dividing by a power of two is
    # exact, so the shift it found, multiplied back, is the same to the last bit
    assert ext_half == pytest.approx([2 * e for e in ext_one], rel=1e-6)
    for a, b in zip(one["T_ref_src_pred"], half["T_ref_src_pred"], strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert one["inlier_rmse"].tolist() == [2.0, 2.0] and half["inlier_rmse"].tolist() == [1.0, 1.0]
    # a classical adapter gets the clouds as they are (its lengths are in its params)
    kw.update(method="icp_p2p", adapter="icp", params={"max_iterations": 1})
    kw.pop("model_path"), kw.pop("adapter_module")
    a = run_pairs([(pairs, clouds, 0, 1)], tmp_path / "c.parquet", **kw)
    b = run_pairs([(pairs, clouds, 0, 1)], tmp_path / "d.parquet", length_scale=0.5, **kw)
    assert np.array_equal(np.asarray(a["T_ref_src_pred"][0]), np.asarray(b["T_ref_src_pred"][0]))


def test_model_and_survey_units():
    p = np.array([[2.0, 4.0, -6.0]])
    assert to_model_units(p, 1.0) is p
    assert to_model_units(p, 0.5).tolist() == [[4.0, 8.0, -12.0]]
    T = np.eye(4)
    T[:3, 3] = [10.0, -4.0, 2.0]
    T[0, 1] = 0.25
    back = to_survey_units(T, 0.1)
    assert back[:3, 3].tolist() == pytest.approx([1.0, -0.4, 0.2])
    assert back[0, 1] == 0.25 and T[0, 3] == 10.0  # rotation kept, input not changed


def test_swath_and_suggested_scale_by_hand():
    # two pings of 5 beams: across-track from -175 to 175 m, and from -20 to 20 m with the
    # outer beams missing (-10 .. 10 m valid); the sonar 100 m (then 10 m) above the median
    xyz = np.full((2, 5, 3), np.nan)
    xyz[0, :, 0] = np.linspace(-175.0, 175.0, 5)
    xyz[0, :, 1] = 3.0
    xyz[0, :, 2] = [-101.0, -100.0, -100.0, -99.0, -100.0]
    xyz[1, 1:4, 0] = [-10.0, 0.0, 10.0]
    xyz[1, 1:4, 1] = 0.0
    xyz[1, 1:4, 2] = -10.0
    st = swath_statistics(xyz, np.array([0.0, 0.0]))
    assert st["swath_m"].tolist() == [350.0, 20.0]
    assert st["altitude_m"].tolist() == [100.0, 10.0]
    assert np.isnan(swath_statistics(np.full((1, 3, 3), np.nan))["swath_m"][0])
    assert suggest_length_scale(350.0, 100.0) == {"length_scale": 1.0, "from_swath": 1.0,
                                                   "from_altitude": 1.0}  # fmt: skip
    # 38.6 m / 350 m = 0.1103 -> 0.11; without a swath the altitude decides
    assert suggest_length_scale(38.6)["length_scale"] == 0.11
    assert suggest_length_scale(None, 45.0)["length_scale"] == 0.45
