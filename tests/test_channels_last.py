"""Shared MLPs as matrix products on channels-last points (mv6d.model.channels_last) against
the 1x1 convolutions they replace (eval mode, batch norm folded)."""

from __future__ import annotations

import copy

import pytest
import torch

from mv6d.model import channels_last
from mv6d.model.heads import MV6DHeads
from mv6d.model.pointnet2 import SharedMLP


def _perturb_norms(module: torch.nn.Module, seed: int) -> None:
    """Batch-norm statistics and affine parameters away from the identity."""
    g = torch.Generator().manual_seed(seed)
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.5, 0.5, generator=g)
            m.running_var.uniform_(0.5, 2.0, generator=g)
            m.weight.data.uniform_(0.5, 1.5, generator=g)
            m.bias.data.uniform_(-0.2, 0.2, generator=g)


def _conv_heads(heads: MV6DHeads, features: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The three heads as the convolution modules compute them, point-major."""
    B, _, N = features.shape
    return (
        heads.segmentation(features).transpose(1, 2),
        heads.centre(features).transpose(1, 2),
        heads.keypoints(features).transpose(1, 2).reshape(B, N, heads.num_keypoints, 3),
    )


@pytest.mark.parametrize("widths", [(32, 16), (24,)])
def test_heads_fold_their_batch_norms_in_eval_mode_and_train_as_convolutions(widths):
    torch.manual_seed(0)
    heads = MV6DHeads(40, widths, num_classes=5, num_keypoints=4)
    _perturb_norms(heads, 2)
    heads.eval()
    features = torch.randn(2, 40, 500)
    with torch.no_grad():
        for a, b in zip(heads(features), _conv_heads(heads, features)):
            assert a.shape == b.shape and a.is_contiguous()
            assert torch.allclose(a, b, atol=1e-5)
    reference = copy.deepcopy(heads).train()
    heads.train()  # the layers themselves: batch statistics, running ones updated
    x_new, x_ref = features.clone().requires_grad_(), features.clone().requires_grad_()
    new, ref = heads(x_new), _conv_heads(reference, x_ref)
    for a, b in zip(new, ref):
        assert torch.equal(a, b) and a.is_contiguous()
    sum(o.square().sum() for o in new).backward()
    assert x_new.grad is not None and all(p.grad is not None for p in heads.parameters())
    for p, q in zip(heads.buffers(), reference.buffers()):
        assert torch.equal(p, q)


def test_pooled_folded_mlp_is_the_max_pool_of_the_convolutions_in_any_chunks():
    torch.manual_seed(0)
    mlp = SharedMLP(9, (16, 32, 48), dims=1)
    _perturb_norms(mlp, 3)
    mlp.eval()
    x = torch.randn(11, 37, 9)
    with torch.no_grad():
        reference = mlp(x.transpose(1, 2)).amax(dim=2)  # the convolutions
        for rows in (1, 37, 100, 10_000):  # one crop per chunk, partial chunks, all at once
            assert torch.allclose(channels_last.pooled_folded_mlp(mlp, x, rows_per_chunk=rows), reference, atol=1e-5)
    assert channels_last.foldable(mlp)
    assert not channels_last.foldable(torch.nn.Sequential(torch.nn.Conv1d(3, 4, 1), torch.nn.BatchNorm1d(4), torch.nn.ReLU()))
    assert not channels_last.foldable(torch.nn.Sequential())


def test_pooled_folded_mlp_rejects_unbatched_points():
    with pytest.raises(ValueError, match=r"\(B, P, C\)"):
        channels_last.pooled_folded_mlp(SharedMLP(3, (4,)), torch.zeros(5, 3))
