"""Tests of mv6d.pose.meanshift against scikit-learn, the naive twin, closed forms and itself."""

from __future__ import annotations


import numpy as np
import pytest
import torch
from sklearn.cluster import MeanShift

import itertools
import math

from mv6d.pose.meanshift import _size_buckets, mean_shift, mean_shift_naive

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])



def _clusters(
    rng: np.random.Generator,
    centres: np.ndarray,
    sizes: list[int],
    sigma: float,
    num_outliers: int = 0,
    outlier_half_width: float = 0.3,
) -> np.ndarray:
    """Isotropic Gaussian clusters (sigma, metres) plus uniform outliers in a cube, shuffled."""
    parts = [c + rng.normal(0.0, sigma, (n, 3)) for c, n in zip(centres, sizes, strict=True)]
    parts.append(
        centres[0] + rng.uniform(-outlier_half_width, outlier_half_width, (num_outliers, 3))
    )
    pts = np.concatenate(parts)
    return pts[rng.permutation(len(pts))]


def _one(votes: np.ndarray, **kwargs) -> tuple[np.ndarray, float, np.ndarray]:
    """Mode (3,), density and inliers (N,) of one set through the batched torch code, float64."""
    res = mean_shift(torch.from_numpy(votes), **kwargs)
    return res.modes[0].numpy(), float(res.density[0]), res.inliers[0].numpy()


def test_agrees_with_sklearn_on_separated_clusters() -> None:
    # sklearn's MeanShift uses a flat kernel (the mean of the points within `bandwidth`), ours a
    # Gaussian one. With a cluster spread sigma = 5 mm and bandwidth 40 mm, the flat ball (radius
    # 8 sigma) around the cluster holds all of that cluster's points and nothing else (the clusters
    # are 0.5 m apart), so sklearn's answer is exactly the cluster's sample mean. The Gaussian
    # weights of those points lie in [exp(-(4 sigma)^2 / (2 h^2)), 1] = [0.88, 1]: nearly uniform,
    # so the Gaussian fixed point is within a small fraction of sigma (far below 1 mm) of the same
    # sample mean. Both must pick the largest cluster and land on the same point to < 1 mm.
    rng = np.random.default_rng(1)
    centres = np.array([[0.0, 0.0, 1.0], [0.5, 0.1, 1.2], [-0.3, 0.5, 0.9]])
    sizes = [300, 200, 100]
    for trial in range(3):
        votes = _clusters(rng, np.roll(centres, trial, axis=0), sizes, sigma=0.005)
        ours, _, _ = _one(votes, bandwidth=0.04)
        theirs = MeanShift(bandwidth=0.04).fit(votes).cluster_centers_[0]
        largest = np.roll(centres, trial, axis=0)[0]
        sample_mean = votes[np.linalg.norm(votes - largest, axis=1) < 0.04].mean(axis=0)
        assert np.linalg.norm(ours - theirs) < 1e-3
        assert np.linalg.norm(theirs - sample_mean) < 1e-9
        assert np.linalg.norm(ours - sample_mean) < 1e-3


# 0.05 prunes here (best densities ~150 > 1 / 0.05): the pruned and the exact paths are compared.
@pytest.mark.parametrize("prune_ratio", [0.0, 0.05])
def test_agrees_with_naive_twin(prune_ratio: float) -> None:
    rng = np.random.default_rng(2)
    for _ in range(4):
        centres = rng.uniform(-0.2, 0.2, (3, 3))
        votes = _clusters(rng, centres, [200, 100, 60], sigma=0.012, num_outliers=100)
        kwargs = dict(
            bandwidth=0.03, tol=1e-8, max_seeds=32, inlier_radius=0.05, prune_ratio=prune_ratio
        )
        res = mean_shift(torch.from_numpy(votes), **kwargs)
        ref = mean_shift_naive(votes, **kwargs)
        np.testing.assert_allclose(res.modes[0].numpy(), ref.mode, atol=1e-7)
        np.testing.assert_allclose(float(res.density[0]), ref.density, rtol=1e-9)
        np.testing.assert_array_equal(res.inliers[0].numpy(), ref.inliers)
        assert res.iterations == ref.iterations
        assert bool(res.converged[0]) == ref.converged and bool(res.valid[0]) == ref.valid


