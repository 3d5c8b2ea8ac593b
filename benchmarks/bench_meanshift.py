"""Benchmark: batched torch mean shift vs scikit-learn on one scene's vote sets.

The workload is one YCB-Video-like scene: 11 objects x 9 vote sets (8 keypoints + centre) = 99 sets
of 2,000 votes. 80 % of the votes are the true point plus Gaussian noise (1 cm), 20 % are outliers
uniform in a 0.3 m ball around it. Ours runs all 99 sets in one call; scikit-learn's ``MeanShift``
(flat kernel, ``bin_seeding=True``) runs once per set and its most populated centre is its answer.

Run: ``python benchmarks/bench_meanshift.py``.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from sklearn.cluster import MeanShift

from mv6d.pose.meanshift import mean_shift

NUM_OBJECTS = 11
SETS_PER_OBJECT = 9
VOTES_PER_SET = 2000
INLIER_FRACTION = 0.8
NOISE_SIGMA_M = 0.01
OUTLIER_RADIUS_M = 0.3
BANDWIDTH_M = 0.04


def make_scene_votes(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic votes of one scene.

    Returns:
        votes ``(99, 2000, 3)`` float64 and the true points ``(99, 3)``, metres, camera-like frame
        (objects 0.6 to 1.2 m in front of the camera, keypoints within 10 cm of their object).
    """
    rng = np.random.default_rng(seed)
    centres = rng.uniform([-0.3, -0.2, 0.6], [0.3, 0.2, 1.2], (NUM_OBJECTS, 3))
    offsets = rng.uniform(-0.1, 0.1, (NUM_OBJECTS, SETS_PER_OBJECT, 3))
    offsets[:, -1] = 0.0  # the last set of each object votes for its centre
    truth = (centres[:, None, :] + offsets).reshape(-1, 3)
    num_sets = len(truth)
    num_in = int(round(INLIER_FRACTION * VOTES_PER_SET))
    num_out = VOTES_PER_SET - num_in
    inliers = truth[:, None, :] + rng.normal(0.0, NOISE_SIGMA_M, (num_sets, num_in, 3))
    # Uniform in a ball: a uniform direction and a radius with density proportional to r^2.
    direction = rng.normal(size=(num_sets, num_out, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    radius = OUTLIER_RADIUS_M * rng.uniform(size=(num_sets, num_out, 1)) ** (1.0 / 3.0)
    outliers = truth[:, None, :] + direction * radius
    votes = np.concatenate([inliers, outliers], axis=1)
    # Shuffle within each set, as votes arrive in point order, not sorted by inlier status.
    order = np.argsort(rng.uniform(size=(num_sets, VOTES_PER_SET)), axis=1)
    return np.take_along_axis(votes, order[..., None], axis=1), truth


def bench_meanshift(seed: int = 0, repeats: int = 3, num_threads: int = 2) -> dict:
    """Time batched :func:`mean_shift` (float32, CPU) against per-set scikit-learn ``MeanShift``.

    Args:
        seed: Seed of the synthetic votes.
        repeats: Timed runs of ours after one warm-up run; the median is reported.
        num_threads: torch intra-op threads during the benchmark (restored afterwards).

    Returns:
        Dict with the wall times in seconds (``ours_s``, ``sklearn_s``), ``speedup``
        (sklearn / ours), ``max_mode_diff_mm`` (largest distance between the two answers of a set),
        the largest distances of each answer to the true point (``ours_max_err_mm``,
        ``sklearn_max_err_mm``), the iterations ours ran and the workload size.
    """
    votes, truth = make_scene_votes(seed)
    votes_t = torch.from_numpy(votes).to(torch.float32)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        result = mean_shift(votes_t, bandwidth=BANDWIDTH_M)  # warm-up
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            result = mean_shift(votes_t, bandwidth=BANDWIDTH_M)
            times.append(time.perf_counter() - start)
        ours_s = float(np.median(times))
        ours_modes = result.modes.double().numpy()

        start = time.perf_counter()
        sk_modes = np.stack(
            [
                MeanShift(bandwidth=BANDWIDTH_M, bin_seeding=True).fit(v).cluster_centers_[0]
                for v in votes
            ]
        )
        sklearn_s = time.perf_counter() - start
    finally:
        torch.set_num_threads(previous_threads)

    report = {
        "num_sets": int(votes.shape[0]),
        "votes_per_set": int(votes.shape[1]),
        "threads": num_threads,
        "ours_s": ours_s,
        "sklearn_s": sklearn_s,
        "speedup": sklearn_s / ours_s,
        "max_mode_diff_mm": 1000.0 * float(np.linalg.norm(ours_modes - sk_modes, axis=1).max()),
        "ours_max_err_mm": 1000.0 * float(np.linalg.norm(ours_modes - truth, axis=1).max()),
        "sklearn_max_err_mm": 1000.0 * float(np.linalg.norm(sk_modes - truth, axis=1).max()),
        "ours_iterations": result.iterations,
    }
    r = report
    print(
        f"mean shift, {r['num_sets']} sets x {r['votes_per_set']} votes, {num_threads} threads: "
        f"ours {ours_s * 1000:.1f} ms, sklearn {sklearn_s * 1000:.0f} ms, "
        f"speed-up {r['speedup']:.1f}x, modes differ by <= {r['max_mode_diff_mm']:.3f} mm "
        f"(to truth: ours <= {r['ours_max_err_mm']:.3f} mm, "
        f"sklearn <= {r['sklearn_max_err_mm']:.3f} mm)"
    )
    return report


if __name__ == "__main__":
    bench_meanshift()
