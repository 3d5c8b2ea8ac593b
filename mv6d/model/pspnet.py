"""PSPNet (Zhao et al. 2017) image encoder-decoder giving per-pixel RGB features.

ResNet backbone (:mod:`mv6d.model.resnet`), pyramid pooling over several grid sizes, then
``len(up_widths)`` x2 upsampling stages and a 1x1 convolution to the feature width, as in
PVN3D/MV6D. With the dilated backbone (output stride 8) and three stages, the features have the
resolution of the network's input image. Every view goes through the same network: views are
stacked along the batch axis by the caller.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from mv6d.model.resnet import ResNet

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "PyramidPooling", "UpsampleStage", "PSPNet"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
"""Per-channel RGB mean (0..1 scale) subtracted before the backbone, as torchvision's weights expect."""
IMAGENET_STD = (0.229, 0.224, 0.225)
"""Per-channel RGB standard deviation the images are divided by."""


class PyramidPooling(nn.Module):
    """Average-pool the features onto several grids, project each, upsample back, concat, fuse."""

    def __init__(self, in_channels: int, branch_width: int, out_channels: int, sizes: Sequence[int]) -> None:
        """
        Args:
            in_channels: backbone feature channels.
            branch_width: channels of each pooled branch (a 1x1 convolution with bias; no batch
                norm, which a 1x1 grid of a single image could not normalise).
            out_channels: channels after the fusing 1x1 convolution + batch norm + ReLU.
            sizes: grid size of each branch.
        """
        super().__init__()
        self.branches = nn.ModuleList(
            nn.Sequential(nn.AdaptiveAvgPool2d(s), nn.Conv2d(in_channels, branch_width, 1)) for s in sizes
        )
        self.fuse = nn.Sequential(
            nn.Conv2d(in_channels + len(sizes) * branch_width, out_channels, 1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in_channels, h, w)`` -> ``(B, out_channels, h, w)``."""
        size = x.shape[-2:]
        pyramid = [
            F.interpolate(b(x), size=size, mode="bilinear", align_corners=False) for b in self.branches
        ]
        return self.fuse(torch.cat([x, *pyramid], dim=1))


class UpsampleStage(nn.Sequential):
    """Bilinear x2 upsampling, then 3x3 convolution + batch norm + ReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
            nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


class PSPNet(nn.Module):
    """Per-pixel RGB features: ResNet, pyramid pooling, x2 upsampling stages, 1x1 projection."""

    channels_last_training: bool = True
    """Run training-mode passes on channels-last memory: oneDNN's convolutions are faster there
    on the CPU (the same results to float rounding; the cpu preset's training step 1.09x at 1
    thread, 1.12x at 2). Eval keeps the contiguous layout, that of the published results;
    channels-last would take a 3-view scene's CNN from 36 to 31 ms on 2 threads."""

    def __init__(
        self,
        resnet_depth: int = 34,
        resnet_widths: Sequence[int] = (64, 128, 256, 512),
        dilated: bool = True,
        pool_sizes: Sequence[int] = (1, 2, 3, 6),
        branch_width: int = 512,
        bottleneck_width: int = 1024,
        up_widths: Sequence[int] = (256, 64, 64),
        out_channels: int = 128,
        dropout: tuple[float, float] = (0.3, 0.15),
    ) -> None:
        """
        Args:
            resnet_depth, resnet_widths, dilated: the backbone (:class:`ResNet`).
            pool_sizes, branch_width, bottleneck_width: the pyramid pooling.
            up_widths: channels of each x2 upsampling stage.
            out_channels: feature channels per pixel.
            dropout: ``Dropout2d`` probability after the pyramid and after each upsampling stage.
        """
        super().__init__()
        self.backbone = ResNet(resnet_depth, resnet_widths, dilated)
        self.pyramid = PyramidPooling(self.backbone.out_channels, branch_width, bottleneck_width, pool_sizes)
        self.pyramid_dropout = nn.Dropout2d(dropout[0])
        stages: list[nn.Module] = []
        in_channels = bottleneck_width
        for width in up_widths:
            stages += [UpsampleStage(in_channels, width), nn.Dropout2d(dropout[1])]
            in_channels = width
        self.up = nn.Sequential(*stages)
        self.final = nn.Conv2d(in_channels, out_channels, 1)
        self.out_channels = out_channels
        self.output_stride = self.backbone.output_stride / 2 ** len(up_widths)
        """Input pixels per feature pixel along each axis (1.0 for the paper's network)."""
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """
        Args:
            images: ``(B, 3, H, W)`` RGB, 0..1 (normalised with the ImageNet statistics here).

        Returns:
            ``(B, out_channels, H', W')`` features, ``H' ~ H / output_stride`` (exact when ``H``
            and ``W`` are multiples of the backbone's output stride); on channels-last memory
            in training mode.
        """
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
        x = (images - self.mean.to(images.dtype)) / self.std.to(images.dtype)
        if self.training and self.channels_last_training:
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.pyramid_dropout(self.pyramid(self.backbone(x)))
        return self.final(self.up(x))
