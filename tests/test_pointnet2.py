"""PointNet++ ops against their naive twins and scipy's KD-tree; SA/FP layers and the encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from mv6d.model import cpu_kernels
from mv6d.model.config import SetAbstractionConfig
from mv6d.model.pointnet2 import (
    FeaturePropagation,
    PointNet2MSG,
    SetAbstractionMSG,
    ball_query,
    ball_query_multi,
    ball_query_naive,
    farthest_point_sample,
    farthest_point_sample_naive,
    group_points,
    random_point_sample,
    three_nn,
    three_nn_interpolate,
    three_nn_interpolate_naive,
)
from mv6d.model.pointnet2 import (
    _ball_query_multi_dense,
    _ball_query_multi_kdtree,
    _farthest_point_sample_cpu,
    _farthest_point_sample_torch,
    _three_nn_dense,
    _three_nn_kdtree,
)



def _cloud(B: int, N: int, seed: int = 0, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, 3, generator=g, dtype=torch.float64).to(dtype)


# --- farthest point sampling ---------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("B,N,npoint", [(1, 1, 1), (2, 50, 50), (3, 300, 40)])
def test_fps_matches_naive_twin(B: int, N: int, npoint: int, dtype: torch.dtype) -> None:
    xyz = _cloud(B, N, seed=N, dtype=dtype)
    fast = farthest_point_sample(xyz, npoint)
    naive = farthest_point_sample_naive(xyz, npoint)
    assert fast.dtype == torch.int64 and fast.shape == (B, npoint)
    assert torch.equal(fast, naive)
    assert (fast[:, 0] == 0).all()
    # Distinct points are never chosen twice while unchosen ones remain.
    assert all(len(set(row.tolist())) == npoint for row in fast)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    "B,N,npoint,scale,grid",
    [(1, 6144, 1536, 0.6, 0), (2, 3072, 768, 0.6, 0), (3, 500, 500, 1.0, 30), (2, 300, 300, 50.0, 4), (1, 7, 5, 1e-3, 0)],
)
def test_cpu_fps_equals_the_torch_loop(B: int, N: int, npoint: int, scale: float, grid: int, dtype) -> None:
    """The CPU path gives the torch loop's (the CUDA path's) indices: network-sized clouds, and
    clouds on a coarse grid (duplicates and exactly equal distances: every tie rule counts)."""
    xyz = _cloud(B, N, seed=N + grid, dtype=torch.float64) * scale
    if grid:
        xyz = torch.round(xyz * grid / scale) * (scale / grid)
    xyz = xyz.to(dtype)
    starts = torch.randint(N, (B,), generator=torch.Generator().manual_seed(N))
    cpu = _farthest_point_sample_cpu(xyz, npoint, starts)
    assert cpu.dtype == torch.int64 and cpu.shape == (B, npoint)
    assert torch.equal(cpu, _farthest_point_sample_torch(xyz, npoint, starts))
    assert torch.equal(cpu[:, 0], starts)


@pytest.mark.parametrize(
    "B,N,npoint,scale,grid",
    [(1, 6144, 1536, 0.6, 0), (2, 3072, 768, 0.6, 0), (3, 500, 500, 1.0, 30), (2, 300, 300, 50.0, 4), (1, 7, 5, 1e-3, 0),
     (1, 1, 1, 1.0, 0), (2, 4099, 1025, 0.6, 0)],
)  # fmt: skip
def test_compiled_fps_equals_the_torch_loop(B: int, N: int, npoint: int, scale: float, grid: int) -> None:
    """The numba loop (the CPU default for float32) picks the torch loop's points, ties and
    duplicates included, on sizes that are and are not multiples of the vector width."""
    pytest.importorskip("numba")
    if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512"):
        assert cpu_kernels.available(), "numba's fused multiply-adds should match torch's kernels here"
    if not cpu_kernels.available():
        pytest.skip(f"torch's CPU kernels ({torch.backends.cpu.get_cpu_capability()}) round otherwise: the torch loop runs")
    xyz = _cloud(B, N, seed=N + grid + 1, dtype=torch.float64) * scale
    if grid:
        xyz = torch.round(xyz * grid / scale) * (scale / grid)
    xyz = xyz.float()
    starts = torch.randint(N, (B,), generator=torch.Generator().manual_seed(N))
    planes = xyz.transpose(1, 2).contiguous().numpy()
    got = torch.from_numpy(cpu_kernels.farthest_point_sample_numba(planes, starts.numpy(), npoint))
    assert torch.equal(got, _farthest_point_sample_torch(xyz, npoint, starts))
    # farthest_point_sample takes this path for finite float32 CPU clouds (first point 0).
    zeros = torch.zeros(B, dtype=torch.int64)
    assert torch.equal(farthest_point_sample(xyz, npoint), _farthest_point_sample_torch(xyz, npoint, zeros))


def test_fps_with_non_finite_points_uses_the_torch_loop() -> None:
    xyz = _cloud(2, 40, seed=9)
    xyz[1, 3] = float("inf")
    starts = torch.zeros(2, dtype=torch.int64)
    assert torch.equal(farthest_point_sample(xyz, 10), _farthest_point_sample_torch(xyz, 10, starts))


def test_fps_with_generator_matches_naive_and_is_reproducible() -> None:
    xyz = _cloud(4, 120, seed=1)
    a = farthest_point_sample(xyz, 30, torch.Generator().manual_seed(7))
    b = farthest_point_sample(xyz, 30, torch.Generator().manual_seed(7))
    naive = farthest_point_sample_naive(xyz, 30, torch.Generator().manual_seed(7))
    assert torch.equal(a, b) and torch.equal(a, naive)
    assert (a[:, 0] != 0).any()  # random starts


def test_fps_second_pick_is_the_farthest_point_and_covers_well() -> None:
    """Closed form: pick 2 is the point farthest from point 0; FPS covers better than random."""
    xyz = _cloud(2, 400, seed=2, dtype=torch.float64)
    idx = farthest_point_sample(xyz, 32)
    expected = ((xyz - xyz[:, :1]) ** 2).sum(-1).argmax(dim=1)
    assert torch.equal(idx[:, 1], expected)

    def covering_radius(sel: torch.Tensor) -> torch.Tensor:
        chosen = torch.gather(xyz, 1, sel[..., None].expand(-1, -1, 3))
        return torch.cdist(xyz, chosen).min(dim=2).values.max(dim=1).values

    rand = random_point_sample(xyz, 32, torch.Generator().manual_seed(0))
    assert (covering_radius(idx) < covering_radius(rand)).all()


def test_fps_repeats_points_only_after_all_distinct_ones() -> None:
    xyz = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]]).repeat(1, 2, 1)  # 3 distinct, each twice
    idx = farthest_point_sample(xyz, 5)
    assert sorted(xyz[0, idx[0, :3]].tolist()) == sorted(xyz[0, :3].tolist())
    assert torch.equal(idx, farthest_point_sample_naive(xyz, 5))


@pytest.mark.parametrize("fn", [farthest_point_sample, farthest_point_sample_naive, random_point_sample])
def test_sampling_errors(fn) -> None:
    xyz = _cloud(1, 10)
    with pytest.raises(ValueError, match="npoint must be an int in 1..10"):
        fn(xyz, 11)
    with pytest.raises(ValueError, match="npoint must be an int"):
        fn(xyz, 0)
    with pytest.raises(ValueError, match=r"xyz must be a floating \(B, N, 3\)"):
        fn(xyz[..., :2], 3)
    with pytest.raises(ValueError, match="at least one point"):
        fn(xyz[:, :0], 1)


def test_random_point_sample_distinct_and_seeded() -> None:
    xyz = _cloud(3, 100)
    a = random_point_sample(xyz, 60, torch.Generator().manual_seed(1))
    b = random_point_sample(xyz, 60, torch.Generator().manual_seed(1))
    assert a.shape == (3, 60) and a.dtype == torch.int64 and torch.equal(a, b)
    assert all(len(set(row.tolist())) == 60 and 0 <= row.min() and row.max() < 100 for row in a)


# --- ball query ----------------------------------------------------------------------------


def _ball_query_kdtree(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> np.ndarray:
    """Reference with scipy: all neighbours, first nsample in index order, padding rules."""
    out = np.empty((*new_xyz.shape[:2], nsample), dtype=np.int64)
    for b in range(xyz.shape[0]):
        pts = xyz[b].double().numpy()
        tree = cKDTree(pts)
        for m, q in enumerate(new_xyz[b].double().numpy()):
            inside = sorted(
                j for j in tree.query_ball_point(q, radius) if np.sum((pts[j] - q) ** 2) < radius**2
            )
            if not inside:
                inside = [int(tree.query(q)[1])]
            inside = inside[:nsample]
            out[b, m] = inside + [inside[0]] * (nsample - len(inside))
    return out


@pytest.mark.parametrize("radius,nsample", [(0.05, 4), (0.15, 16), (0.4, 32), (2.0, 8)])
def test_ball_query_matches_naive_and_kdtree(radius: float, nsample: int) -> None:
    xyz = _cloud(2, 300, seed=3)
    new_xyz = torch.cat([xyz[:, :30] + 0.01, torch.full((2, 2, 3), 5.0)], dim=1)  # 2 far queries: empty balls
    fast = ball_query(radius, nsample, xyz, new_xyz)
    assert fast.shape == (2, 32, nsample) and fast.dtype == torch.int64
    assert torch.equal(fast, ball_query_naive(radius, nsample, xyz, new_xyz))
    np.testing.assert_array_equal(fast.numpy(), _ball_query_kdtree(radius, nsample, xyz, new_xyz))


def test_ball_query_empty_ball_gives_nearest_point() -> None:
    xyz = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [3, 0, 0]]])
    idx = ball_query(0.1, 3, xyz, torch.tensor([[[2.8, 0, 0], [0.05, 0, 0]]]))
    assert idx.tolist() == [[[2, 2, 2], [0, 0, 0]]]


def test_ball_query_chunked_and_multi_scale_equal_single_calls() -> None:
    xyz = _cloud(3, 200, seed=4)
    new_xyz = xyz[:, ::4]
    radii, nsamples = (0.1, 0.2, 0.3), (8, 16, 300)  # nsample > N pads
    # The dense op (other devices) in chunks of 1 query; the CPU's KD-tree op in one piece.
    chunked = _ball_query_multi_dense(radii, nsamples, xyz, new_xyz, max_elements=1000)
    whole = ball_query_multi(radii, nsamples, xyz, new_xyz)
    for r, k, a, b in zip(radii, nsamples, chunked, whole):
        assert torch.equal(a, b)
        assert torch.equal(a, ball_query(r, k, xyz, new_xyz))
    assert torch.equal(chunked[2], ball_query_naive(0.3, 300, xyz, new_xyz))


def _grid_cloud(B: int, side: int, spacing: float, seed: int, dtype: torch.dtype) -> torch.Tensor:
    """Grid points (many exactly one radius apart: boundary ties), duplicated and shuffled."""
    g = torch.Generator().manual_seed(seed)
    axis = torch.arange(side, dtype=torch.float64) * spacing
    grid = torch.cartesian_prod(axis, axis, axis)
    grid = torch.cat([grid, grid[: grid.shape[0] // 3]])  # duplicates
    return torch.stack([grid[torch.randperm(grid.shape[0], generator=g)] for _ in range(B)]).to(dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    "radii,nsamples",
    [((0.1, 0.2), (8, 32)), ((0.1000001, 0.3), (4, 64)), ((0.05,), (3,)), ((0.25, 0.6), (500, 1000))],
)
def test_kdtree_ball_query_equals_dense_op(radii, nsamples, dtype: torch.dtype) -> None:
    """The CPU's KD-tree op returns the dense op's indices bit for bit: order, padding, empty
    balls (queries far away, radius below the grid spacing) and radii on the grid's distances."""
    xyz = _grid_cloud(2, 7, 0.1, seed=11, dtype=dtype)
    g = torch.Generator().manual_seed(12)
    new_xyz = torch.cat(
        [
            xyz[:, :40],  # centres on points: neighbours exactly 0.1, 0.2 ... away
            xyz[:, 40:80] + (torch.rand(2, 40, 3, generator=g, dtype=torch.float64) * 0.02).to(dtype),
            torch.full((2, 3, 3), 4.0, dtype=dtype),  # empty balls
        ],
        dim=1,
    )
    dense = _ball_query_multi_dense(radii, nsamples, xyz, new_xyz)
    kdtree = _ball_query_multi_kdtree(radii, nsamples, xyz, new_xyz)
    chunked = _ball_query_multi_kdtree(radii, nsamples, xyz, new_xyz, max_elements=8 * 457 * 7)  # 7 queries
    for a, b, c in zip(dense, kdtree, chunked):
        assert a.dtype == b.dtype == c.dtype == torch.int64
        assert torch.equal(a, b) and torch.equal(a, c)
    for a, r, k in zip(kdtree, radii, nsamples):
        assert torch.equal(a[:, :45], ball_query_naive(r, k, xyz, new_xyz[:, :45]))