def test_closed_form_symmetric_cluster() -> None:
    # A centre point and six points at +-a along each axis: by symmetry the KDE peaks at the centre
    # (unimodal for a = h / 2), with density 1 + 6 exp(-a^2 / (2 h^2)).
    h, a = 0.04, 0.02
    c = np.array([0.1, -0.2, 0.7])
    votes = np.concatenate([c[None], c + a * np.eye(3), c - a * np.eye(3)])
    mode, density, inliers = _one(votes, bandwidth=h, tol=1e-10)
    np.testing.assert_allclose(mode, c, atol=1e-8)
    np.testing.assert_allclose(density, 1 + 6 * np.exp(-(a**2) / (2 * h**2)), rtol=1e-9)
    assert inliers.all()


@pytest.mark.parametrize("device", DEVICES)
def test_batched_equals_per_set_and_chunking(device: str) -> None:
    rng = np.random.default_rng(3)
    sizes = [500, 37, 260, 1, 400]
    sets = [
        _clusters(
            rng,
            rng.uniform(-0.3, 0.3, (2, 3)),
            [int(0.6 * n), int(0.2 * n)],
            0.01,
            n - int(0.8 * n),
        )
        for n in sizes
    ]
    n_max = max(sizes)
    votes = torch.zeros(len(sets), n_max, 3, dtype=torch.float64)
    mask = torch.zeros(len(sets), n_max, dtype=torch.bool)
    for b, s in enumerate(sets):
        votes[b, : len(s)] = torch.from_numpy(s)
        mask[b, : len(s)] = True
    votes, mask = votes.to(device), mask.to(device)
    kwargs = dict(bandwidth=0.04, max_seeds=64)
    full = mean_shift(votes, mask, **kwargs)
    chunked = mean_shift(
        votes, mask, max_kernel_elements=3000, **kwargs
    )  # forces set and seed chunks
    again = mean_shift(votes, mask, **kwargs)
    torch.testing.assert_close(full.modes, again.modes, rtol=0, atol=0)  # deterministic
    for res in (full, chunked):
        for b, s in enumerate(sets):
            single = mean_shift(torch.from_numpy(s).to(device), **kwargs)
            torch.testing.assert_close(res.modes[b], single.modes[0], rtol=0, atol=1e-9)
            torch.testing.assert_close(res.density[b], single.density[0], rtol=1e-9, atol=0)
            assert torch.equal(res.inliers[b, : len(s)], single.inliers[0])
            assert not res.inliers[b, len(s) :].any()
    assert full.modes.shape == (len(sets), 3) and full.inliers.shape == (len(sets), n_max)
    assert full.valid.all() and full.converged.all()


def test_size_buckets_are_the_cheapest_split() -> None:
    """The dynamic programme's split costs no more than any split into contiguous runs of the
    sorted sets (brute force), and every non-empty set is in exactly one bucket."""
    rng = np.random.default_rng(11)
    for trial in range(30):
        counts = [int(c) for c in rng.integers(0, 900, rng.integers(1, 8))]
        overhead, seeds = float(rng.choice([0.0, 1e4, 1e5, 1e6])), int(rng.choice([16, 256]))
        buckets = _size_buckets(counts, seeds, overhead)
        listed = sorted(i for sets, _ in buckets for i in sets)
        assert listed == [i for i, c in enumerate(counts) if c > 0]
        assert all(width == max(counts[i] for i in sets) for sets, width in buckets)

        def cost(groups):
            return sum(overhead + len(g) * min(seeds, max(g)) * max(g) for g in groups)

        sizes = sorted((c for c in counts if c > 0), reverse=True)
        brute = min(
            (cost([sizes[a:b] for a, b in zip((0, *cuts), (*cuts, len(sizes)))])
             for k in range(len(sizes)) for cuts in itertools.combinations(range(1, len(sizes)), k)),
            default=0.0,
        )  # fmt: skip
        assert cost([[counts[i] for i in sets] for sets, _ in buckets]) <= brute + 1e-6
    assert len(_size_buckets([500, 3, 40], 256, math.inf)) == 1
    assert _size_buckets([0, 0], 256, 0.0) == []


