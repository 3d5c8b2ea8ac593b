"""View lists (paper Sec. IV-C) and the one-view-count-per-batch sampler."""

from __future__ import annotations

import itertools
import math
from collections import Counter

import pytest

from mv6d.data.views import ViewCountBatchSampler, default_batch_sizes, rotations, training_view_lists


def test_rotations_are_the_cyclic_shifts():
    assert rotations([4, 7, 1]) == [(4, 7, 1), (7, 1, 4), (1, 4, 7)]
    assert rotations((3,)) == [(3,)]
    with pytest.raises(ValueError, match="distinct"):
        rotations([1, 1])
    with pytest.raises(ValueError, match="at least one"):
        rotations([])
    with pytest.raises(ValueError, match="integer"):
        rotations([0.5, 1])


def test_fixcam_gives_the_three_rotations():
    assert training_view_lists(3, [3]) == {3: [(0, 1, 2), (1, 2, 0), (2, 0, 1)]}


@pytest.mark.parametrize("num_cameras", [1, 3, 4, 5])
def test_view_lists_match_a_brute_force_enumeration(num_cameras):
    counts = list(range(1, num_cameras + 1))
    lists = training_view_lists(num_cameras, counts[::-1])
    assert list(lists) == counts
    for v in counts:
        # Brute force: the permutations whose first camera is any one and whose order is the
        # cyclic order of the sorted combination, i.e. rotations of a sorted tuple.
        expected = {
            p
            for p in itertools.permutations(range(num_cameras), v)
            if any(p == tuple(sorted(p))[i:] + tuple(sorted(p))[:i] for i in range(v))
        }
        assert set(lists[v]) == expected and len(lists[v]) == len(expected) == math.comb(num_cameras, v) * v
        firsts = Counter(vl[0] for vl in lists[v])
        assert set(firsts.values()) == {math.comb(num_cameras - 1, v - 1)}  # every camera leads equally often


def test_view_list_arguments_are_checked():
    with pytest.raises(ValueError, match="view_counts must be distinct values in 1..3"):
        training_view_lists(3, [4])
    with pytest.raises(ValueError, match="view_counts must be distinct"):
        training_view_lists(3, [2, 2])
    with pytest.raises(ValueError, match="num_cameras must be >= 1"):
        training_view_lists(0, [1])


def test_default_batch_sizes_balance_the_number_of_views():
    assert default_batch_sizes([1, 2, 3, 4], 2) == {1: 8, 2: 4, 3: 3, 4: 2}
    assert default_batch_sizes([3], 5) == {3: 5}
    assert default_batch_sizes([1, 2], 1) == {1: 2, 2: 1}
    with pytest.raises(ValueError, match="base_batch_size must be >= 1"):
        default_batch_sizes([1], 0)


def _movingcam_counts(num_scenes: int) -> list[int]:
    """View count of each item of a MovingCam-like dataset (4 cameras, counts 1..4)."""
    lists = training_view_lists(4, [1, 2, 3, 4])
    return [v for v in lists for _ in range(num_scenes) for _ in lists[v]]