def test_kdtree_ball_query_equals_dense_op_on_a_network_sized_cloud() -> None:
    """3 views x 2,048 points and 1,536 centroids, the sizes of the first level at inference."""
    xyz = _cloud(1, 6144, seed=13) * 0.6
    new_xyz = xyz[:, torch.randperm(6144, generator=torch.Generator().manual_seed(14))[:1536]]
    dense = _ball_query_multi_dense((0.03, 0.06), (8, 16), xyz, new_xyz)
    for a, b in zip(dense, ball_query_multi((0.03, 0.06), (8, 16), xyz, new_xyz)):
        assert torch.equal(a, b)


def test_ball_query_with_non_finite_points_uses_the_dense_op() -> None:
    xyz = _cloud(1, 50, seed=15)
    xyz[0, 7] = float("nan")
    new_xyz = xyz[:, :10]
    assert torch.equal(ball_query(0.3, 8, xyz, new_xyz), _ball_query_multi_dense((0.3,), (8,), xyz, new_xyz)[0])


def test_ball_query_errors() -> None:
    xyz = _cloud(2, 20)
    with pytest.raises(ValueError, match="radius must be a number > 0"):
        ball_query(0.0, 4, xyz, xyz)
    with pytest.raises(ValueError, match="nsample must be an int >= 1"):
        ball_query(0.1, 0, xyz, xyz)
    with pytest.raises(ValueError, match="must share batch size"):
        ball_query(0.1, 4, xyz, xyz[:1])
    with pytest.raises(ValueError, match="must share batch size, dtype"):
        ball_query_naive(0.1, 4, xyz, xyz.double())
    with pytest.raises(ValueError, match="radii and nsamples must be non-empty and of one length"):
        ball_query_multi((0.1, 0.2), (4,), xyz, xyz)


