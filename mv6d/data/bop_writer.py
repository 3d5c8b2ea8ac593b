"""Write multi-view scenes in the BOP layouts users' datasets come in (``mv6d/data/layouts.py``).

The generator uses these to write test fixtures of each layout, which then go through the same
readers a user's data does:

- :func:`write_pbr_chunk`: arrangements of ``PBR_VIEWS`` cameras into one ``train_pbr`` chunk
  (JPEG colour, as BlenderProc writes it);
- :func:`write_video_scene`: the frames of one moving camera as one BOP scene;
- :func:`write_multisensor_scene`: timestamps of several synchronised sensors, each with its own
  intrinsics and resolution, as one BOP-H3 scene (``*_{sensor}`` files).

Each writes into a temporary folder and renames it into place, so a folder is complete or absent.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

from mv6d.data import format as fmt
from mv6d.data.format import SceneRecord
from mv6d.data.layouts import PBR_CHUNK, PBR_VIEWS

__all__ = ["write_pbr_chunk", "write_video_scene", "write_multisensor_scene"]


def _publish(tmp: Path, final: Path) -> Path:
    if final.exists():
        shutil.rmtree(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    os.rename(tmp, final)
    return final


def _staging(final: Path) -> Path:
    tmp = final.parent / f".{final.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    return tmp


def write_pbr_chunk(split_dir: Path, chunk: int, arrangements: Sequence[SceneRecord]) -> Path:
    """Write ``train_pbr``-style chunk ``chunk``: arrangement ``a`` (``PBR_VIEWS`` views each)
    becomes images ``a * PBR_VIEWS ...``; returns the chunk folder."""
    per_chunk = PBR_CHUNK // PBR_VIEWS
    if not 1 <= len(arrangements) <= per_chunk:
        raise ValueError(f"a chunk holds 1..{per_chunk} arrangements, got {len(arrangements)}")
    final = Path(split_dir) / f"{int(chunk):06d}"
    tmp = _staging(final)
    tables: list[dict] = [{}, {}, {}]
    for a, record in enumerate(arrangements):
        if record.num_views != PBR_VIEWS:
            raise ValueError(f"arrangement {a} has {record.num_views} views, a train_pbr arrangement has {PBR_VIEWS}")
        entries = fmt.write_images(tmp, record, range(a * PBR_VIEWS, (a + 1) * PBR_VIEWS), rgb_ext="jpg")
        for table, part in zip(tables, entries):
            table.update(part)
    for name, table in zip(("scene_camera", "scene_gt", "scene_gt_info"), tables):
        fmt.dump_json(tmp / f"{name}.json", table)
    return _publish(tmp, final)


def write_video_scene(split_dir: Path, scene_id: int, frames: SceneRecord, world_poses: bool = True) -> Path:
    """Write the views of ``frames`` as the images of BOP scene ``scene_id``; ``world_poses=False``
    leaves out ``cam_R_w2c`` / ``cam_t_w2c`` (as data sets without them do)."""
    final = Path(split_dir) / f"{int(scene_id):06d}"
    tmp = _staging(final)
    cameras, gts, infos = fmt.write_images(tmp, frames, range(frames.num_views))
    if not world_poses:
        for camera in cameras.values():
            for key in ("cam_R_w2c", "cam_t_w2c", "cam_R_w2c_nominal", "cam_t_w2c_nominal"):
                camera.pop(key, None)
    for name, table in zip(("scene_camera", "scene_gt", "scene_gt_info"), (cameras, gts, infos)):
        fmt.dump_json(tmp / f"{name}.json", table)
    return _publish(tmp, final)


def write_multisensor_scene(split_dir: Path, scene_id: int, timestamps: Sequence[Mapping[str, SceneRecord]]) -> Path:
    """Write one BOP-H3 scene: at timestamp ``t`` (image id ``t``) sensor ``name`` saw the one
    view of ``timestamps[t][name]``; its files are ``rgb_{name}/``, ``scene_camera_{name}.json``, ..."""
    if not timestamps or not timestamps[0]:
        raise ValueError("timestamps must hold at least one timestamp with at least one sensor")
    names = list(timestamps[0])
    for name in names:
        if not all(c.isalnum() or c == "-" for c in name):
            raise ValueError(f"sensor names must be letters, digits or '-', got {name!r}")
    final = Path(split_dir) / f"{int(scene_id):06d}"
    tmp = _staging(final)
    tables = {name: [{}, {}, {}] for name in names}
    for t, sensors in enumerate(timestamps):
        if list(sensors) != names:
            raise ValueError(f"timestamp {t} has sensors {list(sensors)}, timestamp 0 has {names}")
        for name, record in sensors.items():
            if record.num_views != 1:
                raise ValueError(f"timestamp {t}, sensor {name}: one view expected, got {record.num_views}")
            for table, part in zip(tables[name], fmt.write_images(tmp, record, [t], suffix=f"_{name}")):
                table.update(part)
    for name, parts in tables.items():
        for kind, table in zip(("scene_camera", "scene_gt", "scene_gt_info"), parts):
            fmt.dump_json(tmp / f"{kind}_{name}.json", table)
    return _publish(tmp, final)
