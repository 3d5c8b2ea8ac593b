"""Object keypoints: farthest point sampling on the mesh surface, seeded by the bounding-box centre.

Per object, MV6D (like PVN3D) votes for ``num_keypoints`` surface keypoints plus the object centre.
The keypoints are picked by greedy farthest point sampling (FPS) over dense surface samples, where
the initial "selected set" is the bounding-box centre, so the first keypoint is the surface sample
farthest from the centre. The returned array has shape ``(num_keypoints + 1, 3)`` with the centre
LAST (see ``mv6d/conventions.md``).
"""

from __future__ import annotations

import numpy as np
import trimesh


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    """Check that ``points`` is a finite ``(N, 3)`` array with N >= 1 and return it as float64."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one point, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got NaN or inf")
    return arr


def _check_fps_args(
    points: np.ndarray, k: int, start_point: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    pts = _as_points(points, "points")
    start = np.asarray(start_point, dtype=np.float64)
    if start.shape != (3,):
        raise ValueError(f"start_point must have shape (3,), got {start.shape}")
    if not np.isfinite(start).all():
        raise ValueError("start_point must be finite, got NaN or inf")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"k must be an int, got {type(k).__name__}")
    if not 1 <= k <= pts.shape[0]:
        raise ValueError(f"k must be in [1, N={pts.shape[0]}], got {k}")
    return pts, start


def bbox_centre(points: np.ndarray) -> np.ndarray:
    """Centre of the axis-aligned bounding box of a point set.

    Args:
        points: ``(N, 3)`` points, metres.

    Returns:
        ``(3,)`` float64, the midpoint of the per-axis minimum and maximum, metres.
    """
    pts = _as_points(points, "points")
    return 0.5 * (pts.min(axis=0) + pts.max(axis=0))


def farthest_point_sampling(points: np.ndarray, k: int, start_point: np.ndarray) -> np.ndarray:
    """Greedy farthest point sampling, seeded by a point that is not part of the output.

    The selected set starts as ``{start_point}``; each step appends the point of ``points`` whose
    distance to the selected set is largest (the first such index on ties). Runs in O(N k) time and
    O(N) memory by keeping each point's distance to the selected set.

    Args:
        points: ``(N, 3)`` candidate points, metres.
        k: Number of points to pick, ``1 <= k <= N``.
        start_point: ``(3,)`` initial member of the selected set (e.g. the bounding-box centre).

    Returns:
        ``(k,)`` int64 indices into ``points``, in the order they were picked.
    """
    pts, start = _check_fps_args(points, k, start_point)
    # Squared distances order the same as distances and save the square roots. The coordinates
    # are kept as three contiguous columns and every step writes into the same two buffers: an
    # (N, 3) difference and a sum over its rows cost several times more. (dx^2 + dy^2) + dz^2 adds
    # in the order of np.sum over a row, so the distances, and the picks, are bit for bit the same.
    cols = [np.ascontiguousarray(pts[:, a]) for a in range(3)]
    dist_sq = np.empty(len(pts))
    new = np.empty(len(pts))
    term = np.empty(len(pts))

    def distances_to(p: np.ndarray, out: np.ndarray) -> None:
        np.subtract(cols[0], p[0], out=out)
        np.multiply(out, out, out=out)
        for a in (1, 2):
            np.subtract(cols[a], p[a], out=term)
            np.multiply(term, term, out=term)
            np.add(out, term, out=out)

    distances_to(start, dist_sq)
    picked = np.empty(k, dtype=np.int64)
    for step in range(k):
        idx = int(np.argmax(dist_sq))
        picked[step] = idx
        distances_to(pts[idx], new)
        np.minimum(dist_sq, new, out=dist_sq)
    return picked


def farthest_point_sampling_naive(
    points: np.ndarray, k: int, start_point: np.ndarray
) -> np.ndarray:
    """Same arguments and result as :func:`farthest_point_sampling`, written as plain loops.

    A reference for tests: each step recomputes every point's distance to the whole selected set.
    """
    pts, start = _check_fps_args(points, k, start_point)
    selected = [start]
    picked: list[int] = []
    for _ in range(k):
        best_idx, best_dist = -1, -1.0
        for i in range(pts.shape[0]):
            nearest = min(
                sum((float(pts[i, a]) - float(s[a])) ** 2 for a in range(3)) for s in selected
            )
            if nearest > best_dist:
                best_idx, best_dist = i, nearest
        picked.append(best_idx)
        selected.append(pts[best_idx])
    return np.asarray(picked, dtype=np.int64)


def object_keypoints(
    mesh: trimesh.Trimesh, num_keypoints: int = 8, num_samples: int = 10000, seed: int = 0
) -> np.ndarray:
    """Keypoints of an object model: FPS on its surface from the bounding-box centre, centre last.

    The surface is sampled uniformly by area (``trimesh.sample.sample_surface`` with a fixed seed,
    so the result is deterministic); FPS starts from the bounding-box centre of the mesh vertices.

    Args:
        mesh: Object model, vertices in the object frame, metres.
        num_keypoints: Number of surface keypoints, ``1 <= num_keypoints <= num_samples``.
        num_samples: Number of surface samples FPS chooses from.
        seed: Seed of the surface sampling.

    Returns:
        ``(num_keypoints + 1, 3)`` float64: the keypoints in FPS order, then the bounding-box
        centre, metres, in the mesh's frame.
    """
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or not mesh.area > 0.0:
        raise ValueError(
            f"mesh must have faces with positive area, "
            f"got {len(mesh.faces)} faces, area {mesh.area}"
        )
    for name, value in (("num_keypoints", num_keypoints), ("num_samples", num_samples)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    if num_keypoints > num_samples:
        raise ValueError(
            f"num_keypoints ({num_keypoints}) must not exceed num_samples ({num_samples})"
        )
    centre = bbox_centre(mesh.vertices)
    samples, _ = trimesh.sample.sample_surface(mesh, int(num_samples), seed=seed)
    picked = farthest_point_sampling(samples, int(num_keypoints), centre)
    return np.concatenate([samples[picked], centre[None, :]], axis=0)
