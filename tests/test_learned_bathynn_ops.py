"""BathyNN's point operators against brute-force references (plain loops, float64)."""

import numpy as np
import pytest
import torch

from mbesreg.learned.bathynn.network import PointConv
from mbesreg.learned.bathynn.ops import (
    farthest_point_sampling,
    fps_count,
    gather_points,
    global_max_pool,
    knn,
    knn_interpolate,
    radius_neighbours,
    squared_distances,
)

# every test of this module on one torch thread (conftest.one_torch_thread)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _clouds(B=3, N=300, seed=0, scale=(20.0, 15.0, 2.0)):
    g = torch.Generator().manual_seed(seed)
    return torch.rand((B, N, 3), generator=g, dtype=torch.float32) * torch.tensor(scale)


def _fps_reference(p: np.ndarray, n: int, start: int) -> list[int]:
    p = p.astype(np.float32)
    out = [start]
    dist = ((p - p[start]) ** 2).sum(1)
    for _ in range(n - 1):
        j = int(np.argmax(dist))
        out.append(j)
        dist = np.minimum(dist, ((p - p[j]) ** 2).sum(1))
    return out


def test_fps_count_is_torch_clusters_ceil():
    assert fps_count(7000, 0.2) == 1400
    assert fps_count(1400, 0.25) == 350
    assert fps_count(5110, 512 / 5110) == 512
    assert fps_count(10, 0.25) == 3


def test_fps_matches_brute_force_deterministic_start():
    pos = _clouds()
    idx = farthest_point_sampling(pos, 40, random_start=False)
    assert idx.shape == (3, 40)
    for b in range(3):
        assert idx[b].tolist() == _fps_reference(pos[b].numpy(), 40, 0)
        assert len(set(idx[b].tolist())) == 40


def test_fps_random_start_is_seeded_and_matches_brute_force():
    pos = _clouds(seed=1)
    a = farthest_point_sampling(
        pos, 25, random_start=True, generator=torch.Generator().manual_seed(7)
    )
    b = farthest_point_sampling(
        pos, 25, random_start=True, generator=torch.Generator().manual_seed(7)
    )
    assert torch.equal(a, b)
    starts = torch.randint(0, 300, (3,), generator=torch.Generator().manual_seed(7))
    assert a[:, 0].tolist() == starts.tolist()
    for k in range(3):
        assert a[k].tolist() == _fps_reference(pos[k].numpy(), 25, int(starts[k]))


def test_fps_rejects_more_samples_than_points():
    with pytest.raises(ValueError, match="sampling of 11 from 10 points"):
        farthest_point_sampling(torch.zeros(1, 10, 3), 11)


def test_squared_distances_exact():
    q, p = _clouds(2, 50, 2), _clouds(2, 70, 3)
    ref = ((q.double()[:, :, None] - p.double()[:, None]) ** 2).sum(-1)
    assert torch.allclose(squared_distances(q, p).double(), ref, rtol=1e-6, atol=1e-4)


@pytest.mark.parametrize("scale", [(20.0, 15.0, 2.0), (8.0, 30.0, 2.0)], ids=["long-x", "long-y"])
@pytest.mark.parametrize("order", ["index", "nearest"])
def test_radius_neighbours_match_brute_force(order, scale):
    # the search windows along the axis of largest extent: x in one case, y in the other
    pts, qry = _clouds(2, 400, 4, scale), _clouds(2, 60, 5, scale)
    r, cap = 3.0, 12
    idx, valid = radius_neighbours(pts, qry, r, cap, order=order)
    assert idx.shape == valid.shape == (2, 60, 12)
    d2 = squared_distances(qry, pts).numpy()
    n_capped = 0
    for b in range(2):
        for m in range(60):
            inside = np.nonzero(d2[b, m] <= r * r)[0]
            if order == "nearest":
                inside = inside[np.argsort(d2[b, m, inside], kind="stable")]
            want = inside[:cap].tolist()
            got = idx[b, m][valid[b, m]].tolist()
            assert got == want
            assert not valid[b, m, len(want) :].any()
            n_capped += len(inside) > cap
    assert n_capped > 10  # the cap was exercised


def test_radius_neighbours_without_any_neighbour():
    pts = torch.zeros(1, 5, 3)
    idx, valid = radius_neighbours(pts, torch.full((1, 2, 3), 100.0), 1.0, 8)
    assert idx.shape == (1, 2, 5) and not valid.any()


def test_knn_and_interpolation_match_brute_force():
    pts, qry = _clouds(2, 200, 6), _clouds(2, 90, 7)
    x = torch.randn(2, 200, 5, generator=torch.Generator().manual_seed(0))
    idx, d2 = knn(pts, qry, 3)
    D = squared_distances(qry, pts)
    for b in range(2):
        for m in range(90):
            order = np.argsort(D[b, m].numpy(), kind="stable")[:3]
            assert set(idx[b, m].tolist()) == set(order.tolist())
            assert torch.all(d2[b, m][1:] >= d2[b, m][:-1])
    y = knn_interpolate(x, pts, qry, k=3)
    ref = torch.zeros(2, 90, 5, dtype=torch.float64)
    for b in range(2):
        for m in range(90):
            j = idx[b, m]
            w = 1.0 / torch.clamp(D[b, m, j].double(), min=1e-16)
            ref[b, m] = (x[b, j].double() * w[:, None]).sum(0) / w.sum()
    assert torch.allclose(y.double(), ref, atol=1e-5)
    # a query on a source point copies its feature; k larger than N is clamped
    y0 = knn_interpolate(x, pts, pts[:, :4], k=3)
    assert torch.allclose(y0, x[:, :4], atol=1e-5)
    assert knn(pts[:, :2], qry, 3)[0].shape == (2, 90, 2)