@pytest.mark.parametrize("device", DEVICES)
def test_buckets_do_not_change_the_modes(device: str) -> None:
    """Sets of very different sizes, run as one padded batch, one bucket per set, or the default
    split, give the same modes, densities and inliers (float64)."""
    rng = np.random.default_rng(12)
    sizes = [900, 12, 300, 1, 75, 0, 420]
    n_max = max(sizes)
    votes = torch.zeros(len(sizes), n_max, 3, dtype=torch.float64)
    mask = torch.zeros(len(sizes), n_max, dtype=torch.bool)
    for b, n in enumerate(sizes):
        pts = _clusters(rng, rng.uniform(-0.3, 0.3, (2, 3)), [int(0.6 * n), int(0.2 * n)], 0.01, n - int(0.8 * n))
        slots = torch.from_numpy(np.sort(rng.choice(n_max, n, replace=False)))  # valid votes anywhere
        votes[b, slots], mask[b, slots] = torch.from_numpy(pts), True
    votes, mask = votes.to(device), mask.to(device)
    runs = [mean_shift(votes, mask, bucket_overhead=o) for o in (math.inf, 0.0, 1e5)]
    for res in runs[1:]:
        torch.testing.assert_close(res.modes, runs[0].modes, rtol=0, atol=1e-9, equal_nan=True)
        torch.testing.assert_close(res.density, runs[0].density, rtol=1e-9, atol=0)
        assert torch.equal(res.inliers, runs[0].inliers) and torch.equal(res.valid, runs[0].valid)
        assert torch.equal(res.converged, runs[0].converged)
    assert runs[0].valid.tolist() == [n > 0 for n in sizes]


@pytest.mark.parametrize("device", DEVICES)
def test_masked_votes_are_ignored(device: str) -> None:
    rng = np.random.default_rng(4)
    real = _clusters(rng, np.array([[0.0, 0.1, 0.8], [0.2, 0.0, 0.8]]), [150, 100], 0.01, 50)
    junk = np.full((120, 3), np.nan)
    junk[::2] = [0.0, 0.1, 0.8]  # a dense, exactly placed fake cluster that must not win
    votes = np.concatenate([junk[:60], real, junk[60:]])
    mask = np.zeros(len(votes), dtype=bool)
    mask[60 : 60 + len(real)] = True
    res = mean_shift(torch.from_numpy(votes).to(device), torch.from_numpy(mask).to(device))
    ref = mean_shift(torch.from_numpy(real).to(device))
    torch.testing.assert_close(res.modes, ref.modes, rtol=0, atol=1e-9)
    torch.testing.assert_close(res.density, ref.density, rtol=1e-9, atol=0)
    assert torch.equal(res.inliers[0, 60 : 60 + len(real)], ref.inliers[0])
    assert not res.inliers[0, ~torch.from_numpy(mask).to(device)].any()


def test_empty_sets() -> None:
    rng = np.random.default_rng(5)
    votes = torch.from_numpy(rng.normal(0.0, 0.01, (3, 50, 3)))
    mask = torch.ones(3, 50, dtype=torch.bool)
    mask[1] = False
    res = mean_shift(votes, mask)
    assert res.valid.tolist() == [True, False, True]
    assert torch.isnan(res.modes[1]).all() and torch.isfinite(res.modes[[0, 2]]).all()
    assert not res.inliers[1].any() and res.density[1] == 0 and not res.converged[1]
    # No valid vote anywhere, and no votes at all.
    for v, m in ((votes, torch.zeros(3, 50, dtype=torch.bool)), (torch.zeros(2, 0, 3), None)):
        res = mean_shift(v, m)
        assert not res.valid.any() and torch.isnan(res.modes).all() and res.iterations == 0
        assert res.modes.shape == (v.shape[0], 3) and not res.converged.any()
    assert not mean_shift_naive(np.zeros((0, 3))).valid


def test_outliers_do_not_move_the_mode() -> None:
    rng = np.random.default_rng(6)
    centre = np.array([0.05, -0.1, 0.9])
    cluster = centre + rng.normal(0.0, 0.01, (500, 3))
    outliers = centre + rng.uniform(-0.3, 0.3, (500, 3))
    votes = np.concatenate([cluster, outliers])
    clean, _, _ = _one(cluster)
    noisy, _, inliers = _one(votes)
    assert np.linalg.norm(noisy - clean) < 1e-3
    # Inliers: the cluster points, and about as many outliers as fall in the ball by chance.
    assert inliers[:500].mean() > 0.95
    expected_outliers = 500 * (4 / 3 * np.pi * 0.04**3) / 0.6**3
    assert inliers[500:].sum() <= 3 * expected_outliers + 3
    brute = np.linalg.norm(votes - noisy, axis=1) <= 0.04
    np.testing.assert_array_equal(inliers, brute)


