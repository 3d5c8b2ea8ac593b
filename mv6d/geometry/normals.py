"""Surface normals from depth maps (image grid) and from point clouds (KNN, open3d).

All normals are unit vectors oriented towards the camera that saw the point.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mv6d.geometry.camera import Intrinsics, _check_depth_m, _ray_grids, valid_depth_mask

__all__ = ["normals_from_depth", "normals_from_grid", "estimate_normals"]


def _normals_from_planes(X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Central-difference normals from the ``(H, W)`` coordinate planes of an organised cloud.

    Works on separate x, y, z planes because interleaved ``(H, W, 3)`` arithmetic and
    ``np.cross`` are several times slower on full-size images.
    """
    H, W = Z.shape
    normals = np.full((H, W, 3), np.nan, dtype=np.float32)
    if H < 3 or W < 3:
        return normals
    inner = (slice(1, -1), slice(1, -1))
    # Differences along +u (image right) and +v (image down).
    dux, duy, duz = (A[1:-1, 2:] - A[1:-1, :-2] for A in (X, Y, Z))
    dvx, dvy, dvz = (A[2:, 1:-1] - A[:-2, 1:-1] for A in (X, Y, Z))
    nx = dvy * duz - dvz * duy  # n = d_v x d_u
    ny = dvz * dux - dvx * duz
    nz = dvx * duy - dvy * dux
    # Orientation test dot(n, -p); NaN wherever the pixel or a neighbour is missing.
    facing = -(nx * X[inner] + ny * Y[inner] + nz * Z[inner])
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        # Degenerate where the cross product vanishes or the surface is seen edge-on.
        ok = np.isfinite(facing) & (norm > 0) & (facing != 0)
        scale = np.where(ok, 1.0 / norm, np.nan).astype(Z.dtype, copy=False)
    np.negative(scale, out=scale, where=facing < 0)  # flip normals that face away
    for c, n in enumerate((nx, ny, nz)):
        normals[1:-1, 1:-1, c] = n * scale
    return normals


def normals_from_grid(points_grid: Any) -> np.ndarray:
    """Normals of an organised point cloud by central differences.

    At pixel ``(v, u)`` the normal is ``(P[v+1, u] - P[v-1, u]) x (P[v, u+1] - P[v, u-1])``,
    normalised, then flipped so that it faces the camera centre (the origin): ``dot(n, -p) > 0``.

    Args:
        points_grid: ``(H, W, 3)`` camera-frame points, metres, NaN where depth is missing.

    Returns:
        ``(H, W, 3)`` float32 unit normals in the camera frame; NaN on the image border, where the
        pixel or one of its four neighbours is NaN, and where the normal is degenerate
        (neighbours collinear, or the surface seen exactly edge-on).
    """
    P = np.asarray(points_grid, dtype=np.float64)
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"points_grid must have shape (H, W, 3), got {P.shape}")
    return _normals_from_planes(P[..., 0], P[..., 1], P[..., 2])


def normals_from_depth(depth_m: Any, intrinsics: Intrinsics) -> np.ndarray:
    """Per-pixel surface normals of a depth map, in the camera frame.

    The depth map is back-projected to an organised cloud (as ``backproject_grid``) and the
    cross product of its central differences gives the normal (see ``normals_from_grid``);
    vectorised, a 640 x 480 map takes a few ms.

    Args:
        depth_m: ``(H, W)`` floating-point depth, metres, matching ``intrinsics``; 0, negative,
            NaN and inf mark missing depth.
        intrinsics: the camera.

    Returns:
        ``(H, W, 3)`` float32 unit normals oriented towards the camera (``dot(n, -p) > 0``);
        NaN where the depth or one of the four neighbours is missing, and on the image border.
    """
    depth_m = _check_depth_m(depth_m, intrinsics, "depth_m")
    # float32 is twice as fast as float64 and changes the normals by < 0.05 deg on MV-YCB depth.
    Z = np.where(valid_depth_mask(depth_m), depth_m, np.nan).astype(np.float32)
    x_over_z, y_over_z = (a.astype(np.float32) for a in _ray_grids(intrinsics))
    return _normals_from_planes(x_over_z[None, :] * Z, y_over_z[:, None] * Z, Z)


def estimate_normals(points: Any, viewpoint: Any, k: int = 30) -> np.ndarray:
    """Normals of an unorganised point cloud by PCA over the ``k`` nearest neighbours (open3d).

    Args:
        points: ``(N, 3)`` points, metres, ``N >= 3``, finite.
        viewpoint: ``(3,)`` camera centre in the same frame as ``points``, metres; each normal is
            flipped to face it (``dot(n, viewpoint - p) >= 0``).
        k: number of neighbours (the point itself included), ``>= 3``.

    Returns:
        ``(N, 3)`` float32 unit normals.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if pts.shape[0] < 3:
        raise ValueError(f"points must hold at least 3 points for normals, got {pts.shape[0]}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite, got NaN or inf entries")
    eye = np.asarray(viewpoint, dtype=np.float64)
    if eye.shape != (3,) or not np.all(np.isfinite(eye)):
        raise ValueError(f"viewpoint must be a finite (3,) vector, got shape {eye.shape}")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 3:
        raise ValueError(f"k must be an integer >= 3, got {k!r}")

    import open3d as o3d  # imported here: open3d is slow to import and only this function needs it

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(k)))
    normals = np.asarray(cloud.normals, dtype=np.float64)
    flip = np.einsum("nc,nc->n", normals, eye - pts) < 0
    normals[flip] *= -1.0
    return normals.astype(np.float32)
