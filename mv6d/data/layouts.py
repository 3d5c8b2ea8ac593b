"""Dataset layouts: where the scenes of a ``--data DIR`` lie and how they become multi-view scenes.

Every command that reads a dataset (``mv6d train``, ``mv6d eval``, ``mv6d show-scene``,
``launch.py``) opens it with :func:`open_dataset`, which recognises the layout (or is told it)
and gives a :class:`DatasetLayout`: the scene ids of each split, and each scene as a
``SceneRecord`` whose views are that layout's notion of "the views of one sample":

``mv-ycb``
    Written by ``mv6d generate`` (``mv6d/data/format.py``): ``split.json`` and
    ``{split}/{scene:06d}/``; a scene's views are its rig's cameras.
``bop-pbr``
    A BlenderProc ``train_pbr`` set: chunk folders ``{chunk:06d}/`` of up to 1,000 images in which
    every 25 consecutive images (``im_id // 25``) show one arrangement of objects from 25 cameras
    with world poses (``cam_R_w2c`` / ``cam_t_w2c``). One arrangement is one scene, id
    ``chunk * 40 + im_id // 25``; its views are its 25 images.
``bop-video``
    A BOP scene filmed by one moving camera (YCB-V ``test``, ``train_real``): world poses from
    ``cam_R_w2c`` / ``cam_t_w2c``, or from a static anchor object where a dataset lacks them. A
    scene's views are ``frames`` of its images whose viewing directions lie farthest apart
    (:func:`mv6d.data.bop_reader.choose_distinct_views`); its id is the BOP scene id.
``bop-multisensor``
    Synchronised sensors (the BOP-H3 layout: ``scene_camera_{sensor}.json``, ``rgb_{sensor}/``,
    ``depth_{sensor}/``, ``mask_visib_{sensor}/`` per sensor, each with its own intrinsics and
    resolution). The images of one timestamp ``im_id`` are the views of one scene, id
    ``scene * 1000 + im_id``, view ``i`` the ``i``-th sensor in name order. Views are resampled
    into the first sensor's camera (same optical centre, so an intrinsics change is a homography
    and depth values stay those of the sensor), since a ``SceneRecord`` has one camera model.

BOP roots hold a ``models/`` folder and split folders: ``train*`` folders are the train split,
``test*`` and ``val*`` folders the test split (each folder's layout recognised on its own, so a
YCB-V root with ``train_pbr/`` and ``test/`` trains on PBR arrangements and tests on videos). A
split folder given directly as ``--data`` works too (its models are then ``../models``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from mv6d.data import format as fmt
from mv6d.data.bop_reader import choose_distinct_views, read_bop_scene_as_multiview, read_tables
from mv6d.data.format import SceneRecord
from mv6d.geometry.camera import Intrinsics

__all__ = [
    "LAYOUTS",
    "PBR_VIEWS",
    "DatasetLayout",
    "MvYcbLayout",
    "BopLayout",
    "open_dataset",
    "resampled_view",
]

Layout = Literal["mv-ycb", "bop-pbr", "bop-video", "bop-multisensor"]
LAYOUTS: tuple[str, ...] = ("mv-ycb", "bop-pbr", "bop-video", "bop-multisensor")
Split = Literal["train", "test", "all"]

PBR_VIEWS = 25
"""Images per object arrangement in a BlenderProc ``train_pbr`` chunk."""
PBR_CHUNK = 1000
"""Images per ``train_pbr`` chunk folder."""
MULTISENSOR_IDS = 1000
"""Scene id of a multi-sensor timestamp: ``scene * MULTISENSOR_IDS + im_id``."""
VIDEO_FRAMES = 5
"""Frames of a ``bop-video`` scene that form its multi-view sample, by default."""

_SENSOR_FILE = re.compile(r"^scene_camera_(.+)\.json$")


class DatasetLayout:
    """The scenes of one dataset root, whatever its layout (see the module docstring)."""

    layout: str
    root: Path
    models_dir: Path | None
    rig: str | None

    def scene_ids(self, split: Split) -> list[int]:
        raise NotImplementedError

    def num_views(self, scene_id: int) -> int:
        raise NotImplementedError

    def load(self, scene_id: int, views: Sequence[int] | None = None, with_full_masks: bool = True) -> SceneRecord:
        """The scene's record; ``views`` picks and orders its views (default: all)."""
        raise NotImplementedError

    def object_ids(self, scene_id: int) -> list[int]:
        """The obj_ids a scene lists (without decoding images)."""
        raise NotImplementedError

    def where(self, scene_id: int) -> Path:
        """The folder holding a scene's files (for messages)."""
        raise NotImplementedError

    def describe(self) -> str:
        raise NotImplementedError


