"""Pinhole camera: intrinsics, depth conversion, back-projection and projection.

OpenCV camera frame (x right, y down, z forward), pixel ``(u, v) = (column, row)`` with the centre
of the top-left pixel at ``(0, 0)``; ``u = fx x / z + cx``, ``v = fy y / z + cy``. Metres inside,
millimetres only where BOP depth images are read (``depth_to_metres``).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from mv6d.geometry.se3 import invert_transform, transform_points

__all__ = [
    "Intrinsics",
    "MVYCB_INTRINSICS",
    "depth_to_metres",
    "valid_depth_mask",
    "backproject_pixels",
    "backproject_depth",
    "backproject_grid",
    "project_points",
    "in_image",
    "round_to_pixel",
    "project_world_points",
    "look_at",
]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an undistorted image of ``width`` x ``height`` pixels."""

    fx: float
    """Focal length along u, pixels (> 0)."""
    fy: float
    """Focal length along v, pixels (> 0)."""
    cx: float
    """Principal point u, pixels."""
    cy: float
    """Principal point v, pixels."""
    width: int
    """Image width (number of columns), pixels (> 0)."""
    height: int
    """Image height (number of rows), pixels (> 0)."""

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ValueError(f"Intrinsics.{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise ValueError(f"Intrinsics.{name} must be > 0, got {getattr(self, name)}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value <= 0:
                raise ValueError(f"Intrinsics.{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` float64 camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``: the shape of a depth map taken with this camera."""
        return (self.height, self.width)

    @classmethod
    def from_K(cls, K: Any, width: int, height: int) -> Intrinsics:
        """Build from a ``(3, 3)`` camera matrix (no skew, last row ``[0, 0, 1]``)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must have shape (3, 3), got {K.shape}")
        expected_zero = np.array([K[0, 1], K[1, 0], K[2, 0], K[2, 1], K[2, 2] - 1.0])
        if not np.allclose(expected_zero, 0.0, atol=1e-9):
            raise ValueError(
                "K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got "
                f"{np.array2string(K, precision=4)}"
            )
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height)


MVYCB_INTRINSICS = Intrinsics(497.7778, 497.7778, 320.0, 240.0, 640, 480)
"""The MV-YCB cameras (640 x 480, from the successor's public loader)."""


def depth_to_metres(
    depth: Any, depth_scale_mm: float | None = None, name: str = "depth"
) -> np.ndarray:
    """Convert a depth map to metres.

    Args:
        depth: ``(H, W)`` depth map. Floating point: already metres, ``depth_scale_mm`` must be
            None. uint16 (a BOP depth PNG): ``value * depth_scale_mm`` gives millimetres.
        depth_scale_mm: millimetres per uint16 unit (BOP's ``depth_scale``); only for uint16.
        name: the argument's name, used in error messages.

    Returns:
        ``(H, W)`` float32 depth in metres (a new array; 0 still marks missing depth).
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W), got {depth.shape}")
    if np.issubdtype(depth.dtype, np.floating):
        if depth_scale_mm is not None:
            raise ValueError(
                f"{name} is floating point (taken as metres), so depth_scale_mm must be None, "
                f"got {depth_scale_mm}"
            )
        return depth.astype(np.float32, copy=True)
    if depth.dtype == np.uint16:
        if depth_scale_mm is None:
            raise ValueError(
                f"{name} is uint16, so depth_scale_mm (millimetres per unit) is required, got None"
            )
        if not (np.isfinite(depth_scale_mm) and depth_scale_mm > 0):
            raise ValueError(f"depth_scale_mm must be a finite number > 0, got {depth_scale_mm}")
        return depth.astype(np.float32) * np.float32(depth_scale_mm / 1000.0)
    raise ValueError(
        f"{name} must be floating point (metres) or uint16 (with depth_scale_mm), "
        f"got dtype {depth.dtype}"
    )


def _check_depth_m(depth_m: Any, intrinsics: Intrinsics, name: str) -> np.ndarray:
    if not isinstance(intrinsics, Intrinsics):
        raise ValueError(f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
    depth_m = np.asarray(depth_m)
    if not np.issubdtype(depth_m.dtype, np.floating):
        raise ValueError(
            f"{name} must be floating point metres, got dtype {depth_m.dtype} "
            "(convert uint16 depth with depth_to_metres)"
        )
    if depth_m.shape != intrinsics.shape:
        raise ValueError(
            f"{name} must have shape (height, width) = {intrinsics.shape} to match the "
            f"intrinsics, got {depth_m.shape}"
        )
    return depth_m


def _ray_grids(intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """``x / z`` per column ``(W,)`` and ``y / z`` per row ``(H,)``, float64."""
    u = np.arange(intrinsics.width, dtype=np.float64)
    v = np.arange(intrinsics.height, dtype=np.float64)
    return (u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy


def valid_depth_mask(depth_m: Any, max_depth_m: float | None = None) -> np.ndarray:
    """Pixels with usable depth: finite, > 0 and (if given) <= ``max_depth_m``.

    Args:
        depth_m: ``(H, W)`` floating-point depth, metres.
        max_depth_m: farthest depth kept, metres (> 0), or None.

    Returns:
        ``(H, W)`` bool mask.
    """
    if max_depth_m is not None and not (max_depth_m > 0):
        raise ValueError(f"max_depth_m must be > 0 or None, got {max_depth_m}")
    depth_m = np.asarray(depth_m)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth_m) & (depth_m > 0)
        if max_depth_m is not None:
            valid &= depth_m <= max_depth_m
    return valid


def backproject_pixels(
    depth_m: Any, intrinsics: Intrinsics, pixels_uv: Any, name: str = "depth_m"
) -> np.ndarray:
    """Back-project chosen pixels of a depth map into the camera frame.

    Args:
        depth_m: ``(H, W)`` floating-point depth, metres, matching ``intrinsics``.
        intrinsics: the camera.
        pixels_uv: ``(N, 2)`` integer pixels ``(u, v)`` inside the image; their depth is used as
            is (pick valid ones, e.g. with ``valid_depth_mask``).
        name: the depth argument's name, used in error messages.

    Returns:
        ``(N, 3)`` float32 camera-frame points, metres.
    """
    depth_m = _check_depth_m(depth_m, intrinsics, name)
    uv = np.asarray(pixels_uv)
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.issubdtype(uv.dtype, np.integer):
        raise ValueError(
            f"pixels_uv must be an integer array of shape (N, 2), got {uv.dtype} {uv.shape}"
        )
    u, v = uv[:, 0], uv[:, 1]
    W, H = intrinsics.width, intrinsics.height
    if len(uv) and (u.min() < 0 or v.min() < 0 or u.max() >= W or v.max() >= H):
        raise ValueError(
            f"pixels_uv must lie inside the {W} x {H} image, got u in [{u.min()}, {u.max()}] "
            f"and v in [{v.min()}, {v.max()}]"
        )
    z = depth_m[v, u].astype(np.float32)
    x_over_z, y_over_z = _ray_grids(intrinsics)
    points = np.empty((z.shape[0], 3), dtype=np.float32)
    points[:, 0] = x_over_z.astype(np.float32)[u] * z
    points[:, 1] = y_over_z.astype(np.float32)[v] * z
    points[:, 2] = z
    return points


def backproject_depth(
    depth_m: Any,
    intrinsics: Intrinsics,
    max_depth_m: float | None = None,
    name: str = "depth_m",
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project the valid pixels of a depth map into the camera frame.

    A pixel is valid when its depth is finite, > 0 and (if given) <= ``max_depth_m``.

    Args:
        depth_m: ``(H, W)`` floating-point depth, metres; ``(H, W)`` must equal
            ``(intrinsics.height, intrinsics.width)``.
        intrinsics: the camera.
        max_depth_m: drop pixels farther than this (metres); None keeps every valid pixel.
        name: the argument's name, used in error messages.

    Returns:
        ``points``: ``(N, 3)`` float32 points in the camera frame, metres, in row-major pixel order;
        ``pixels_uv``: ``(N, 2)`` int32 pixel of each point as ``(u, v) = (column, row)``.
    """
    depth_m = _check_depth_m(depth_m, intrinsics, name)
    v, u = np.nonzero(valid_depth_mask(depth_m, max_depth_m))
    pixels_uv = np.stack([u, v], axis=1).astype(np.int32)
    return backproject_pixels(depth_m, intrinsics, pixels_uv, name=name), pixels_uv


def backproject_grid(depth_m: Any, intrinsics: Intrinsics, name: str = "depth_m") -> np.ndarray:
    """Back-project every pixel, keeping the image layout.

    Args:
        depth_m: ``(H, W)`` floating-point depth, metres, matching the intrinsics.
        intrinsics: the camera.
        name: the argument's name, used in error messages.

    Returns:
        ``(H, W, 3)`` float64 camera-frame points, metres; NaN at pixels whose depth is 0,
        negative, NaN or inf.
    """
    depth_m = _check_depth_m(depth_m, intrinsics, name).astype(np.float64)
    depth_m = np.where(valid_depth_mask(depth_m), depth_m, np.nan)
    x_over_z, y_over_z = _ray_grids(intrinsics)
    grid = np.empty(depth_m.shape + (3,))
    grid[..., 0] = x_over_z[None, :] * depth_m
    grid[..., 1] = y_over_z[:, None] * depth_m
    grid[..., 2] = depth_m
    return grid


def project_points(points_cam: Any, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixel coordinates.

    Args:
        points_cam: ``(..., N, 3)`` points in the camera frame, metres.
        intrinsics: the camera.

    Returns:
        ``uv``: ``(..., N, 2)`` pixel coordinates ``(u, v)`` (floating, not rounded; inf or NaN
        where ``z == 0``); ``z``: ``(..., N)`` depth along the optical axis, metres. Use
        ``in_image(uv, z, intrinsics)`` to keep points in front of the camera and inside the image.
    """
    p = np.asarray(points_cam)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"points_cam must have shape (..., N, 3), got {p.shape}")
    if not np.issubdtype(p.dtype, np.floating):
        p = p.astype(np.float64)
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * (p[..., 0] / z) + intrinsics.cx
        v = intrinsics.fy * (p[..., 1] / z) + intrinsics.cy
    return np.stack([u, v], axis=-1).astype(p.dtype, copy=False), z.copy()


def in_image(uv: Any, z: Any, intrinsics: Intrinsics) -> np.ndarray:
    """Which projections land on the image, in front of the camera.

    Pixel ``(i, j)`` covers ``[i - 0.5, i + 0.5) x [j - 0.5, j + 0.5)``, so ``uv`` is inside when
    ``-0.5 <= u < width - 0.5`` and ``-0.5 <= v < height - 0.5``.

    Args:
        uv: ``(..., N, 2)`` pixel coordinates from ``project_points``.
        z: ``(..., N)`` depths, metres.
        intrinsics: the camera.

    Returns:
        ``(..., N)`` bool mask: ``z > 0`` (finite) and inside the image.
    """
    uv = np.asarray(uv)
    z = np.asarray(z)
    if uv.shape[-1:] != (2,) or uv.shape[:-1] != z.shape:
        raise ValueError(
            f"uv must have shape (..., N, 2) and z (..., N), got {uv.shape} and {z.shape}"
        )
    u, v = uv[..., 0], uv[..., 1]
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(z)
            & (z > 0)
            & (u >= -0.5)
            & (u < intrinsics.width - 0.5)
            & (v >= -0.5)
            & (v < intrinsics.height - 0.5)
        )


def round_to_pixel(uv: Any) -> np.ndarray:
    """Round pixel coordinates to the pixel that contains them.

    Args:
        uv: ``(..., 2)`` finite pixel coordinates.

    Returns:
        ``(..., 2)`` int32 pixel indices ``(u, v)``, ``floor(uv + 0.5)`` (halves round up,
        matching the pixel extent used by ``in_image``).
    """
    return np.floor(np.asarray(uv, dtype=np.float64) + 0.5).astype(np.int32)


def project_world_points(
    points_world: Any, T_world_cam: Any, intrinsics: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Project world-frame points into a camera.

    Args:
        points_world: ``(..., N, 3)`` points in the world frame, metres.
        T_world_cam: ``(..., 4, 4)`` camera pose (maps camera coordinates to world coordinates).
        intrinsics: the camera.

    Returns:
        ``uv`` ``(..., N, 2)`` and ``z`` ``(..., N)`` as in ``project_points``.
    """
    points_cam = transform_points(invert_transform(T_world_cam), points_world)
    return project_points(points_cam, intrinsics)


def look_at(eye_world: Any, target_world: Any, up_world: Any = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose of an OpenCV camera at ``eye_world`` looking at ``target_world``.

    The camera's z axis points at the target and its y axis (image down) points as much as
    possible against ``up_world``, so world "up" appears up in the image.

    Args:
        eye_world: ``(3,)`` camera centre in the world frame, metres.
        target_world: ``(3,)`` point the optical axis passes through, metres.
        up_world: ``(3,)`` world direction that should appear up in the image.

    Returns:
        ``(4, 4)`` float64 ``T_world_cam``.
    """
    eye = np.asarray(eye_world, dtype=np.float64)
    target = np.asarray(target_world, dtype=np.float64)
    up = np.asarray(up_world, dtype=np.float64)
    for arr, name in ((eye, "eye_world"), (target, "target_world"), (up, "up_world")):
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be a finite (3,) vector, got {arr!r}")
    z = target - eye
    if np.linalg.norm(z) < 1e-12:
        raise ValueError("target_world must differ from eye_world")
    z = z / np.linalg.norm(z)
    x = np.cross(-up, z)  # x = y cross z, with y as close to -up as possible
    if not np.linalg.norm(x) > 1e-9 * np.linalg.norm(up):
        raise ValueError("up_world must not be parallel to the viewing direction")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T
