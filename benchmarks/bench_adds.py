"""ADD-S with a KD-tree against brute force on a 2,600-point model (about a YCB model's size).

Run as a script (``python benchmarks/bench_adds.py``) or call ``bench_adds()`` from
``benchmarks/bench_core.py``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from mv6d.metrics import adds, adds_naive


def box_surface_points(
    n_points: int, extents_m: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """(n_points, 3) points uniform on the surface of a box centred at the origin, metres.

    Args:
        n_points: number of points.
        extents_m: (3,) box side lengths, metres.
        rng: random generator.
    """
    half = np.asarray(extents_m, dtype=np.float64) / 2.0
    # Pick a face pair (normal axis) with probability proportional to its area, then a side.
    face_areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    axis = rng.choice(3, size=n_points, p=face_areas / face_areas.sum())
    pts = rng.uniform(-half, half, size=(n_points, 3))
    side = rng.choice([-1.0, 1.0], size=n_points)
    pts[np.arange(n_points), axis] = side * half[axis]
    return pts


def _median_time_s(fn: Callable[[], float], repetitions: int) -> tuple[float, float]:
    """Median wall time of ``fn()`` in seconds over ``repetitions`` calls, and its last result."""
    times, value = [], float("nan")
    for _ in range(repetitions):
        start = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), value


def bench_adds(n_points: int = 2600, repetitions: int = 7, seed: int = 0) -> dict:
    """Time ``adds`` (cKDTree) and ``adds_naive`` (brute force) on one random pose error.

    The model is a 10 x 7 x 20 cm box surface; the estimate is off by 10 degrees about a random
    axis and 1 cm per axis (std). Each timing is the median over ``repetitions`` calls and
    includes posing the model (and, for the KD-tree, building the tree).

    Returns:
        dict with n_points, repetitions, kdtree_s, brute_force_s, speedup (brute / KD-tree),
        adds_m and abs_diff_m (|KD-tree - brute force|, 0 up to rounding).
    """
    rng = np.random.default_rng(seed)
    pts = box_surface_points(n_points, np.array([0.10, 0.07, 0.20]), rng)
    R_gt = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    t_gt = np.array([0.05, -0.02, 0.9])
    axis = rng.normal(size=3)
    R_delta = Rotation.from_rotvec(np.deg2rad(10.0) * axis / np.linalg.norm(axis)).as_matrix()
    R_est, t_est = R_delta @ R_gt, t_gt + rng.normal(scale=0.01, size=3)
    args = (R_est, t_est, R_gt, t_gt, pts)

    kdtree_s, adds_kdtree_m = _median_time_s(lambda: adds(*args), repetitions)
    brute_s, adds_brute_m = _median_time_s(lambda: adds_naive(*args), repetitions)
    result = {
        "n_points": n_points,
        "repetitions": repetitions,
        "kdtree_s": kdtree_s,
        "brute_force_s": brute_s,
        "speedup": brute_s / kdtree_s,
        "adds_m": adds_kdtree_m,
        "abs_diff_m": abs(adds_kdtree_m - adds_brute_m),
    }
    print(
        f"ADD-S, {n_points} points, median of {repetitions}: "
        f"KD-tree {kdtree_s * 1e3:.2f} ms, brute force {brute_s * 1e3:.2f} ms, "
        f"speed-up x{result['speedup']:.1f}; ADD-S {adds_kdtree_m * 1e3:.3f} mm, "
        f"|difference| {result['abs_diff_m']:.1e} m"
    )
    return result


if __name__ == "__main__":
    bench_adds()
