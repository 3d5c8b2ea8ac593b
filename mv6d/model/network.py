"""The MV6D network (paper Sec. III-A/B): multi-view RGB-D points in, point-wise predictions out.

Forward pass for a batch of ``B`` samples with ``V`` views and ``N`` points each:

1. the ``B * V`` images are resized by ``cfg.image_scale`` and encoded by ONE PSPNet (shared
   weights): ``(B * V, C_rgb, H', W')``;
2. each point takes the feature of its own pixel in its own view (``view_index``, ``pixel_uv``);
3. PointNet++ MSG encodes the fused cloud (xyz in the reference frame; RGB and normal as point
   features) into ``(B, C_geo, N)``;
4. DenseFusion concatenates both with a global feature averaged over all ``N`` points;
5. three shared-MLP heads give class logits, centre offsets and keypoint offsets per point.

Any ``V >= 1`` and any ``N`` work with one model: nothing depends on the view count but the
gather, and PointNet++ keeps a fixed fraction of points per level. Nothing depends on the ORDER
of the views either: relabelling the views (images and ``view_index`` together) leaves the
output unchanged. The geometry enters PointNet++ only as coordinates relative to centroids, so
translating every point leaves the outputs unchanged (up to rounding) too.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from mv6d.model.config import ModelConfig
from mv6d.model.densefusion import DenseFusion, gather_pixel_features
from mv6d.model.heads import MV6DHeads
from mv6d.model.object_keypoints import ObjectKeypointNet
from mv6d.model.pointnet2 import PointNet2MSG
from mv6d.model.pspnet import PSPNet

__all__ = ["POINT_FEATURE_CHANNELS", "NetOutput", "MV6DNet", "count_parameters"]

POINT_FEATURE_CHANNELS = 6
"""PointNet++ input features per point: RGB (0..1) then the unit normal."""


class NetOutput(NamedTuple):
    """Point-wise predictions, in the reference frame (the first view's camera), metres."""

    seg_logits: torch.Tensor
    """``(B, N, num_classes)`` class logits (0: background)."""
    centre_offsets: torch.Tensor
    """``(B, N, 3)`` predicted ``centre - point``."""
    keypoint_offsets: torch.Tensor
    """``(B, N, num_keypoints, 3)`` predicted ``keypoint_k - point``."""
    image_seg_logits: torch.Tensor | None = None
    """``(B, V, num_classes, H', W')`` per-pixel class logits of the PSPNet maps, where the
    network has ``cfg.image_seg_head`` (a training aid); else None."""


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameter elements of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def _check_batch(batch: Any) -> tuple[torch.Tensor, ...]:
    """The tensors the network reads from a ``MultiViewBatch`` (or any object with its fields)."""
    names = ("points", "rgb_points", "normals", "view_index", "pixel_uv", "images")
    missing = [n for n in names if not isinstance(getattr(batch, n, None), torch.Tensor)]
    if missing:
        raise ValueError(
            f"batch must carry tensors {names} (a MultiViewBatch); missing or not tensors: {missing}"
        )
    points, rgb, normals, view_index, pixel_uv, images = (getattr(batch, n) for n in names)
    if points.ndim != 3 or points.shape[-1] != 3 or not points.is_floating_point() or points.shape[1] == 0:
        raise ValueError(
            f"batch.points must be a floating (B, N, 3) tensor with N >= 1, "
            f"got {tuple(points.shape)} {points.dtype}"
        )
    B, N, _ = points.shape
    for name, t in (("rgb_points", rgb), ("normals", normals)):
        if t.shape != points.shape or not t.is_floating_point():
            raise ValueError(
                f"batch.{name} must be a floating {(B, N, 3)} tensor like points, "
                f"got {tuple(t.shape)} {t.dtype}"
            )
    if view_index.shape != (B, N) or view_index.is_floating_point():
        raise ValueError(
            f"batch.view_index must be an integer {(B, N)} tensor, "
            f"got {tuple(view_index.shape)} {view_index.dtype}"
        )
    if pixel_uv.shape != (B, N, 2) or pixel_uv.is_floating_point():
        raise ValueError(
            f"batch.pixel_uv must be an integer {(B, N, 2)} tensor, "
            f"got {tuple(pixel_uv.shape)} {pixel_uv.dtype}"
        )
    if images.ndim != 5 or images.shape[0] != B or images.shape[2] != 3 or images.shape[1] < 1:
        raise ValueError(
            f"batch.images must be a (B={B}, V, 3, H, W) tensor with V >= 1, got {tuple(images.shape)}"
        )
    devices = {t.device for t in (points, rgb, normals, view_index, pixel_uv, images)}
    if len(devices) > 1:
        raise ValueError(f"batch tensors must live on one device, got {sorted(map(str, devices))}")
    V, H, W = images.shape[1], images.shape[3], images.shape[4]
    bad = (view_index < 0) | (view_index >= V) | (pixel_uv[..., 0] < 0) | (pixel_uv[..., 0] >= W)
    bad |= (pixel_uv[..., 1] < 0) | (pixel_uv[..., 1] >= H)
    if bool(bad.any()):
        b, n = (int(i) for i in bad.nonzero()[0])
        raise ValueError(
            f"point {n} of sample {b} has view_index {int(view_index[b, n])} and pixel_uv "
            f"{pixel_uv[b, n].tolist()}, expected a view in 0..{V - 1} and (u, v) inside {W}x{H} images"
        )
    return points, rgb, normals, view_index, pixel_uv, images


class MV6DNet(nn.Module):
    """MV6D: PSPNet + PointNet++ + DenseFusion + point-wise heads (see the module docstring)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        if not isinstance(cfg, ModelConfig):
            raise ValueError(f"cfg must be a ModelConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.cnn = PSPNet(
            resnet_depth=cfg.resnet_depth,
            resnet_widths=cfg.resnet_widths,
            dilated=cfg.resnet_dilated,
            pool_sizes=cfg.psp_pool_sizes,
            branch_width=cfg.psp_branch_width,
            bottleneck_width=cfg.psp_bottleneck_width,
            up_widths=cfg.psp_up_widths,
            out_channels=cfg.rgb_feature_width,
            dropout=cfg.psp_dropout,
        )
        self.pointnet = PointNet2MSG(
            POINT_FEATURE_CHANNELS, cfg.sa_levels, cfg.fp_mlps, cfg.sampling, normalize_xyz=cfg.normalize_xyz
        )
        self.fusion = DenseFusion(
            cfg.rgb_feature_width,
            self.pointnet.out_channels,
            cfg.fusion_point_width,
            cfg.fusion_global_widths,
        )
        self.heads = MV6DHeads(self.fusion.out_channels, cfg.head_widths, cfg.num_classes, cfg.num_keypoints)
        self.image_seg = nn.Conv2d(cfg.rgb_feature_width, cfg.num_classes, 1) if cfg.image_seg_head else None
        # Run by mv6d.inference on each found object, not by forward (it needs the voted centres).
        self.object_net = None if cfg.object_net is None else ObjectKeypointNet(cfg.object_net)
        self.object_refiner = None if cfg.object_refiner is None else ObjectKeypointNet(cfg.object_refiner)

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """Per-pixel RGB features of every view.

        Args:
            images: ``(B, V, 3, H, W)`` RGB, 0..1, full resolution.

        Returns:
            ``(B, V, rgb_feature_width, H', W')``, the maps of the images resized by
            ``cfg.image_scale``.
        """
        B, V, _, H, W = images.shape
        x = images.reshape(B * V, 3, H, W)
        if self.cfg.image_scale != 1.0:
            size = (max(1, round(H * self.cfg.image_scale)), max(1, round(W * self.cfg.image_scale)))
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)
        maps = self.cnn(x)
        return maps.reshape(B, V, *maps.shape[1:])

    def forward(self, batch: Any, image_maps: torch.Tensor | None = None) -> NetOutput:
        """
        Args:
            batch: a ``MultiViewBatch`` (or any object with its fields): ``points (B, N, 3)``
                metres in the reference frame, ``rgb_points (B, N, 3)`` 0..1, ``normals (B, N, 3)``,
                ``view_index (B, N)`` int, ``pixel_uv (B, N, 2)`` int (full resolution),
                ``images (B, V, 3, H, W)`` 0..1.
            image_maps: ``(B, V, rgb_feature_width, H', W')`` the output of
                :meth:`image_features` for ``batch.images``, when the caller kept it: a view's
                maps depend on its image alone (not on the camera poses nor on the other views),
                so an interactive caller re-running on other poses or view subsets skips the CNN.

        Returns:
            :class:`NetOutput`.
        """
        points, rgb, normals, view_index, pixel_uv, images = _check_batch(batch)
        if image_maps is None:
            maps = self.image_features(images)
        else:
            expected = (*images.shape[:2], self.cfg.rgb_feature_width)
            if image_maps.ndim != 5 or tuple(image_maps.shape[:3]) != expected:
                raise ValueError(
                    f"image_maps must have shape (B, V, C, H', W') = {expected} + (H', W'), "
                    f"got {tuple(image_maps.shape)}"
                )
            maps = image_maps
        rgb_features = gather_pixel_features(maps, view_index, pixel_uv, tuple(images.shape[-2:]))
        point_features = torch.cat([rgb, normals], dim=-1).transpose(1, 2)
        geometry_features = self.pointnet(points, point_features)
        fused = self.fusion(rgb_features, geometry_features)
        image_seg_logits = None if self.image_seg is None else self.image_segmentation(maps)
        return NetOutput(*self.heads(fused), image_seg_logits=image_seg_logits)

    def image_segmentation(self, maps: torch.Tensor) -> torch.Tensor:
        """Per-pixel class logits of the image-segmentation head (``cfg.image_seg_head``).

        Args:
            maps: ``(B, V, rgb_feature_width, H', W')`` from :meth:`image_features`.

        Returns:
            ``(B, V, num_classes, H', W')``.
        """
        if self.image_seg is None:
            raise ValueError("this network has no image-segmentation head (ModelConfig.image_seg_head=False)")
        return self.image_seg(maps.flatten(0, 1)).unflatten(0, tuple(maps.shape[:2]))
