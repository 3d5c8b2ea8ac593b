"""Surface normals from depth maps (image grid) and from point clouds (KNN, open3d).

All normals are unit vectors oriented towards the camera that saw the point.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mv6d.geometry.camera import Intrinsics, _check_depth_m, _ray_grids, valid_depth_mask

__all__ = [
    "normals_from_depth",
    "normals_defined",
    "normals_at_pixels",
    "normals_from_grid",
    "estimate_normals",
]


def _cross_terms(
    du: tuple[np.ndarray, np.ndarray, np.ndarray],
    dv: tuple[np.ndarray, np.ndarray, np.ndarray],
    p: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unnormalised normal ``n = dv x du``, orientation test and squared length, per element.

    Every array has one common shape; the full-image and the per-pixel paths both go through
    here, so they do the same float operations in the same order and agree bit for bit.

    Args:
        du: x, y, z components of the difference along +u (image right), metres.
        dv: x, y, z components of the difference along +v (image down), metres.
        p: x, y, z components of the point itself, metres.

    Returns:
        ``(nx, ny, nz, facing, sumsq)``: ``facing = dot(n, -p)`` and ``sumsq = |n|^2``; NaN
        wherever an input is NaN.
    """
    dux, duy, duz = du
    dvx, dvy, dvz = dv
    nx = dvy * duz - dvz * duy
    ny = dvz * dux - dvx * duz
    nz = dvx * duy - dvy * dux
    facing = -(nx * p[0] + ny * p[1] + nz * p[2])
    sumsq = nx * nx + ny * ny + nz * nz
    return nx, ny, nz, facing, sumsq


def _defined(facing: np.ndarray, sumsq: np.ndarray) -> np.ndarray:
    """Where a normal exists: no missing input, and neither degenerate (collinear neighbours,
    ``sumsq == 0``) nor seen exactly edge-on (``facing == 0``)."""
    return np.isfinite(facing) & (sumsq > 0) & (facing != 0)


def _unit_scale(facing: np.ndarray, sumsq: np.ndarray) -> np.ndarray:
    """Signed ``1 / |n|`` that normalises ``n`` and turns it towards the camera; NaN where
    ``_defined`` is False."""
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(sumsq)
        scale = np.where(_defined(facing, sumsq), 1.0 / norm, np.nan).astype(sumsq.dtype, copy=False)
    np.negative(scale, out=scale, where=facing < 0)  # flip normals that face away
    return scale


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
    du = tuple(A[1:-1, 2:] - A[1:-1, :-2] for A in (X, Y, Z))
    dv = tuple(A[2:, 1:-1] - A[:-2, 1:-1] for A in (X, Y, Z))
    nx, ny, nz, facing, sumsq = _cross_terms(du, dv, (X[inner], Y[inner], Z[inner]))
    scale = _unit_scale(facing, sumsq)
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


