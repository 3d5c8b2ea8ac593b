"""PointNet++ with multi-scale grouping (Qi et al. 2017) in PyTorch, on CPU and CUDA.

Sampling, grouping and interpolation ops work on batched clouds ``xyz: (B, N, 3)`` and return
int64 indices into the point axis. Each fast op has a slow, loop-based ``*_naive`` twin with the
same arguments, for the tests. Index computations run without autograd: gradients flow through
the features, never through the coordinates.

Two paths, one answer. Off the CPU, ball query and three-nearest-neighbour search use the
distances between every query and every point, in chunks of queries holding at most
:data:`MAX_CHUNK_ELEMENTS` distances, never as a whole ``(B, M, N)`` tensor (at the paper's
36,864 points of three views and 6,144 centroids that would be 0.9 GB of float32 per sample,
plus the sort keys). On the CPU (finite points, at least :data:`KDTREE_MIN_DISTANCES`
distances) scipy's KD-tree lists the candidates and only their distances are computed;
farthest point sampling runs as one compiled loop with torch's arithmetic
(:mod:`mv6d.model.cpu_kernels`, numba), else drives torch's kernels from numpy. Each CPU path
returns exactly the indices of the device-independent one (the tests compare them).

Distances are computed coordinate by coordinate (:func:`_square_distance`), the same arithmetic
in every op and twin, so the twins agree exactly except for ties.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from mv6d.model import cpu_kernels
from mv6d.model.config import SetAbstractionConfig

__all__ = [
    "MAX_CHUNK_ELEMENTS",
    "farthest_point_sample",
    "farthest_point_sample_naive",
    "random_point_sample",
    "ball_query",
    "ball_query_multi",
    "ball_query_naive",
    "group_points",
    "three_nn",
    "three_nn_interpolate",
    "three_nn_interpolate_naive",
    "SharedMLP",
    "SetAbstractionMSG",
    "FeaturePropagation",
    "PointNet2MSG",
]

MAX_CHUNK_ELEMENTS = 1 << 24
"""Most query-point distances held at once by :func:`ball_query` and :func:`three_nn` (16 Mi:
64 MiB of float32 distances plus 64 MiB of int32 keys)."""

INTERPOLATION_EPS = 1e-8
"""Added to neighbour distances (metres) before inverting them into interpolation weights."""


def _check_cloud(name: str, xyz: torch.Tensor) -> tuple[int, int]:
    if (
        not isinstance(xyz, torch.Tensor)
        or xyz.ndim != 3
        or xyz.shape[-1] != 3
        or not xyz.is_floating_point()
    ):
        got = tuple(xyz.shape) if isinstance(xyz, torch.Tensor) else type(xyz).__name__
        raise ValueError(f"{name} must be a floating (B, N, 3) tensor, got {got}")
    if xyz.shape[1] == 0:
        raise ValueError(f"{name} must hold at least one point, got shape {tuple(xyz.shape)}")
    return xyz.shape[0], xyz.shape[1]


def _check_pair(xyz: torch.Tensor, new_xyz: torch.Tensor, names: tuple[str, str]) -> tuple[int, int, int]:
    B, N = _check_cloud(names[0], xyz)
    B2, M = _check_cloud(names[1], new_xyz)
    if B2 != B or new_xyz.device != xyz.device or new_xyz.dtype != xyz.dtype:
        raise ValueError(
            f"{names[0]} and {names[1]} must share batch size, dtype and device, got "
            f"{tuple(xyz.shape)} {xyz.dtype} {xyz.device} and "
            f"{tuple(new_xyz.shape)} {new_xyz.dtype} {new_xyz.device}"
        )
    return B, N, M


def _check_npoint(npoint: int, num_points: int) -> None:
    if isinstance(npoint, bool) or not isinstance(npoint, int) or not 1 <= npoint <= num_points:
        raise ValueError(f"npoint must be an int in 1..{num_points} (the number of points), got {npoint!r}")


def _square_distance(queries: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Squared distances ``(B, M, N)`` between ``queries (B, M, 3)`` and ``points (B, N, 3)``."""
    # Contiguous coordinate planes and in-place accumulation: about twice as fast on CPU as
    # broadcasting the strided (..., 3) views.
    q = queries.transpose(1, 2).contiguous()
    p = points.transpose(1, 2).contiguous()
    d2 = torch.sub(q[:, 0, :, None], p[:, 0, None, :]).square_()
    for k in (1, 2):
        diff = torch.sub(q[:, k, :, None], p[:, k, None, :])
        d2.addcmul_(diff, diff)
    return d2


