"""Batched Gaussian mean shift over vote sets: the densest mode of each set, with its inliers.

At inference every object gets 9 vote sets (8 keypoints + centre), each a cloud of 3-D votes
``point + offset``. The keypoint is the densest mode of its votes under a Gaussian kernel
``k(x, y) = exp(-|x - y|^2 / (2 h^2))`` with bandwidth ``h`` (0.04 m after FFB6D's fix).

:func:`mean_shift` runs all sets and all seeds at once in torch (the same code on CPU and CUDA).
Each seed ``x`` moves to the kernel-weighted mean of its set's valid votes,
``x <- sum_i k(x, v_i) v_i / sum_i k(x, v_i)``, until it moves less than ``tol``. The answer per set
is the seed whose end point has the largest kernel density ``sum_i k(x, v_i)``. Memory is
O(seeds x votes) per chunk of sets, never O(votes^2).

On the CPU the sets run in buckets of similar size (:func:`_size_buckets`): the voting stage's
sets range from a handful of votes to thousands, and one padded batch would give every set the
largest one's votes and seeds (at 2,048 points per view, 4x the kernel weights that the sets hold).

Seeds whose density falls below ``prune_ratio`` times the best density of their set are stopped
early. Along a Gaussian mean-shift path the density only grows (Comaniciu & Meer, TPAMI 2002), so
such a seed can change the answer only by climbing more than ``1 / prune_ratio``-fold to a mode that
no other seed reaches; as seeds are spread evenly over the votes, a mode dense enough to win holds
seeds of its own. Pruning removes the long tail of seeds crawling across sparse outliers (hundreds
of iterations at a density ~1000x below the answer), which otherwise dominates the run time.
``prune_ratio=0`` turns it off.

:func:`mean_shift_naive` is a plain numpy twin for one set, used by the tests.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

# Most kernel weights held at once: 2**22 float32 = 16 MiB. Bigger (sets, seeds, votes) problems are
# evaluated in chunks; on CPU chunks of 2**18 to 2**22 run equally fast, larger ones slower.
DEFAULT_MAX_KERNEL_ELEMENTS = 1 << 22
# One more bucket of sets costs about as much as this many kernel weights per shift iteration on
# a CPU core (a dozen small torch calls, ~0.1 ms, against ~2 ns per weight for the two batch
# products and the exponential); see _size_buckets.
DEFAULT_BUCKET_OVERHEAD = float(1 << 16)


class MeanShiftResult(NamedTuple):
    """Densest mode of each vote set. Always batched: a single ``(N, 3)`` input gives ``B = 1``."""

    modes: torch.Tensor
    """``(B, 3)`` densest mode per set, units and dtype of the votes; NaN where not ``valid``."""
    inliers: torch.Tensor
    """``(B, N)`` bool: valid votes within ``inlier_radius`` of their set's mode."""
    density: torch.Tensor
    """``(B,)`` density at the mode, ``sum_i k(mode, v_i)`` over valid votes; 0 if not valid."""
    valid: torch.Tensor
    """``(B,)`` bool: False where a set had no valid votes."""
    iterations: int
    """Number of shift iterations run (the most any seed needed, at most ``max_iter``)."""
    converged: torch.Tensor
    """``(B,)`` bool: every seed of the set stopped (moved less than ``tol``, or was pruned) within
    ``max_iter`` iterations; False if not ``valid``."""


class NaiveMeanShiftResult(NamedTuple):
    """Result of :func:`mean_shift_naive` for one set (numpy)."""

    mode: np.ndarray
    """``(3,)`` densest mode, NaN if the set is empty."""
    inliers: np.ndarray
    """``(N,)`` bool: votes within ``inlier_radius`` of the mode."""
    density: float
    """Kernel density at the mode, 0 if the set is empty."""
    valid: bool
    """False if the set is empty."""
    iterations: int
    """Number of iterations run."""
    converged: bool
    """Every seed stopped within ``max_iter`` iterations; False if the set is empty."""


