"""MinkowskiEngine checkpoints onto our modules, and our own checkpoint round trip."""

from __future__ import annotations

import sys
import types

import pytest
import torch

from mbesreg.learned.checkpoint import ChecksumError, save_checkpoint, sha256_file
from mbesreg.learned.convert import me_state_to_ours, model_from_me_checkpoint, ours_state_to_me
from mbesreg.learned.data import make_synthetic_pair, voxelize
from mbesreg.learned.dgr import DGRModel, build_dgr, correspondence_input, putative_correspondences
from mbesreg.learned.fcgf import ResUNet, batched_input, build_fcgf, count_parameters
from mbesreg.learned.sparse import HYPERCROSS, HYPERCUBE, SparseTensor
from mbesreg.learned.weights import load_model

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _me_resunet_state(channels, tr, *, k_conv1, k_block, c_in=1, c_out=32, seed=0):
    """An ME 0.5 ``ResUNet2`` state dict written out by hand (names and shapes).

    1x1 kernels are stored 2-D (C_in, C_out) and the conv bias as (1, C_out), as ME 0.5 does.
    """
    g = torch.Generator().manual_seed(seed)
    sd = {}

    def conv(name, k, ci, co):
        shape = (ci, co) if k == 1 else (k, ci, co)
        sd[f"{name}.kernel"] = torch.randn(shape, generator=g)

    def bn(name, c):
        sd[f"{name}.bn.weight"] = torch.rand(c, generator=g) + 0.5
        sd[f"{name}.bn.bias"] = torch.randn(c, generator=g)
        sd[f"{name}.bn.running_mean"] = torch.randn(c, generator=g)
        sd[f"{name}.bn.running_var"] = torch.rand(c, generator=g) + 0.5
        sd[f"{name}.bn.num_batches_tracked"] = torch.tensor(1234)

    def block(name, c):
        conv(f"{name}.conv1", k_block, c, c)
        bn(f"{name}.norm1", c)
        conv(f"{name}.conv2", k_block, c, c)
        bn(f"{name}.norm2", c)

    c1, c2, c3, c4 = channels
    t1, t2, t3, t4 = tr
    conv("conv1", k_conv1, c_in, c1)
    bn("norm1", c1)
    block("block1", c1)
    for i, (a, b) in enumerate([(c1, c2), (c2, c3), (c3, c4)], start=2):
        conv(f"conv{i}", k_block, a, b)
        bn(f"norm{i}", b)
        block(f"block{i}", b)
    conv("conv4_tr", k_block, c4, t4)
    bn("norm4_tr", t4)
    block("block4_tr", t4)
    conv("conv3_tr", k_block, c3 + t4, t3)
    bn("norm3_tr", t3)
    block("block3_tr", t3)
    conv("conv2_tr", k_block, c2 + t3, t2)
    bn("norm2_tr", t2)
    block("block2_tr", t2)
    conv("conv1_tr", 1, c1 + t2, t1)
    conv("final", 1, t1, c_out)
    sd["final.bias"] = torch.randn((1, c_out), generator=g)
    return sd


TINY = ((8, 16, 32, 64), (16, 16, 16, 32))


def test_fcgf_me_state_dict_round_trip():
    me = _me_resunet_state(*TINY, k_conv1=125, k_block=27)
    model = model_from_me_checkpoint({"state_dict": me, "config": {"normalize_feature": True}})
    assert isinstance(model, ResUNet)
    assert model.arch == build_fcgf("tiny").arch
    assert model.conv1.kernel.shape == (125, 1, 8)
    assert model.final.kernel.shape == (1, 16, 32)
    assert model.final.bias.shape == (32,)
    assert torch.equal(model.conv3_tr.kernel, me["conv3_tr.kernel"])  # used as is
    back = ours_state_to_me(model.state_dict())
    assert back.keys() == me.keys()
    assert all(torch.equal(back[k], me[k]) for k in me)
    # DataParallel prefixes are stripped
    prefixed = {f"module.{k}": v for k, v in me.items()}
    assert all(
        torch.equal(a, b)
        for a, b in zip(
            me_state_to_ours(prefixed).values(), me_state_to_ours(me).values(), strict=True
        )
    )


def test_full_fcgf_names_give_the_authors_model():
    me = _me_resunet_state((32, 64, 128, 256), (64, 64, 64, 128), k_conv1=125, k_block=27)
    model = model_from_me_checkpoint({"state_dict": me})
    assert count_parameters(model) == 8_753_408
    assert model.profile == "full"
    assert model.normalize_feature is True


