"""Core speed figures on this machine (``make bench``); printed, never asserted.

1. Batched Gaussian mean shift vs scikit-learn's MeanShift(bin_seeding=True) on one scene's
   workload (11 objects x 9 vote sets x ~2,000 noisy votes).
2. ADD-S with a KD-tree vs brute force on a 2,600-point model.
3. Fusion of 3 views of 640x480 depth (with normals).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_adds import bench_adds  # noqa: E402
from bench_meanshift import bench_meanshift  # noqa: E402

from mv6d.geometry.camera import MVYCB_INTRINSICS  # noqa: E402
from mv6d.geometry.fusion import DepthView, fuse_views  # noqa: E402
from mv6d.geometry.camera import look_at  # noqa: E402


def bench_fusion(repeats: int = 5) -> dict:
    """Fuse 3 synthetic 640x480 depth maps (a bumpy surface seen from a 3-camera ring)."""
    intr = MVYCB_INTRINSICS
    rng = np.random.default_rng(0)
    views = []
    for k in range(3):
        angle = 2 * np.pi * k / 3
        eye = np.array([0.6 * np.cos(angle), 0.6 * np.sin(angle), 0.5])
        depth = 0.8 + 0.05 * np.sin(np.arange(intr.width) / 20.0)[None, :] + rng.normal(0, 1e-3, (intr.height, intr.width))
        views.append(DepthView(depth.astype(np.float32), intr, look_at(eye, np.zeros(3))))
    fuse_views(views, points_per_view=12288, seed=0)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        cloud = fuse_views(views, points_per_view=12288, seed=0)
        times.append(time.perf_counter() - start)
    ms = 1000 * float(np.median(times))
    print(f"fusion: 3 views of 640x480 depth with normals -> {len(cloud.points)} points: {ms:.1f} ms (median of {repeats})")
    return {"fusion_3views_ms": ms}


def main() -> None:
    print("== mean shift ==")
    bench_meanshift()
    print("== ADD-S ==")
    bench_adds()
    print("== fusion ==")
    bench_fusion()


if __name__ == "__main__":
    main()
