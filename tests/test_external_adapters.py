"""External adapters: module paths, ``module:function``, entry points, the API checks made
when the workflow is parsed, source hashes as rerun triggers, and a run through the
prediction workers."""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pandas as pd
import pytest
import yaml
from support import ROOT

from mbesreg.config import ConfigError, check_config, validate_schema
from mbesreg.methods import (
    API_VERSION,
    adapter_info,
    adapter_source_hash,
    get_adapter,
    resolve_params,
)
from mbesreg.predict import run_shard

SHIFT = """
import numpy as np
from mbesreg.methods import MethodResult

DEFAULTS = {"dx_m": 1.0}
FEATURE_BASED = True


def register(points_src, points_ref, params, *, threads=1, context=None):
    T = np.eye(4)
    T[0, 3] = params["dx_m"]
    n = min(len(points_src), len(points_ref))
    return MethodResult(T, corr_src=np.arange(n), corr_ref=np.arange(n))


def back(points_src, points_ref, params, *, threads=1, context=None):
    T = np.eye(4)
    T[1, 3] = -params["dy_m"]
    return MethodResult(T, diagnostics={"seed": context.seed})


back.DEFAULTS = {"dy_m": 2.0}


def check_params(params):
    if params.get("dx_m", 0) < 0:
        raise ValueError("dx_m must be >= 0")
"""


@pytest.fixture
def modules(tmp_path, monkeypatch):
    """A folder on sys.path to write adapter modules into; caches cleared around."""
    folder = tmp_path / "mods"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))
    adapter_info.cache_clear()

    def write(name: str, text: str):
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
        for mod in [m for m in sys.modules if m == name.split("/")[0].removesuffix(".py")
                    or m.startswith(name.split("/")[0] + ".")]:  # fmt: skip
            del sys.modules[mod]
        adapter_info.cache_clear()
        return path

    yield write
    adapter_info.cache_clear()


def _config(**methods):
    raw = yaml.safe_load((ROOT / "config" / "tiny.yaml").read_text())
    raw["methods"] = {"null": {"adapter": "null"}, **methods}
    return raw


def test_module_path_adapter(modules):
    modules("shift_mod.py", SHIFT)
    info = adapter_info("shift_mod")
    assert (info.module, info.function, info.builtin) == ("shift_mod", "register", False)
    assert info.feature_based and not info.baseline and not info.learned
    assert resolve_params("shift_mod", {"dx_m": 3.0}) == {"dx_m": 3.0}
    res = get_adapter("shift_mod").register(np.zeros((5, 3)), np.zeros((4, 3)), {"dx_m": 3.0})
    assert res.T_ref_src_pred[0, 3] == 3.0 and len(res.corr_src) == 4
    with pytest.raises(ValueError, match=r"adapter 'shift_mod' has no parameter\(s\) dy_m"):
        resolve_params("shift_mod", {"dy_m": 1.0})


def test_module_function_adapter_has_its_own_defaults(modules):
    modules("shift_mod.py", SHIFT)
    assert adapter_info("shift_mod:back").target == "shift_mod:back"
    assert resolve_params("shift_mod:back", {}) == {"dy_m": 2.0}
    res = get_adapter("shift_mod:back").register(None, None, {"dy_m": 2.0}, context=_ctx(7))
    assert res.T_ref_src_pred[1, 3] == -2.0 and res.diagnostics == {"seed": 7}


def _ctx(seed):
    from mbesreg.methods import MethodContext

    return MethodContext(seed=seed)


def test_packaged_adapter_from_an_entry_point(modules):
    modules("mypkg/__init__.py", "")
    modules("mypkg/method.py", SHIFT)
    modules("mypkg-1.0.dist-info/METADATA", "Metadata-Version: 2.1\nName: mypkg\nVersion: 1.0\n")
    modules(
        "mypkg-1.0.dist-info/entry_points.txt", "[mbesreg.methods]\nshifty = mypkg.method:back\n"
    )
    info = adapter_info("shifty")
    assert (info.module, info.function) == ("mypkg.method", "back")
    assert resolve_params("shifty", {}) == {"dy_m": 2.0}
    # built-in names win over entry points
    assert adapter_info("gicp").builtin