# --- grouping and interpolation ------------------------------------------------------------


def test_group_points_indexes_and_backpropagates() -> None:
    g = torch.Generator().manual_seed(5)
    features = torch.randn(2, 4, 10, generator=g, dtype=torch.float64, requires_grad=True)
    idx = torch.randint(0, 10, (2, 3, 5), generator=g)
    out = group_points(features, idx)
    assert out.shape == (2, 4, 3, 5)
    for b in range(2):
        for m in range(3):
            for k in range(5):
                assert torch.equal(out[b, :, m, k], features[b, :, idx[b, m, k]])
    assert torch.autograd.gradcheck(lambda f: group_points(f, idx), (features,))
    with pytest.raises(ValueError, match=r"features must be \(B, C, N\) and idx \(B, M, K\)"):
        group_points(features, idx[0])


def test_three_nn_matches_kdtree() -> None:
    known, unknown = _cloud(2, 50, seed=6), _cloud(2, 80, seed=7)
    dist, idx = three_nn(unknown, known)
    chunked = three_nn(unknown, known, max_elements=60)
    assert torch.equal(idx, chunked[1]) and torch.equal(dist, chunked[0])
    for b in range(2):
        ref_d, ref_i = cKDTree(known[b].double().numpy()).query(unknown[b].double().numpy(), k=3)
        np.testing.assert_array_equal(idx[b].numpy(), ref_i)
        np.testing.assert_allclose(dist[b].numpy(), ref_d, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    "B,n,m,grid", [(1, 6144, 1536, 0), (2, 1536, 384, 0), (2, 500, 300, 10), (1, 400, 100, 4), (2, 60, 5, 0), (1, 30, 2, 0)]
)
def test_kdtree_three_nn_equals_dense_op(B: int, n: int, m: int, grid: int, dtype: torch.dtype) -> None:
    """The CPU's KD-tree op returns the dense op's distances and indices bit for bit, also on
    grids where many distances are exactly equal (those rows go to the dense op)."""
    known = _cloud(B, m, seed=m, dtype=torch.float64) * 0.6
    unknown = _cloud(B, n, seed=n + 1, dtype=torch.float64) * 0.6
    if grid:
        known, unknown = (torch.round(c * grid / 0.6) * (0.6 / grid) for c in (known, unknown))
    known, unknown = known.to(dtype), unknown.to(dtype)
    d_dense, i_dense = _three_nn_dense(unknown, known)
    d_tree, i_tree = _three_nn_kdtree(unknown, known)
    assert torch.equal(i_dense, i_tree) and torch.equal(d_dense, d_tree)
    assert torch.equal(three_nn(unknown, known)[1], i_dense)


