"""The ``mv6d`` command line: one entry point, one sub-command per module of this package.

Each sub-command module keeps its heavy imports (torch, open3d, pyrender) inside the function so
that ``mv6d --help`` answers at once.
"""

from __future__ import annotations

from typing import Callable

import tyro

from mv6d.cli.compare import compare
from mv6d.cli.doctor import doctor
from mv6d.cli.eval import eval_checkpoint
from mv6d.cli.generate import generate
from mv6d.cli.keypoints import keypoints
from mv6d.cli.show_scene import show_scene
from mv6d.cli.train import train
from mv6d.cli.train_objects import train_objects

SUBCOMMANDS: dict[str, Callable[..., object]] = {
    "compare": compare,
    "doctor": doctor,
    "eval": eval_checkpoint,
    "generate": generate,
    "keypoints": keypoints,
    "show-scene": show_scene,
    "train": train,
    "train-objects": train_objects,
}


def main() -> None:
    """Entry point of the ``mv6d`` console script."""
    result = tyro.extras.subcommand_cli_from_dict(
        SUBCOMMANDS,
        prog="mv6d",
        description="MV6D: multi-view 6D pose estimation on RGB-D frames.",
    )
    if isinstance(result, int) and result != 0:
        raise SystemExit(result)
