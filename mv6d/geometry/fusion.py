"""Fuse the depth maps of several calibrated views into one point cloud.

Every view is back-projected, moved into the REFERENCE frame (the camera frame of the first view
of the list, where the network sees points and predicts poses), optionally subsampled to a fixed
budget, and concatenated in view order. Each point remembers the view and pixel it came from.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mv6d.geometry.camera import Intrinsics, backproject_pixels, depth_to_metres, valid_depth_mask
from mv6d.geometry.normals import normals_at_pixels, normals_defined, normals_from_depth
from mv6d.geometry.se3 import (
    compose,
    invert_transform,
    rotate_vectors,
    transform_points,
    validate_transform,
)

__all__ = ["DepthView", "FusedCloud", "subsample_indices", "fuse_views"]


@dataclass
class DepthView:
    """One calibrated RGB-D view."""

    depth: np.ndarray
    """``(H, W)`` depth: floating point in metres, or uint16 with ``depth_scale_mm``."""
    intrinsics: Intrinsics
    """The camera; ``(intrinsics.height, intrinsics.width)`` must equal ``depth.shape``."""
    T_world_cam: np.ndarray
    """``(4, 4)`` camera pose: maps camera coordinates to world coordinates, metres."""
    depth_scale_mm: float | None = None
    """Millimetres per uint16 depth unit (BOP ``depth_scale``); None for metric float depth."""
    rgb: np.ndarray | None = None
    """``(H, W, 3)`` uint8 colour image registered to ``depth``, or None."""


def _coerce(value: np.ndarray, dtype: type, kinds: str, name: str) -> np.ndarray:
    """``value`` as ``dtype`` if its dtype kind is one of ``kinds`` (no silent float -> int)."""
    arr = np.asarray(value)
    if arr.dtype.kind not in kinds:
        raise ValueError(
            f"FusedCloud.{name} must have a dtype like {np.dtype(dtype)}, got {arr.dtype}"
        )
    return arr.astype(dtype, copy=False)


@dataclass
class FusedCloud:
    """Points of several views in the reference frame, with their provenance."""

    points: np.ndarray
    """``(N, 3)`` float32 points in the reference frame (first view's camera frame), metres."""
    view_index: np.ndarray
    """``(N,)`` int64 index (into the fused view list) of the view that saw each point."""
    pixel_uv: np.ndarray
    """``(N, 2)`` int32 pixel ``(u, v) = (column, row)`` of each point in its own view."""
    normals: np.ndarray | None
    """``(N, 3)`` float32 unit normals in the reference frame, facing the camera that saw the
    point; or None."""
    rgb: np.ndarray | None
    """``(N, 3)`` uint8 colour of each point, or None."""
    T_ref_cam: np.ndarray
    """``(V, 4, 4)`` float64 pose of each view's camera in the reference frame
    (``T_ref_cam[0]`` is the identity)."""

    def __post_init__(self) -> None:
        self.points = _coerce(self.points, np.float32, "f", "points")
        n = self.points.shape[0] if self.points.ndim == 2 else -1
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"FusedCloud.points must have shape (N, 3), got {self.points.shape}")
        self.view_index = _coerce(self.view_index, np.int64, "iu", "view_index")
        if self.view_index.shape != (n,):
            raise ValueError(
                f"FusedCloud.view_index must have shape ({n},), got {self.view_index.shape}"
            )
        self.pixel_uv = _coerce(self.pixel_uv, np.int32, "iu", "pixel_uv")
        if self.pixel_uv.shape != (n, 2):
            raise ValueError(
                f"FusedCloud.pixel_uv must have shape ({n}, 2), got {self.pixel_uv.shape}"
            )
        if self.normals is not None:
            self.normals = _coerce(self.normals, np.float32, "f", "normals")
            if self.normals.shape != (n, 3):
                raise ValueError(
                    f"FusedCloud.normals must have shape ({n}, 3) or be None, "
                    f"got {self.normals.shape}"
                )
        if self.rgb is not None:
            self.rgb = _coerce(self.rgb, np.uint8, "u", "rgb")
            if self.rgb.shape != (n, 3):
                raise ValueError(
                    f"FusedCloud.rgb must have shape ({n}, 3) or be None, got {self.rgb.shape}"
                )
        self.T_ref_cam = _coerce(self.T_ref_cam, np.float64, "fiu", "T_ref_cam")
        T_shape = self.T_ref_cam.shape
        if len(T_shape) != 3 or T_shape[1:] != (4, 4) or T_shape[0] == 0:
            raise ValueError(
                f"FusedCloud.T_ref_cam must have shape (V, 4, 4) with V >= 1, "
                f"got {self.T_ref_cam.shape}"
            )
        n_views = self.T_ref_cam.shape[0]
        if n and (self.view_index.min() < 0 or self.view_index.max() >= n_views):
            raise ValueError(
                f"FusedCloud.view_index must lie in [0, {n_views}), got values in "
                f"[{self.view_index.min()}, {self.view_index.max()}]"
            )

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_views(self) -> int:
        """Number of fused views ``V``."""
        return int(self.T_ref_cam.shape[0])


