"""Shared MLPs in eval mode as matrix products on channels-last points ``(..., C)``.

Why: on the CPU a 1x1 ``conv1d`` over ``(B, C, N)`` takes a slower path than one matrix product
over ``(B * N, C)``, and each 1x1 convolution and the batch norm after it fold into one linear
layer (one memory pass instead of three). The results are the layers' to float rounding
(``tests/test_channels_last.py``); the weights stay the convolutions'. Training runs the layers
themselves (batch statistics).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["foldable", "folded_layers", "pooled_folded_mlp"]

POOL_ROWS_PER_CHUNK = 2048
"""Points per chunk of :func:`pooled_folded_mlp`: the widest layer's output of a chunk (2,048 x
512 floats, 4 MB) stays in the cache between the product and the max pool."""


def foldable(mlp: nn.Sequential) -> bool:
    """True for a stack of (1x1 conv without bias, batch norm with running statistics, ReLU)."""
    layers = list(mlp)
    return len(layers) > 0 and len(layers) % 3 == 0 and all(
        isinstance(c, nn.Conv1d) and c.bias is None and c.groups == 1 and c.kernel_size == (1,)
        and isinstance(n, nn.BatchNorm1d) and n.running_mean is not None
        and isinstance(r, nn.ReLU)
        for c, n, r in zip(layers[::3], layers[1::3], layers[2::3])
    )


def folded_layers(mlp: nn.Sequential) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per (conv, batch norm) pair of a :func:`foldable` ``mlp`` the weight ``(C_out, C_in)`` and
    bias ``(C_out,)`` of the one linear layer it is in eval mode."""
    layers = list(mlp)
    out = []
    for conv, norm in zip(layers[::3], layers[1::3]):
        scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
        out.append((conv.weight.flatten(1) * scale[:, None], norm.bias - norm.running_mean * scale))
    return out


def pooled_folded_mlp(mlp: nn.Sequential, x: torch.Tensor, rows_per_chunk: int = POOL_ROWS_PER_CHUNK) -> torch.Tensor:
    """A :func:`foldable` ``mlp`` in eval mode on channels-last points ``x (B, P, C_in)``,
    max-pooled over the points: ``(B, C_out)``. In chunks of crops, the last layer's bias and
    ReLU after the max pool: both are monotone per channel, so
    ``max_p relu(y_p + b) = relu(max_p y_p + b)`` holds in floating point too, and the widest
    tensor is written once and read once."""
    layers = folded_layers(mlp)
    *hidden, (last_w, last_b) = layers
    if x.ndim != 3:
        raise ValueError(f"x must be (B, P, C), got {tuple(x.shape)}")
    step = max(1, rows_per_chunk // max(1, x.shape[1]))
    pooled = []
    for chunk in x.split(step):
        for weight, bias in hidden:
            chunk = F.linear(chunk, weight, bias).relu_()
        pooled.append(torch.matmul(chunk, last_w.T).amax(dim=1))
    return (torch.cat(pooled) + last_b).relu_()
