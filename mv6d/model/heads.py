"""Point-wise heads of MV6D: semantic segmentation, centre offsets and keypoint offsets.

Each head is a shared MLP (1x1 conv1d + batch norm + ReLU per hidden width) ending in a linear
1x1 conv1d. Offsets follow ``mv6d/conventions.md``: ``offset = target - point``, metres.

In eval mode the three heads run on channels-last points as matrix products, each batch norm
folded into its convolution and their first layers (which read the same features) as one
(``mv6d.model.channels_last``); training runs the layers themselves.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from mv6d.model import channels_last
from mv6d.model.pointnet2 import SharedMLP

__all__ = ["PointwiseHead", "MV6DHeads"]


class PointwiseHead(nn.Sequential):
    """Shared MLP ``(B, in_channels, N) -> (B, out_channels, N)``."""

    def __init__(self, in_channels: int, widths: Sequence[int], out_channels: int) -> None:
        hidden = SharedMLP(in_channels, widths, dims=1)
        super().__init__(hidden, nn.Conv1d(hidden.out_channels, out_channels, 1))
        self.out_channels = out_channels


class MV6DHeads(nn.Module):
    """The three heads on the fused point features."""

    def __init__(self, in_channels: int, widths: Sequence[int], num_classes: int, num_keypoints: int) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.num_keypoints = num_keypoints
        self.segmentation = PointwiseHead(in_channels, widths, num_classes)
        self.centre = PointwiseHead(in_channels, widths, 3)
        self.keypoints = PointwiseHead(in_channels, widths, 3 * num_keypoints)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """
        Args:
            features: ``(B, in_channels, N)`` fused point features.

        Returns:
            ``seg_logits (B, N, num_classes)``, ``centre_offsets (B, N, 3)`` and
            ``keypoint_offsets (B, N, num_keypoints, 3)`` (channel ``3 k + j`` is coordinate ``j``
            of keypoint ``k``), metres.
        """
        if features.ndim != 3 or features.shape[1] != self.in_channels:
            raise ValueError(f"features must be (B, {self.in_channels}, N), got {tuple(features.shape)}")
        B, _, N = features.shape
        heads = (self.segmentation, self.centre, self.keypoints)
        if self.training or not all(channels_last.foldable(h[0]) for h in heads):
            # contiguous point-major outputs, so that callers may .view() them
            seg = self.segmentation(features).transpose(1, 2).contiguous()
            centre = self.centre(features).transpose(1, 2).contiguous()
            keypoints = self.keypoints(features).transpose(1, 2).contiguous()
            return seg, centre, keypoints.view(B, N, self.num_keypoints, 3)
        # eval: folded layers on channels-last points, the heads' first layers as one product
        folded = [channels_last.folded_layers(h[0]) for h in heads]
        first = torch.matmul(features.transpose(1, 2), torch.cat([f[0][0] for f in folded]).T)  # (B, N, sum C)
        first += torch.cat([f[0][1] for f in folded])
        parts = first.relu_().view(B * N, -1).split([f[0][0].shape[0] for f in folded], dim=1)
        outs = []
        for head, layers, x in zip(heads, folded, parts):
            for weight, bias in layers[1:]:
                x = nn.functional.linear(x, weight, bias).relu_()
            outs.append(nn.functional.linear(x, head[1].weight.flatten(1), head[1].bias).view(B, N, -1))
        return outs[0], outs[1], outs[2].view(B, N, self.num_keypoints, 3)