def _as_int(value: object, name: str) -> int:
    try:
        return operator.index(value)  # ints and numpy integers; floats are refused
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None


def subsample_indices(n_available: int, budget: int, rng: np.random.Generator) -> np.ndarray:
    """Pick exactly ``budget`` indices into ``n_available`` items.

    Without replacement when ``n_available >= budget``; otherwise every index once plus
    ``budget - n_available`` indices drawn uniformly with replacement (padding by repetition).

    Args:
        n_available: number of items to choose from (>= 1).
        budget: number of indices wanted (>= 1).
        rng: numpy random generator.

    Returns:
        ``(budget,)`` int64 indices in ascending order (keeps the pixel order of the source).
    """
    n_available = _as_int(n_available, "n_available")
    budget = _as_int(budget, "budget")
    if n_available <= 0:
        raise ValueError(f"n_available must be >= 1 to draw from, got {n_available}")
    if budget <= 0:
        raise ValueError(f"budget must be >= 1, got {budget}")
    if n_available >= budget:
        idx = rng.choice(n_available, size=budget, replace=False)
    else:
        extra = rng.integers(0, n_available, size=budget - n_available)
        idx = np.concatenate([np.arange(n_available), extra])
    return np.sort(idx).astype(np.int64)


def _check_view(i: int, view: DepthView) -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(depth_m, T_world_cam)`` of ``views[i]``; ValueErrors name the view."""
    if not isinstance(view, DepthView):
        raise ValueError(f"views[{i}] must be a DepthView, got {type(view).__name__}")
    if not isinstance(view.intrinsics, Intrinsics):
        raise ValueError(
            f"views[{i}].intrinsics must be an Intrinsics, got {type(view.intrinsics).__name__}"
        )
    T = validate_transform(view.T_world_cam, name=f"views[{i}].T_world_cam")
    if T.shape != (4, 4):
        raise ValueError(f"views[{i}].T_world_cam must have shape (4, 4), got {T.shape}")
    depth_m = depth_to_metres(view.depth, view.depth_scale_mm, name=f"views[{i}].depth")
    if depth_m.shape != view.intrinsics.shape:
        raise ValueError(
            f"views[{i}].depth has shape {depth_m.shape} but its intrinsics expect "
            f"(height, width) = {view.intrinsics.shape}"
        )
    if view.rgb is not None:
        rgb = np.asarray(view.rgb)
        if rgb.shape != depth_m.shape + (3,) or rgb.dtype != np.uint8:
            raise ValueError(
                f"views[{i}].rgb must be uint8 of shape {depth_m.shape + (3,)} to match the "
                f"depth, got {rgb.dtype} {rgb.shape}"
            )
    return depth_m, T


def fuse_views(
    views: Sequence[DepthView],
    points_per_view: int | None = None,
    seed: int = 0,
    max_depth_m: float | None = None,
    with_normals: bool = True,
) -> FusedCloud:
    """Back-project several views and fuse them in the frame of ``views[0]``.

    Per view ``i``: back-project the valid depth pixels (finite, > 0, <= ``max_depth_m``);
    with ``with_normals``, compute normals from the depth map (``normals_from_depth``) and drop
    points whose normal is undefined; subsample to ``points_per_view`` (padding by repetition when
    fewer are available, see ``subsample_indices``); move points and normals into the reference
    frame with ``T_ref_cam[i] = inv(T_world_cam[0]) @ T_world_cam[i]``. Views are concatenated
    in list order. View ``i`` samples from its own random stream derived from ``(seed, i)``, so
    the result is byte-identical for the same inputs and seed. With a budget, only the kept
    pixels' normals are computed (``normals_defined`` then ``normals_at_pixels``), which gives
    the same bits as the full ``normals_from_depth`` map.

    Args:
        views: ``V >= 1`` views; all or none of them carry ``rgb``.
        points_per_view: points kept per view; None keeps every valid point (no sampling).
        seed: seed of the subsampling.
        max_depth_m: drop points farther than this along the optical axis, metres (None: keep).
            Normals are computed from the full depth map, so this does not blank their neighbours.
        with_normals: compute normals (and drop points without one); False gives ``normals=None``.

    Returns:
        The ``FusedCloud``; ``N = V * points_per_view`` when a budget is given.
    """
    if len(views) == 0:
        raise ValueError("views must hold at least one DepthView, got an empty sequence")
    if points_per_view is not None:
        points_per_view = _as_int(points_per_view, "points_per_view")
        if points_per_view <= 0:
            raise ValueError(f"points_per_view must be >= 1 or None, got {points_per_view}")
    checked = [_check_view(i, view) for i, view in enumerate(views)]
    has_rgb = [view.rgb is not None for view in views]
    if any(has_rgb) and not all(has_rgb):
        raise ValueError(
            "views must all carry rgb or all have rgb=None; rgb is None for views "
            f"{[i for i, h in enumerate(has_rgb) if not h]}"
        )
    T_ref_world = invert_transform(checked[0][1])
    T_ref_cam = np.stack([compose(T_ref_world, T) for _, T in checked])
    streams = np.random.SeedSequence(seed).spawn(len(views))

    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("points", "view", "uv", "normals", "rgb")}
    for i, (view, (depth_m, _)) in enumerate(zip(views, checked)):
        # Choose pixels on the image first, so that only the kept ones are back-projected.
        keep = valid_depth_mask(depth_m, max_depth_m)
        normals_img = None
        if with_normals and points_per_view is None:
            # Every kept pixel needs its normal: one pass over the whole map is cheapest.
            normals_img = normals_from_depth(depth_m, view.intrinsics)
            keep &= np.isfinite(normals_img[..., 0])  # a NaN normal is NaN in every component
        elif with_normals:
            # A budget keeps a few pixels: decide which have a normal, compute only theirs.
            keep &= normals_defined(depth_m, view.intrinsics)
        flat = np.flatnonzero(keep)
        if points_per_view is not None:
            if len(flat) == 0:
                raise ValueError(
                    f"views[{i}] has no valid depth pixels"
                    + (" with a defined normal" if with_normals else "")
                    + f", so {points_per_view} points cannot be sampled from it"
                )
            rng = np.random.default_rng(streams[i])
            flat = flat[subsample_indices(len(flat), points_per_view, rng)]
        v, u = np.divmod(flat, view.intrinsics.width)
        uv = np.stack([u, v], axis=1).astype(np.int32)
        points = backproject_pixels(depth_m, view.intrinsics, uv, name=f"views[{i}].depth")
        parts["points"].append(transform_points(T_ref_cam[i], points))
        parts["view"].append(np.full(len(flat), i, dtype=np.int64))
        parts["uv"].append(uv)
        if with_normals:
            if normals_img is not None:
                normals = normals_img.reshape(-1, 3)[flat]
            else:
                normals = normals_at_pixels(depth_m, view.intrinsics, uv)
            parts["normals"].append(rotate_vectors(T_ref_cam[i, :3, :3], normals))
        if view.rgb is not None:
            parts["rgb"].append(np.asarray(view.rgb).reshape(-1, 3)[flat])

    return FusedCloud(
        points=np.concatenate(parts["points"]),
        view_index=np.concatenate(parts["view"]),
        pixel_uv=np.concatenate(parts["uv"]),
        normals=np.concatenate(parts["normals"]) if with_normals else None,
        rgb=np.concatenate(parts["rgb"]) if any(has_rgb) else None,
        T_ref_cam=T_ref_cam,
    )
