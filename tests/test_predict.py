"""The shard runner: isolation of failing, hanging and crashing pairs; schema; determinism."""

from __future__ import annotations

import textwrap

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from mbesreg.predict import (
    PREDICTION_COLUMNS,
    PREDICTION_SCHEMA,
    gather_predictions,
    run_pairs,
    run_shard,
    shard_blocks,
    shard_rows,
)

FAKE = textwrap.dedent(
    '''
    """A misbehaving adapter for the runner tests: its behaviour depends on the pair."""
    import os
    import time

    import numpy as np

    from mbesreg.methods.base import MethodResult

    DEFAULTS = {}


    def register(points_src, points_ref, params, *, threads=1, context=None):
        i = int(context.pair_id.rsplit("-", 1)[1])
        if i == 1:
            raise RuntimeError("boom on purpose")
        if i == 2:
            time.sleep(60)
        if i == 3:
            os._exit(3)
        T = np.eye(4)
        T[0, 3] = 1.5 + i
        return MethodResult(T_ref_src_pred=T, status="ok", iterations=7, fitness=0.5)
    '''
)


@pytest.fixture
def fake_adapter(tmp_path, monkeypatch):
    (tmp_path / "fake_adapter_for_tests.py").write_text(FAKE)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    return "fake_adapter_for_tests"


def test_one_bad_pair_never_kills_the_shard(small_survey, tmp_path, fake_adapter):
    pairs, clouds = small_survey.pairs("test", 0.6)
    out = tmp_path / "shard.parquet"
    df = run_shard(pairs, clouds, out, method="fake", adapter="icp", params={}, shard=0,
                   shard_size=5, pair_timeout_s=3.0, progress=False,
                   adapter_module=fake_adapter)  # fmt: skip
    assert df["pair_id"].tolist() == [f"test-0.6-{i:05d}" for i in range(5)]
    status = df["status"].tolist()
    assert status[0] == "ok"
    assert status[1] == "error: RuntimeError: boom on purpose"
    assert status[2] == "timeout"
    assert status[3].startswith("error: worker died (exit code 3)")
    assert status[4] == "ok"  # a fresh worker took over
    assert df["success"].tolist() == [True, False, False, False, True]
    assert 2.9 < df["runtime_s"].iloc[2] < 10
    T = np.asarray(df["T_ref_src_pred"].iloc[4]).reshape(4, 4)
    assert T[0, 3] == pytest.approx(5.5)
    for k in (1, 2, 3):
        assert np.array_equal(np.asarray(df["T_ref_src_pred"].iloc[k]).reshape(4, 4), np.eye(4))
    assert pq.read_schema(out).equals(PREDICTION_SCHEMA, check_metadata=False)