def normals_defined(depth_m: Any, intrinsics: Intrinsics) -> np.ndarray:
    """Where ``normals_from_depth`` gives a normal, without normalising or storing any.

    Equal to ``np.isfinite(normals_from_depth(depth_m, intrinsics)[..., 0])`` bit for bit (the
    same float32 cross products decide it), about twice as fast: the work is limited to the
    bounding box of the valid depth, and no ``(H, W, 3)`` image is built. Loaders that keep a
    few of the pixels then compute their normals with ``normals_at_pixels``.

    Args:
        depth_m: ``(H, W)`` floating-point depth, metres, matching ``intrinsics``; 0, negative,
            NaN and inf mark missing depth.
        intrinsics: the camera.

    Returns:
        ``(H, W)`` bool: the pixel and its four neighbours have depth and the normal is not
        degenerate; False on the image border.
    """
    depth_m = _check_depth_m(depth_m, intrinsics, "depth_m")
    valid = valid_depth_mask(depth_m)
    defined = np.zeros(valid.shape, dtype=bool)
    rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
    if len(rows) < 3 or len(cols) < 3 or rows[-1] - rows[0] < 2 or cols[-1] - cols[0] < 2:
        return defined  # no pixel with depth on all four sides
    # Outside the box every pixel lacks depth, so a box-border pixel lacks a neighbour, as an
    # image-border one does: the box interior holds every defined normal.
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    Z = np.where(valid[box], depth_m[box], np.nan).astype(np.float32)
    x_over_z, y_over_z = (a.astype(np.float32) for a in _ray_grids(intrinsics))
    X, Y = x_over_z[None, box[1]] * Z, y_over_z[box[0], None] * Z
    inner = (slice(1, -1), slice(1, -1))
    du = tuple(A[1:-1, 2:] - A[1:-1, :-2] for A in (X, Y, Z))
    dv = tuple(A[2:, 1:-1] - A[:-2, 1:-1] for A in (X, Y, Z))
    _, _, _, facing, sumsq = _cross_terms(du, dv, (X[inner], Y[inner], Z[inner]))
    with np.errstate(invalid="ignore"):
        defined[rows[0] + 1 : rows[-1], cols[0] + 1 : cols[-1]] = _defined(facing, sumsq)
    return defined


def normals_at_pixels(depth_m: Any, intrinsics: Intrinsics, pixels_uv: Any) -> np.ndarray:
    """``normals_from_depth`` at chosen pixels only, from each pixel's four neighbours.

    Bit for bit ``normals_from_depth(depth_m, intrinsics)[v, u]``: the same float32 operations
    on the same values, but only on ``5 N`` depth samples instead of the whole map.

    Args:
        depth_m: ``(H, W)`` floating-point depth, metres, matching ``intrinsics``; 0, negative,
            NaN and inf mark missing depth.
        intrinsics: the camera.
        pixels_uv: ``(N, 2)`` integer pixels ``(u, v) = (column, row)`` inside the image.

    Returns:
        ``(N, 3)`` float32 unit normals oriented towards the camera; NaN rows where
        ``normals_defined`` is False.
    """
    depth_m = _check_depth_m(depth_m, intrinsics, "depth_m")
    uv = np.asarray(pixels_uv)
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.issubdtype(uv.dtype, np.integer):
        raise ValueError(f"pixels_uv must be an integer array of shape (N, 2), got {uv.dtype} {uv.shape}")
    H, W = depth_m.shape
    u, v = uv[:, 0].astype(np.int64), uv[:, 1].astype(np.int64)
    if len(uv) and (u.min() < 0 or v.min() < 0 or u.max() >= W or v.max() >= H):
        raise ValueError(
            f"pixels_uv must lie inside the {W} x {H} image, got u in [{u.min()}, {u.max()}] "
            f"and v in [{v.min()}, {v.max()}]"
        )
    x_over_z, y_over_z = (a.astype(np.float32) for a in _ray_grids(intrinsics))

    def point(dv: int, du: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Clipped so that border pixels index inside the image; their normal is blanked below.
        rr, cc = np.clip(v + dv, 0, H - 1), np.clip(u + du, 0, W - 1)
        z = depth_m[rr, cc]
        with np.errstate(invalid="ignore"):
            z = np.where(np.isfinite(z) & (z > 0), z, np.nan).astype(np.float32)
        return x_over_z[cc] * z, y_over_z[rr] * z, z

    left, right, up, down = point(0, -1), point(0, 1), point(-1, 0), point(1, 0)
    du = tuple(a - b for a, b in zip(right, left))
    dv = tuple(a - b for a, b in zip(down, up))
    nx, ny, nz, facing, sumsq = _cross_terms(du, dv, point(0, 0))
    scale = _unit_scale(facing, sumsq)
    normals = np.stack([nx * scale, ny * scale, nz * scale], axis=1)
    normals[(u == 0) | (v == 0) | (u == W - 1) | (v == H - 1)] = np.nan
    return normals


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
