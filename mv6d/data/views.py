"""View lists for training and a batch sampler that keeps one view count per batch.

A *view list* is a tuple of distinct camera indices of one scene, e.g. ``(2, 0, 1)``; its FIRST
camera defines the reference frame in which the network sees points and predicts poses
(``mv6d/conventions.md``). The paper (Sec. IV-C) trains on every combination of cameras of each
view count, each in all its cyclic rotations, so that every camera serves as the reference once;
other permutations add nothing because only the first camera matters.
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Iterator, Mapping, Sequence

import numpy as np
import torch.utils.data

__all__ = [
    "rotations",
    "training_view_lists",
    "default_batch_sizes",
    "ViewCountBatchSampler",
]


def _as_int(value: object, name: str) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    try:
        return operator.index(value)  # ints and numpy integers; floats are refused
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None


def rotations(view_list: Sequence[int]) -> list[tuple[int, ...]]:
    """All cyclic rotations of a view list, starting with the list itself.

    ``rotations([c1, c2, c3]) == [(c1, c2, c3), (c2, c3, c1), (c3, c1, c2)]``: each camera is the
    reference (first) camera exactly once.

    Args:
        view_list: ``V >= 1`` distinct non-negative camera indices.

    Returns:
        ``V`` tuples of length ``V``.
    """
    views = tuple(_as_int(c, f"view_list[{i}]") for i, c in enumerate(view_list))
    if not views:
        raise ValueError("view_list must hold at least one camera index, got an empty sequence")
    if min(views) < 0 or len(set(views)) != len(views):
        raise ValueError(f"view_list must hold distinct non-negative camera indices, got {views}")
    return [views[i:] + views[:i] for i in range(len(views))]


def training_view_lists(num_cameras: int, view_counts: Sequence[int]) -> dict[int, list[tuple[int, ...]]]:
    """Every view list used for training, grouped by view count (paper Sec. IV-C).

    For each view count ``v``: every combination of ``v`` of the ``num_cameras`` cameras (in
    increasing camera order, ``itertools.combinations``), each followed by its cyclic rotations.
    FixCam / WiggleCam (``num_cameras=3, view_counts=[3]``) give the 3 rotations of
    ``(0, 1, 2)``; MovingCam with 4 cameras and counts 1..4 gives 4 + 12 + 12 + 4 lists.

    Args:
        num_cameras: number of cameras of a scene, ``>= 1``.
        view_counts: distinct view counts, each in ``1..num_cameras``.

    Returns:
        ``{v: [view list, ...]}`` with keys in increasing order; ``C(num_cameras, v) * v`` lists
        per count (1 list per combination for ``v = 1``).
    """
    num_cameras = _as_int(num_cameras, "num_cameras")
    if num_cameras < 1:
        raise ValueError(f"num_cameras must be >= 1, got {num_cameras}")
    counts = [_as_int(v, f"view_counts[{i}]") for i, v in enumerate(view_counts)]
    if not counts:
        raise ValueError("view_counts must hold at least one view count, got an empty sequence")
    if len(set(counts)) != len(counts) or not all(1 <= v <= num_cameras for v in counts):
        raise ValueError(
            f"view_counts must be distinct values in 1..{num_cameras} (num_cameras), got {counts}"
        )
    return {
        v: [r for combo in itertools.combinations(range(num_cameras), v) for r in rotations(combo)]
        for v in sorted(counts)
    }


def default_batch_sizes(view_counts: Sequence[int], base_batch_size: int) -> dict[int, int]:
    """Batch size per view count so that every batch holds about the same number of views.

    ``round(base_batch_size * max(view_counts) / v)`` (Python's round, halves to even), at
    least 1: e.g. counts 1..4 with base 2 give ``{1: 8, 2: 4, 3: 3, 4: 2}``.

    Args:
        view_counts: the view counts, each ``>= 1``.
        base_batch_size: batch size of the largest view count, ``>= 1``.
    """
    counts = sorted({_as_int(v, "view_counts entry") for v in view_counts})
    base = _as_int(base_batch_size, "base_batch_size")
    if not counts or counts[0] < 1:
        raise ValueError(f"view_counts must be non-empty with every count >= 1, got {counts}")
    if base < 1:
        raise ValueError(f"base_batch_size must be >= 1, got {base}")
    return {v: max(1, round(base * counts[-1] / v)) for v in counts}


class ViewCountBatchSampler(torch.utils.data.Sampler[list[int]]):
    """Batches of dataset indices in which every sample has the same view count.

    Per epoch and view count ``v``, the indices of count ``v`` are shuffled and cut into full
    batches of ``batch_sizes[v]`` (no partial batch: every batch has the same shape). Every view
    count contributes the same number ``B`` of batches: by default the smallest number of full
    batches any count can fill, so no index repeats within an epoch; with
    ``num_batches_per_view_count`` set higher, a count that runs out starts a fresh permutation
    of its indices (sampling with repetition across passes). The batches of all counts are then
    interleaved in a random order.

    Distributed training: ``B`` is rounded down to a multiple of ``num_replicas``; rank ``r``
    takes batches ``r, r + R, r + 2R, ...`` of each view count, so the ranks' batches are
    disjoint, together they are exactly the epoch's batches, and every rank gets ``B / R``
    batches per view count. All ranks share one schedule of view counts per step (step ``s`` has
    the same view count on every rank), which keeps their step times alike.

    The order is a pure function of ``(seed, epoch)``; call :meth:`set_epoch` before each epoch
    (as with ``DistributedSampler``) to get a new order.

    Example::

        sampler = ViewCountBatchSampler(dataset.item_view_counts, base_batch_size=2)
        loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=collate_multiview)
    """

    def __init__(
        self,
        item_view_counts: Sequence[int],
        batch_sizes: Mapping[int, int] | None = None,
        base_batch_size: int | None = None,
        num_batches_per_view_count: int | None = None,
        shuffle: bool = True,
        seed: int = 0,
        num_replicas: int = 1,
        rank: int = 0,
    ) -> None:
        """Build the sampler.

        Args:
            item_view_counts: ``(num_items,)`` view count of each dataset index
                (``MultiViewDataset.item_view_counts``).
            batch_sizes: samples per batch for each view count present; give this or
                ``base_batch_size``.
            base_batch_size: batch size of the largest view count; the others follow
                :func:`default_batch_sizes`.
            num_batches_per_view_count: batches per view count per epoch (over all ranks);
                None: the most that every count fills without repeating an index.
            shuffle: shuffle within each view count and interleave the counts randomly; False
                keeps index order and cycles through the counts in increasing order.
            seed: seed of the shuffling.
            num_replicas: number of distributed processes ``R``.
            rank: this process's rank in ``0..R-1``.
        """
        counts = np.asarray([_as_int(v, "item_view_counts entry") for v in item_view_counts], dtype=np.int64)
        if counts.size == 0:
            raise ValueError("item_view_counts must hold at least one item, got an empty sequence")
        present = sorted(int(v) for v in np.unique(counts))
        if present[0] < 1:
            raise ValueError(f"item_view_counts must all be >= 1, got a count of {present[0]}")
        if (batch_sizes is None) == (base_batch_size is None):
            raise ValueError("give exactly one of batch_sizes and base_batch_size")
        if batch_sizes is None:
            sizes = default_batch_sizes(present, base_batch_size)  # type: ignore[arg-type]
        else:
            sizes = {
                _as_int(k, "batch_sizes key"): _as_int(b, f"batch_sizes[{k}]") for k, b in batch_sizes.items()
            }
            missing = [v for v in present if v not in sizes]
            if missing:
                raise ValueError(
                    f"batch_sizes must give a size for every view count present {present}, lacks {missing}"
                )
            if any(sizes[v] < 1 for v in present):
                raise ValueError(f"batch_sizes must all be >= 1, got {sizes}")
        self.num_replicas = _as_int(num_replicas, "num_replicas")
        self.rank = _as_int(rank, "rank")
        if self.num_replicas < 1 or not 0 <= self.rank < self.num_replicas:
            raise ValueError(
                f"rank must be in 0..num_replicas-1 with num_replicas >= 1, "
                f"got rank {rank}, num_replicas {num_replicas}"
            )
        self.batch_sizes = {v: sizes[v] for v in present}
        self.view_counts = present
        self._indices = {v: np.flatnonzero(counts == v) for v in present}
        short = {
            v: (len(self._indices[v]), self.batch_sizes[v])
            for v in present
            if len(self._indices[v]) < self.batch_sizes[v]
        }
        if short:
            raise ValueError(
                "every view count needs at least one full batch of items; "
                f"(items, batch size) per short count: {short}"
            )
        full = min(len(self._indices[v]) // self.batch_sizes[v] for v in present)
        if num_batches_per_view_count is None:
            total = full
        else:
            total = _as_int(num_batches_per_view_count, "num_batches_per_view_count")
            if total < 1:
                raise ValueError(f"num_batches_per_view_count must be >= 1 or None, got {total}")
        per_rank = total // self.num_replicas
        if per_rank == 0:
            raise ValueError(
                f"{total} batches per view count cannot give every one of {self.num_replicas} replicas "
                "a batch of each count; lower the batch sizes or raise num_batches_per_view_count"
            )
        # Batches per view count per epoch, over all replicas.
        self.batches_per_view_count = per_rank * self.num_replicas
        self.shuffle = bool(shuffle)
        self.seed = _as_int(seed, "seed")
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose order :meth:`__iter__` yields (call before each epoch)."""
        self.epoch = _as_int(epoch, "epoch")

    def __len__(self) -> int:
        """Batches this rank yields per epoch."""
        return self.batches_per_view_count * len(self.view_counts) // self.num_replicas

    def epoch_batches(self) -> dict[int, list[list[int]]]:
        """All batches of the current epoch over all replicas, ``{view count: [batch, ...]}``.

        Rank ``r`` yields ``batches[v][r::num_replicas]`` of every count ``v``.
        """
        rng = np.random.default_rng([self.seed, self.epoch])
        out: dict[int, list[list[int]]] = {}
        for v in self.view_counts:
            indices, size = self._indices[v], self.batch_sizes[v]
            # Each pass over the indices gives its full batches only, so no batch holds an
            # index twice; a new pass (a new permutation) starts where more are needed.
            per_pass = len(indices) // size
            batches: list[list[int]] = []
            while len(batches) < self.batches_per_view_count:
                order = rng.permutation(indices) if self.shuffle else indices
                batches += [order[i * size : (i + 1) * size].tolist() for i in range(per_pass)]
            out[v] = batches[: self.batches_per_view_count]
        return out

    def _schedule(self) -> list[int]:
        """View count of each step of this epoch, the same on every rank."""
        per_rank = self.batches_per_view_count // self.num_replicas
        if not self.shuffle:
            return [v for _ in range(per_rank) for v in self.view_counts]
        steps = np.repeat(np.asarray(self.view_counts), per_rank)
        # A stream of its own, so that the schedule does not depend on the batches' draws.
        return np.random.default_rng([self.seed, self.epoch, 1]).permutation(steps).tolist()

    def __iter__(self) -> Iterator[list[int]]:
        batches = self.epoch_batches()
        mine = {v: iter(batches[v][self.rank :: self.num_replicas]) for v in self.view_counts}
        for v in self._schedule():
            yield next(mine[v])

