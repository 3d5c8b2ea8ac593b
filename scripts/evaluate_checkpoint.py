"""Evaluate a checkpoint on held-out scenes for several view counts and write a JSON summary.

Used to write ``assets/checkpoints/<name>.eval.json`` for the shipped checkpoint. It is a thin
driver over ``mv6d.train.trainer.evaluate`` (the same code as the periodic evaluation in training);
the full evaluation command with baselines and plots is ``mv6d eval`` (issue 5).

    python scripts/evaluate_checkpoint.py --checkpoint assets/checkpoints/mv6d_cpu_movingcam.pt \
        --data data/mv-ycb-fixcam --views 1 3 --scenes 50 --out eval.json
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import tyro


@dataclass
class Args:
    checkpoint: Path
    """Checkpoint file (latest.pt of a run, or a shipped one)."""
    data: Path
    """Dataset root with a test split."""
    views: tuple[int, ...] = (1, 3)
    """View counts to evaluate; each uses the first combination of cameras (0, 1, ...)."""
    scenes: int = 50
    """Number of test scenes (the first ones by id)."""
    camera_poses: str = "true"
    """Camera poses given to the model: "true" or "nominal" (WiggleCam)."""
    out: Path | None = None
    """JSON file for the summary; printed only when not given."""


def main(args: Args) -> None:
    import torch

    from mv6d.data.dataset import LoaderConfig, MultiViewDataset
    from mv6d.data.format import load_split_json
    from mv6d.data.models import load_object_models
    from mv6d.inference import InferenceConfig
    from mv6d.train.checkpoint import load_model
    from mv6d.train.trainer import evaluate, model_info

    torch.set_num_threads(2)
    model, cfg = load_model(args.checkpoint)
    models = load_object_models()
    info = model_info(models)
    test_ids = load_split_json(args.data)["test"][: args.scenes]
    if not test_ids:
        raise SystemExit(f"{args.data} has no test scenes")
    summary: dict = {
        "checkpoint": str(args.checkpoint),
        "data": str(args.data),
        "scenes": test_ids,
        "camera_poses": args.camera_poses,
        "points_per_view": cfg.points_per_view,
        "views": {},
    }
    for v in args.views:
        dataset = MultiViewDataset(
            args.data, "test", models, {v: [tuple(range(v))]},
            LoaderConfig(points_per_view=cfg.points_per_view, camera_poses=args.camera_poses), scene_ids=test_ids,
        )
        start = time.perf_counter()
        reports = evaluate(model, dataset, info, InferenceConfig())
        seconds = time.perf_counter() - start
        report, _ = reports[v]
        print(f"\n## {args.data.name}, {v} view(s), {len(test_ids)} scenes ({seconds:.0f} s)\n")
        print(report.to_markdown())
        summary["views"][str(v)] = {"report": report.to_dict(), "seconds": round(seconds, 1)}
    if args.out:
        args.out.write_text(json.dumps(summary, indent=1) + "\n")
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main(tyro.cli(Args))
