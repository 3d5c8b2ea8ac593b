"""The earlier forms that ``benchmarks/bench_model.py --impl old`` times against the package give
the package's results, so that its old/new ratios compare the same work."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_model  # noqa: E402

from mv6d.model import MV6DNet, channels_last, object_keypoints  # noqa: E402
from mv6d.model.heads import MV6DHeads  # noqa: E402
from mv6d.model.pspnet import PSPNet  # noqa: E402
from mv6d.pose import appearance  # noqa: E402


def test_the_old_colour_score_gives_the_new_scores():
    rng = np.random.default_rng(0)
    surface = rng.normal(size=(2000, 3)) * 0.03
    model = appearance.AppearanceModel(surface, rng.random((2000, 3)), np.zeros(3), np.eye(3)[None])
    points = surface[:400] + rng.normal(0, 0.002, (400, 3))
    rgb = np.clip(model.colours[:400] + rng.normal(0, 0.1, (400, 3)), 0, 1)
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])])
    t = rng.normal(0, 0.003, (3, 3))
    new = appearance.colour_agreements(points, rgb, R, t, model)
    old = bench_model._two_pass_colour_agreements(points, rgb, R, t, model)
    assert np.isfinite(new).all()
    np.testing.assert_allclose(old, new, atol=1e-12)


def test_old_ops_switch_the_heads_and_object_networks_back_and_restore_them():
    cfg = bench_model.model_config("cpu")
    torch.manual_seed(0)
    net = MV6DNet(cfg).eval()
    batch = bench_model.synthetic_batch(cfg, 1, 1)
    with torch.no_grad():
        new = net(batch)
        with bench_model.pointnet_ops("old"):
            assert MV6DHeads.forward is bench_model._conv_heads_forward
            assert not channels_last.foldable(net.heads.centre[0])
            assert object_keypoints.colour_agreements is bench_model._two_pass_colour_agreements
            assert not PSPNet.channels_last_training
            old = net(batch)
    assert PSPNet.channels_last_training
    assert MV6DHeads.forward is not bench_model._conv_heads_forward
    assert object_keypoints.colour_agreements is appearance.colour_agreements
    assert channels_last.foldable(net.heads.centre[0])
    for name in ("seg_logits", "centre_offsets", "keypoint_offsets"):
        torch.testing.assert_close(getattr(old, name), getattr(new, name), rtol=1e-4, atol=1e-5)