def test_pruning_keeps_the_mode_and_cuts_iterations() -> None:
    rng = np.random.default_rng(7)
    votes = torch.from_numpy(
        np.stack(
            [_clusters(rng, rng.uniform(-0.2, 0.2, (1, 3)), [800], 0.01, 200) for _ in range(4)]
        )
    )
    exact = mean_shift(votes, prune_ratio=0.0, max_seeds=64)
    pruned = mean_shift(votes, max_seeds=64)
    torch.testing.assert_close(pruned.modes, exact.modes, rtol=0, atol=1e-4)
    assert pruned.iterations < exact.iterations


def test_single_set_is_batched_and_max_iter_reports_no_convergence() -> None:
    rng = np.random.default_rng(8)
    votes = torch.from_numpy(rng.normal(0.0, 0.02, (200, 3)))
    res = mean_shift(votes, max_iter=1, tol=1e-12)
    assert res.modes.shape == (1, 3) and res.inliers.shape == (1, 200)
    assert res.iterations == 1 and not res.converged[0]
    ref = mean_shift_naive(votes.numpy(), max_iter=1, tol=1e-12)
    np.testing.assert_allclose(res.modes[0].numpy(), ref.mode, atol=1e-12)
    assert not ref.converged
    # Votes straight from a network (requires_grad) are accepted; the result is detached.
    res_grad = mean_shift(votes.clone().requires_grad_(), max_iter=1, tol=1e-12)
    assert not res_grad.modes.requires_grad
    torch.testing.assert_close(res_grad.modes, res.modes, rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_float32_and_float64(device: str) -> None:
    rng = np.random.default_rng(9)
    sets = np.stack(
        [
            _clusters(rng, rng.uniform(-0.3, 0.3, (1, 3)) + [0, 0, 1.0], [400], 0.01, 100)
            for _ in range(3)
        ]
    )
    res64 = mean_shift(torch.from_numpy(sets).to(device))
    res32 = mean_shift(torch.from_numpy(sets).float().to(device))
    assert res64.modes.dtype == torch.float64 and res32.modes.dtype == torch.float32
    assert res32.density.dtype == torch.float32 and res32.modes.device.type == device
    torch.testing.assert_close(res32.modes.double(), res64.modes, rtol=0, atol=2e-5)
    torch.testing.assert_close(res32.density.double(), res64.density, rtol=1e-4, atol=0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(votes=np.zeros((5, 3))), "votes must be a torch.Tensor"),
        (dict(votes=torch.zeros(5, 3, dtype=torch.int64)), "float32 or float64"),
        (dict(votes=torch.zeros(5, 2)), r"shape \(B, N, 3\) or \(N, 3\)"),
        (dict(votes=torch.zeros(2, 2, 5, 3)), r"shape \(B, N, 3\) or \(N, 3\)"),
        (
            dict(votes=torch.zeros(2, 5, 3), mask=torch.ones(2, 4, dtype=torch.bool)),
            "mask must have shape",
        ),
        (dict(votes=torch.zeros(2, 5, 3), mask=torch.ones(2, 5)), "mask must be a bool"),
        (dict(votes=torch.tensor([[0.0, 0.0, float("nan")]])), "finite wherever mask is True"),
        (dict(votes=torch.zeros(5, 3), bandwidth=0.0), "bandwidth must be"),
        (dict(votes=torch.zeros(5, 3), bandwidth=float("nan")), "bandwidth must be"),
        (dict(votes=torch.zeros(5, 3), tol=-1.0), "tol must be"),
        (dict(votes=torch.zeros(5, 3), inlier_radius=0.0), "inlier_radius must be"),
        (dict(votes=torch.zeros(5, 3), max_iter=0), "max_iter must be"),
        (dict(votes=torch.zeros(5, 3), max_seeds=2.5), "max_seeds must be"),
        (dict(votes=torch.zeros(5, 3), prune_ratio=1.0), "prune_ratio must be"),
        (dict(votes=torch.zeros(5, 3), max_kernel_elements=0), "max_kernel_elements must be"),
        (dict(votes=torch.zeros(5, 3), bucket_overhead=-1.0), "bucket_overhead must be"),
    ],
)
def test_invalid_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        mean_shift(**kwargs)


def test_naive_invalid_arguments() -> None:
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        mean_shift_naive(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        mean_shift_naive(np.array([[0.0, np.inf, 0.0]]))
    with pytest.raises(ValueError, match="bandwidth must be"):
        mean_shift_naive(np.zeros((4, 3)), bandwidth=-0.1)
