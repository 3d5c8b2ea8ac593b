"""``mv6d show-scene``: a contact sheet PNG of one generated scene."""

from __future__ import annotations

from pathlib import Path
from typing import Literal


def show_scene(
    dataset: Path,
    /,
    scene: int = 0,
    out: Path = Path("sheet.png"),
    layout: Literal["mv-ycb", "bop-pbr", "bop-video", "bop-multisensor"] | None = None,
    anchor_obj_id: int | None = None,
) -> int:
    """Write a contact sheet of a scene: each view's RGB, depth colour-mapped, masks with names.

    Args:
        dataset: Dataset root: the --out folder of ``mv6d generate``, or a BOP root.
        scene: Scene id.
        out: PNG file to write.
        layout: The layout of the dataset (mv6d/data/layouts.py); default: recognised.
        anchor_obj_id: For bop-video scenes without world camera poses (cam_R_w2c / cam_t_w2c in
            scene_camera.json, as YCB-V's test videos): the obj_id of a static object whose frame
            is the world.
    """
    from mv6d.data.contact_sheet import save_contact_sheet
    from mv6d.data.layouts import open_dataset
    from mv6d.data.models import load_object_models

    try:
        data = open_dataset(dataset, layout, anchor_obj_id=anchor_obj_id)
        print(f"{dataset}: {data.describe()}")
        if scene not in data.scene_ids("all"):
            ids = data.scene_ids("all")
            raise ValueError(f"scene {scene} not found: {dataset} holds {len(ids)} scenes, ids {ids[0]}..{ids[-1]}")
        record = data.load(scene)
        names = {m.obj_id: m.name for m in load_object_models(data.models_dir)}
    except ValueError as exc:
        raise SystemExit(f"mv6d show-scene: {exc}") from None
    save_contact_sheet(record, names, out, title=f"{Path(dataset).name}: scene {scene}")
    print(f"wrote {out}")
    return 0