def test_global_max_pool_and_gather():
    x = torch.randn(3, 11, 4)
    assert torch.equal(global_max_pool(x), torch.stack([x[b].max(0).values for b in range(3)]))
    idx = torch.tensor([[0, 5], [10, 10], [3, 1]])
    g = gather_points(x, idx)
    assert torch.equal(g[1, 0], x[1, 10]) and torch.equal(g[2, 1], x[2, 1])


def test_point_conv_is_max_of_mlp_over_real_edges():
    torch.manual_seed(0)
    conv = PointConv([4 + 3, 8, 6])
    pts, qry = _clouds(2, 150, 8), _clouds(2, 20, 9)
    x = torch.randn(2, 150, 4)
    idx, valid = radius_neighbours(pts, qry, 4.0, 10)
    qry = qry.clone()
    # eval mode: the message MLP per edge, max per query, 0 without neighbours
    conv.eval()
    out = conv(x, pts, qry, idx, valid)
    for b in range(2):
        for m in range(20):
            j = idx[b, m][valid[b, m]]
            if len(j) == 0:
                assert torch.all(out[b, m] == 0)
                continue
            msg = torch.cat([x[b, j], pts[b, j] - qry[b, m]], dim=1)
            assert torch.allclose(out[b, m], conv.mlp(msg).max(0).values, atol=1e-5)
    # training mode: BN statistics over the real edges only (padding excluded)
    conv.train()
    conv.mlp.norms[0].reset_running_stats()
    conv.mlp.norms[0].momentum = 1.0
    conv(x, pts, qry, idx, valid)
    edges = torch.cat([gather_points(x, idx), gather_points(pts, idx) - qry[:, :, None]], -1)
    h = conv.mlp.lins[0](edges[valid])
    assert torch.allclose(conv.mlp.norms[0].running_mean, h.mean(0), atol=1e-5)


def _swath(N=7000, seed=0, duplicates=0):
    """A swath-like cloud (85 m x 230 m, 30 m of relief), centred; ``duplicates`` points
    repeated (exact distance ties)."""
    g = torch.Generator().manual_seed(seed)
    p = torch.rand((1, N, 3), generator=g) * torch.tensor([85.0, 230.0, 30.0])
    if duplicates:
        p[0, -duplicates:] = p[0, :duplicates]
    return p - p.mean(dim=1, keepdim=True)


def test_cpu_searches_equal_the_torch_ones_bit_for_bit():
    from mbesreg.learned.bathynn.ops import _fps_torch, _knn_numpy, _knn_torch, _radius_torch

    pos = _swath(duplicates=40)
    i1 = farthest_point_sampling(pos, 1400, random_start=False)
    assert torch.equal(i1, _fps_torch(pos, 1400, torch.zeros(1, dtype=torch.long)))
    i1 = farthest_point_sampling(pos, 1400, random_start=True,
                                 generator=torch.Generator().manual_seed(5))  # fmt: skip
    start = i1[:, 0]
    assert torch.equal(i1, _fps_torch(pos, 1400, start))
    q1 = gather_points(pos, i1)
    # queries beyond the cloud (no neighbours), on it, and the cloud itself
    far = torch.tensor([[[500.0, 0.0, 0.0], [0.0, -400.0, 0.0], [42.6, 115.1, 0.0]]])
    queries = torch.cat([q1, far, pos[:, :500]], dim=1)
    for r, cap in ((10.0, 64), (15.0, 128), (25.0, 64), (2.0, 3)):
        idx, valid = radius_neighbours(pos, queries, r, cap)
        want_idx, want_valid = _radius_torch(pos, queries, r, min(cap, pos.shape[1]), "index")
        assert torch.equal(idx, want_idx) and torch.equal(valid, want_valid), r
        assert valid.any()
    for k in (1, 3):
        idx, d2 = knn(q1, pos, k)
        want_idx, want_d2 = _knn_torch(q1, pos, k)
        assert torch.equal(idx, want_idx) and torch.equal(d2, want_d2), k
    # duplicated points: ties that the k-d tree's candidates cannot order, searched again
    assert _knn_numpy(pos[0].numpy(), pos[0, -50:].numpy(), 3)[2].sum() == 40
    idx, d2 = knn(pos, pos[:, -50:], 3)
    want_idx, want_d2 = _knn_torch(pos, pos[:, -50:], 3)
    assert torch.equal(idx, want_idx) and torch.equal(d2, want_d2)


def test_eval_point_conv_blocks_equal_one_block():
    torch.manual_seed(1)
    conv = PointConv([32 + 3, 32, 32]).eval()
    pos = _swath(N=2000, seed=2)
    x = torch.randn(1, 2000, 32)
    idx, valid = radius_neighbours(pos, pos, 15.0, 128)
    with torch.no_grad():
        default = conv(x, pos, pos, idx, valid)
        lin0 = conv.mlp.lins[0]
        per_point = x @ lin0.weight[:, :32].T + pos @ lin0.weight[:, 32:].T
        per_query = pos @ lin0.weight[:, 32:].T - lin0.bias
        one = conv._eval_max(per_point, per_query, idx, valid, chunk=2000)
    assert torch.equal(default, one)
