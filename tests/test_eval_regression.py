"""The shipped checkpoint's per-object distances on a fixed handful of scenes do not move.

The pinned values in ``tests/data/eval_regression.json`` were computed by ``mv6d eval``'s
``evaluate_scenes`` on two generated FixCam scenes and one WiggleCam scene (nominal camera
poses; the real texture set), for every method at the view counts below and with 10 mm of camera-pose noise. A change
of structure (the run chain, the camera-pose model, the scoring rule) must reproduce them; a
change that is MEANT to move them regenerates the file with

    .venv/bin/python tests/test_eval_regression.py --write

and says why in its commit.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

PINNED = Path(__file__).resolve().parent / "data" / "eval_regression.json"
CASES = (
    # (rig, scenes, cameras, camera noise mm, methods, view counts)
    ("fixcam", (9, 19), "true", 0.0, ("mv6d", "pvn3d", "cosypose", "mv6d-unknown"), (1, 3)),
    ("fixcam", (9,), "true", 10.0, ("mv6d", "cosypose"), (3,)),
    ("wigglecam", (9,), "nominal", 0.0, ("mv6d",), (2, 3)),
)
KEYS = ("add_m", "adds_m", "add_or_adds_m")


def _evaluate(root: Path) -> dict[str, list[dict]]:
    """``{case label: [per-object records]}`` of every case, scenes generated under ``root``."""
    import torch

    from mv6d.assets import SHIPPED_CHECKPOINT
    from mv6d.data.camera_noise import CameraPoseNoise
    from mv6d.data.dataset import LoaderConfig
    from mv6d.data.generate import generate_dataset
    from mv6d.data.models import TEXTURE_SETS, load_object_models
    from mv6d.data.objects import model_info
    from mv6d.eval.methods import MethodSettings
    from mv6d.eval.runner import evaluate_scenes
    from mv6d.pipeline import RunSettings
    from mv6d.train.checkpoint import load_model

    torch.set_num_threads(1)
    model, cfg = load_model(SHIPPED_CHECKPOINT)
    info = model_info(load_object_models(), looks=load_object_models(TEXTURE_SETS["real"]))  # what the scenes show
    out: dict[str, list[dict]] = {}
    for rig, scenes, cameras, noise_mm, methods, counts in CASES:
        data = root / rig
        # The texture set is fixed, so that the generator's default may change without moving these.
        generate_dataset(rig, scenes, data, workers=1, progress=False, textures="real")
        settings = MethodSettings(
            RunSettings(
                loader=LoaderConfig(points_per_view=cfg.inference_points),
                cameras=cameras,
                noise=CameraPoseNoise(sigma_t_m=noise_mm / 1000.0),
            )
        )
        doc = evaluate_scenes(model, data, scenes, methods, counts, info, settings, progress=False)
        runs = doc["runs"] if isinstance(doc, dict) else [r.to_dict() for r in doc.runs]
        for run in runs:
            label = f"{rig}/{cameras}/noise{noise_mm:g}mm/{run['method']}/{run['views']}views"
            out[label] = [
                {"scene_id": o["scene_id"], "obj_id": o["obj_id"], **{k: o[k] for k in KEYS}} for o in run["objects"]
            ]
    return out


@pytest.mark.slow
def test_shipped_checkpoint_distances_are_pinned(tmp_path):
    pinned = json.loads(PINNED.read_text())
    got = _evaluate(tmp_path)
    assert sorted(got) == sorted(pinned), "the cases evaluated differ from the pinned ones"
    for label, records in pinned.items():
        assert [(r["scene_id"], r["obj_id"]) for r in got[label]] == [
            (r["scene_id"], r["obj_id"]) for r in records
        ], f"{label}: the objects counted differ"
        for want, have in zip(records, got[label]):
            for key in KEYS:
                where = f"{label}, scene {want['scene_id']}, obj {want['obj_id']}, {key}"
                if want[key] is None:
                    assert have[key] is None, f"{where}: pinned as missed, now {have[key]}"
                else:
                    assert have[key] is not None and math.isclose(have[key], want[key], abs_tol=1e-6), (
                        f"{where}: pinned {want[key]}, now {have[key]}"
                    )


if __name__ == "__main__" and "--write" in sys.argv:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        result = _evaluate(Path(tmp))
    PINNED.parent.mkdir(exist_ok=True)
    PINNED.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {PINNED}: {sum(len(v) for v in result.values())} object records in {len(result)} runs")