def test_converted_kernel_keeps_minkowski_offset_order():
    me = _me_resunet_state(*TINY, k_conv1=125, k_block=27)
    k = torch.zeros(125, 1, 8)
    k[63, 0, 0] = 1.0  # ME index i_x + 5 i_y + 25 i_z = 3 + 10 + 50: offset (+1, 0, 0)
    k[2 + 5 * 3 + 25 * 2, 0, 1] = 1.0  # offset (0, +1, 0)
    me["conv1.kernel"] = k
    model = model_from_me_checkpoint({"state_dict": me})
    g = torch.stack(torch.meshgrid(*[torch.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    coords = torch.cat([torch.zeros(len(g), 1, dtype=torch.int64), g], 1)
    feats = (g[:, 0] * 100 + g[:, 1] * 10 + g[:, 2]).double().unsqueeze(1) + 1
    out = model.conv1.double()(SparseTensor.from_coords(coords, feats)).feats
    value = {tuple(c.tolist()): float(f) for c, f in zip(g, feats[:, 0], strict=True)}
    for c, row in zip(g.tolist(), out.tolist(), strict=True):
        assert row[0] == value.get((c[0] + 1, c[1], c[2]), 0.0)
        assert row[1] == value.get((c[0], c[1] + 1, c[2]), 0.0)


def test_dgr_me_checkpoint_with_hypercross_and_hypercube_inlier_nets():
    fcgf = _me_resunet_state(*TINY, k_conv1=125, k_block=27)
    cross = _me_resunet_state(*TINY, k_conv1=13, k_block=13, c_out=1, seed=1)
    model = model_from_me_checkpoint({"state_dict": fcgf, "state_dict_inlier": cross})
    assert isinstance(model, DGRModel)
    assert model.inlier.arch["dimension"] == 6
    assert model.inlier.arch["region"] == HYPERCROSS
    assert model.inlier.arch["conv1_kernel_size"] == 3
    assert model.inlier.arch["normalize_feature"] is False
    assert model.inlier.arch == build_dgr("tiny").inlier.arch
    cube = _me_resunet_state((2, 2, 2, 2), (2, 2, 2, 2), k_conv1=729, k_block=729, c_out=1)
    model = model_from_me_checkpoint({"state_dict": fcgf, "state_dict_inlier": cube})
    assert model.inlier.arch["region"] == HYPERCUBE
    assert model.inlier.conv1.kernel.shape == (729, 1, 2)
    assert model.profile == "custom"
    back = ours_state_to_me(model.inlier.state_dict())
    assert all(torch.equal(back[k], cube[k]) for k in cube)


def test_mismatched_me_state_dict_is_rejected():
    me = _me_resunet_state(*TINY, k_conv1=125, k_block=27)
    del me["block2.norm1.bn.weight"]
    with pytest.raises(ValueError, match=r"missing \['block2.norm1.bn.weight'\]"):
        model_from_me_checkpoint({"state_dict": me})
    with pytest.raises(ValueError, match="state_dict"):
        model_from_me_checkpoint({"model": {}})


def test_me_checkpoint_file_with_pickled_easydict_and_sha256(tmp_path, monkeypatch):
    class EasyDict(dict):  # behaves like easydict.EasyDict: items mirrored as attributes
        def __init__(self, d=None):
            super().__init__()
            for k, v in (d or {}).items():
                setattr(self, k, v)

        def __setattr__(self, name, value):
            super().__setattr__(name, value)
            super().__setitem__(name, value)

    fake = types.ModuleType("easydict")
    EasyDict.__module__ = "easydict"
    EasyDict.__qualname__ = "EasyDict"
    fake.EasyDict = EasyDict
    monkeypatch.setitem(sys.modules, "easydict", fake)
    path = tmp_path / "checkpoint_96.pth"
    me = _me_resunet_state(*TINY, k_conv1=125, k_block=27)
    config = EasyDict({"model": "ResUNetBN2C", "normalize_feature": True, "bn_momentum": 0.05})
    torch.save({"state_dict": me, "config": config, "epoch": 96}, path)
    monkeypatch.delitem(sys.modules, "easydict")  # easydict is not installed here
    digest = sha256_file(path)
    model = load_model(path, "cpu", sha256=digest.upper())
    assert isinstance(model, ResUNet)
    assert model.weights_sha256 == digest.upper()
    assert not model.training
    assert torch.equal(model.block4.conv2.kernel, me["block4.conv2.kernel"])
    with pytest.raises(ChecksumError, match=r"checkpoint_96\.pth"):
        load_model(path, "cpu", sha256="0" * 64)
    with pytest.raises(FileNotFoundError, match=r"missing\.pth"):
        load_model(tmp_path / "missing.pth")


def test_our_checkpoint_round_trip_same_outputs(tmp_path):
    pair = make_synthetic_pair(3, size_m=(30.0, 20.0), n_points=600)
    torch.manual_seed(0)
    fcgf = build_fcgf("tiny")
    fcgf.train()
    with torch.no_grad():  # move the BN running statistics away from their init
        fcgf(batched_input([voxelize(pair.points_src).coords], "cpu"))
    fcgf.eval()
    x = batched_input([voxelize(pair.points_ref).coords], "cpu")
    path = save_checkpoint(tmp_path / "fcgf.pt", fcgf, epoch=3, config={"note": "test"})
    loaded = load_model(path, "cpu")
    assert isinstance(loaded, ResUNet)
    assert loaded.profile == "tiny"
    with torch.no_grad():
        assert torch.equal(fcgf(x).feats, loaded(x).feats)
    dgr = build_dgr("tiny", fcgf)
    dgr.eval()
    path = save_checkpoint(tmp_path / "dgr.pt", dgr)
    device = "cpu" if torch.cuda.is_available() else "auto"  # "auto" = the CPU here
    loaded_dgr = load_model(path, device)
    assert next(loaded_dgr.parameters()).device.type == "cpu"
    assert isinstance(loaded_dgr, DGRModel)
    put = putative_correspondences(loaded_dgr.fcgf, pair.points_src, pair.points_ref)
    inp = correspondence_input(
        [(put.vox_src.coords[put.idx_src], put.vox_ref.coords[put.idx_ref])], "cpu"
    )
    with torch.no_grad():
        assert torch.equal(dgr.inlier(inp).feats, loaded_dgr.inlier(inp).feats)
    assert sha256_file(path) == loaded_dgr.weights_sha256