def _chunk_size(batch: int, num_points: int, max_elements: int) -> int:
    return max(1, max_elements // max(1, batch * num_points))


def _start_indices(B: int, N: int, device: torch.device, generator: torch.Generator | None) -> torch.Tensor:
    if generator is None:
        return torch.zeros(B, dtype=torch.int64, device=device)
    return torch.randint(N, (B,), generator=generator, device=generator.device).to(device)


@torch.no_grad()
def farthest_point_sample(
    xyz: torch.Tensor, npoint: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Farthest point sampling: each new point is the one farthest from those already chosen.

    Args:
        xyz: ``(B, N, 3)`` points (any unit).
        npoint: points to choose, ``1 <= npoint <= N``.
        generator: None starts every cloud at point 0 (deterministic); otherwise the first point
            of each cloud is drawn from this generator (it must live on ``xyz``'s device or CPU).

    Returns:
        ``(B, npoint)`` int64 indices in selection order. Ties go to the lowest index; once every
        distinct point is chosen, the remaining picks repeat already chosen points.
    """
    B, N = _check_cloud("xyz", xyz)
    _check_npoint(npoint, N)
    starts = _start_indices(B, N, xyz.device, generator)
    if xyz.device.type == "cpu" and bool(torch.isfinite(xyz).all()):
        if xyz.dtype == torch.float32 and cpu_kernels.available():
            planes = xyz.detach().transpose(1, 2).contiguous().numpy()
            return torch.from_numpy(cpu_kernels.farthest_point_sample_numba(planes, starts.numpy(), npoint))
        return _farthest_point_sample_cpu(xyz, npoint, starts)
    return _farthest_point_sample_torch(xyz, npoint, starts)


def _farthest_point_sample_torch(xyz: torch.Tensor, npoint: int, starts: torch.Tensor) -> torch.Tensor:
    """:func:`farthest_point_sample` from ``starts (B,)`` in torch ops alone (any device).

    One vectorised distance update per pick: O(npoint * N) work, O(N) memory per cloud.
    """
    B, N, _ = xyz.shape
    x, y, z = (xyz[..., k].contiguous() for k in range(3))
    batch = torch.arange(B, device=xyz.device)
    idx = torch.empty(B, npoint, dtype=torch.int64, device=xyz.device)
    min_d2 = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    farthest = starts
    for i in range(npoint):
        idx[:, i] = farthest
        c = xyz[batch, farthest]  # (B, 3)
        # The arithmetic of _square_distance, on one query per cloud.
        d2 = torch.sub(c[:, 0:1], x).square_()
        for k, coord in ((1, y), (2, z)):
            diff = torch.sub(c[:, k : k + 1], coord)
            d2.addcmul_(diff, diff)
        torch.minimum(min_d2, d2, out=min_d2)
        farthest = min_d2.argmax(dim=1)
    return idx


def _farthest_point_sample_cpu(xyz: torch.Tensor, npoint: int, starts: torch.Tensor) -> torch.Tensor:
    """:func:`_farthest_point_sample_torch` on finite CPU points, same indices, ~3x faster.

    The pick loop is bound by the cost of each call, not by the arithmetic on ``N`` floats. So
    the distances stay torch's own kernels (the same roundings: ``_square_distance``'s fused
    multiply-adds, which numpy would not reproduce), written into preallocated buffers, while
    the argmax (first maximum, as torch's) and the bookkeeping run in numpy on the same memory,
    which costs a fraction of torch's calls.
    """
    B, N, _ = xyz.shape
    planes = xyz.detach().transpose(1, 2).contiguous()  # (B, 3, N)
    planes_np = planes.numpy()
    clouds = np.arange(B)
    picks = np.empty((npoint, B), dtype=np.int64)
    centre = torch.empty(B, 3, 1, dtype=xyz.dtype)  # the latest pick of each cloud
    centre_np = centre.numpy()[..., 0]
    diff = torch.empty(B, 3, N, dtype=xyz.dtype)
    dx, dy, dz = diff.unbind(1)
    d2 = torch.empty(B, N, dtype=xyz.dtype)
    min_d2 = torch.full((B, N), float("inf"), dtype=xyz.dtype)
    min_d2_np = min_d2.numpy()
    farthest = starts.numpy().copy()
    for i in range(npoint):
        picks[i] = farthest
        centre_np[...] = planes_np[clouds, :, farthest]
        torch.sub(centre, planes, out=diff)
        torch.mul(dx, dx, out=d2)
        d2.addcmul_(dy, dy)
        d2.addcmul_(dz, dz)
        torch.minimum(min_d2, d2, out=min_d2)
        farthest = min_d2_np.argmax(axis=1)
    return torch.from_numpy(np.ascontiguousarray(picks.T))


@torch.no_grad()
def farthest_point_sample_naive(
    xyz: torch.Tensor, npoint: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Same Args/Returns as :func:`farthest_point_sample`; recomputes every distance each pick."""
    B, N = _check_cloud("xyz", xyz)
    _check_npoint(npoint, N)
    starts = _start_indices(B, N, xyz.device, generator)
    out = torch.empty(B, npoint, dtype=torch.int64, device=xyz.device)
    for b in range(B):
        chosen = [int(starts[b])]
        while len(chosen) < npoint:
            d2 = _square_distance(xyz[b : b + 1, chosen], xyz[b : b + 1])[0]  # (len(chosen), N)
            chosen.append(int(d2.min(dim=0).values.argmax()))
        out[b] = torch.tensor(chosen, dtype=torch.int64, device=xyz.device)
    return out


@torch.no_grad()
def random_point_sample(
    xyz: torch.Tensor, npoint: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Uniform random sampling without replacement, the cheap alternative to FPS.

    Args:
        xyz: ``(B, N, 3)`` points (only the shape and device are used).
        npoint: points to choose, ``1 <= npoint <= N``.
        generator: random source (on ``xyz``'s device); None uses torch's global generator.

    Returns:
        ``(B, npoint)`` int64 distinct indices per cloud, in random order.
    """
    B, N = _check_cloud("xyz", xyz)
    _check_npoint(npoint, N)
    keys = torch.rand(B, N, generator=generator, device=xyz.device)
    return keys.topk(npoint, dim=1, sorted=False).indices


def _check_radius_nsample(radius: float, nsample: int) -> None:
    if not (isinstance(radius, (int, float)) and radius > 0):
        raise ValueError(f"radius must be a number > 0, got {radius!r}")
    if isinstance(nsample, bool) or not isinstance(nsample, int) or nsample < 1:
        raise ValueError(f"nsample must be an int >= 1, got {nsample!r}")


@torch.no_grad()
def ball_query_multi(
    radii: Sequence[float],
    nsamples: Sequence[int],
    xyz: torch.Tensor,
    new_xyz: torch.Tensor,
    max_elements: int = MAX_CHUNK_ELEMENTS,
) -> list[torch.Tensor]:
    """:func:`ball_query` at several scales, sharing one neighbour search.

    On the CPU the candidates come from a KD-tree (:func:`_ball_query_multi_kdtree`); on other
    devices, for small problems or for non-finite coordinates, from chunked dense distances
    (:func:`_ball_query_multi_dense`, at most ``max_elements`` distances at once). Both return
    the same indices.

    Returns:
        one ``(B, M, nsamples[s])`` int64 tensor per scale ``s``.
    """
    if len(radii) != len(nsamples) or not radii:
        raise ValueError(
            f"radii and nsamples must be non-empty and of one length, got {len(radii)} and {len(nsamples)}"
        )
    for r, k in zip(radii, nsamples):
        _check_radius_nsample(r, k)
    _check_pair(xyz, new_xyz, ("xyz", "new_xyz"))
    if _use_kdtree(xyz, new_xyz):
        return _ball_query_multi_kdtree(radii, nsamples, xyz, new_xyz, max_elements)
    return _ball_query_multi_dense(radii, nsamples, xyz, new_xyz, max_elements)


KDTREE_MIN_DISTANCES = 1 << 18
"""Below this many query-point distances (``B M N``) the dense ops beat building KD-trees."""


def _use_kdtree(points: torch.Tensor, queries: torch.Tensor) -> bool:
    """Whether the CPU's KD-tree ops serve this pair: finite CPU points, a large enough problem."""
    return (
        points.device.type == "cpu"
        and points.shape[0] * points.shape[1] * queries.shape[1] >= KDTREE_MIN_DISTANCES
        and bool(torch.isfinite(points).all())
        and bool(torch.isfinite(queries).all())
    )


_SEARCH_MARGIN = 1e-4
"""Relative widening of the KD-tree's search radius: its float64 distances must find every
point that the float32 test ``d2 < r * r`` accepts (rounding errors are ~1e-7 relative)."""


def _pair_square_distance(queries: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Squared distances ``(P,)`` of paired rows of ``queries, points (P, 3)``.

    The operations of :func:`_square_distance` element by element (subtraction, square, fused
    multiply-adds), so each pair gets the bits the dense ``(B, M, N)`` computation gives it.
    """
    diff = queries - points
    d2 = diff[:, 0].square()
    d2.addcmul_(diff[:, 1], diff[:, 1])
    d2.addcmul_(diff[:, 2], diff[:, 2])
    return d2


def _nearest_point(
    queries: torch.Tensor, points: torch.Tensor, max_elements: int = MAX_CHUNK_ELEMENTS
) -> torch.Tensor:
    """Index ``(Q,)`` of the nearest of ``points (N, 3)`` to each of ``queries (Q, 3)`` by the
    dense squared distances (lowest index on ties), in chunks of ``max_elements``."""
    chunk = _chunk_size(1, points.shape[0], max_elements)
    return torch.cat(
        [
            _square_distance(queries[None, start : start + chunk], points[None])[0].argmin(dim=-1)
            for start in range(0, queries.shape[0], chunk)
        ]
    )


def _ball_query_multi_kdtree(
    radii: Sequence[float],
    nsamples: Sequence[int],
    xyz: torch.Tensor,
    new_xyz: torch.Tensor,
    max_elements: int = MAX_CHUNK_ELEMENTS,
) -> list[torch.Tensor]:
    """:func:`ball_query_multi` on the CPU without ``(M, N)`` masks.

    A KD-tree lists the candidate pairs within the largest radius (slightly widened); their
    squared distances are then recomputed with the dense op's float arithmetic
    (:func:`_pair_square_distance`) and tested ``d2 < r * r`` as there. The first ``nsample``
    hits of each query in index order are kept, padded by the first hit; an empty ball gets the
    nearest point from the dense distances of its query (lowest index on ties). Queries go in
    chunks of ``max_elements / (8 N)``: a ball holding every point then costs about the dense
    op's memory (a listed pair takes ~8 times a dense distance).
    """
    B, N = xyz.shape[:2]
    M = new_xyz.shape[1]
    search = max(radii) * (1.0 + _SEARCH_MARGIN)
    chunk = _chunk_size(1, 8 * N, max_elements)
    outs = [np.empty((B, M, k), dtype=np.int64) for k in nsamples]
    # Index bookkeeping in numpy: single-threaded, so it does not wait on busy OpenMP threads.
    for b in range(B):
        points = xyz[b].detach()
        tree = cKDTree(points.double().numpy())
        for start in range(0, M, chunk):
            queries = new_xyz[b, start : start + chunk].detach()
            Q = queries.shape[0]
            pairs = cKDTree(queries.double().numpy()).sparse_distance_matrix(tree, search, output_type="ndarray")
            # Sorting by (query, point) puts each query's hits in index order.
            key = np.sort(pairs["i"].astype(np.int64) * N + pairs["j"])
            qi, pj = key // N, key % N
            d2 = _pair_square_distance(queries[torch.from_numpy(qi)], points[torch.from_numpy(pj)])
            for r, k, out in zip(radii, nsamples, outs):
                inside = (d2 < r * r).numpy()
                q_in, p_in = qi[inside], pj[inside]
                counts = np.bincount(q_in, minlength=Q)
                starts = np.cumsum(counts) - counts
                rank = np.arange(q_in.size) - starts[q_in]
                found = counts > 0
                first = np.zeros(Q, dtype=np.int64)
                first[found] = p_in[starts[found]]
                if not found.all():
                    empty = np.flatnonzero(~found)
                    first[empty] = _nearest_point(queries[torch.from_numpy(empty)], points, max_elements).numpy()
                idx = out[b, start : start + Q]
                idx[...] = first[:, None]
                keep = rank < k
                idx[q_in[keep], rank[keep]] = p_in[keep]
    return [torch.from_numpy(out) for out in outs]


@torch.no_grad()
def _ball_query_multi_dense(
    radii: Sequence[float],
    nsamples: Sequence[int],
    xyz: torch.Tensor,
    new_xyz: torch.Tensor,
    max_elements: int = MAX_CHUNK_ELEMENTS,
) -> list[torch.Tensor]:
    """:func:`ball_query_multi` from chunks of dense ``(B, chunk, N)`` distances (any device)."""
    B, N, M = _check_pair(xyz, new_xyz, ("xyz", "new_xyz"))
    # int32 keys halve the memory of the sort keys; N sentinel-marks "outside the ball".
    positions = torch.arange(N, dtype=torch.int32, device=xyz.device)
    outs: list[list[torch.Tensor]] = [[] for _ in radii]
    chunk = _chunk_size(B, N, max_elements)
    for start in range(0, M, chunk):
        d2 = _square_distance(new_xyz[:, start : start + chunk], xyz)
        nearest = None
        for r, k, out in zip(radii, nsamples, outs):
            keys = torch.where(d2 < r * r, positions, N)
            first = keys.topk(min(k, N), dim=-1, largest=False, sorted=True).values
            if k > N:
                first = torch.cat([first, first.new_full((*first.shape[:2], k - N), N)], dim=-1)
            first = torch.where(first == N, first[..., :1], first)  # pad with the first found
            if bool((first[..., 0] == N).any()):  # some ball is empty: use the nearest point
                if nearest is None:
                    nearest = d2.argmin(dim=-1, keepdim=True).to(torch.int32)
                first = torch.where(first == N, nearest, first)
            out.append(first)
    return [torch.cat(chunks, dim=1).long() for chunks in outs]


def ball_query(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    """Neighbours of each query within a ball, with PointNet++ semantics.

    Args:
        radius: ball radius, units of ``xyz``; a point is inside if its distance is ``< radius``.
        nsample: neighbours returned per query.
        xyz: ``(B, N, 3)`` points.
        new_xyz: ``(B, M, 3)`` queries (ball centres).

    Returns:
        ``(B, M, nsample)`` int64 indices into ``xyz``: the FIRST ``nsample`` points inside the
        ball in index order; if fewer are inside, padded by repeating the first one found; if
        none is inside, every entry is the index of the nearest point (lowest index on ties),
        so a group is never empty (the original CUDA op returns index 0 there).
    """
    return ball_query_multi((radius,), (nsample,), xyz, new_xyz)[0]


@torch.no_grad()
def ball_query_naive(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    """Same Args/Returns as :func:`ball_query`; one query and one point at a time."""
    _check_radius_nsample(radius, nsample)
    B, N, M = _check_pair(xyz, new_xyz, ("xyz", "new_xyz"))
    # The threshold in the points' dtype, as the fast op compares.
    r2 = torch.tensor(radius * radius, dtype=xyz.dtype).item()
    out = torch.empty(B, M, nsample, dtype=torch.int64)
    for b in range(B):
        for m in range(M):
            d2 = _square_distance(new_xyz[b : b + 1, m : m + 1], xyz[b : b + 1])[0, 0].tolist()
            inside: list[int] = []
            for j in range(N):
                if d2[j] < r2:
                    inside.append(j)
                    if len(inside) == nsample:
                        break
            if not inside:
                inside = [min(range(N), key=lambda j: d2[j])]
            out[b, m] = torch.tensor(inside + [inside[0]] * (nsample - len(inside)))
    return out.to(xyz.device)


def group_points(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather the features of grouped points.

    Args:
        features: ``(B, C, N)`` per-point features.
        idx: ``(B, M, K)`` int64 indices into the point axis (e.g. :func:`ball_query`).

    Returns:
        ``(B, C, M, K)`` features; differentiable with respect to ``features``.
    """
    if features.ndim != 3 or idx.ndim != 3 or idx.shape[0] != features.shape[0]:
        raise ValueError(
            f"features must be (B, C, N) and idx (B, M, K) with one B, "
            f"got {tuple(features.shape)} and {tuple(idx.shape)}"
        )
    B, C, _ = features.shape
    _, M, K = idx.shape
    flat = idx.reshape(B, 1, M * K).expand(B, C, M * K)
    return features.gather(2, flat).view(B, C, M, K)


@torch.no_grad()
def three_nn(
    unknown: torch.Tensor, known: torch.Tensor, max_elements: int = MAX_CHUNK_ELEMENTS
) -> tuple[torch.Tensor, torch.Tensor]:
    """The three nearest known points of every unknown point.

    On the CPU the candidates come from a KD-tree (:func:`_three_nn_kdtree`); on other devices,
    for small problems or for non-finite coordinates, from chunks of dense distances
    (:func:`_three_nn_dense`, ``max_elements`` at once). Both return the same distances and
    indices.

    Args:
        unknown: ``(B, n, 3)`` points to interpolate at.
        known: ``(B, m, 3)`` points carrying features; with ``m < 3`` all ``m`` are returned.

    Returns:
        ``dist (B, n, k)`` Euclidean distances (ascending) and ``idx (B, n, k)`` int64 indices into
        ``known``, ``k = min(3, m)``.
    """
    _check_pair(known, unknown, ("known", "unknown"))
    if _use_kdtree(known, unknown):
        return _three_nn_kdtree(unknown, known, max_elements)
    return _three_nn_dense(unknown, known, max_elements)


def _three_nn_dense(
    unknown: torch.Tensor, known: torch.Tensor, max_elements: int = MAX_CHUNK_ELEMENTS
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`three_nn` from chunks of dense ``(B, chunk, m)`` distances (any device)."""
    B, m, n = _check_pair(known, unknown, ("known", "unknown"))
    k = min(3, m)
    dists, idxs = [], []
    chunk = _chunk_size(B, m, max_elements)
    for start in range(0, n, chunk):
        d2 = _square_distance(unknown[:, start : start + chunk], known)
        d2k, ik = d2.topk(k, dim=-1, largest=False, sorted=True)
        dists.append(d2k.sqrt())
        idxs.append(ik)
    return torch.cat(dists, dim=1), torch.cat(idxs, dim=1)


_THREE_NN_CANDIDATES = 8
"""Nearest known points the KD-tree lists per unknown point for :func:`_three_nn_kdtree`."""


def _three_nn_kdtree(
    unknown: torch.Tensor, known: torch.Tensor, max_elements: int = MAX_CHUNK_ELEMENTS
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`three_nn` on the CPU without ``(n, m)`` distances.

    A KD-tree lists the nearest known points (float64 distances); their squared distances are
    recomputed with the dense op's float arithmetic (:func:`_pair_square_distance`) and sorted.
    Where that cannot reproduce the dense op's ``topk`` exactly, the row is computed densely:
    when the four smallest recomputed values are not all distinct (``topk``'s order among ties
    is its own), or when a point outside the list could be among them (the list's farthest
    float64 distance is not clearly beyond the fourth value; rounding is ~1e-7 relative).
    """
    B, m, _ = known.shape
    n = unknown.shape[1]
    k = min(3, m)
    width = min(_THREE_NN_CANDIDATES, m)
    dist = torch.empty(B, n, k, dtype=unknown.dtype)
    idx = torch.empty(B, n, k, dtype=torch.int64)
    for b in range(B):
        tree = cKDTree(known[b].detach().double().numpy())
        far, cand = tree.query(unknown[b].detach().double().numpy(), k=width)
        far, cand = far.reshape(n, width), cand.reshape(n, width)
        cand_t = torch.from_numpy(cand)
        d2 = _pair_square_distance(
            unknown[b, :, None].expand(n, width, 3).reshape(-1, 3), known[b, cand_t.reshape(-1)]
        ).view(n, width)
        d2_sorted, order = d2.sort(dim=1, stable=True)
        d2_np = d2_sorted.numpy()
        top = min(k + 1, width)
        unsure = (d2_np[:, 1:top] == d2_np[:, : top - 1]).any(axis=1)
        if width < m:  # known points beyond the list exist
            unsure |= d2_np[:, top - 1] >= far[:, -1] ** 2 * (1.0 - 1e-5)
        dist[b] = d2_sorted[:, :k].sqrt()
        idx[b] = cand_t.gather(1, order[:, :k])
        if unsure.any():
            rows = torch.from_numpy(np.flatnonzero(unsure))
            d_rows, i_rows = _three_nn_dense(unknown[b : b + 1, rows], known[b : b + 1], max_elements)
            dist[b, rows], idx[b, rows] = d_rows[0], i_rows[0]
    return dist, idx


def _interpolation_weights(dist: torch.Tensor) -> torch.Tensor:
    w = 1.0 / (dist + INTERPOLATION_EPS)
    return w / w.sum(dim=-1, keepdim=True)


def _check_interpolation(unknown: torch.Tensor, known: torch.Tensor, known_features: torch.Tensor) -> None:
    B, m, _ = _check_pair(known, unknown, ("known_xyz", "unknown_xyz"))
    if known_features.ndim != 3 or known_features.shape[0] != B or known_features.shape[2] != m:
        raise ValueError(
            f"known_features must be (B, C, m) = ({B}, C, {m}), got {tuple(known_features.shape)}"
        )


def three_nn_interpolate(
    unknown_xyz: torch.Tensor, known_xyz: torch.Tensor, known_features: torch.Tensor
) -> torch.Tensor:
    """Inverse-distance interpolation from the three nearest known points (PointNet++ FP).

    Weights are ``w_i = 1 / (d_i + 1e-8)`` normalised to sum to one, ``d_i`` the Euclidean
    distances from :func:`three_nn`.

    Args:
        unknown_xyz: ``(B, n, 3)`` points to interpolate at.
        known_xyz: ``(B, m, 3)`` points carrying the features.
        known_features: ``(B, C, m)`` features of ``known_xyz``.

    Returns:
        ``(B, C, n)`` interpolated features; differentiable with respect to ``known_features``.
    """
    _check_interpolation(unknown_xyz, known_xyz, known_features)
    dist, idx = three_nn(unknown_xyz, known_xyz)
    weights = _interpolation_weights(dist).to(known_features.dtype)  # (B, n, k)
    neighbours = group_points(known_features, idx)  # (B, C, n, k)
    return (neighbours * weights[:, None]).sum(dim=-1)


@torch.no_grad()
def three_nn_interpolate_naive(
    unknown_xyz: torch.Tensor, known_xyz: torch.Tensor, known_features: torch.Tensor
) -> torch.Tensor:
    """Same Args/Returns as :func:`three_nn_interpolate`; one unknown point at a time, by sorting."""
    _check_interpolation(unknown_xyz, known_xyz, known_features)
    B, n, _ = unknown_xyz.shape
    m = known_xyz.shape[1]
    out = known_features.new_empty(B, known_features.shape[1], n)
    for b in range(B):
        for i in range(n):
            d2 = _square_distance(unknown_xyz[b : b + 1, i : i + 1], known_xyz[b : b + 1])[0, 0]
            order = torch.argsort(d2, stable=True)[: min(3, m)]
            w = _interpolation_weights(d2[order].sqrt())
            out[b, :, i] = (known_features[b][:, order] * w).sum(dim=-1)
    return out


class SharedMLP(nn.Sequential):
    """Point-wise MLP: 1x1 convolutions, each followed by batch norm and ReLU.

    ``dims=2`` works on grouped ``(B, C, M, K)`` tensors, ``dims=1`` on ``(B, C, N)``.
    """

    def __init__(self, in_channels: int, widths: Sequence[int], dims: int = 1) -> None:
        conv, norm = (nn.Conv1d, nn.BatchNorm1d) if dims == 1 else (nn.Conv2d, nn.BatchNorm2d)
        layers: list[nn.Module] = []
        for width in widths:
            layers += [conv(in_channels, width, 1, bias=False), norm(width), nn.ReLU(inplace=True)]
            in_channels = width
        super().__init__(*layers)
        self.out_channels = in_channels


def _num_centroids(num_points: int, fraction: float) -> int:
    return max(1, min(num_points, round(num_points * fraction)))


class SetAbstractionMSG(nn.Module):
    """Set abstraction with multi-scale grouping: sample centroids, group balls, PointNet each.

    Each scale groups ``nsample`` neighbours per centroid (:func:`ball_query`), takes their
    coordinates relative to the centroid (metres, or divided by the radius with
    ``normalize_xyz``) concatenated with their
    features, applies a shared MLP and max-pools over the group.
    """

    def __init__(
        self, in_channels: int, cfg: SetAbstractionConfig, sampling: str = "fps", normalize_xyz: bool = False
    ) -> None:
        """
        Args:
            in_channels: feature channels per input point (0 for none; xyz is always added).
            cfg: centroid fraction, radii, group sizes and MLP widths.
            sampling: ``"fps"`` or ``"random"``.
            normalize_xyz: divide the centroid-relative coordinates by the ball radius.
        """
        super().__init__()
        if sampling not in ("fps", "random"):
            raise ValueError(f"sampling must be 'fps' or 'random', got {sampling!r}")
        self.cfg = cfg
        self.sampling = sampling
        self.normalize_xyz = bool(normalize_xyz)
        self.in_channels = in_channels
        self.mlps = nn.ModuleList(SharedMLP(in_channels + 3, widths, dims=2) for widths in cfg.mlps)
        self.out_channels = cfg.out_channels

    def num_centroids(self, num_points: int) -> int:
        """Centroids kept from ``num_points`` input points."""
        return _num_centroids(num_points, self.cfg.npoint_fraction)

    def forward(
        self, xyz: torch.Tensor, features: torch.Tensor | None, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """
        Args:
            xyz: ``(B, N, 3)`` points, metres.
            features: ``(B, in_channels, N)`` or None when ``in_channels == 0``.
            generator: random source for ``sampling="random"`` (None: the global one); FPS
                always starts at point 0.

        Returns:
            ``new_xyz (B, M, 3)`` centroids and their features ``(B, out_channels, M)``.
        """
        B, N = _check_cloud("xyz", xyz)
        expected = (B, self.in_channels, N)
        if (features is None) != (self.in_channels == 0) or (
            features is not None and tuple(features.shape) != expected
        ):
            got = None if features is None else tuple(features.shape)
            raise ValueError(f"features must be {expected if self.in_channels else None}, got {got}")
        M = self.num_centroids(N)
        if self.sampling == "fps":
            centroid_idx = farthest_point_sample(xyz, M)
        else:
            centroid_idx = random_point_sample(xyz, M, generator)
        new_xyz = xyz.gather(1, centroid_idx[..., None].expand(B, M, 3))
        groups = ball_query_multi(self.cfg.radii_m, self.cfg.nsamples, xyz, new_xyz)
        xyz_t = xyz.transpose(1, 2)
        centre = new_xyz.transpose(1, 2)[..., None]  # (B, 3, M, 1)
        pooled = []
        for idx, mlp, radius in zip(groups, self.mlps, self.cfg.radii_m):
            grouped = group_points(xyz_t, idx) - centre  # (B, 3, M, K)
            if self.normalize_xyz:
                grouped = grouped / radius
            if features is not None:
                grouped = torch.cat([grouped, group_points(features, idx)], dim=1)
            pooled.append(mlp(grouped).amax(dim=-1))
        return new_xyz, torch.cat(pooled, dim=1)


class FeaturePropagation(nn.Module):
    """Feature propagation: interpolate coarse features onto finer points, concat skip, MLP."""

    def __init__(self, known_channels: int, skip_channels: int, widths: Sequence[int]) -> None:
        """
        Args:
            known_channels: channels of the coarse (known) features.
            skip_channels: channels of the fine points' own features (0 for none).
            widths: shared-MLP widths.
        """
        super().__init__()
        self.skip_channels = skip_channels
        self.mlp = SharedMLP(known_channels + skip_channels, widths, dims=1)
        self.out_channels = self.mlp.out_channels

    def forward(
        self,
        unknown_xyz: torch.Tensor,
        known_xyz: torch.Tensor,
        unknown_features: torch.Tensor | None,
        known_features: torch.Tensor,
    ) -> torch.Tensor:
        """
        Args:
            unknown_xyz: ``(B, n, 3)`` fine points; known_xyz: ``(B, m, 3)`` coarse points.
            unknown_features: ``(B, skip_channels, n)`` or None; known_features: ``(B, C, m)``.

        Returns:
            ``(B, out_channels, n)`` features of the fine points.
        """
        x = three_nn_interpolate(unknown_xyz, known_xyz, known_features)
        if unknown_features is not None:
            x = torch.cat([x, unknown_features], dim=1)
        return self.mlp(x)


class PointNet2MSG(nn.Module):
    """PointNet++ encoder-decoder: set abstraction down to a few centroids, then feature
    propagation back up to every input point.

    The geometry enters only as coordinates relative to each centroid, so the features are
    invariant to translating the whole cloud (up to rounding).
    """

    def __init__(
        self,
        in_channels: int,
        sa_levels: Sequence[SetAbstractionConfig],
        fp_mlps: Sequence[Sequence[int]],
        sampling: str = "fps",
        normalize_xyz: bool = False,
    ) -> None:
        """
        Args:
            in_channels: per-point input feature channels (6 for RGB + normal).
            sa_levels: set-abstraction levels, fine to coarse.
            fp_mlps: ``fp_mlps[i]`` brings features back to level ``i`` (0: the input points).
            sampling: centroid sampling, ``"fps"`` or ``"random"``.
            normalize_xyz: divide grouped offsets by the ball radius (``SetAbstractionMSG``).
        """
        super().__init__()
        if len(fp_mlps) != len(sa_levels) or not sa_levels:
            raise ValueError(
                f"fp_mlps must have one entry per SA level ({len(sa_levels)}), got {len(fp_mlps)}"
            )
        self.sampling = sampling
        self.sa = nn.ModuleList()
        level_channels = [in_channels]
        for cfg in sa_levels:
            self.sa.append(SetAbstractionMSG(level_channels[-1], cfg, sampling, normalize_xyz))
            level_channels.append(cfg.out_channels)
        known = level_channels[-1]
        fp_modules = []
        for i in reversed(range(len(sa_levels))):
            fp_modules.append(FeaturePropagation(known, level_channels[i], fp_mlps[i]))
            known = fp_mlps[i][-1]
        self.fp = nn.ModuleList(reversed(fp_modules))  # self.fp[i] brings features to level i
        self.in_channels = in_channels
        self.out_channels = known

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """
        Args:
            xyz: ``(B, N, 3)`` points, metres.
            features: ``(B, in_channels, N)`` per-point features.

        Returns:
            ``(B, out_channels, N)`` per-point features.
        """
        B, N = _check_cloud("xyz", xyz)
        if features.shape != (B, self.in_channels, N):
            raise ValueError(
                f"features must be (B, C, N) = {(B, self.in_channels, N)}, got {tuple(features.shape)}"
            )
        generator = None
        if self.sampling == "random" and not self.training:
            # Evaluation draws the same centroids for the same input.
            generator = torch.Generator(device=xyz.device).manual_seed(0)
        levels_xyz, levels_feat = [xyz], [features]
        for sa in self.sa:
            new_xyz, new_feat = sa(levels_xyz[-1], levels_feat[-1], generator)
            levels_xyz.append(new_xyz)
            levels_feat.append(new_feat)
        x = levels_feat[-1]
        for i in reversed(range(len(self.sa))):
            x = self.fp[i](levels_xyz[i], levels_xyz[i + 1], levels_feat[i], x)
        return x
