"""The checkpoint shipped in assets/ loads safely, matches the cpu preset and runs."""

from __future__ import annotations

import json

import torch

from mv6d.assets import SHIPPED_CHECKPOINT
from mv6d.model.config import model_config
from mv6d.train.checkpoint import load_checkpoint, load_model

SUMMARY = SHIPPED_CHECKPOINT.with_name(SHIPPED_CHECKPOINT.stem + ".eval.json")


def test_shipped_checkpoint_loads_and_runs():
    model, cfg = load_model(SHIPPED_CHECKPOINT, expected_cfg=model_config("cpu"))
    data = load_checkpoint(SHIPPED_CHECKPOINT)  # weights_only=True inside
    summary = json.loads(SUMMARY.read_text())
    assert data["step"] == summary["step"]
    # It carries its object keypoint network and refiner (mv6d train-objects), and the optimiser
    # state of its point-wise training, so that training resumes.
    assert cfg.object_net is not None and model.object_net is not None
    assert cfg.object_refiner is not None and model.object_refiner is not None
    assert data["optimizer"] is not None and data["extra"]["object_net"]["epoch"] >= 1
    assert data["extra"]["object_refiner"]["epoch"] >= 1
    # A forward pass on a small random 2-view input gives finite outputs of the right shapes.
    g = torch.Generator().manual_seed(0)
    B, V, N, H, W = 1, 2, 256, 48, 64
    batch = type("Batch", (), {})()
    batch.points = torch.randn(B, N, 3, generator=g) * 0.1 + torch.tensor([0.0, 0.0, 0.7])
    batch.rgb_points = torch.rand(B, N, 3, generator=g)
    batch.normals = torch.nn.functional.normalize(torch.randn(B, N, 3, generator=g), dim=-1)
    batch.view_index = torch.randint(0, V, (B, N), generator=g)
    batch.pixel_uv = torch.stack([torch.randint(0, W, (B, N), generator=g), torch.randint(0, H, (B, N), generator=g)], -1)
    batch.images = torch.rand(B, V, 3, H, W, generator=g)
    with torch.no_grad():
        out = model(batch)
    assert out.seg_logits.shape == (B, N, cfg.num_classes)
    assert out.keypoint_offsets.shape == (B, N, cfg.num_keypoints, 3)
    assert all(torch.isfinite(t).all() for t in out if t is not None)
