"""``mv6d show-scene``: a contact sheet PNG of one generated scene."""

from __future__ import annotations

from pathlib import Path


def show_scene(dataset: Path, /, scene: int = 0, out: Path = Path("sheet.png")) -> int:
    """Write a contact sheet of a scene: each view's RGB, depth colour-mapped, masks with names.

    Args:
        dataset: Dataset root (the --out folder of ``mv6d generate``).
        scene: Scene id.
        out: PNG file to write.
    """
    from mv6d.data.contact_sheet import save_contact_sheet
    from mv6d.data.format import load_scene, scene_dir
    from mv6d.data.models import YCB_OBJECTS

    path = scene_dir(dataset, scene)
    if not path.is_dir():
        raise SystemExit(f"mv6d show-scene: scene {scene} not found (looked for {path})")
    record = load_scene(path)
    names = {i + 1: name for i, name in enumerate(YCB_OBJECTS)}
    save_contact_sheet(record, names, out, title=f"{Path(dataset).name}: scene {scene}")
    print(f"wrote {out}")
    return 0