@pytest.mark.parametrize("m", [1, 2, 3, 40])
def test_three_nn_interpolate_matches_naive(m: int) -> None:
    known, unknown = _cloud(2, m, seed=8), _cloud(2, 60, seed=9)
    feats = torch.randn(2, 5, m, generator=torch.Generator().manual_seed(0))
    fast = three_nn_interpolate(unknown, known, feats)
    assert fast.shape == (2, 5, 60)
    torch.testing.assert_close(fast, three_nn_interpolate_naive(unknown, known, feats), rtol=1e-5, atol=1e-6)


def test_three_nn_interpolate_closed_forms_and_gradient() -> None:
    known = _cloud(1, 20, seed=10, dtype=torch.float64)
    feats = torch.randn(1, 3, 20, dtype=torch.float64, requires_grad=True)
    # At a known point, its own feature; a constant field stays constant.
    at_known = three_nn_interpolate(known, known, feats)
    torch.testing.assert_close(at_known, feats, rtol=1e-6, atol=1e-6)
    ones = three_nn_interpolate(
        _cloud(1, 30, seed=11, dtype=torch.float64), known, torch.ones(1, 2, 20, dtype=torch.float64)
    )
    torch.testing.assert_close(ones, torch.ones_like(ones))
    query = _cloud(1, 15, seed=12, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda f: three_nn_interpolate(query, known, f), (feats,))
    with pytest.raises(ValueError, match=r"known_features must be \(B, C, m\) = \(1, C, 20\)"):
        three_nn_interpolate(query, known, feats[..., :5])


