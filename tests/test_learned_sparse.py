"""Plain-torch sparse convolution against dense torch convolutions and brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from mbesreg.learned import kernel_map
from mbesreg.learned.sparse import (
    HYPERCROSS,
    HYPERCUBE,
    CoordinateManager,
    SparseBatchNorm,
    SparseConv,
    SparseTensor,
    global_avg_pool,
    global_max_pool,
    global_sum_pool,
    kernel_offsets,
    kernel_volume,
    relu,
    sparse_conv,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _grid(shape, batch=0):
    axes = [torch.arange(n) for n in shape]
    g = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, len(shape))
    return torch.cat([torch.full((len(g), 1), batch, dtype=torch.int64), g], dim=1)


def _dense(coords, feats, shape):
    """(1, C, X, Y, Z) dense tensor from stride-1 coordinates (x, y, z) and features."""
    d = torch.zeros((1, feats.shape[1], *shape), dtype=feats.dtype)
    d[0, :, coords[:, 1], coords[:, 2], coords[:, 3]] = feats.T
    return d


def _dense_weight(kernel, k, transpose=False):
    """Our (K^3, C_in, C_out) kernel as a torch conv weight over dims (x, y, z)."""
    c_in, c_out = kernel.shape[1], kernel.shape[2]
    w = kernel.reshape(k, k, k, c_in, c_out)  # [i_z, i_y, i_x, c_in, c_out]
    if transpose:
        return w.permute(3, 4, 2, 1, 0)  # (C_in, C_out, i_x, i_y, i_z)
    return w.permute(4, 3, 2, 1, 0)  # (C_out, C_in, i_x, i_y, i_z)


def test_kernel_offsets_follow_minkowski_order():
    off = kernel_offsets(3, 3, HYPERCUBE)
    assert off.shape == (27, 3)
    for k in range(27):
        assert off[k].tolist() == [k % 3 - 1, (k // 3) % 3 - 1, k // 9 - 1]
    assert off[14].tolist() == [1, 0, 0]  # i_x = 2, i_y = i_z = 1: x runs fastest
    assert off[16].tolist() == [0, 1, 0]
    assert off[22].tolist() == [0, 0, 1]
    assert kernel_offsets(3, 5).shape == (125, 3)
    assert kernel_offsets(3, 5)[63].tolist() == [1, 0, 0]  # 3 + 5*2 + 25*2
    cross = kernel_offsets(6, 3, HYPERCROSS)
    assert cross.shape == (13, 6)
    assert cross[0].tolist() == [0] * 6
    assert cross[1].tolist() == [1, 0, 0, 0, 0, 0]
    assert cross[2].tolist() == [-1, 0, 0, 0, 0, 0]
    assert cross[12].tolist() == [0, 0, 0, 0, 0, -1]
    assert kernel_offsets(3, 5, HYPERCROSS)[1:5, 0].tolist() == [1, 2, -2, -1]
    assert kernel_volume(6, 3, HYPERCUBE) == 729
    assert kernel_volume(6, 3, HYPERCROSS) == 13
    with pytest.raises(ValueError, match="odd"):
        kernel_offsets(3, 2)


@pytest.mark.parametrize(("kernel_size", "stride"), [(3, 1), (5, 1), (3, 2), (1, 1)])
def test_conv_equals_conv3d_on_full_grid(kernel_size, stride):
    torch.manual_seed(0)
    shape = (5, 6, 4)
    coords = _grid(shape)
    feats = torch.randn(len(coords), 3, dtype=torch.float64, requires_grad=True)
    conv = SparseConv(3, 4, kernel_size, stride).double()
    out = conv(SparseTensor.from_coords(coords, feats))
    assert out.stride == stride
    w = _dense_weight(conv.kernel, kernel_size).detach().clone().requires_grad_(True)
    dense_in = _dense(coords, feats, shape)
    ref = F.conv3d(dense_in, w, padding=kernel_size // 2, stride=stride)
    c = out.coords
    ref_rows = ref[0][:, c[:, 1] // stride, c[:, 2] // stride, c[:, 3] // stride].T
    assert len(c) == ref[0, 0].numel()  # every output cell is occupied
    assert torch.allclose(out.feats, ref_rows, atol=1e-10)
    # gradients w.r.t. the input features and the kernel
    g = torch.randn_like(out.feats)
    gf, gk = torch.autograd.grad(out.feats, (feats, conv.kernel), g)
    gf_ref, gw_ref = torch.autograd.grad(ref_rows, (feats, w), g)
    assert torch.allclose(gf, gf_ref, atol=1e-5)
    assert torch.allclose(_dense_weight(gk, kernel_size), gw_ref, atol=1e-5)


def test_transposed_conv_equals_conv_transpose3d_and_restores_coordinates():
    torch.manual_seed(1)
    shape = (6, 4, 5)
    coords = _grid(shape)
    x = SparseTensor.from_coords(coords, torch.randn(len(coords), 2, dtype=torch.float64))
    down = SparseConv(2, 3, 3, 2).double()(x)
    coarse = down.feats.detach().clone().requires_grad_(True)
    tr = SparseConv(3, 2, 3, 2, transpose=True).double()
    up = tr(down.replace(coarse))
    assert up.stride == 1
    assert torch.equal(up.coords, x.coords)  # back on the original coordinate set
    c2 = down.coords
    coarse_shape = tuple(int(c2[:, i].max()) // 2 + 1 for i in (1, 2, 3))
    d2 = torch.zeros((1, 3, *coarse_shape), dtype=torch.float64)
    d2[0, :, c2[:, 1] // 2, c2[:, 2] // 2, c2[:, 3] // 2] = coarse.T
    w = _dense_weight(tr.kernel, 3, transpose=True).detach().clone().requires_grad_(True)
    out_pad = tuple(s - ((cs - 1) * 2 - 2 + 3) for s, cs in zip(shape, coarse_shape, strict=True))
    ref = F.conv_transpose3d(d2, w, stride=2, padding=1, output_padding=out_pad)
    c = up.coords
    ref_rows = ref[0][:, c[:, 1], c[:, 2], c[:, 3]].T
    assert torch.allclose(up.feats, ref_rows, atol=1e-10)
    g = torch.randn_like(up.feats)
    gc, gk = torch.autograd.grad(up.feats, (coarse, tr.kernel), g)
    gd2, gw = torch.autograd.grad(ref_rows, (d2, w), g)
    assert torch.allclose(gc, gd2[0][:, c2[:, 1] // 2, c2[:, 2] // 2, c2[:, 3] // 2].T, atol=1e-5)
    assert torch.allclose(_dense_weight(gk, 3, transpose=True), gw, atol=1e-5)


@pytest.mark.parametrize("device", DEVICES)
def test_strided_then_transposed_restores_sparse_coordinates_and_caches_maps(device):
    rng = np.random.default_rng(0)
    pts = np.unique(rng.integers(-20, 20, (300, 3)), axis=0)
    coords = torch.cat([torch.zeros(len(pts), 1, dtype=torch.int64), torch.from_numpy(pts)], 1)
    x = SparseTensor.from_coords(coords.to(device), torch.randn(len(pts), 4, device=device))
    down1 = SparseConv(4, 5, 3, 2).to(device)
    down2 = SparseConv(5, 6, 3, 2).to(device)
    up2 = SparseConv(6, 5, 3, 2, transpose=True).to(device)
    up1 = SparseConv(5, 4, 3, 2, transpose=True).to(device)
    y = up1(up2(down2(down1(x))))
    assert y.stride == 1
    assert torch.equal(y.coords, x.coords)
    mgr = x.manager
    assert mgr.maps_built == 2  # the transposed convolutions reused the strided maps
    c4 = mgr.coords(4)
    assert torch.equal(c4[:, 1:] % 4, torch.zeros_like(c4[:, 1:]))
    expected = np.unique(np.floor(pts / 4).astype(np.int64) * 4, axis=0)
    assert np.array_equal(c4[:, 1:].cpu().numpy(), expected)
    SparseConv(4, 4, 3).to(device)(x)
    SparseConv(4, 2, 3).to(device)(x)
    assert mgr.maps_built == 3  # same (stride, kernel) -> one map per cloud


def test_minkowski_kernel_index_semantics():
    # A kernel that is the identity at ME index 14 (offset +x) and zero elsewhere reads
    # the neighbour at +1 along x: out[o] = in[o + e_x].
    coords = _grid((4, 3, 3))
    feats = torch.arange(len(coords), dtype=torch.float64).reshape(-1, 1)
    conv = SparseConv(1, 1, 3).double()
    with torch.no_grad():
        conv.kernel.zero_()
        conv.kernel[14, 0, 0] = 1.0
    out = conv(SparseTensor.from_coords(coords, feats)).feats[:, 0]
    lookup = {tuple(c.tolist()): float(f) for c, f in zip(coords, feats[:, 0], strict=True)}
    for c, v in zip(coords.tolist(), out.tolist(), strict=True):
        nb = (c[0], c[1] + 1, c[2], c[3])
        assert v == lookup.get(nb, 0.0)


def _brute_conv(coords_in, feats_in, kernel, offsets, in_stride, out_coords):
    table = {tuple(c): i for i, c in enumerate(coords_in.tolist())}
    out = np.zeros((len(out_coords), kernel.shape[2]))
    for o, oc in enumerate(out_coords.tolist()):
        for k, off in enumerate(offsets.tolist()):
            q = (oc[0], *[oc[1 + d] + off[d] * in_stride for d in range(len(off))])
            if q in table:
                out[o] += feats_in[table[q]] @ kernel[k]
    return out


@pytest.mark.parametrize("region", [HYPERCUBE, HYPERCROSS])
def test_six_dimensional_conv_matches_brute_force(region):
    rng = np.random.default_rng(3)
    pts = np.unique(rng.integers(0, 4, (120, 6)), axis=0)
    batch = (np.arange(len(pts)) % 2)[:, None]
    coords = torch.from_numpy(np.concatenate([batch, pts], axis=1).astype(np.int64))
    feats = torch.randn(len(pts), 2, dtype=torch.float64)
    x = SparseTensor.from_coords(coords, feats)
    offsets = kernel_offsets(6, 3, region).numpy()
    for stride in (1, 2):
        conv = SparseConv(2, 3, 3, stride, dimension=6, region=region).double()
        y = conv(x)
        k = conv.kernel.detach().numpy()
        ref = _brute_conv(coords.numpy(), feats.numpy(), k, offsets, 1, y.coords.numpy())
        assert np.allclose(y.feats.detach().numpy(), ref, atol=1e-12)
        if stride == 2:
            # strided output coordinates = floor(c / 2) * 2 per batch item
            c = coords.numpy().copy()
            c[:, 1:] = np.floor(c[:, 1:] / 2) * 2
            assert np.array_equal(y.coords.numpy(), np.unique(c, axis=0))
            # transposed back onto the fine set = adjoint of the strided map
            tr = SparseConv(3, 2, 3, 2, dimension=6, region=region, transpose=True).double()
            z = tr(y)
            assert torch.equal(z.coords, x.coords)
            kt = tr.kernel.detach().numpy()
            yc, yf = y.coords.numpy(), y.feats.detach().numpy()
            table = {tuple(r): i for i, r in enumerate(yc.tolist())}
            ref_t = np.zeros((len(coords), 2))
            for a, ac in enumerate(coords.numpy().tolist()):
                for b, bc in enumerate(yc.tolist()):
                    for kk, off in enumerate(offsets.tolist()):
                        if ac[0] == bc[0] and all(
                            ac[1 + d] == bc[1 + d] + off[d] for d in range(6)
                        ):
                            ref_t[a] += yf[b] @ kt[kk]
            assert len(table) == len(yc)
            assert np.allclose(z.feats.detach().numpy(), ref_t, atol=1e-12)


def test_batch_items_do_not_interact():
    rng = np.random.default_rng(5)
    pts = np.unique(rng.integers(0, 6, (80, 3)), axis=0)
    c = torch.from_numpy(pts)
    zeros = torch.zeros(len(pts), 1, dtype=torch.int64)
    feats = torch.randn(len(pts), 2)
    conv = SparseConv(2, 3, 3)
    single = conv(SparseTensor.from_coords(torch.cat([zeros, c], 1), feats)).feats
    both = torch.cat([torch.cat([zeros, c], 1), torch.cat([zeros + 1, c], 1)])
    pair = conv(SparseTensor.from_coords(both, torch.cat([feats, 2 * feats]))).feats
    assert torch.allclose(pair[: len(pts)], single, atol=1e-6)
    assert torch.allclose(pair[len(pts) :], 2 * single, atol=1e-5)


def test_batchnorm_relu_and_global_pooling():
    coords = torch.tensor([[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [1, 5, 5, 5], [1, 2, 2, 2]])
    feats = torch.tensor([[1.0, -2.0], [3.0, 4.0], [-5.0, 6.0], [7.0, 8.0], [0.0, -1.0]])
    x = SparseTensor.from_coords(coords, feats)
    assert torch.equal(relu(x).feats, feats.clamp(min=0))
    assert torch.equal(global_sum_pool(x), torch.tensor([[4.0, 2.0], [2.0, 13.0]]))
    assert torch.allclose(global_avg_pool(x), torch.tensor([[2.0, 1.0], [2.0 / 3, 13.0 / 3]]))
    assert torch.equal(global_max_pool(x), torch.tensor([[3.0, 4.0], [7.0, 8.0]]))
    bn = SparseBatchNorm(2, momentum=0.05)
    y = bn(x).feats
    mean, var = feats.mean(0), feats.var(0, unbiased=False)
    assert torch.allclose(y, (feats - mean) / torch.sqrt(var + 1e-5), atol=1e-6)
    assert torch.allclose(bn.bn.running_mean, 0.05 * mean)


def test_duplicate_and_float_coordinates_are_rejected():
    with pytest.raises(ValueError, match="duplicate"):
        CoordinateManager(torch.tensor([[0, 1, 2, 3], [0, 1, 2, 3]]))
    with pytest.raises(TypeError):
        CoordinateManager(torch.tensor([[0.0, 1.0, 2.0, 3.0]]))
    x = SparseTensor.from_coords(torch.tensor([[0, 1, 2, 3]]), torch.ones(1, 1))
    with pytest.raises(ValueError, match="3-D"):
        SparseConv(1, 1, 3, dimension=6)(x)


def test_negative_coordinates_stride_with_floor():
    coords = torch.tensor([[0, -1, 0, 0], [0, -2, 0, 0], [0, 1, 0, 0], [0, -3, -3, 5]])
    mgr = CoordinateManager(coords)
    expected = {(0, -2, 0, 0), (0, 0, 0, 0), (0, -4, -4, 4)}
    assert {tuple(r) for r in mgr.coords(2).tolist()} == expected
    found = mgr.lookup(2, torch.tensor([[0, -4, -4, 4], [0, 2, 0, 0]])).tolist()
    assert found[1] == -1
    assert mgr.coords(2)[found[0]].tolist() == [0, -4, -4, 4]
    hits = {
        (a, b, c): mgr.lookup(1, torch.tensor([[0, a, b, c]])).item()
        for a, b, c in itertools.product((-1, 0, 1), repeat=3)
    }
    assert hits.pop((1, 0, 0)) == 2
    assert hits.pop((-1, 0, 0)) == 0
    assert set(hits.values()) == {-1}


def _autograd_conv(feats, kernel, kmap, transpose):
    """The convolution as plain autograd ops (the reference for the hand-written backward)."""
    out = feats.new_zeros((kmap.n_in if transpose else kmap.n_out, kernel.shape[2]))
    for k in range(len(kmap)):
        src, dst = kmap.in_idx[k], kmap.out_idx[k]
        if transpose:
            src, dst = dst, src
        out = out.index_add(0, dst, feats.index_select(0, src) @ kernel[k])
    return out


@pytest.mark.parametrize("transpose", [False, True])
def test_hand_written_backward_equals_autograd_and_keeps_only_its_inputs(transpose):
    torch.manual_seed(2)
    rng = np.random.default_rng(2)
    xyz = np.unique(rng.integers(0, 12, size=(400, 3)), axis=0)  # a sparse, irregular set
    coords = torch.from_numpy(np.concatenate([np.zeros((len(xyz), 1), int), xyz], 1))
    x = SparseTensor.from_coords(coords, torch.zeros(len(coords), 1, dtype=torch.float64))
    kmap = x.manager.kernel_map(1, 2, 3, "hypercube", 1)  # the stride-2 map
    n_in = kmap.n_out if transpose else kmap.n_in
    feats = torch.randn(n_in, 5, dtype=torch.float64, requires_grad=True)
    kernel = torch.randn(len(kmap), 5, 7, dtype=torch.float64, requires_grad=True)
    out = sparse_conv(feats, kernel, kmap, transpose=transpose)
    saved = out.grad_fn.saved_tensors
    assert len(saved) == 2  # feats and kernel, no gathered rows
    assert saved[0].data_ptr() == feats.data_ptr() and saved[1].data_ptr() == kernel.data_ptr()
    ref = _autograd_conv(feats, kernel, kmap, transpose)
    assert torch.allclose(out, ref, rtol=0, atol=1e-12)
    g = torch.randn_like(out)
    got = torch.autograd.grad(out, (feats, kernel), g)
    want = torch.autograd.grad(ref, (feats, kernel), g)
    for a, b in zip(got, want, strict=True):
        assert torch.allclose(a, b, rtol=0, atol=1e-12)
    # only the kernel needs a gradient (a network's first layer)
    frozen = feats.detach()
    (gk,) = torch.autograd.grad(sparse_conv(frozen, kernel, kmap, transpose=transpose), kernel, g)
    assert torch.allclose(gk, want[1], rtol=0, atol=1e-12)
    with torch.no_grad():
        assert sparse_conv(feats, kernel, kmap, transpose=transpose).grad_fn is None


# --- the two evaluations of the convolution (im2col and grouped per-offset products) ---


def _conv_both(feats, kernel, kmap, transpose, g):
    """Output and (feats, kernel) gradients of each method for the output gradient ``g``."""
    res = {}
    for method in ("im2col", "offsets"):
        out = sparse_conv(feats, kernel, kmap, transpose=transpose, method=method)
        res[method] = (out, *torch.autograd.grad(out, (feats, kernel), g))
    return res


@pytest.mark.parametrize(
    ("kernel_size", "stride", "transpose"),
    [(3, 1, False), (5, 1, False), (3, 2, False), (3, 1, True), (3, 2, True)],
)
def test_im2col_and_offsets_equal_dense_convolutions(kernel_size, stride, transpose):
    torch.manual_seed(4)
    shape = (6, 5, 4)
    coords = _grid(shape)
    x = SparseTensor.from_coords(coords, torch.zeros(len(coords), 1, dtype=torch.float64))
    kmap = x.manager.kernel_map(1, stride, kernel_size)
    n_src = kmap.n_out if transpose else kmap.n_in
    feats = torch.randn(n_src, 3, dtype=torch.float64, requires_grad=True)
    kernel = torch.randn(len(kmap), 3, 2, dtype=torch.float64, requires_grad=True)
    w = _dense_weight(kernel, kernel_size, transpose).detach().clone().requires_grad_(True)
    c_fine, c_coarse = x.manager.coords(1), x.manager.coords(stride)
    if not transpose:
        dense_in = _dense(c_fine, feats, shape)
        ref = F.conv3d(dense_in, w, padding=kernel_size // 2, stride=stride)
        c = c_coarse // stride
        ref_rows = ref[0][:, c[:, 1], c[:, 2], c[:, 3]].T
    else:
        coarse_shape = tuple(int(c_coarse[:, i].max()) // stride + 1 for i in (1, 2, 3))
        cc = c_coarse // stride
        d_in = torch.zeros((1, 3, *coarse_shape), dtype=torch.float64)
        d_in[0, :, cc[:, 1], cc[:, 2], cc[:, 3]] = feats.T
        pad = kernel_size // 2
        out_pad = tuple(s - ((cs - 1) * stride - 2 * pad + kernel_size)
                        for s, cs in zip(shape, coarse_shape, strict=True))  # fmt: skip
        ref = F.conv_transpose3d(d_in, w, stride=stride, padding=pad, output_padding=out_pad)
        ref_rows = ref[0][:, c_fine[:, 1], c_fine[:, 2], c_fine[:, 3]].T
    g = torch.randn_like(ref_rows)
    gf_ref, gw_ref = torch.autograd.grad(ref_rows, (feats, w), g)
    for method, (out, gf, gk) in _conv_both(feats, kernel, kmap, transpose, g).items():
        assert torch.allclose(out, ref_rows, rtol=0, atol=1e-12), method
        assert torch.allclose(gf, gf_ref, rtol=0, atol=1e-12), method
        assert torch.allclose(_dense_weight(gk, kernel_size, transpose), gw_ref, atol=1e-12)


def _sparse_set(seed, n=500, size=10, dimension=3):
    rng = np.random.default_rng(seed)
    pts = np.unique(rng.integers(-size, size, (n, dimension)), axis=0)
    batch = rng.integers(0, 2, (len(pts), 1))
    return torch.from_numpy(np.unique(np.concatenate([batch, pts], axis=1), axis=0))


@pytest.mark.parametrize(
    ("dimension", "region", "in_stride", "out_stride", "kernel_size", "transpose"),
    [(3, HYPERCUBE, 1, 1, 3, False), (3, HYPERCUBE, 1, 1, 5, False),
     (3, HYPERCUBE, 1, 2, 3, False), (3, HYPERCUBE, 2, 4, 3, True),
     (6, HYPERCROSS, 1, 1, 3, False), (6, HYPERCROSS, 1, 2, 3, True)],
)  # fmt: skip
def test_im2col_equals_offsets_and_brute_force_on_sparse_sets(
    dimension, region, in_stride, out_stride, kernel_size, transpose, monkeypatch
):
    monkeypatch.setattr(kernel_map, "_DENSE_MIN_FILL", 0.0)  # keep every neighbour matrix
    torch.manual_seed(6)
    size = 10 if dimension == 3 else 2
    coords = _sparse_set(7, n=600, size=size, dimension=dimension)
    mgr = SparseTensor.from_coords(coords, torch.zeros(len(coords), 1)).manager
    kmap = mgr.kernel_map(in_stride, out_stride, kernel_size, region)
    assert kmap.has_matrix
    n_src = kmap.n_out if transpose else kmap.n_in
    feats = torch.randn(n_src, 4, dtype=torch.float64, requires_grad=True)
    kernel = torch.randn(len(kmap), 4, 3, dtype=torch.float64, requires_grad=True)
    g = torch.randn(kmap.n_in if transpose else kmap.n_out, 3, dtype=torch.float64)
    res = _conv_both(feats, kernel, kmap, transpose, g)
    ref = _autograd_conv(feats, kernel, kmap, transpose)
    want = (ref, *torch.autograd.grad(ref, (feats, kernel), g))
    for method, got in res.items():
        for a, b in zip(got, want, strict=True):
            assert torch.allclose(a, b, rtol=0, atol=1e-12), method
    if not transpose:  # and against the brute-force sum over coordinates
        offsets = kernel_offsets(dimension, kernel_size, region).numpy()
        brute = _brute_conv(mgr.coords(in_stride).numpy(), feats.detach().numpy(),
                            kernel.detach().numpy(), offsets, in_stride,
                            mgr.coords(out_stride).numpy())  # fmt: skip
        assert np.allclose(res["im2col"][0].detach().numpy(), brute, rtol=0, atol=1e-12)


def test_im2col_with_a_frozen_input_and_chunked_products(monkeypatch):
    from mbesreg.learned import sparse as sp

    monkeypatch.setattr(kernel_map, "_DENSE_MIN_FILL", 0.0)
    torch.manual_seed(8)
    coords = _sparse_set(9, n=800)
    mgr = SparseTensor.from_coords(coords, torch.zeros(len(coords), 1)).manager
    kmap = mgr.kernel_map(1, 1, 5)
    feats = torch.randn(kmap.n_in, 2, dtype=torch.float64)  # no gradient: a first layer
    kernel = torch.randn(125, 2, 3, dtype=torch.float64, requires_grad=True)
    g = torch.randn(kmap.n_out, 3, dtype=torch.float64)
    whole = {}
    for method in ("im2col", "offsets"):
        out = sparse_conv(feats, kernel, kmap, method=method)
        whole[method] = (out, *torch.autograd.grad(out, kernel, g))
    monkeypatch.setattr(sp, "_IM2COL_CHUNK", 64)  # a few rows per gather
    monkeypatch.setattr(sp, "_PAIR_CHUNK", 64)  # one group per offset
    for method in ("im2col", "offsets"):
        out = sparse_conv(feats, kernel, kmap, method=method)
        assert len(out.grad_fn.saved_tensors) == 2  # feats and kernel only
        (gk,) = torch.autograd.grad(out, kernel, g)
        assert torch.allclose(out, whole["offsets"][0], rtol=0, atol=1e-12), method
        assert torch.allclose(gk, whole["offsets"][1], rtol=0, atol=1e-12), method
    assert torch.allclose(whole["im2col"][1], whole["offsets"][1], rtol=0, atol=1e-12)


def test_conv_method_follows_the_occupancy():
    from mbesreg.learned.sparse import conv_method

    full = SparseTensor.from_coords(_grid((12, 12, 12)), torch.ones(12**3, 1)).manager
    assert conv_method(full.kernel_map(1, 1, 3), 16, 16) == "im2col"  # 26 of 27 neighbours
    assert conv_method(full.kernel_map(1, 1, 1), 16, 16) == "offsets"  # a plain product
    # a 2.5-D surface: a few neighbours of 27
    xy = _grid((30, 30))[:, 1:]
    z = (xy[:, :1] // 7 + xy[:, 1:] // 9) % 3
    surf = torch.cat([torch.zeros(len(xy), 1, dtype=torch.int64), xy, z], dim=1)
    kmap = SparseTensor.from_coords(surf, torch.ones(len(surf), 1)).manager.kernel_map(1, 1, 3)
    assert kmap.num_pairs() < 0.4 * kmap.n_out * 27
    assert conv_method(kmap, 16, 16) == "offsets"
    # a 6-D hypercube over sparse correspondences keeps no neighbour matrix
    six = _sparse_set(10, n=300, size=6, dimension=6)
    kmap6 = SparseTensor.from_coords(six, torch.ones(len(six), 1)).manager.kernel_map(1, 1, 3)
    assert not kmap6.has_matrix and conv_method(kmap6, 8, 8) == "offsets"
    with pytest.raises(ValueError, match="no neighbour matrix"):
        sparse_conv(torch.ones(len(six), 8), torch.ones(729, 8, 8), kmap6, method="im2col")
    with pytest.raises(ValueError, match="unknown convolution method"):
        sparse_conv(torch.ones(len(six), 8), torch.ones(729, 8, 8), kmap6, method="dense")


def test_training_steps_are_bit_identical_with_two_threads():
    from mbesreg.learned.fcgf import batched_input, build_fcgf

    xyz = [_sparse_set(s, n=700, size=8)[:, 1:] for s in (11, 12)]
    weights = []
    threads, det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    try:
        torch.set_num_threads(2)
        torch.use_deterministic_algorithms(True)
        for _ in range(2):
            torch.manual_seed(0)
            model = build_fcgf("tiny")
            opt = torch.optim.Adam(model.parameters(), lr=0.01)
            for _ in range(2):
                f = model(batched_input(xyz, "cpu")).feats
                loss = (f[:100] * f[100:200]).sum()
                opt.zero_grad()
                loss.backward()
                opt.step()
            weights.append([p.detach().clone() for p in model.parameters()])
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(det)
    assert all(torch.equal(a, b) for a, b in zip(*weights, strict=True))
