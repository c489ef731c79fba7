"""Config validation: schema errors name the key; semantic checks; defaults in sync."""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
from collections import Counter

import pandas as pd
import pytest
import yaml
from support import REAL_MBES, ROOT

from mbesreg.config import (
    ConfigError,
    check_config,
    external_prediction_files,
    load_config,
    pair_splits,
    validate_schema,
)
from mbesreg.pairs import PairConfig, pair_index
from mbesreg.simulate.presets import PRESETS
from mbesreg.simulate.sonar import SonarConfig
from mbesreg.simulate.terrain import TerrainConfig
from mbesreg.simulate.vehicle import VehicleConfig
from mbesreg.submaps import n_submaps_for

DEFAULT = ROOT / "config" / "config.yaml"
TINY = ROOT / "config" / "tiny.yaml"
STANDARD = ROOT / "config" / "standard.yaml"


def _raw(path=DEFAULT):
    return yaml.safe_load(path.read_text())


@pytest.mark.parametrize(
    "path",
    [DEFAULT, TINY]
    + [ROOT / "config" / f for f in ("real-r2sonic.yaml", "paper.yaml", "paper-classical.yaml")],
)
def test_shipped_configs_are_valid(path):
    cfg = load_config(path)
    levels = [0.2, 0.6, 1.0] if path == TINY else [0.2, 0.4, 0.6, 0.8, 1.0]
    assert cfg["pairs"]["overlaps"] == levels
    assert cfg["submaps"]["pings_per_submap"] == 100


def test_fast_overlay_changes_only_the_open3d_stall_stop():
    base = ROOT / "config" / "paper-classical.yaml"
    fast = yaml.safe_load((ROOT / "config" / "paper-classical-fast.yaml").read_text())
    faithful, merged = load_config(base), load_config(base, overrides=fast)
    assert merged["survey"]["name"] == "dotson-sim-paper-classical-fast"
    assert merged["pairs"] == faithful["pairs"] and merged["simulator"] == faithful["simulator"]
    assert merged["methods"].keys() == faithful["methods"].keys()
    for name, spec in merged["methods"].items():
        params = dict(spec.get("params") or {})
        stall = params.pop("stall_iterations", 0)
        window = params.pop("stall_window_chunks", 0)
        assert (stall, window) == ((25, 4) if name in ("icp_p2plane", "gicp") else (0, 0))
        assert params == dict(faithful["methods"][name].get("params") or {})


def test_default_config_has_every_learned_method_of_the_paper_then_gicp_small():
    methods = load_config(DEFAULT)["methods"]
    two = {m: s["params"] for m, s in methods.items() if s["adapter"] == "two_stage"}
    assert set(two) == {"fpfh_4dof_gicp", "fcgf_4dof_gicp", "dgr_gicp", "predator_4dof_gicp",
                        "bathynn_4dof_gicp"}  # fmt: skip
    coarse = {methods[p["coarse"]]["adapter"] for p in two.values()}
    assert coarse == {"fpfh_4dof", "fcgf", "dgr", "predator", "bathynn"}
    assert all(p["fine"] == "gicp_small" and p.get("reuse_coarse", True) for p in two.values())


def test_misspelt_key_is_named():
    raw = _raw()
    raw["pairs"]["crop_kepe"] = 0.7
    with pytest.raises(ConfigError, match=r"config key pairs: .*'crop_kepe' was unexpected"):
        validate_schema(raw)


def test_wrong_type_is_named():
    raw = _raw()
    raw["benchmark"]["shard_size"] = "twenty"
    with pytest.raises(ConfigError, match=r"config key benchmark\.shard_size: 'twenty'"):
        validate_schema(raw)


def test_value_out_of_range_is_named():
    raw = _raw()
    raw["pairs"]["crop_keep"] = 1.5
    with pytest.raises(ConfigError, match=r"config key pairs\.crop_keep: 1\.5"):
        validate_schema(raw)
    raw = _raw()
    raw["pairs"]["overlaps"] = [0.3]
    with pytest.raises(ConfigError, match=r"config key pairs\.overlaps\.0"):
        validate_schema(raw)


