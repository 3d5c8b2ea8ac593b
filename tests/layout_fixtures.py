"""Helpers of the tests that render BOP layout fixtures (mv6d generate --layout)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

PROJECT_MODELS = Path(__file__).resolve().parents[1] / "assets" / "models"


def model_subset(folder: Path, obj_ids: list[int]) -> Path:
    """A BOP models folder holding some of the project's models (fewer objects render faster)."""
    folder.mkdir(parents=True)
    keep = {str(i) for i in obj_ids}
    for name in ("models_info.json", "keypoints.json"):
        table = json.loads((PROJECT_MODELS / name).read_text())
        (folder / name).write_text(json.dumps({k: v for k, v in table.items() if k in keep}))
    for i in obj_ids:
        for name in (f"obj_{i:06d}.ply", f"obj_{i:06d}_points.xyz"):
            shutil.copyfile(PROJECT_MODELS / name, folder / name)
    return folder
