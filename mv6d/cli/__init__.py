"""The ``mv6d`` command line: one entry point, one sub-command per module of this package.

Each sub-command module keeps its heavy imports (torch, open3d, pyrender) inside the function so
that ``mv6d --help`` answers at once.

Exit statuses: 0 done; 1 done, but some inputs failed and were reported (e.g. unreadable
scenes of ``mv6d eval``, listed in its output); 2 bad input (a flag, a file, a checkpoint): one
line ``mv6d SUB: message`` on stderr and nothing written; 130 interrupted. ``MV6D_DEBUG=1`` shows
the traceback of a bad-input error instead.
"""

from __future__ import annotations

import os
import sys
from typing import Callable

import tyro

from mv6d.cli.calibrate import calibrate
from mv6d.cli.compare import compare
from mv6d.cli.doctor import doctor
from mv6d.cli.eval import eval_checkpoint
from mv6d.cli.generate import generate
from mv6d.cli.keypoints import keypoints
from mv6d.cli.record import record
from mv6d.cli.show_scene import show_scene
from mv6d.cli.train import train
from mv6d.cli.train_objects import train_objects

SUBCOMMANDS: dict[str, Callable[..., object]] = {
    "calibrate": calibrate,
    "compare": compare,
    "doctor": doctor,
    "eval": eval_checkpoint,
    "generate": generate,
    "keypoints": keypoints,
    "record": record,
    "show-scene": show_scene,
    "train": train,
    "train-objects": train_objects,
}


BAD_INPUT = 2
"""Exit status of a bad flag, file or checkpoint."""


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def main() -> None:
    """Entry point of the ``mv6d`` console script (exit statuses: the module docstring)."""
    sub = next((a for a in sys.argv[1:] if a in SUBCOMMANDS), None)
    prefix = f"mv6d {sub}" if sub else "mv6d"
    try:
        result = tyro.extras.subcommand_cli_from_dict(
            SUBCOMMANDS,
            prog="mv6d",
            description="MV6D: multi-view 6D pose estimation on RGB-D frames.",
        )
    except SystemExit as exc:
        if isinstance(exc.code, str):  # a sub-command's own message about its input
            print(_one_line(exc.code), file=sys.stderr)
            raise SystemExit(BAD_INPUT) from None
        raise
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except (ValueError, OSError) as exc:  # bad input that no sub-command turned into a message
        if os.environ.get("MV6D_DEBUG"):
            raise
        message = _one_line(str(exc)) or type(exc).__name__
        print(f"{prefix}: {message}", file=sys.stderr)
        raise SystemExit(BAD_INPUT) from None
    if isinstance(result, int) and result != 0:
        raise SystemExit(result)
