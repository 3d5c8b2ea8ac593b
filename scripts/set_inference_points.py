"""Store the points per view a checkpoint is run with at inference (mv6d eval, launch.py and the
workbench read it; an explicit --points-per-view still wins):

    python scripts/set_inference_points.py assets/checkpoints/mv6d_cpu_movingcam.pt --points 2048
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from mv6d.train.checkpoint import load_model, set_inference_points


@dataclass
class Args:
    checkpoint: tyro.conf.Positional[Path]
    """Checkpoint file to change."""
    points: int | None = None
    """Points per view at inference; omitted: back to the points it was trained with."""
    out: Path | None = None
    """File to write; default: the checkpoint itself."""


def main(args: Args) -> Path:
    written = set_inference_points(args.checkpoint, args.points, args.out)
    cfg = load_model(written)[1]
    print(f"{written}: {cfg.inference_points} points per view at inference (trained with {cfg.points_per_view})")
    return written


if __name__ == "__main__":
    main(tyro.cli(Args))