def test_unknown_method_parameter_is_named():
    raw = _raw()
    raw["methods"]["gicp"]["params"] = {"max_iteration": 10}
    with pytest.raises(ConfigError, match=r"methods\.gicp\.params: .*max_iteration"):
        check_config(validate_schema(raw))


def test_method_parameter_type_is_checked():
    raw = _raw()
    raw["methods"]["fpfh"]["params"] = {"ransac_n": 3.5}
    with pytest.raises(ConfigError, match=r"methods\.fpfh\.params\.ransac_n: expected int"):
        check_config(validate_schema(raw))


def test_unknown_adapter_is_named():
    raw = _raw()
    raw["methods"]["mine"] = {"adapter": "teaser"}
    with pytest.raises(
        ConfigError, match=r"config key methods\.mine\.adapter: unknown adapter 'teaser'"
    ):
        check_config(validate_schema(raw))
    raw["methods"]["mine"] = {"adapter": "not a module!"}
    with pytest.raises(ConfigError, match=r"config key methods\.mine\.adapter: 'not a module!'"):
        validate_schema(raw)


def test_survey_too_short_is_rejected():
    raw = _raw(TINY)
    raw["simulator"]["blocks"]["test"]["n_pings"] = 150
    with pytest.raises(ConfigError, match=r"blocks\.test\.n_pings: 150 pings give 3 submaps"):
        check_config(validate_schema(raw))


def test_blocks_of_a_split_are_checked_together():
    raw = _raw()  # the default's test split: blocks test and test-north
    assert sorted(raw["simulator"]["blocks"]) == ["test", "test-north", "train", "val"]
    raw["simulator"]["blocks"]["test"]["n_pings"] = 150  # 3 submaps: too few for 0.2 alone
    check_config(validate_schema(raw))  # test-north still pairs submaps 4 apart
    raw["simulator"]["blocks"]["test-north"]["n_pings"] = 150
    with pytest.raises(ConfigError, match=r"no block of split test has more than 4 submaps "
                                          r"\(test 3, test-north 3\)"):  # fmt: skip
        check_config(validate_schema(raw))
    raw["simulator"]["blocks"]["test-north"]["n_pings"] = 90
    with pytest.raises(ConfigError, match=r"test-north\.n_pings: 90 pings, fewer than one"):
        check_config(validate_schema(raw))


def test_block_names_and_terrains_are_checked():
    raw = _raw(TINY)
    raw["simulator"]["blocks"]["tset-plain"] = {"n_pings": 200}
    with pytest.raises(ConfigError, match="tset-plain"):
        validate_schema(raw)
    raw = _raw(TINY)
    raw["simulator"]["blocks"]["test-plain"] = {"n_pings": 200, "terrain": "lava"}
    with pytest.raises(ConfigError, match="lava"):
        validate_schema(raw)
    raw["simulator"]["blocks"]["test-plain"]["terrain"] = "bag"
    with pytest.raises(ConfigError, match=r"simulator\.bag_path: block test-plain .* bag"):
        check_config(validate_schema(raw))
    raw["simulator"]["blocks"]["test-plain"]["terrain"] = "sediment_plain"
    cfg = check_config(validate_schema(raw))
    assert cfg["simulator"]["terrain"] == "glacial"  # the default of the other blocks


def test_split_without_pings_is_rejected():
    raw = _raw()
    raw["benchmark"] = {"splits": ["val", "test"]}
    raw["simulator"]["blocks"]["val"]["n_pings"] = 0
    with pytest.raises(ConfigError, match="needs split"):
        check_config(validate_schema(raw))


def test_defaults_are_filled():
    cfg = validate_schema({"survey": {"name": "x"}})
    assert cfg["pairs"]["jitter_sigma_m"] == [0.5, 0.5, 0.2]
    assert cfg["benchmark"]["pair_timeout_s"] == 300
    assert cfg["survey"]["source"] == "simulator"