# --- layers and the encoder ----------------------------------------------------------------


def test_set_abstraction_shapes_and_centroids() -> None:
    cfg = SetAbstractionConfig(0.25, (0.1, 0.3), (4, 8), ((8, 16), (8, 8, 12)))
    sa = SetAbstractionMSG(6, cfg, "fps")
    xyz = _cloud(2, 100)
    new_xyz, feats = sa(xyz, torch.randn(2, 6, 100))
    assert new_xyz.shape == (2, 25, 3) and feats.shape == (2, 28, 25) and sa.out_channels == 28
    torch.testing.assert_close(
        new_xyz, torch.gather(xyz, 1, farthest_point_sample(xyz, 25)[..., None].expand(-1, -1, 3))
    )
    assert sa.num_centroids(3) == 1 and sa.num_centroids(1000) == 250
    with pytest.raises(ValueError, match=r"features must be \(2, 6, 100\)"):
        sa(xyz, torch.randn(2, 5, 100))
    with pytest.raises(ValueError, match="sampling must be 'fps' or 'random'"):
        SetAbstractionMSG(6, cfg, "grid")


def test_normalized_set_abstraction_is_scale_invariant() -> None:
    """With offsets divided by the radius, a cloud scaled by s with radii scaled by s gives the
    same features (same balls, same normalised offsets); without it the features change."""
    torch.manual_seed(0)
    cfg = SetAbstractionConfig(0.25, (0.1, 0.3), (4, 8), ((8, 16), (8, 12)))
    scaled_cfg = SetAbstractionConfig(0.25, (0.25, 0.75), (4, 8), ((8, 16), (8, 12)))
    xyz, feats = _cloud(2, 100), torch.randn(2, 6, 100)
    for normalize in (True, False):
        sa = SetAbstractionMSG(6, cfg, "fps", normalize_xyz=normalize).eval()
        sa_scaled = SetAbstractionMSG(6, scaled_cfg, "fps", normalize_xyz=normalize).eval()
        sa_scaled.load_state_dict(sa.state_dict())
        with torch.no_grad():
            _, a = sa(xyz, feats)
            _, b = sa_scaled(xyz * 2.5, feats)
        if normalize:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
        else:
            assert (a - b).abs().max() > 1e-3