def test_batches_have_one_view_count_and_equal_numbers_per_count():
    counts = _movingcam_counts(10)  # 40, 120, 120, 40 items
    sampler = ViewCountBatchSampler(counts, base_batch_size=2, seed=5)
    assert sampler.batch_sizes == {1: 8, 2: 4, 3: 3, 4: 2}
    assert sampler.batches_per_view_count == min(40 // 8, 120 // 4, 120 // 3, 40 // 2) == 5
    batches = list(sampler)
    assert len(batches) == len(sampler) == 20
    per_count = Counter()
    for batch in batches:
        views = {counts[i] for i in batch}
        assert len(views) == 1
        v = views.pop()
        assert len(batch) == sampler.batch_sizes[v] and len(set(batch)) == len(batch)
        per_count[v] += 1
    assert per_count == {1: 5, 2: 5, 3: 5, 4: 5}
    flat = [i for b in batches for i in b]
    assert len(flat) == len(set(flat))  # no repetition within an epoch by default
    assert {counts[b[0]] for b in batches[:8]} != {1}  # counts are interleaved, not blocked


def test_order_is_a_function_of_seed_and_epoch():
    counts = _movingcam_counts(6)
    a = ViewCountBatchSampler(counts, base_batch_size=1, seed=0)
    b = ViewCountBatchSampler(counts, base_batch_size=1, seed=0)
    first = list(a)
    assert first == list(b) == list(a)
    a.set_epoch(1)
    second = list(a)
    assert second != first and sorted(map(len, second)) == sorted(map(len, first))
    b.set_epoch(1)
    assert list(b) == second
    assert list(ViewCountBatchSampler(counts, base_batch_size=1, seed=1)) != first


@pytest.mark.parametrize("num_replicas", [2, 3])
def test_distributed_split_is_disjoint_complete_and_even(num_replicas):
    counts = _movingcam_counts(12)  # batches per count with base 1: min(48/4, 144/2, 144/1, 48/1)=12
    ranks = [
        ViewCountBatchSampler(counts, base_batch_size=1, seed=2, num_replicas=num_replicas, rank=r)
        for r in range(num_replicas)
    ]
    for s in ranks:
        s.set_epoch(3)
    single = ViewCountBatchSampler(counts, base_batch_size=1, seed=2)
    single.set_epoch(3)
    per_rank = [list(s) for s in ranks]
    assert len({len(p) for p in per_rank}) == 1 and len(per_rank[0]) == len(ranks[0])
    # Disjoint and, together, exactly the single-process epoch (12 divides by 2 and 3).
    all_batches = [tuple(b) for p in per_rank for b in p]
    assert len(all_batches) == len(set(all_batches))
    assert sorted(all_batches) == sorted(tuple(b) for b in single)
    # Every step has the same view count on every rank.
    for step in zip(*per_rank):
        assert len({counts[b[0]] for b in step}) == 1


def test_distributed_rounds_down_to_equal_shares():
    counts = [1] * 10 + [2] * 10
    ranks = [ViewCountBatchSampler(counts, batch_sizes={1: 2, 2: 2}, num_replicas=4, rank=r) for r in range(4)]
    assert ranks[0].batches_per_view_count == 4  # 5 full batches per count, rounded down to 4
    assert [len(list(s)) for s in ranks] == [2, 2, 2, 2]


def test_more_batches_than_items_cycle_through_fresh_permutations():
    counts = [1] * 5 + [3] * 30
    sampler = ViewCountBatchSampler(counts, batch_sizes={1: 2, 3: 3}, num_batches_per_view_count=6, seed=1)
    batches = list(sampler)
    ones = [b for b in batches if counts[b[0]] == 1]
    assert len(ones) == 6 and all(len(set(b)) == 2 for b in ones)  # no index twice in a batch
    used = Counter(i for b in ones for i in b)
    assert set(used) <= set(range(5)) and len(used) == 5


def test_unshuffled_order_is_index_order():
    counts = [1] * 4 + [2] * 4
    batches = list(ViewCountBatchSampler(counts, batch_sizes={1: 2, 2: 2}, shuffle=False))
    assert batches == [[0, 1], [4, 5], [2, 3], [6, 7]]


def test_sampler_arguments_are_checked():
    with pytest.raises(ValueError, match="exactly one of batch_sizes and base_batch_size"):
        ViewCountBatchSampler([1, 1])
    with pytest.raises(ValueError, match="lacks \\[2\\]"):
        ViewCountBatchSampler([1, 2], batch_sizes={1: 1})
    with pytest.raises(ValueError, match="at least one full batch"):
        ViewCountBatchSampler([1, 2, 2], batch_sizes={1: 2, 2: 1})
    with pytest.raises(ValueError, match="rank must be in"):
        ViewCountBatchSampler([1, 1], base_batch_size=1, num_replicas=2, rank=2)
    with pytest.raises(ValueError, match="cannot give every one of 3 replicas"):
        ViewCountBatchSampler([1, 1], base_batch_size=1, num_replicas=3, rank=0)
    with pytest.raises(ValueError, match="at least one item"):
        ViewCountBatchSampler([], base_batch_size=1)