def test_pair_splits_include_training_only_for_learned_methods():
    cfg = load_config(TINY)
    assert pair_splits(cfg) == {
        "test": [0.2, 0.6, 1.0],
        "train": [0.4, 0.6, 0.8, 1.0],
        "val": [0.4, 0.6, 0.8, 1.0],
    }
    raw = _raw(TINY)
    # (and fcgf_gicp, the two-stage method whose coarse stage is fcgf)
    for m in ("fcgf", "dgr", "predator", "bathynn", "heightnet", "fcgf_gicp"):
        del raw["methods"][m]
    assert pair_splits(check_config(validate_schema(raw))) == {"test": [0.2, 0.6, 1.0]}


def test_learned_method_checks():
    raw = _raw(TINY)
    raw["methods"]["fcgf"]["train"] = {"profile": "tiny", "epochz": 3}
    with pytest.raises(ConfigError, match=r"methods\.fcgf\.train: .*epochz"):
        check_config(validate_schema(raw))
    raw = _raw(TINY)
    raw["methods"]["dgr"]["features_from"] = "gicp"
    with pytest.raises(ConfigError, match=r"methods\.dgr\.features_from: must name"):
        check_config(validate_schema(raw))
    raw = _raw(TINY)
    raw["methods"]["gicp"]["weights"] = "x.pt"
    with pytest.raises(ConfigError, match=r"methods\.gicp\.weights: only learned"):
        check_config(validate_schema(raw))


@pytest.mark.parametrize(
    ("section", "cls"),
    [
        ("procedural", TerrainConfig),
        ("vehicle", VehicleConfig),
        ("sonar", SonarConfig),
        *((name, cls) for name, (cls, _) in PRESETS.items()),
    ],
)
def test_schema_defaults_match_the_simulator(section, cls):
    cfg = validate_schema({"survey": {"name": "x"}, "simulator": {section: {}}})
    filled = cfg["simulator"][section]
    for f in dataclasses.fields(cls):
        default = f.default
        value = filled[f.name]
        assert (list(default) if isinstance(default, tuple) else default) == value, f.name


def test_schema_defaults_match_the_pair_config():
    filled = validate_schema({"survey": {"name": "x"}})["pairs"]
    for f in dataclasses.fields(PairConfig):
        default = f.default
        assert (list(default) if isinstance(default, tuple) else default) == filled[f.name]


