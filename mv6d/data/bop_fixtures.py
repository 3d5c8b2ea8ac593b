"""``mv6d generate --layout``: datasets in the BOP layouts users have, rendered by the generator.

No real BOP dataset can be fetched everywhere the project runs, so the generator writes each
layout itself (``mv6d/data/layouts.py`` reads them as it reads a user's):

- ``bop-pbr``: ``train_pbr/`` chunks of up to 1,000 JPEG images, 25 cameras per arrangement
  (rig ``pbr``); scene ``i`` is arrangement ``i % 40`` of chunk ``i // 40``;
- ``bop-video``: ``test/{scene:06d}/``, 60 frames of one moving camera (rig ``video``) with world
  camera poses (``world_poses=False`` leaves them out, for the anchor-object path);
- ``bop-multisensor``: ``test/{scene:06d}/`` of a 2-sensor rig, ``cam1`` 640x480 and ``cam2``
  1280x720 (different intrinsics); each timestamp a new arrangement of objects.

Object ids: where every object is a YCB-V object (by name), the fixture numbers them as YCB-V
does (the drill is 15, not MV-YCB's 11) and writes ``models/`` with those ids. Scenes are first
rendered into ``OUT/.staging/`` (resumable, as ``mv6d generate`` is) and then written into the
layout; the staging folder is removed once the layout is complete.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mv6d.data import format as fmt
from mv6d.data.bop_writer import write_multisensor_scene, write_pbr_chunk, write_video_scene
from mv6d.data.format import SceneRecord
from mv6d.data.layouts import PBR_CHUNK, PBR_VIEWS
from mv6d.geometry.camera import MVYCB_INTRINSICS, Intrinsics

__all__ = ["FIXTURE_LAYOUTS", "YCBV_NAMES", "SENSORS", "generate_layout"]

FIXTURE_LAYOUTS: dict[str, str] = {"bop-pbr": "pbr", "bop-video": "video", "bop-multisensor": "multisensor"}
"""Layout -> the rig its scenes are rendered with."""

YCBV_NAMES: tuple[str, ...] = (
    "002_master_chef_can", "003_cracker_box", "004_sugar_box", "005_tomato_soup_can", "006_mustard_bottle",
    "007_tuna_fish_can", "008_pudding_box", "009_gelatin_box", "010_potted_meat_can", "011_banana",
    "019_pitcher_base", "021_bleach_cleanser", "024_bowl", "025_mug", "035_power_drill", "036_wood_block",
    "037_scissors", "040_large_marker", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick",
)  # fmt: skip
"""The 21 YCB-V objects; obj_id ``i`` is ``YCBV_NAMES[i - 1]`` (BOP's numbering)."""

SENSORS: dict[str, Intrinsics] = {
    "cam1": MVYCB_INTRINSICS,
    "cam2": Intrinsics(995.6, 995.6, 639.5, 359.5, 1280, 720),
}
"""The 2-sensor rig of the ``bop-multisensor`` fixture: sensor name -> its camera."""

TIMESTAMPS = 3
"""Timestamps (object arrangements) per ``bop-multisensor`` scene."""


def _bop_models_dir(models_dir: Path) -> Path:
    """The BOP models folder of the rendered set (a google_16k tree scores with the project's geometry)."""
    from mv6d.data.models import TEXTURE_SETS

    if (Path(models_dir) / "models_info.json").is_file():
        return Path(models_dir)
    return TEXTURE_SETS["procedural"]


def _ycbv_ids(models_dir: Path) -> dict[int, int]:
    """obj_id -> YCB-V obj_id where every object is named as a YCB-V object, else the identity."""
    info = json.loads((models_dir / "models_info.json").read_text())
    names = {int(k): v.get("name") for k, v in info.items()}
    if all(n in YCBV_NAMES for n in names.values()):
        return {k: YCBV_NAMES.index(n) + 1 for k, n in names.items()}
    return {k: k for k in names}


def _write_models(source: Path, target: Path, ids: dict[int, int]) -> None:
    """``source``'s BOP models folder with its objects renumbered by ``ids``."""
    tmp = target.parent / f".{target.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    info = json.loads((source / "models_info.json").read_text())
    fmt.dump_json(tmp / "models_info.json", {str(ids[int(k)]): v for k, v in info.items()})
    keypoints = source / "keypoints.json"
    if keypoints.is_file():
        fmt.dump_json(tmp / "keypoints.json", {str(ids[int(k)]): v for k, v in json.loads(keypoints.read_text()).items()})
    for old, new in ids.items():
        for pattern in ("obj_{:06d}.ply", "obj_{:06d}_points.xyz"):
            if (source / pattern.format(old)).is_file():
                shutil.copyfile(source / pattern.format(old), tmp / pattern.format(new))
    shutil.rmtree(target, ignore_errors=True)
    tmp.rename(target)


def _renumbered(record: SceneRecord, ids: dict[int, int]) -> SceneRecord:
    return dataclasses.replace(record, obj_ids=np.array([ids[int(o)] for o in record.obj_ids], np.int64))


def _stage(rig: str, scene_ids: Sequence[int], out: Path, models_dir: Path | None, textures: str | None,
           workers: int, intrinsics: Intrinsics | None = None) -> Path:  # fmt: skip
    from mv6d.data.generate import generate_dataset

    staging = out / ".staging" / (rig if intrinsics is None else f"{rig}-{intrinsics.width}x{intrinsics.height}")
    report = generate_dataset(rig, scene_ids, staging, workers=workers, models_dir=models_dir, textures=textures,
                              intrinsics=intrinsics)  # fmt: skip
    if report.failed:
        first = next(iter(report.failed.items()))
        raise ValueError(f"{len(report.failed)} scenes could not be made (scene {first[0]}: {first[1]})")
    return staging


def generate_layout(
    layout: str,
    scene_ids: Sequence[int],
    out: Path,
    models_dir: Path | None = None,
    textures: str | None = None,
    workers: int = 2,
    world_poses: bool = True,
) -> Path:
    """Render ``scene_ids`` and write them under ``out`` in ``layout`` (see the module docstring).

    Returns:
        The folder the scenes went to (``out/train_pbr`` or ``out/test``).
    """
    from mv6d.data.generate import render_models_dir

    if layout not in FIXTURE_LAYOUTS:
        raise ValueError(f"--layout must be one of {', '.join(FIXTURE_LAYOUTS)} or mv-ycb, got {layout!r}")
    out = Path(out)
    rig = FIXTURE_LAYOUTS[layout]
    source = render_models_dir(models_dir, textures)
    geometry = _bop_models_dir(source)
    ids = _ycbv_ids(geometry)
    ids_sorted = sorted(int(i) for i in scene_ids)
    if layout == "bop-pbr":
        staging = _stage(rig, ids_sorted, out, models_dir, textures, workers)
        split_dir = out / "train_pbr"
        per_chunk = PBR_CHUNK // PBR_VIEWS
        chunks: dict[int, list[int]] = {}
        for sid in ids_sorted:
            chunks.setdefault(sid // per_chunk, []).append(sid)
        for chunk, members in chunks.items():
            if members != list(range(chunk * per_chunk, chunk * per_chunk + len(members))):
                raise ValueError(f"chunk {chunk} needs consecutive arrangements from {chunk * per_chunk}, got {members}")
            records = [_renumbered(fmt.load_scene(fmt.scene_dir(staging, s), scene_id=s), ids) for s in members]
            write_pbr_chunk(split_dir, chunk, records)
    elif layout == "bop-video":
        staging = _stage(rig, ids_sorted, out, models_dir, textures, workers)
        split_dir = out / "test"
        for sid in ids_sorted:
            record = _renumbered(fmt.load_scene(fmt.scene_dir(staging, sid), scene_id=sid), ids)
            write_video_scene(split_dir, sid, record, world_poses=world_poses)
    else:
        stamps = [s * TIMESTAMPS + t for s in ids_sorted for t in range(TIMESTAMPS)]
        stagings = {name: _stage(rig, stamps, out, models_dir, textures, workers, K) for name, K in SENSORS.items()}
        split_dir = out / "test"
        for sid in ids_sorted:
            timestamps = [
                {name: _renumbered(fmt.load_scene(fmt.scene_dir(staging, s), scene_id=s, views=[view]), ids)
                 for view, (name, staging) in enumerate(stagings.items())}
                for s in range(sid * TIMESTAMPS, (sid + 1) * TIMESTAMPS)
            ]  # fmt: skip
            write_multisensor_scene(split_dir, sid, timestamps)
    _write_models(geometry, out / "models", ids)
    shutil.rmtree(out / ".staging", ignore_errors=True)
    return split_dir

