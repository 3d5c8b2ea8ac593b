"""``mv6d generate``: render an MV-YCB dataset (physics + offscreen rendering), resumably."""

from __future__ import annotations

from pathlib import Path
from typing import Literal


def generate(
    rig: Literal["fixcam", "wigglecam", "movingcam"] = "fixcam",
    scenes: str = "0:20",
    out: Path = Path("data/mv-ycb-fixcam"),
    workers: int = 2,
    models: Path | None = None,
    textures: Literal["real", "procedural"] | None = None,
    depth_noise_mm: float = 0.0,
    layout: Literal["mv-ycb", "bop-pbr", "bop-video", "bop-multisensor"] = "mv-ycb",
    world_poses: bool = True,
) -> int:
    """Generate scenes of an MV-YCB dataset in BOP format; complete scenes are skipped.

    Args:
        rig: Camera rig: fixcam (3 fixed cameras), wigglecam (fixcam + pose noise, nominal poses
            stored too) or movingcam (4 random cameras, one per quadrant).
        scenes: Scene ids, "A:B" (B exclusive), "N" or a comma-separated list of both.
        out: Dataset root folder.
        workers: Worker processes (each with its own renderer).
        models: Folder of object models to render (BOP models folder or YCB google_16k tree);
            default: the texture set of --textures.
        textures: The project's own object models to render: real (the real textured YCB scans,
            assets/ycb_google16k) or procedural (symmetry-breaking procedural colours,
            assets/models); default: mv6d.data.models.DEFAULT_TEXTURES. Not with --models.
        depth_noise_mm: Standard deviation of Gaussian depth noise (0 = none).
        layout: mv-ycb (this project's datasets, of --rig), or a BOP layout users' datasets come
            in, rendered with its own rig (mv6d/data/bop_fixtures.py): bop-pbr (train_pbr chunks,
            25 cameras per arrangement), bop-video (60 frames of a moving camera) or
            bop-multisensor (a 640x480 and a 1280x720 sensor). --rig is then not used.
        world_poses: bop-video only: write the world camera poses (cam_R_w2c / cam_t_w2c);
            --no-world-poses leaves them out, as some data sets do.

    Returns:
        0 when every scene exists afterwards, 1 when some failed (listed).
    """
    from mv6d.data.generate import generate_dataset, parse_scene_range

    if out.exists() and not out.is_dir():
        raise SystemExit(f"mv6d generate: --out {out} is a file, not a folder")
    try:
        ids = parse_scene_range(scenes)
        if layout != "mv-ycb":
            from mv6d.data.bop_fixtures import generate_layout
            from mv6d.data.layouts import open_dataset

            where = generate_layout(layout, ids, out, models_dir=models, textures=textures, workers=workers,
                                    world_poses=world_poses)  # fmt: skip
            print(f"{where}: {open_dataset(out).describe()}")
            return 0
        report = generate_dataset(
            rig, ids, out, workers=workers, models_dir=models, depth_noise_m=depth_noise_mm / 1000.0, textures=textures
        )
    except ValueError as exc:
        raise SystemExit(f"mv6d generate: {exc}") from None
    except PermissionError as exc:
        raise SystemExit(f"mv6d generate: cannot write under --out {out}: {exc.strerror} ({exc.filename})") from None
    print(f"{len(report.written)} scenes written, {len(report.skipped)} already complete, {len(report.failed)} failed")
    if report.visib_fract_by_obj:
        print("mean visible fraction per object (over views and written scenes):")
        from mv6d.data.generate import render_models_dir
        from mv6d.data.models import load_object_models

        names = {m.obj_id: m.name for m in load_object_models(render_models_dir(models, textures))}
        for obj_id, fract in report.visib_fract_by_obj.items():
            print(f"  {obj_id:2d} {names.get(obj_id, ''):22s} {fract:.3f}")
    for scene_id, message in report.failed.items():
        print(f"  scene {scene_id} failed: {message}")
    return 1 if report.failed else 0