def _check_positive(name: str, value: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{name} must be a finite number > 0 (metres), got {value!r}")
    return float(value)


def _check_scalars(
    bandwidth: float,
    max_iter: int,
    tol: float | None,
    max_seeds: int,
    inlier_radius: float | None,
    prune_ratio: float,
) -> tuple[float, float, float]:
    """Validate the scalars; return ``(bandwidth, tol, inlier_radius)`` with defaults filled."""
    bandwidth = _check_positive("bandwidth", bandwidth)
    for name, value in (("max_iter", max_iter), ("max_seeds", max_seeds)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    tol = _check_positive("tol", bandwidth * 1e-3 if tol is None else tol)
    inlier_radius = _check_positive(
        "inlier_radius", bandwidth if inlier_radius is None else inlier_radius
    )
    if (
        isinstance(prune_ratio, bool)
        or not isinstance(prune_ratio, (int, float))
        or not 0 <= prune_ratio < 1
    ):
        raise ValueError(f"prune_ratio must be a number in [0, 1), got {prune_ratio!r}")
    return bandwidth, tol, inlier_radius


def _check_votes(
    votes: torch.Tensor, mask: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate votes and mask; return them batched as ``(B, N, 3)`` and ``(B, N)``."""
    if not isinstance(votes, torch.Tensor):
        raise ValueError(f"votes must be a torch.Tensor, got {type(votes).__name__}")
    if votes.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"votes must be float32 or float64, got {votes.dtype}")
    if votes.ndim not in (2, 3) or votes.shape[-1] != 3:
        raise ValueError(f"votes must have shape (B, N, 3) or (N, 3), got {tuple(votes.shape)}")
    batched_votes = votes if votes.ndim == 3 else votes.unsqueeze(0)
    if mask is None:
        batched_mask = torch.ones(batched_votes.shape[:2], dtype=torch.bool, device=votes.device)
    else:
        if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool:
            raise ValueError(
                f"mask must be a bool torch.Tensor, got {getattr(mask, 'dtype', type(mask))}"
            )
        if mask.shape != votes.shape[:-1]:
            raise ValueError(
                f"mask must have shape {tuple(votes.shape[:-1])} (votes without the last axis), "
                f"got {tuple(mask.shape)}"
            )
        if mask.device != votes.device:
            raise ValueError(f"mask is on {mask.device} but votes are on {votes.device}")
        batched_mask = mask if mask.ndim == 2 else mask.unsqueeze(0)
    # Padded votes may hold anything; only the valid ones must be finite.
    if not torch.isfinite(batched_votes[batched_mask]).all():
        raise ValueError("votes must be finite wherever mask is True, got NaN or inf")
    return batched_votes, batched_mask


def _seed_indices(mask: torch.Tensor, max_seeds: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Deterministic seeds: up to ``max_seeds`` valid votes per set at a fixed stride.

    A set with ``n >= S`` valid votes uses its valid votes number ``floor(j n / S)``, ``j < S``, in
    index order; a smaller set uses all its votes. ``S = min(max_seeds, largest n)``.

    Returns:
        ``(B, S)`` int64 vote indices and ``(B, S)`` bool seed validity.
    """
    counts = mask.sum(dim=1)
    num_seeds = int(min(max_seeds, int(counts.max()) if counts.numel() else 0))
    j = torch.arange(num_seeds, device=mask.device)
    strided = (j[None, :] * counts[:, None]) // max(num_seeds, 1)
    pos = torch.where(counts[:, None] >= num_seeds, strided, j[None, :].expand_as(strided))
    seed_valid = j[None, :] < counts[:, None]
    pos = torch.minimum(pos, (counts[:, None] - 1).clamp_min(0))
    # A stable sort on "is padding" lists each set's valid indices first, in their original order.
    valid_first = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)
    return valid_first.gather(1, pos), seed_valid


class _KernelOperands(NamedTuple):
    """Per-set vote matrices that turn the kernel and the weighted means into two batch matmuls."""

    exponent_rhs: torch.Tensor
    """``(B, 5, N)``: rows ``v``, ``1``, ``-|v|^2 / (2 h^2)``."""
    mean_rhs: torch.Tensor
    """``(B, N, 4)``: ``[v, 1]`` (zero for padded votes), so ``weights @ mean_rhs`` gives the
    weighted sum and the weight sum."""

    def take(self, sets: torch.Tensor | slice) -> _KernelOperands:
        """The operands of the sets ``sets`` (an index tensor or a slice)."""
        return _KernelOperands(self.exponent_rhs[sets], self.mean_rhs[sets])


def _kernel_operands(votes: torch.Tensor, mask: torch.Tensor, bandwidth: float) -> _KernelOperands:
    inv_two_h2 = 1.0 / (2.0 * bandwidth * bandwidth)
    ones = torch.ones_like(votes[..., :1])
    vote_term = -(votes * votes).sum(-1, keepdim=True) * inv_two_h2
    exponent_rhs = torch.cat([votes, ones, vote_term], dim=-1).transpose(1, 2)
    # Zero rows make padded votes add exactly nothing to the weighted sums or the weight sums.
    mean_rhs = torch.cat([votes, ones], dim=-1) * mask[..., None].to(votes.dtype)
    return _KernelOperands(exponent_rhs, mean_rhs)


def _weighted_sums(
    x: torch.Tensor, ops: _KernelOperands, bandwidth: float, workspace: torch.Tensor
) -> torch.Tensor:
    """Kernel-weighted vote sums at query points, in one piece.

    Args:
        x: ``(B, S, 3)`` query points (centred coordinates, metres).
        ops: Operands of the same ``B`` sets.
        workspace: Flat buffer of at least ``B S N`` elements for the kernel weights; reusing it
            saves allocating (and page-faulting) a large tensor per call, which costs more than the
            maths.

    Returns:
        ``(B, S, 4)``: ``sum_i k(x, v_i) v_i`` in the first three columns, ``sum_i k(x, v_i)`` last.
    """
    inv_h2 = 1.0 / (bandwidth * bandwidth)
    # -|x - v|^2 / (2 h^2) = x.v / h^2 - |x|^2 / (2 h^2) - |v|^2 / (2 h^2): one matmul, K = 5.
    lhs = torch.cat(
        [x * inv_h2, -(x * x).sum(-1, keepdim=True) * (0.5 * inv_h2), torch.ones_like(x[..., :1])],
        dim=-1,
    )
    num_sets, num_points, _ = x.shape
    weights = workspace[: num_sets * num_points * ops.mean_rhs.shape[1]].view(
        num_sets, num_points, -1
    )
    torch.bmm(lhs, ops.exponent_rhs, out=weights)
    # Flooring the exponent one above log(smallest normal) keeps exp() out of subnormals, which are
    # ~100x slower on CPUs; it changes no weight above ~3e-38 (float32) or ~6e-308 (float64), and it
    # keeps every weight sum > 0.
    weights.clamp_(min=math.log(torch.finfo(x.dtype).tiny) + 1.0).exp_()
    # The product as (4, N) @ (N, S), transposed back: BLAS runs this shape several times faster
    # than (S, N) @ (N, 4) on the CPU.
    return torch.bmm(ops.mean_rhs.transpose(1, 2), weights.transpose(1, 2)).transpose(1, 2)


def _kernel_sums(
    x: torch.Tensor, ops: _KernelOperands, bandwidth: float, workspace: torch.Tensor
) -> torch.Tensor:
    """:func:`_weighted_sums` in chunks of sets (and of seeds, for huge sets) fitting ``workspace``.

    ``workspace`` must hold at least ``N`` elements (one query point against all votes).
    """
    num_sets, num_points, _ = x.shape
    num_votes = ops.mean_rhs.shape[1]
    seed_step = min(num_points, workspace.numel() // num_votes)
    set_step = max(1, workspace.numel() // (seed_step * num_votes))
    rows = []
    for lo in range(0, num_sets, set_step):
        set_ops = ops.take(slice(lo, lo + set_step))
        pieces = [
            _weighted_sums(x[lo : lo + set_step, j : j + seed_step], set_ops, bandwidth, workspace)
            for j in range(0, num_points, seed_step)
        ]
        rows.append(torch.cat(pieces, dim=1))
    return torch.cat(rows)


def _shift_seeds(
    ops: _KernelOperands,
    seeds: torch.Tensor,
    seed_valid: torch.Tensor,
    bandwidth: float,
    max_iter: int,
    tol: float,
    prune_ratio: float,
    workspace: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Shift every seed until it moves less than ``tol``, is pruned, or ``max_iter`` is reached.

    Args:
        ops: Kernel operands of the ``B`` sets.
        seeds: ``(B, S, 3)`` start points (centred coordinates, metres).
        seed_valid: ``(B, S)`` which seeds exist.

    Returns:
        End points ``(B, S, 3)``, the seeds still moving at ``max_iter`` ``(B, S)``, and the number
        of iterations run.
    """
    x = seeds.clone()
    still_moving = seed_valid.clone()
    # Density at each seed's latest evaluated position; -inf before that and for missing seeds.
    density = torch.full(seed_valid.shape, -torch.inf, dtype=seeds.dtype, device=seeds.device)
    # The "live" sets are those with a moving seed; their state is kept compacted and gathered anew
    # only when a set finishes, so finished sets cost nothing.
    live = torch.arange(seeds.shape[0], device=seeds.device)
    live_ops, live_x, live_moving, live_density = ops, x.clone(), still_moving.clone(), density
    iterations = 0
    while iterations < max_iter:
        set_alive = live_moving.any(dim=1)
        if not bool(set_alive.all()):
            x[live], still_moving[live] = live_x, live_moving
            keep = set_alive.nonzero().squeeze(1)
            live, live_ops = live[keep], live_ops.take(keep)
            live_x, live_moving, live_density = live_x[keep], live_moving[keep], live_density[keep]
            if live.numel() == 0:
                break
        # Within the live sets, sort moving seeds first and work on the first `width` only.
        width = int(live_moving.sum(dim=1).max())
        order = torch.argsort((~live_moving).to(torch.int8), dim=1, stable=True)[:, :width]
        order3 = order[..., None].expand(-1, -1, 3)
        moving = live_moving.gather(1, order)
        old = live_x.gather(1, order3)
        sums = _kernel_sums(old, live_ops, bandwidth, workspace)
        new = torch.where(moving[..., None], sums[..., :3] / sums[..., 3:], old)
        live_x = live_x.scatter(1, order3, new)
        old_density = live_density.gather(1, order)
        live_density = live_density.scatter(
            1, order, torch.where(moving, sums[..., 3], old_density)
        )
        live_moving = live_moving.scatter(1, order, moving & ((new - old).norm(dim=-1) >= tol))
        best = live_density.max(dim=1, keepdim=True).values
        live_moving &= live_density >= prune_ratio * best
        iterations += 1
    x[live], still_moving[live] = live_x, live_moving
    return x, still_moving, iterations


def _size_buckets(
    counts: list[int], max_seeds: int, overhead: float
) -> list[tuple[list[int], int]]:
    """Split the non-empty sets into buckets of similar size, each run as one padded batch.

    A batch costs, per shift iteration, ``sets x seeds x votes`` kernel weights at the width of
    its largest set (seeds ``min(max_seeds, votes)``); every bucket adds ``overhead``. The split
    minimising the sum over buckets of contiguous runs of the sets sorted by size is found by
    dynamic programming (O(B^2), B the number of sets). The voting stage's sets range from a
    handful of votes to thousands: one batch pads them all to the largest.

    Args:
        counts: valid votes per set.
        max_seeds: most seeds per set.
        overhead: cost of one more bucket, in kernel weights (``math.inf``: one bucket).

    Returns:
        ``(set indices, width)`` per bucket, ``width`` the bucket's largest count; empty sets are
        left out.
    """
    order = sorted((i for i, c in enumerate(counts) if c > 0), key=lambda i: -counts[i])
    if not order:
        return []
    if math.isinf(overhead):
        return [(order, counts[order[0]])]
    n = len(order)
    best = [0.0] + [math.inf] * n  # best[j]: cheapest split of the j largest sets
    cut = [0] * (n + 1)
    for j in range(1, n + 1):
        for i in range(j):  # the last bucket holds sets i..j-1, the largest being order[i]
            width = counts[order[i]]
            cost = best[i] + overhead + (j - i) * min(max_seeds, width) * width
            if cost < best[j]:
                best[j], cut[j] = cost, i
    buckets = []
    j = n
    while j > 0:
        i = cut[j]
        buckets.append((order[i:j], counts[order[i]]))
        j = i
    return buckets[::-1]


def _densest_modes(
    votes: torch.Tensor,
    mask: torch.Tensor,
    bandwidth: float,
    max_iter: int,
    tol: float,
    max_seeds: int,
    prune_ratio: float,
    max_kernel_elements: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Seed, shift and pick the densest end point of each of ``B`` non-empty sets.

    Args:
        votes: ``(B, N, 3)`` centred votes; mask: ``(B, N)`` valid votes, at least one per set.

    Returns:
        ``(B, 3)`` modes (centred), ``(B,)`` their densities, ``(B,)`` whether every seed
        stopped, and the iterations run.
    """
    num_sets, num_votes, _ = votes.shape
    seed_idx, seed_valid = _seed_indices(mask, max_seeds)
    num_seeds = seed_idx.shape[1]
    ops = _kernel_operands(votes, mask, bandwidth)
    workspace = torch.empty(
        max(min(int(max_kernel_elements), num_sets * num_seeds * num_votes), num_votes),
        dtype=votes.dtype,
        device=votes.device,
    )
    seeds = votes.gather(1, seed_idx[..., None].expand(-1, -1, 3))
    ends, unconverged, iterations = _shift_seeds(
        ops, seeds, seed_valid, bandwidth, max_iter, tol, float(prune_ratio), workspace
    )
    density = _kernel_sums(ends, ops, bandwidth, workspace)[..., 3]
    density = torch.where(seed_valid, density, -torch.inf)
    best = density.argmax(dim=1)
    mode = ends.gather(1, best[:, None, None].expand(-1, 1, 3)).squeeze(1)
    return mode, density.gather(1, best[:, None]).squeeze(1), ~unconverged.any(dim=1), iterations


@torch.no_grad()
def mean_shift(
    votes: torch.Tensor,
    mask: torch.Tensor | None = None,
    bandwidth: float = 0.04,
    max_iter: int = 300,
    tol: float | None = None,
    max_seeds: int = 256,
    inlier_radius: float | None = None,
    prune_ratio: float = 0.01,
    max_kernel_elements: int = DEFAULT_MAX_KERNEL_ELEMENTS,
    bucket_overhead: float | None = None,
) -> MeanShiftResult:
    """Densest Gaussian-kernel mode of every vote set, all sets and seeds at once.

    Seeds are up to ``max_seeds`` valid votes per set at a fixed stride (deterministic). In each
    iteration every moving seed moves to the kernel-weighted mean of its set's valid votes; it stops
    once it moved less than ``tol``, or once the density at its position is below ``prune_ratio``
    times the largest density any seed of its set has reached (see the module docstring). The run
    ends when no seed moves or after ``max_iter`` iterations. The mode is the seed end point with
    the largest density ``sum_i exp(-|x - v_i|^2 / (2 bandwidth^2))`` over the set's valid votes.

    Args:
        votes: ``(B, N, 3)`` vote sets, or one set ``(N, 3)``, metres; float32 or float64, any
            device.
            Entries where ``mask`` is False are ignored and may hold anything (NaN included).
        mask: ``(B, N)`` (or ``(N,)``) bool, True for real votes; None means all are real.
        bandwidth: Gaussian kernel standard deviation ``h``, metres, > 0.
        max_iter: Most shift iterations.
        tol: A seed stops once it moves less than this, metres; default ``bandwidth * 1e-3``.
        max_seeds: Most seeds per set.
        inlier_radius: Votes within this distance of the mode are inliers, metres; default
            ``bandwidth``.
        prune_ratio: In ``[0, 1)``; 0 turns pruning off (every seed runs until ``tol``). Every
            seed starts on a vote, so its density is at least 1 and no seed of a set whose best
            density is below ``1 / prune_ratio`` is ever pruned.
        max_kernel_elements: Most ``seeds x votes`` kernel weights held at once (memory bound);
            bigger problems are split into chunks of sets and seeds with the same result.
        bucket_overhead: On the CPU, sets are run in buckets of similar size so that a small set
            is not padded to the largest one's votes and seeds (:func:`_size_buckets`): the cost
            of one more bucket, in kernel weights per iteration (None: ``DEFAULT_BUCKET_OVERHEAD``).
            ``math.inf`` runs all sets in one batch (as on other devices, where padding costs
            little and calls much).

    Returns:
        A :class:`MeanShiftResult`, always batched (``B = 1`` for an ``(N, 3)`` input), on the
        votes' device and in their dtype. Runs without autograd: nothing flows back to ``votes``.
    """
    bandwidth, tol, inlier_radius = _check_scalars(
        bandwidth, max_iter, tol, max_seeds, inlier_radius, prune_ratio
    )
    if bucket_overhead is None:
        bucket_overhead = DEFAULT_BUCKET_OVERHEAD
    if isinstance(bucket_overhead, bool) or not isinstance(bucket_overhead, (int, float)) or not bucket_overhead >= 0:
        raise ValueError(f"bucket_overhead must be a number >= 0 (math.inf: one batch), got {bucket_overhead!r}")
    if (
        isinstance(max_kernel_elements, bool)
        or not isinstance(max_kernel_elements, (int, np.integer))
        or max_kernel_elements < 1
    ):
        raise ValueError(f"max_kernel_elements must be an int >= 1, got {max_kernel_elements!r}")
    batched, mask = _check_votes(votes, mask)
    num_sets, num_votes, _ = batched.shape
    counts = mask.sum(dim=1)
    valid = counts > 0

    # Centre each set on the mean of its valid votes: keeps the expanded squared distance precise.
    zero_padded = torch.where(mask[..., None], batched, 0.0)
    origin = zero_padded.sum(dim=1) / counts.clamp_min(1)[:, None].to(batched.dtype)
    centred = torch.where(mask[..., None], batched - origin[:, None, :], 0.0)

    mode_centred = torch.zeros((num_sets, 3), dtype=batched.dtype, device=batched.device)
    best_density = torch.zeros(num_sets, dtype=batched.dtype, device=batched.device)
    converged = torch.zeros_like(valid)
    iterations = 0
    if bool(valid.any()):
        # Valid votes first, in index order: a bucket then holds only its largest set's width.
        valid_first = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)
        overhead = bucket_overhead if batched.device.type == "cpu" else math.inf
        for sets, width in _size_buckets(counts.tolist(), max_seeds, overhead):
            rows = torch.tensor(sets, device=batched.device)
            cols = valid_first[rows, :width]
            votes_b = centred[rows[:, None], cols]
            mask_b = mask[rows[:, None], cols]
            mode_b, density_b, converged_b, iterations_b = _densest_modes(
                votes_b, mask_b, bandwidth, max_iter, tol, max_seeds, prune_ratio, max_kernel_elements
            )
            mode_centred[rows], best_density[rows], converged[rows] = mode_b, density_b, converged_b
            iterations = max(iterations, iterations_b)
    dist = (centred - mode_centred[:, None, :]).norm(dim=-1)
    inliers = mask & (dist <= inlier_radius) & valid[:, None]
    modes = torch.where(valid[:, None], mode_centred + origin, torch.nan)
    best_density = torch.where(valid, best_density, 0.0)
    return MeanShiftResult(modes, inliers, best_density, valid, iterations, converged)


def mean_shift_naive(
    votes: np.ndarray,
    bandwidth: float = 0.04,
    max_iter: int = 300,
    tol: float | None = None,
    max_seeds: int = 256,
    inlier_radius: float | None = None,
    prune_ratio: float = 0.01,
) -> NaiveMeanShiftResult:
    """Reference twin of :func:`mean_shift` for one set, with plain loops over iterations and seeds.

    Same seeds, stopping and pruning rules and mode choice as :func:`mean_shift`, computed in
    float64 with direct differences ``x - v``.

    Args:
        votes: ``(N, 3)`` votes, metres (all of them valid; pass the subset the mask keeps).
        bandwidth, max_iter, tol, max_seeds, inlier_radius, prune_ratio: As in :func:`mean_shift`.
    """
    bandwidth, tol, inlier_radius = _check_scalars(
        bandwidth, max_iter, tol, max_seeds, inlier_radius, prune_ratio
    )
    pts = np.asarray(votes, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"votes must have shape (N, 3), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("votes must be finite, got NaN or inf")
    n = pts.shape[0]
    if n == 0:
        return NaiveMeanShiftResult(np.full(3, np.nan), np.zeros(0, bool), 0.0, False, 0, False)

    def kernel(x: np.ndarray) -> np.ndarray:
        return np.exp(-np.sum((pts - x) ** 2, axis=1) / (2.0 * bandwidth**2))

    num_seeds = min(max_seeds, n)
    xs = [pts[(j * n) // num_seeds].copy() for j in range(num_seeds)]
    moving = [True] * num_seeds
    density = [-np.inf] * num_seeds
    iterations = 0
    while iterations < max_iter and any(moving):
        for j in range(num_seeds):
            if not moving[j]:
                continue
            w = kernel(xs[j])
            density[j] = float(w.sum())
            new = (w[:, None] * pts).sum(axis=0) / density[j]
            moving[j] = float(np.linalg.norm(new - xs[j])) >= tol
            xs[j] = new
        best = max(density)
        for j in range(num_seeds):
            if density[j] < prune_ratio * best:
                moving[j] = False
        iterations += 1
    final = [float(kernel(x).sum()) for x in xs]
    best_j = max(range(num_seeds), key=lambda j: final[j])  # first of equal maxima, as argmax
    mode = xs[best_j]
    inliers = np.linalg.norm(pts - mode, axis=1) <= inlier_radius
    return NaiveMeanShiftResult(mode, inliers, final[best_j], True, iterations, not any(moving))
