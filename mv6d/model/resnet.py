"""BasicBlock ResNet-18/34 backbone (He et al. 2016), optionally dilated as in PSPNet.

Module and parameter names follow torchvision's ``resnet18``/``resnet34`` (``conv1``, ``bn1``,
``layer1.0.conv1`` ..., ``downsample.0``/``downsample.1``), so a torchvision state dict maps onto
it key by key (:func:`load_torchvision_resnet34_weights`). There is no ``fc`` head: the network
returns the stage-4 feature map.

Dilated variant: stages 3 and 4 keep the resolution of stage 2 and dilate their 3x3
convolutions by 2 and 4 instead (output stride 8, as PSPNet's dilated ResNet); the weights have
the same shapes either way.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["BLOCKS_PER_STAGE", "BasicBlock", "Projection", "ResNet", "load_torchvision_resnet34_weights"]

BLOCKS_PER_STAGE: dict[int, tuple[int, int, int, int]] = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}
"""BasicBlocks in each of the four stages, by depth."""

TORCHVISION_WIDTHS = (64, 128, 256, 512)
"""Stage widths of torchvision's ResNet-18/34."""


class Projection(nn.Sequential):
    """The residual branch's 1x1 strided convolution + batch norm (``downsample.0``/``.1``).

    On channels-last memory it samples every ``stride``-th pixel first and convolves at stride 1
    (the same products): oneDNN's AVX2 kernel for the weight gradient of a strided 1x1
    convolution on channels-last memory with fewer than 8 input channels writes past its
    buffer (heap corruption, hangs or wrong gradients; reported upstream as
    uxlfoundation/oneDNN#6035 on GitHub), and a stride-1 1x1 convolution does
    not use that path."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__(nn.Conv2d(in_channels, out_channels, 1, stride, bias=False), nn.BatchNorm2d(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv, bn = self[0], self[1]
        sh, sw = conv.stride
        if (sh, sw) != (1, 1) and x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous():
            return bn(F.conv2d(x[:, :, ::sh, ::sw], conv.weight))
        return bn(conv(x))


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and a residual connection (1x1 projection when the
    shape changes)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(
            in_channels, out_channels, 3, stride, padding=dilation, dilation=dilation, bias=False
        )
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(
            out_channels, out_channels, 3, 1, padding=dilation, dilation=dilation, bias=False
        )
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = Projection(in_channels, out_channels, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """ResNet-18/34 feature extractor: stem (7x7/2 conv, 3x3/2 max pool) and four stages."""

    def __init__(
        self, depth: int = 34, widths: Sequence[int] = TORCHVISION_WIDTHS, dilated: bool = False
    ) -> None:
        """
        Args:
            depth: 18 or 34.
            widths: channels of the four stages; the stem has ``widths[0]``.
            dilated: dilate stages 3 and 4 instead of striding them (output stride 8, not 32).
        """
        super().__init__()
        if depth not in BLOCKS_PER_STAGE:
            raise ValueError(f"depth must be one of {sorted(BLOCKS_PER_STAGE)}, got {depth!r}")
        if len(widths) != 4 or not all(isinstance(w, int) and w >= 1 for w in widths):
            raise ValueError(f"widths must be 4 ints >= 1, got {tuple(widths)!r}")
        self.depth = depth
        self.widths = tuple(widths)
        self.dilated = dilated
        self.conv1 = nn.Conv2d(3, widths[0], 7, 2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(widths[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, padding=1)
        strides = (1, 2, 1, 1) if dilated else (1, 2, 2, 2)
        dilations = (1, 1, 2, 4) if dilated else (1, 1, 1, 1)
        in_channels = widths[0]
        for i, (blocks, width, stride, dilation) in enumerate(
            zip(BLOCKS_PER_STAGE[depth], widths, strides, dilations), start=1
        ):
            layer = [BasicBlock(in_channels, width, stride, dilation)]
            layer += [BasicBlock(width, width, 1, dilation) for _ in range(blocks - 1)]
            setattr(self, f"layer{i}", nn.Sequential(*layer))
            in_channels = width
        self.out_channels = widths[3]
        self.output_stride = 8 if dilated else 32

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """
        Args:
            images: ``(B, 3, H, W)`` normalised images; on channels-last memory the whole
                backbone runs on it.

        Returns:
            ``(B, widths[3], ceil(H / s), ceil(W / s))`` features, ``s = output_stride``
            (exactly so when ``H`` and ``W`` are multiples of ``s``).
        """
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
        x = self.relu(self.bn1(self.conv1(images)))
        # Max pooling is several times faster on channels-last memory on the CPU (same values);
        # the stages then run on the layout of the input.
        x = self.maxpool(x.contiguous(memory_format=torch.channels_last))
        if not images.is_contiguous(memory_format=torch.channels_last):
            x = x.contiguous()
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def load_torchvision_resnet34_weights(backbone: ResNet, path: str | PathLike) -> None:
    """Copy a torchvision-format ResNet-34 state dict file onto ``backbone`` (in place).

    The file is read with ``torch.load(path, map_location="cpu", weights_only=True)`` and must
    hold torchvision's keys (``conv1.weight``, ``bn1.*``, ``layer1.0.conv1.weight``, ...,
    ``layer2.0.downsample.0.weight``, ...); the classifier ``fc.*`` is ignored, and missing
    ``*.num_batches_tracked`` counters (old files) start at 0. Dilation does not
    change weight shapes, so the weights fit the dilated backbone too. Tensors are copied onto
    the backbone's device and dtype.

    Args:
        backbone: a ``ResNet(depth=34, widths=(64, 128, 256, 512))``.
        path: the ``.pth`` file.

    Raises:
        ValueError: the backbone is not a standard-width ResNet-34, the file is not a state dict,
            keys are missing or unexpected, or a tensor has the wrong shape.
    """
    if not isinstance(backbone, ResNet) or backbone.depth != 34 or backbone.widths != TORCHVISION_WIDTHS:
        got = (backbone.depth, backbone.widths) if isinstance(backbone, ResNet) else type(backbone).__name__
        raise ValueError(f"backbone must be a ResNet of depth 34 and widths {TORCHVISION_WIDTHS}, got {got}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path} must hold a state dict of tensors, got {type(state).__name__}")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = backbone.state_dict()
    # Files saved before PyTorch 0.4 (torchvision's original resnet34 release) lack the
    # batch-norm step counters; they only matter for momentum=None.
    for k in own:
        if k.endswith("num_batches_tracked") and k not in state:
            state[k] = torch.zeros_like(own[k])
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:

        def first(keys: list[str]) -> str:
            return f"{keys[:5]}{' ...' if len(keys) > 5 else ''}"

        raise ValueError(
            f"{path} is not a torchvision resnet34 state dict: missing keys {first(missing)}, "
            f"unexpected keys {first(unexpected)}"
        )
    wrong = [
        f"{k}: {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
        for k in own
        if state[k].shape != own[k].shape
    ]
    if wrong:
        raise ValueError(f"{path}: tensors of the wrong shape (file vs backbone): {wrong[:5]}")
    backbone.load_state_dict(state, strict=True)
