"""The Open3D RANSAC wrapper: its seeding rule, that every RANSAC caller goes through it,
and that a seed fixes the result (on one thread)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from support import ROOT

from mbesreg import registration_open3d as ro3d
from mbesreg.geometry import apply_transform, make_transform, rot_z
from mbesreg.methods import fpfh, resolve_params
from mbesreg.methods._feature_ransac import RANSAC_DEFAULTS, register_on_features
from mbesreg.methods.base import MethodContext


def _pair(n=300, seed=0):
    """Points on a bumpy patch, the reference moved by a known transform, and descriptors
    that identify each point up to noise (so feature matching finds the true pairs)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-30.0, 30.0, (n, 2))
    src = np.c_[xy, np.sin(xy[:, 0] / 5.0) * np.cos(xy[:, 1] / 4.0)]
    T = make_transform(rot_z(np.radians(5.0)), [3.0, -2.0, 0.5])
    ref = apply_transform(T, src) + rng.normal(0.0, 0.05, src.shape)
    f = rng.normal(size=(n, 8))
    return src, ref, f, f + rng.normal(0.0, 0.3, f.shape)


@pytest.fixture
def seeds(monkeypatch):
    """Record the seeds handed to Open3D's generator."""
    import open3d as o3d

    got = []
    monkeypatch.setattr(o3d.utility.random, "seed", got.append)
    return got


def test_seed_rule_is_the_seed_modulo_2_to_the_31(seeds):
    values = [0, 7, 2**31 - 1, 2**31, 2**32 - 5, -1, 3_000_000_000]
    for v in values:
        ro3d.seed_open3d(v)
    assert seeds == [0, 7, 2**31 - 1, 0, 2**31 - 5, 2**31 - 1, 3_000_000_000 - 2**31]
    assert seeds == [v & 0x7FFFFFFF for v in values]


def test_the_wrapper_seeds_with_the_callers_seed_on_either_input(seeds):
    src, ref, fs, fr = _pair()
    kw = {"distance_m": 1.0, "ransac_n": 3, "iterations": 50}
    res = ro3d.ransac_open3d(src, ref, features=(fs, fr), seed=2**32 - 3, **kw)
    corr = np.c_[np.arange(len(src)), np.arange(len(src))]
    ro3d.ransac_open3d(src, ref, correspondences=corr, seed=11, **kw)
    assert seeds == [2**31 - 3, 11]
    assert res.T_ref_src.shape == (4, 4) and res.correspondences.shape[1] == 2
    with pytest.raises(ValueError, match="either features or correspondences"):
        ro3d.ransac_open3d(src, ref, seed=0, **kw)
    with pytest.raises(ValueError, match="either features or correspondences"):
        ro3d.ransac_open3d(src, ref, features=(fs, fr), correspondences=corr, seed=0, **kw)


def test_fpfh_and_the_learned_adapters_seed_with_the_pair_seed(seeds):
    src, ref, fs, fr = _pair()
    params = resolve_params("fpfh", {"ransac_iterations": 50})
    fpfh.register(src, ref, params, context=MethodContext(seed=4_000_000_000))
    p = {**RANSAC_DEFAULTS, "ransac_n": 4, "ransac_iterations": 50}
    register_on_features(src, ref, fs, fr, p, threads=1, seed=12345)
    assert seeds == [4_000_000_000 % 2**31, 12345]


_SCRIPT = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from test_registration_open3d import _pair
from mbesreg.registration_open3d import ransac_open3d, seed_open3d

src, ref, fs, fr = _pair()
def run(seed):
    r = ransac_open3d(src, ref, features=(fs, fr), seed=seed, distance_m=1.5, ransac_n=3,
                      iterations=30)
    return r.T_ref_src.tolist()
a = run(5)
seed_open3d(99)  # another state of the generator in between
b = run(5)
c = run(5 + 2**31)
d = run(6)
print(json.dumps([a, b, c, d]))
"""


def test_a_seed_fixes_the_result_on_one_thread():
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(ROOT / "tests")],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    a, b, c, d = (np.array(t) for t in json.loads(out.stdout.splitlines()[-1]))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)  # the same seed under the rule
    assert not np.array_equal(a, d)