class MvYcbLayout(DatasetLayout):
    """A dataset written by ``mv6d generate`` (``mv6d/data/format.py``)."""

    layout = "mv-ycb"

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        if (self.root / "split.json").is_file():
            self._split = fmt.load_split_json(self.root)
        else:  # scenes copied by hand: the complete scene folders there
            self._split = {
                split: sorted(
                    int(p.name) for p in (self.root / split).iterdir()
                    if p.name.isdigit() and fmt.split_of(int(p.name)) == split and fmt.is_complete_scene(p)
                ) if (self.root / split).is_dir() else []
                for split in ("train", "test")
            }  # fmt: skip
        models = self.root / "models"
        self.models_dir = models if (models / "models_info.json").is_file() else None
        info = self.root / "dataset_info.json"
        self.rig = fmt.load_json(info).get("rig") if info.is_file() else None

    def scene_ids(self, split: Split) -> list[int]:
        if split == "all":
            return sorted(self._split["train"] + self._split["test"])
        return list(self._split[split])

    def where(self, scene_id: int) -> Path:
        return fmt.scene_dir(self.root, int(scene_id))

    def num_views(self, scene_id: int) -> int:
        return len(fmt.load_scene_camera(self.where(scene_id)))

    def load(self, scene_id: int, views: Sequence[int] | None = None, with_full_masks: bool = True) -> SceneRecord:
        return fmt.load_scene(self.where(scene_id), scene_id=int(scene_id), views=views, with_full_masks=with_full_masks)

    def object_ids(self, scene_id: int) -> list[int]:
        gts = fmt.load_scene_gt(self.where(scene_id))
        return [int(g["obj_id"]) for g in gts[min(gts)]] if gts else []

    def describe(self) -> str:
        return (
            f"mv-ycb ({self.rig or 'unknown'} rig): {len(self._split['train'])} train and "
            f"{len(self._split['test'])} test scenes"
        )


@dataclass(frozen=True)
class _BopScene:
    """Where one scene of a BOP layout lies: a scene folder and its images (or sensors)."""

    kind: str  # bop-pbr, bop-video or bop-multisensor
    split: str
    folder: Path
    im_ids: tuple[int, ...]  # pbr: the arrangement's images; video: every image; multisensor: (im_id,)
    sensors: tuple[str, ...] = ()


def _scene_folders(split_dir: Path) -> list[Path]:
    return sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())


def _sensors(folder: Path) -> tuple[str, ...]:
    return tuple(sorted(m.group(1) for p in folder.iterdir() if (m := _SENSOR_FILE.match(p.name))))


def _folder_kind(split_dir: Path, scenes: list[Path]) -> str:
    """The layout of a BOP split folder, from its name and its first scene's files."""
    if _sensors(scenes[0]) and not (scenes[0] / "scene_camera.json").is_file():
        return "bop-multisensor"
    return "bop-pbr" if split_dir.name.endswith("_pbr") else "bop-video"


def _split_name(folder: Path) -> str | None:
    name = folder.name.lower()
    if name.startswith("train"):
        return "train"
    if name.startswith(("test", "val")):
        return "test"
    return None