def test_prediction_schema_and_gather(small_survey, tmp_path):
    pairs, clouds = small_survey.pairs("test", 1.0)
    n = len(pd.read_parquet(pairs))
    paths = []
    for shard in range(-(-n // 4)):
        p = tmp_path / f"shard~{shard}.parquet"
        run_shard(pairs, clouds, p, method="gt", adapter="gt", params={}, shard=shard,
                  shard_size=4, progress=False)  # fmt: skip
        paths.append(p)
    out = gather_predictions(paths, tmp_path / "all.parquet")
    assert list(out.columns) == list(PREDICTION_COLUMNS)
    assert len(out) == n
    assert out["pair_id"].is_unique
    truth = pd.read_parquet(pairs)
    for j in range(n):
        assert np.array_equal(np.asarray(out["T_ref_src_pred"].iloc[j]),
                              np.asarray(truth["T_ref_src_gt"].iloc[j]))  # fmt: skip
    assert out["success"].all()  # baselines always succeed
    assert (out["status"] == "ok").all()
    assert out["corr_src"].isna().all()


def test_deterministic_method_predictions_are_bitwise_identical(small_survey, tmp_path):
    pairs, clouds = small_survey.pairs("test", 0.8)
    runs = []
    for k in range(2):
        p = tmp_path / f"run{k}.parquet"
        runs.append(run_shard(pairs, clouds, p, method="icp", adapter="icp",
                              params={"max_iterations": 30}, shard=0, shard_size=3,
                              progress=False))  # fmt: skip
    a = np.stack(runs[0]["T_ref_src_pred"].to_numpy())
    b = np.stack(runs[1]["T_ref_src_pred"].to_numpy())
    assert a.tobytes() == b.tobytes()
    cols = [c for c in PREDICTION_COLUMNS if c != "runtime_s"]
    pd.testing.assert_frame_equal(runs[0][cols], runs[1][cols])


def test_feature_method_records_mutual_correspondences(small_survey, tmp_path):
    pairs, clouds = small_survey.pairs("test", 1.0)
    df = run_shard(
        pairs,
        clouds,
        tmp_path / "f.parquet",
        method="fpfh",
        adapter="fpfh",
        params={"ransac_iterations": 500},
        shard=0,
        shard_size=1,
        progress=False,
    )
    corr_src, corr_ref = np.asarray(df["corr_src"].iloc[0]), np.asarray(df["corr_ref"].iloc[0])
    assert corr_src.dtype == np.int32
    assert len(corr_src) == len(corr_ref) == df["n_correspondences"].iloc[0] > 100
    assert corr_src.max() < 7000 and corr_ref.max() < 7000
    assert len(np.unique(corr_src)) == len(corr_src)  # mutual: one-to-one


def test_shard_rows():
    assert list(shard_rows(45, 0, 20)) == list(range(20))
    assert list(shard_rows(45, 2, 20)) == list(range(40, 45))
    with pytest.raises(ValueError, match="past the last pair"):
        shard_rows(45, 3, 20)


def test_unknown_adapter_and_parameter(small_survey, tmp_path):
    pairs, clouds = small_survey.pairs("test", 1.0)
    with pytest.raises(ValueError, match="unknown adapter 'nope'"):
        run_shard(pairs, clouds, tmp_path / "x.parquet", method="m", adapter="nope",
                  params={}, shard=0, shard_size=1, progress=False)  # fmt: skip
    with pytest.raises(ValueError, match="has no parameter"):
        run_shard(pairs, clouds, tmp_path / "x.parquet", method="m", adapter="gicp",
                  params={"iterations": 3}, shard=0, shard_size=1, progress=False)  # fmt: skip
    assert not (tmp_path / "x.parquet").exists()


def test_shard_blocks_lay_the_levels_end_to_end():
    assert shard_blocks([2, 4, 6], 0, 10) == [(0, 0, 2), (1, 0, 4), (2, 0, 4)]
    assert shard_blocks([2, 4, 6], 1, 10) == [(2, 4, 6)]
    assert shard_blocks([3, 0, 5], 0, 3) == [(0, 0, 3)]
    assert shard_blocks([3, 0, 5], 1, 3) == [(2, 0, 3)]
    assert shard_blocks([0], 0, 10) == []
    with pytest.raises(ValueError, match="shard 2 is past the last pair"):
        shard_blocks([2, 4, 6], 2, 10)


def test_a_shard_spanning_two_levels_is_gathered_per_level(small_survey, tmp_path):
    levels = [small_survey.pairs("test", r) for r in (0.8, 1.0)]
    ids = [pd.read_parquet(p)["pair_id"].tolist() for p, _ in levels]
    # shard 0: the whole first level and 3 pairs of the second; shard 1: the rest
    size = len(ids[0]) + 3
    shards = []
    for k in range(2):
        blocks = [(*levels[i], a, b) for i, a, b in shard_blocks(map(len, ids), k, size)]
        out = tmp_path / f"shard~{k}.parquet"
        run_pairs(blocks, out, method="gt", adapter="gt", params={}, progress=False)
        shards.append(out)
    first = pd.read_parquet(shards[0])
    assert first["pair_id"].tolist() == ids[0] + ids[1][:3]
    for (pairs, _), want in zip(levels, ids, strict=True):
        got = gather_predictions(shards, tmp_path / "level.parquet", want)
        assert got["pair_id"].tolist() == want
        truth = pd.read_parquet(pairs)["T_ref_src_gt"]
        for t, g in zip(truth, got["T_ref_src_pred"], strict=True):
            assert np.array_equal(np.asarray(t), np.asarray(g))
    with pytest.raises(ValueError, match="have no rows for pair"):
        gather_predictions(shards[:1], tmp_path / "x.parquet", ids[1])
    assert not (tmp_path / "x.parquet").exists()
