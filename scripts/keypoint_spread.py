"""Has a checkpoint learned orientations? Keypoint spread and projection on a few scenes.

    python scripts/keypoint_spread.py --checkpoint assets/checkpoints/mv6d_cpu_movingcam.pt \
        --data data/mv-ycb-movingcam --split test --scenes 20 --views 1

Prints the keypoint L1 (the loss's keypoint term), the L1 of "every keypoint at the predicted
centre", and the spread and projection of ``mv6d.eval.keypoint_stats`` (0 and 0 for a network that
votes every keypoint at the centre, 1 and 1 for a perfect one), on the scenes' ground-truth
foreground points. Cheap (a forward pass per scene): run it on training checkpoints long before
ADD(-S) moves.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
import tyro

from mv6d.data import format as fmt
from mv6d.data.dataset import LoaderConfig, MultiViewDataset, collate_multiview
from mv6d.data.models import dataset_models_dir, load_object_models
from mv6d.eval.keypoint_stats import keypoint_direction_stats
from mv6d.train.checkpoint import load_model


@dataclass
class Args:
    checkpoint: Path
    """A checkpoint of ``mv6d train``."""
    data: Path
    """Dataset root."""
    split: Literal["train", "test"] = "test"
    """Split the scenes come from."""
    scenes: int = 20
    """The split's first this many scenes."""
    views: int = 1
    """Views per sample: the scene's views 0..views-1."""
    models: Path | None = None
    """Object models; None: DATA/models where it exists, else the project's assets/models."""


def main(args: Args) -> None:
    model, cfg = load_model(args.checkpoint)
    models_dir = args.models if args.models is not None else dataset_models_dir(args.data)
    scene_ids = fmt.load_split_json(args.data)[args.split][: args.scenes]
    if not scene_ids:
        raise SystemExit(f"{args.data} has no {args.split} scenes")
    dataset = MultiViewDataset(
        args.data, args.split, load_object_models(models_dir), [tuple(range(args.views))],
        LoaderConfig(points_per_view=cfg.points_per_view), scene_ids=scene_ids,
    )  # fmt: skip
    parts: list[list[torch.Tensor]] = [[], [], [], []]
    with torch.no_grad():
        for i in range(len(dataset)):
            batch = collate_multiview([dataset[i]])
            out = model(batch)
            fg = batch.labels[0] > 0
            for acc, value in zip(parts, (out.keypoint_offsets, out.centre_offsets, batch.keypoint_offsets, batch.centre_offsets)):
                acc.append(value[0][fg])
    stats = keypoint_direction_stats(*(torch.cat(p) for p in parts))
    print(f"{args.checkpoint}: {len(dataset)} {args.split} scenes x {args.views} view(s), {stats.points} foreground points")
    print(f"keypoint L1 {stats.keypoint_l1_m * 1000:.1f} mm (all keypoints at the predicted centre: "
          f"{stats.centre_vote_l1_m * 1000:.1f} mm); spread {stats.spread:.3f}; projection {stats.projection:.3f}")  # fmt: skip


if __name__ == "__main__":
    main(tyro.cli(Args))