class BopLayout(DatasetLayout):
    """A BOP dataset root (or one split folder of one): see the module docstring."""

    def __init__(
        self,
        root: Path,
        layout: str | None = None,
        frames: int = VIDEO_FRAMES,
        anchor_obj_id: int | None = None,
    ) -> None:
        self.root = Path(root)
        if layout is not None and layout not in LAYOUTS[1:]:
            raise ValueError(f"layout must be one of {', '.join(LAYOUTS[1:])} for a BOP root, got {layout!r}")
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
            raise ValueError(f"frames must be an int >= 1, got {frames!r}")
        self.frames, self.anchor_obj_id = frames, anchor_obj_id
        split_dirs = self._split_dirs()
        self._scenes: dict[int, _BopScene] = {}
        self._tables: dict[tuple[Path, str | None], tuple[dict, dict]] = {}
        self._chosen: dict[int, tuple[int, ...]] = {}
        found: list[str] = []
        for split, split_dir in split_dirs:
            folders = _scene_folders(split_dir)
            if not folders:
                continue
            kind = layout or _folder_kind(split_dir, folders)
            before = len(self._scenes)
            for folder in folders:
                for sid, scene in self._index(kind, split, folder):
                    if sid in self._scenes:
                        other = self._scenes[sid]
                        raise ValueError(
                            f"scene id {sid} is both {other.folder} and {folder}: a dataset's scenes need "
                            "distinct ids across its split folders; pass one split folder as --data"
                        )
                    self._scenes[sid] = scene
            found.append(f"{split_dir.name}/ ({split}): {len(self._scenes) - before} {kind[4:]} scenes")
        if not self._scenes:
            raise ValueError(
                f"{self.root} is not a dataset root: no split.json (MV-YCB, `mv6d generate`) and found no BOP "
                "scenes (folders NNNNNN/ with scene_camera.json and scene_gt.json in train*/, test*/ or val*/ folders)"
            )
        kinds = sorted({s.kind for s in self._scenes.values()})
        self.layout = kinds[0] if len(kinds) == 1 else "+".join(kinds)
        self.rig = self.layout
        self._found = "; ".join(found)
        in_root = self.root / "models"
        beside = self.root.parent / "models"
        models = in_root if (in_root / "models_info.json").is_file() else beside
        self.models_dir = models if (models / "models_info.json").is_file() else None

    # -- indexing ---------------------------------------------------------------------------

    def _split_dirs(self) -> list[tuple[str, Path]]:
        """``(split, folder)`` of every split folder: the root's ``train*/test*/val*`` folders,
        or the root itself when it holds scene folders."""
        own = _split_name(self.root)
        if _scene_folders(self.root):
            return [(own or "train", self.root)]
        dirs = [(s, p) for p in sorted(self.root.iterdir()) if p.is_dir() and (s := _split_name(p))]
        return dirs

    def _index(self, kind: str, split: str, folder: Path) -> list[tuple[int, _BopScene]]:
        if kind == "bop-multisensor":
            sensors = _sensors(folder)
            if not sensors:
                raise ValueError(f"{folder}: no scene_camera_{{sensor}}.json files (a multi-sensor scene)")
            tables = [self._read(folder, s)[0] for s in sensors]
            common = sorted(set.intersection(*(set(t) for t in tables)))
            for s, t in zip(sensors, tables):
                if set(t) != set(common):
                    extra = sorted(set(t) - set(common))[:5]
                    raise ValueError(
                        f"{folder / f'scene_camera_{s}.json'}: images {extra} have no counterpart in every "
                        f"sensor ({', '.join(sensors)}): the sensors must share their timestamps (image ids)"
                    )
            if common and common[-1] >= MULTISENSOR_IDS:
                raise ValueError(f"{folder}: image id {common[-1]} >= {MULTISENSOR_IDS}, too many for scene ids")
            base = int(folder.name) * MULTISENSOR_IDS
            return [(base + im, _BopScene(kind, split, folder, (im,), sensors)) for im in common]
        cameras, gts = self._read(folder, None)
        ids = sorted(set(cameras) & set(gts))
        if kind == "bop-video":
            return [(int(folder.name), _BopScene(kind, split, folder, tuple(ids)))]
        if ids and ids[-1] >= PBR_CHUNK:
            raise ValueError(f"{folder}: image id {ids[-1]} >= {PBR_CHUNK}: a train_pbr chunk holds at most {PBR_CHUNK}")
        groups: dict[int, list[int]] = {}
        for im in ids:
            groups.setdefault(im // PBR_VIEWS, []).append(im)
        per_chunk = PBR_CHUNK // PBR_VIEWS
        return [
            (int(folder.name) * per_chunk + g, _BopScene(kind, split, folder, tuple(ims)))
            for g, ims in sorted(groups.items())
        ]

    def _read(self, folder: Path, sensor: str | None) -> tuple[dict, dict]:
        key = (folder, sensor)
        if key not in self._tables:
            if len(self._tables) > 64:  # a few chunks' worth: a loader walks chunk after chunk
                self._tables.clear()
            self._tables[key] = read_tables(folder, sensor)
        return self._tables[key]

    def _scene(self, scene_id: int) -> _BopScene:
        try:
            return self._scenes[int(scene_id)]
        except KeyError:
            raise ValueError(f"scene {scene_id} is not a scene of {self.root} ({self.describe()})") from None

    def _views_of(self, scene_id: int) -> tuple[int, ...]:
        """Image ids (pbr, video) or sensor indices (multisensor) of a scene's views."""
        scene = self._scene(scene_id)
        if scene.kind == "bop-multisensor":
            return tuple(range(len(scene.sensors)))
        if scene.kind == "bop-pbr":
            return scene.im_ids
        if scene_id not in self._chosen:
            count = min(self.frames, len(scene.im_ids))
            self._chosen[scene_id] = tuple(
                choose_distinct_views(scene.folder, count, 0.0, candidates=scene.im_ids, anchor_obj_id=self.anchor_obj_id)
            )
        return self._chosen[scene_id]

    # -- the interface ----------------------------------------------------------------------

    def scene_ids(self, split: Split) -> list[int]:
        if split not in ("train", "test", "all"):
            raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
        return sorted(sid for sid, s in self._scenes.items() if split == "all" or s.split == split)

    def where(self, scene_id: int) -> Path:
        return self._scene(scene_id).folder

    def num_views(self, scene_id: int) -> int:
        return len(self._views_of(scene_id))

    def object_ids(self, scene_id: int) -> list[int]:
        scene = self._scene(scene_id)
        sensor = scene.sensors[0] if scene.sensors else None
        gts = self._read(scene.folder, sensor)[1]
        ims = scene.im_ids if scene.kind != "bop-video" else self._views_of(scene_id)
        return sorted({int(g["obj_id"]) for im in ims for g in gts.get(im, [])})

    def load(self, scene_id: int, views: Sequence[int] | None = None, with_full_masks: bool = True) -> SceneRecord:
        scene = self._scene(scene_id)
        all_views = self._views_of(scene_id)
        picked = list(range(len(all_views))) if views is None else [int(v) for v in views]
        bad = [v for v in picked if not 0 <= v < len(all_views)]
        if bad or not picked:
            raise ValueError(f"scene {scene_id} has views 0..{len(all_views) - 1}, asked for {picked}")
        if scene.kind == "bop-multisensor":
            return self._load_sensors(scene_id, scene, [scene.sensors[v] for v in picked])
        return read_bop_scene_as_multiview(
            scene.folder,
            [all_views[v] for v in picked],
            scene_id=int(scene_id),
            anchor_obj_id=self.anchor_obj_id,
            tables=self._read(scene.folder, None),
        )

    def _load_sensors(self, scene_id: int, scene: _BopScene, sensors: list[str]) -> SceneRecord:
        """One timestamp of a multi-sensor scene, every view resampled into the first sensor's camera."""
        im = scene.im_ids[0]
        records = [
            read_bop_scene_as_multiview(scene.folder, [im], scene_id=scene_id, sensor=s, tables=self._read(scene.folder, s))
            for s in scene.sensors
        ]
        reference = records[0].intrinsics
        by_name = dict(zip(scene.sensors, records))
        return _merge_views([resampled_view(by_name[s], reference) for s in sensors], scene_id, reference)

    def describe(self) -> str:
        return f"{self.layout}: {self._found}"


def resampled_view(record: SceneRecord, target: Intrinsics) -> SceneRecord:
    """A one-view record seen through ``target``'s camera model from the same optical centre.

    Pixel ``p`` of the target camera looks along the ray ``inv(K_t) p``, which the source camera
    sees at ``K_s inv(K_t) p``: a homography; depth along the optical axis is unchanged.
    """
    if record.intrinsics == target:
        return record
    H = record.intrinsics.K @ np.linalg.inv(target.K)
    size = (target.width, target.height)
    flags = cv2.WARP_INVERSE_MAP  # H maps target pixels to source pixels

    def warp(image: np.ndarray, interpolation: int) -> np.ndarray:
        return cv2.warpPerspective(image, H, size, flags=interpolation | flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    rgb = warp(record.rgb[0], cv2.INTER_LINEAR)[None]
    depth = warp(record.depth_m[0], cv2.INTER_NEAREST)[None]
    masks = [
        np.stack([warp(m.astype(np.uint8), cv2.INTER_NEAREST) > 0 for m in kind[0]])[None]
        if len(record.obj_ids)
        else np.zeros((1, 0, target.height, target.width), bool)
        for kind in (record.masks_visib, record.masks_full)
    ]
    return SceneRecord(
        scene_id=record.scene_id, intrinsics=target, rgb=rgb, depth_m=depth, T_world_cam=record.T_world_cam,
        T_world_cam_nominal=None, obj_ids=record.obj_ids, T_world_obj=record.T_world_obj,
        masks_visib=masks[0], masks_full=masks[1],
    )  # fmt: skip


def _merge_views(records: list[SceneRecord], scene_id: int, intrinsics: Intrinsics, tol_m: float = 0.01) -> SceneRecord:
    """One record from one-view records of one static scene: objects matched by obj_id and world
    position (within ``tol_m``), an object a view does not list empty in that view."""
    obj_ids: list[int] = []
    poses: list[np.ndarray] = []
    owner: list[list[int | None]] = []  # per view: record object index of each merged object
    for record in records:
        mine: dict[int, int] = {}
        for k, (obj_id, T) in enumerate(zip(record.obj_ids, record.T_world_obj)):
            match = [
                j for j, (o, P) in enumerate(zip(obj_ids, poses))
                if o == obj_id and j not in mine and np.linalg.norm(P[:3, 3] - T[:3, 3]) <= tol_m
            ]  # fmt: skip
            if match:
                mine[match[0]] = k
            else:
                obj_ids.append(int(obj_id))
                poses.append(T)
                mine[len(obj_ids) - 1] = k
        owner.append([mine.get(j) for j in range(len(obj_ids))])
    V, K, H, W = len(records), len(obj_ids), intrinsics.height, intrinsics.width
    visib = np.zeros((V, K, H, W), bool)
    full = np.zeros((V, K, H, W), bool)
    for v, (record, own) in enumerate(zip(records, owner)):
        for j, k in enumerate(own + [None] * (K - len(own))):
            if k is not None:
                visib[v, j], full[v, j] = record.masks_visib[0, k], record.masks_full[0, k]
    return SceneRecord(
        scene_id=int(scene_id), intrinsics=intrinsics,
        rgb=np.concatenate([r.rgb for r in records]), depth_m=np.concatenate([r.depth_m for r in records]),
        T_world_cam=np.concatenate([r.T_world_cam for r in records]), T_world_cam_nominal=None,
        obj_ids=np.asarray(obj_ids, np.int64), T_world_obj=np.stack(poses) if K else np.zeros((0, 4, 4)),
        masks_visib=visib, masks_full=full,
    )  # fmt: skip


def _is_mv_ycb(root: Path) -> bool:
    """True for a root written by ``mv6d generate`` (or laid out as one: ``train/`` and ``test/``
    only, each scene in the folder of its id's split, one camera per image table)."""
    if (root / "split.json").is_file() or (root / "dataset_info.json").is_file():
        return True
    folders = [p for p in root.iterdir() if p.is_dir() and _split_name(p)]
    if not folders or any(p.name not in ("train", "test") for p in folders):
        return False
    scenes = [(p.name, s) for p in folders for s in _scene_folders(p)]
    return bool(scenes) and all(fmt.split_of(int(s.name)) == split and not _sensors(s) for split, s in scenes)


def open_dataset(
    root: Path | str | DatasetLayout,
    layout: str | None = None,
    frames: int = VIDEO_FRAMES,
    anchor_obj_id: int | None = None,
) -> DatasetLayout:
    """The dataset at ``root``, its layout recognised (``layout=None``) or as told.

    Args:
        root: a dataset root (or one BOP split folder); an opened dataset is returned as it is.
        layout: one of :data:`LAYOUTS`, or None to recognise it: ``split.json`` or
            ``dataset_info.json`` (or only ``train/`` and ``test/`` folders whose scene ids follow
            the MV-YCB split rule) mean ``mv-ycb``; otherwise each BOP split folder is
            recognised on its own.
        frames: views of a ``bop-video`` scene.
        anchor_obj_id: a static object whose frame is the world, for ``bop-video`` scenes
            without ``cam_R_w2c`` / ``cam_t_w2c``.

    Raises:
        ValueError: the folder is missing or holds no dataset of the layout, with what was looked for.
    """
    if isinstance(root, DatasetLayout):
        return root
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"data folder {root} does not exist")
    if layout is not None and layout not in LAYOUTS:
        raise ValueError(f"--layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    if layout == "mv-ycb" or (layout is None and _is_mv_ycb(root)):
        return MvYcbLayout(root)
    return BopLayout(root, layout, frames=frames, anchor_obj_id=anchor_obj_id)