def test_snakemake_rejects_a_misspelt_key_at_parse_time(tmp_path):
    raw = _raw(TINY)
    raw["pairs"] = {"seeed": 1}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(raw))
    p = subprocess.run(
        [sys.executable, "-m", "snakemake", "-n", "--cores", "1", "--configfile", str(bad),
         "-d", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert p.returncode != 0
    assert "seeed" in p.stdout + p.stderr
    assert not (tmp_path / "results").exists()


def test_external_methods_need_their_prediction_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    raw = _raw(TINY)
    raw["methods"]["mine"] = {"adapter": "external"}
    with pytest.raises(ConfigError, match=r"methods\.mine\.predictions: adapter external needs"):
        check_config(validate_schema(raw))
    raw["methods"]["mine"]["predictions"] = "p/{split}.csv"
    with pytest.raises(ConfigError, match=r"has no \{overlap\}"):
        check_config(validate_schema(raw))
    raw["methods"]["mine"]["predictions"] = "p/{split}/{overlap}.csv"
    with pytest.raises(ConfigError, match=r"not found: p/test/0\.2\.csv \(test, 0\.2\)"):
        check_config(validate_schema(raw))
    for r in ("0.2", "0.6", "1.0"):  # the tiny config's levels
        (tmp_path / "p" / "test").mkdir(parents=True, exist_ok=True)
        (tmp_path / "p" / "test" / f"{r}.csv").write_text("pair_id\n")
    cfg = check_config(validate_schema(raw))
    assert external_prediction_files(cfg, "mine")[("test", "0.6")] == "p/test/0.6.csv"
    raw["methods"]["gicp"]["predictions"] = "p/{split}/{overlap}.csv"
    with pytest.raises(ConfigError, match=r"methods\.gicp\.predictions: only adapter external"):
        check_config(validate_schema(raw))


def test_standard_config_has_30_pairs_per_level_on_every_seafloor():
    # the submaps of its blocks laid out as the submaps stage lays them (blocks in name
    # order, ceil((n_pings - 99) / 20) submaps each, starts 20 pings apart), then the pairs
    raw = _raw(STANDARD)
    blocks = raw["simulator"]["blocks"]
    terrain_of = {name: b["terrain"] for name, b in blocks.items()}
    assert set(terrain_of.values()) == {"glacial", *PRESETS, "bag"}
    rows, first_ping = [], 0
    for name in sorted(blocks):
        for k in range(n_submaps_for(blocks[name]["n_pings"])):
            rows.append({"submap_id": len(rows), "split": "test", "block": name,
                         "ping_start": first_ping + 20 * k})  # fmt: skip
        first_ping += blocks[name]["n_pings"]
    manifest = pd.DataFrame(rows)
    levels = load_config(DEFAULT)["pairs"]["overlaps"]
    assert raw.get("pairs", {}).get("overlaps", levels) == levels == [0.2, 0.4, 0.6, 0.8, 1.0]
    total = 0
    for r in levels:
        pairs = pair_index(manifest, "test", r)
        per_terrain = Counter(terrain_of[manifest["block"][src]] for _, src, _ in pairs)
        assert len(per_terrain) == 6 and min(per_terrain.values()) >= 30, (r, per_terrain)
        total += len(pairs)
    assert total == 960
    # every method of the paper, and ours
    paper = {"null", "gt", "icp_p2p", "icp_p2plane", "gicp", "fpfh", "fcgf", "dgr",
             "predator", "bathynn"}  # fmt: skip
    ours = {"gicp_small", "fpfh_4dof", "fcgf_4dof", "predator_4dof", "bathynn_4dof",
            "heightnet"}  # fmt: skip
    assert paper | ours <= set(raw["methods"])


def test_standard_config_is_valid_where_the_bag_is():
    bag = REAL_MBES / "NAVO_JD211_2m_UTM.bag"
    if not bag.is_file():
        pytest.skip(f"real MBES file not found: {bag} (set MBESREG_REAL_MBES)")
    cfg = load_config(STANDARD, overrides={"simulator": {"bag_path": str(bag)}})
    assert cfg["survey"]["name"] == "standard-sim"
    with pytest.raises(ConfigError, match=r"standard\.yaml: .*bag_path: .*nowhere\.bag: no such"):
        load_config(STANDARD, overrides={"simulator": {"bag_path": "nowhere.bag"}})


def test_bag_fine_tuning_config_tests_on_the_standard_bag_line():
    # its test line is the standard benchmark's test-bag line; its train and val lines lie
    # elsewhere in the BAG, at least a swath apart; the fine-tuned methods start from the
    # zoo's weights of the methods they stand beside
    raw = _raw(ROOT / "config" / "bag-ft.yaml")
    blocks = raw["simulator"]["blocks"]
    assert blocks["test-bag"] == _raw(STANDARD)["simulator"]["blocks"]["test-bag"]
    ys = sorted(b["origin_m"][1] for b in blocks.values())
    assert all(b - a > 2 * 156.0 for a, b in itertools.pairwise(ys))
    methods = raw["methods"]
    for ft, zoo in (("heightnet_ft", "heightnet"), ("fcgf_4dof_ft", "fcgf_4dof")):
        assert methods[ft]["init_weights"] == methods[zoo]["weights"]
        assert methods[ft]["init_weights_sha256"] == methods[zoo]["weights_sha256"]
        assert methods[ft].get("params") == methods[zoo].get("params")
        assert methods[ft]["max_minutes"] == 15
    bag = REAL_MBES / "NAVO_JD211_2m_UTM.bag"
    if not bag.is_file():
        pytest.skip(f"real MBES file not found: {bag} (set MBESREG_REAL_MBES)")
    cfg = load_config(
        ROOT / "config" / "bag-ft.yaml", overrides={"simulator": {"bag_path": str(bag)}}
    )
    assert cfg["survey"]["name"] == "bag-ft-sim"