def test_parse_time_errors_name_method_module_and_problem(modules):
    modules("broken_mod.py", "import numpy as np\ndef (:\n")
    modules("noreg_mod.py", "DEFAULTS = {}\n")
    modules("v2_mod.py", SHIFT + "\nMBESREG_API = 2\n")
    modules("learned_mod.py", SHIFT + "\nLEARNED = True\n")
    cases = {
        "broken_mod": r"methods\.m\.adapter: adapter 'broken_mod': module broken_mod does not "
        r"import \(SyntaxError",
        "noreg_mod": r"methods\.m\.adapter: adapter 'noreg_mod': module noreg_mod has no "
        r"function register\(\)",
        "shift_mod:nothing": r"module shift_mod has no function nothing\(\)",
        "v2_mod": rf"written for adapter API version 2; this mbesreg implements version "
        rf"{API_VERSION}",
        "learned_mod": r"sets LEARNED but has no load_model",
        "no_such_mod": r"unknown adapter 'no_such_mod'.*module no_such_mod is not found",
    }
    modules("shift_mod.py", SHIFT)
    for adapter, pattern in cases.items():
        with pytest.raises(ConfigError, match=pattern):
            check_config(validate_schema(_config(m={"adapter": adapter})))
    # params: unknown keys, wrong types and the adapter's own check_params
    bad = {
        "dy_m": r"methods\.m\.params: adapter 'shift_mod' has no parameter\(s\) dy_m",
        "dx_m": r"methods\.m\.params: adapter 'shift_mod': module shift_mod rejects its "
        r"params: dx_m must be >= 0",
    }
    for key, pattern in bad.items():
        cfg = _config(m={"adapter": "shift_mod", "params": {key: -1.0}})
        with pytest.raises(ConfigError, match=pattern):
            check_config(validate_schema(cfg))
    with pytest.raises(ConfigError, match=r"params\.dx_m: expected float"):
        check_config(validate_schema(_config(m={"adapter": "shift_mod",
                                                "params": {"dx_m": "far"}})))  # fmt: skip
    # external adapters are not trained by our rules
    with pytest.raises(ConfigError, match=r"methods\.m\.train: shift_mod is not trained"):
        check_config(validate_schema(_config(m={"adapter": "shift_mod",
                                                "train": {"epochs": 1}})))  # fmt: skip
    ok = check_config(validate_schema(_config(m={"adapter": "shift_mod"})))
    assert ok["methods"]["m"]["adapter"] == "shift_mod"


def test_source_hash_follows_the_whole_package(modules):
    modules("hpkg/__init__.py", "")
    modules("hpkg/method.py", SHIFT)
    helper = modules("hpkg/helpers.py", "X = 1\n")
    before = adapter_source_hash("hpkg.method")
    assert before == adapter_source_hash("hpkg.method:back")  # one package, one hash
    helper.write_text("X = 2\n")
    assert adapter_source_hash("hpkg.method") != before
    single = modules("single_mod.py", SHIFT)
    h = adapter_source_hash("single_mod")
    single.write_text(SHIFT + "\n# edited\n")
    assert adapter_source_hash("single_mod") != h
    assert len(h) == 16 and adapter_source_hash("gicp") == adapter_source_hash("gicp")


def test_external_adapter_runs_in_the_prediction_workers(modules, small_survey, tmp_path):
    modules("shift_mod.py", SHIFT)
    modules("fail_mod.py", SHIFT.replace("n = min(", "n = 1 / 0 + min(", 1))
    pairs, clouds = small_survey.pairs("test", 1.0)
    n = len(pd.read_parquet(pairs))
    out = tmp_path / "pred.parquet"
    df = run_shard(pairs, clouds, out, method="mine", adapter="shift_mod", params={"dx_m": 2.5},
                   shard=0, shard_size=100, progress=False)  # fmt: skip
    assert len(df) == n and set(df["adapter"]) == {"shift_mod"}
    T = np.asarray(df["T_ref_src_pred"].iloc[0]).reshape(4, 4)
    assert T[0, 3] == 2.5 and df["success"].all() and (df["status"] == "ok").all()
    assert (df["n_correspondences"] == 7000).all()
    # an exception in the adapter is a failed row with its message; the run goes on
    bad = run_shard(pairs, clouds, tmp_path / "bad.parquet", method="bad", adapter="fail_mod",
                    params={}, shard=0, shard_size=100, progress=False)  # fmt: skip
    assert len(bad) == n and not bad["success"].any()
    assert bad["status"].str.startswith("error: ZeroDivisionError").all()