def test_feature_propagation_shape() -> None:
    fp = FeaturePropagation(16, 6, (12, 10))
    out = fp(_cloud(2, 40), _cloud(2, 10, seed=1), torch.randn(2, 6, 40), torch.randn(2, 16, 10))
    assert out.shape == (2, 10, 40) and fp.out_channels == 10


def _tiny_encoder(sampling: str = "fps") -> PointNet2MSG:
    levels = (
        SetAbstractionConfig(0.25, (0.1, 0.2), (8, 16), ((8, 16), (8, 16))),
        SetAbstractionConfig(0.25, (0.4,), (8,), ((16, 32),)),
    )
    return PointNet2MSG(6, levels, ((16,), (24,)), sampling)


@pytest.mark.parametrize("sampling", ["fps", "random"])
def test_pointnet2_any_point_count_and_deterministic_eval(sampling: str) -> None:
    torch.manual_seed(0)
    net = _tiny_encoder(sampling)
    for N in (5, 64, 257):
        out = net(_cloud(2, N), torch.randn(2, 6, N))
        assert out.shape == (2, 16, N)
    net.eval()
    xyz, feats = _cloud(1, 100), torch.randn(1, 6, 100)
    with torch.no_grad():
        assert torch.equal(net(xyz, feats), net(xyz, feats))
    with pytest.raises(ValueError, match=r"features must be \(B, C, N\) = \(1, 6, 100\)"):
        net(xyz, feats[:, :3])


def test_pointnet2_translation_invariant() -> None:
    """Only relative coordinates enter the network: shifting the cloud changes nothing (float64)."""
    torch.manual_seed(0)
    net = _tiny_encoder().double().eval()
    xyz = _cloud(2, 120, dtype=torch.float64)
    feats = torch.randn(2, 6, 120, dtype=torch.float64)
    with torch.no_grad():
        a = net(xyz, feats)
        b = net(xyz + torch.tensor([0.3, -1.2, 2.5], dtype=torch.float64), feats)
    torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)
