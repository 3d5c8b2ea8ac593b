"""On-disk format of MV-YCB datasets: the BOP layout plus a documented extension.

Only this module knows the disk layout. Everything is BOP-compatible (millimetres on disk,
metres in memory)::

    DATASET/
      camera.json                    dataset-level intrinsics (fx, fy, cx, cy, width, height, depth_scale)
      dataset_info.json              generator, rig name and rig parameters
      split.json                     the train/test rule and the scene ids of each split
      models/                        models_info.json, obj_{id:06d}.ply, keypoints.json
      {split}/{scene:06d}/
        rgb/{im:06d}.png             8-bit RGB
        depth/{im:06d}.png           uint16, value * depth_scale = millimetres
        mask/{im:06d}_{gt:06d}.png   full (unoccluded) object mask
        mask_visib/{im:06d}_{gt:06d}.png   visible object mask
        scene_camera.json            per image: cam_K, depth_scale, cam_R_w2c, cam_t_w2c (TRUE pose)
        scene_gt.json                per image: [{obj_id, cam_R_m2c, cam_t_m2c}]
        scene_gt_info.json           per image: [{bbox_obj, bbox_visib, px_count_*, visib_fract}]

Extension (ignored by the BOP toolkit, which reads only the keys it knows): in scene_camera.json,
``cam_R_w2c_nominal`` / ``cam_t_w2c_nominal`` hold the NOMINAL camera pose a user believes in
(WiggleCam: the unperturbed FixCam pose); where absent the nominal pose equals the true one.
``cam_R_w2c`` maps world to camera (R_cam_world), ``cam_t_w2c`` is t_cam_world in mm.

Image ids are the view indices 0..V-1 of the scene's rig; ``gt`` indices follow ``obj_ids``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from mv6d.geometry.camera import Intrinsics
from mv6d.geometry.se3 import invert_transform, make_transform, validate_transform
from mv6d.io import write_json_atomic

DEPTH_SCALE_MM = 0.1
"""Depth PNG unit: value * 0.1 = mm, so uint16 covers 0..6.55 m at 0.1 mm resolution."""

TEST_EVERY = 10
"""Split rule: scene ids with ``id % 10 == 9`` are test scenes (10%), the others train (90%)."""


def split_of(scene_id: int) -> str:
    """Return "train" or "test" for a scene id (the 90/10 rule stated in split.json)."""
    if scene_id < 0:
        raise ValueError(f"scene_id must be >= 0, got {scene_id}")
    return "test" if scene_id % TEST_EVERY == TEST_EVERY - 1 else "train"


def scene_dir(root: Path, scene_id: int) -> Path:
    """Folder of one scene inside a dataset root."""
    return Path(root) / split_of(scene_id) / f"{scene_id:06d}"


@dataclass
class SceneRecord:
    """Everything stored for one multi-view scene (V views, K objects), in metres.

    Attributes:
        scene_id: Scene number within its rig's dataset.
        intrinsics: Camera intrinsics shared by all views.
        rgb: (V, H, W, 3) uint8 images.
        depth_m: (V, H, W) float32 depth in metres, 0 where nothing was seen.
        T_world_cam: (V, 4, 4) TRUE camera poses (the ones that rendered the images).
        T_world_cam_nominal: (V, 4, 4) camera poses a user believes in (WiggleCam), or None.
        obj_ids: (K,) BOP object ids.
        T_world_obj: (K, 4, 4) object poses.
        masks_visib: (V, K, H, W) bool visible masks.
        masks_full: (V, K, H, W) bool unoccluded masks (for visib_fract).
    """

    scene_id: int
    intrinsics: Intrinsics
    rgb: np.ndarray
    depth_m: np.ndarray
    T_world_cam: np.ndarray
    T_world_cam_nominal: np.ndarray | None
    obj_ids: np.ndarray
    T_world_obj: np.ndarray
    masks_visib: np.ndarray
    masks_full: np.ndarray

    def __post_init__(self) -> None:
        V, H, W = self.depth_m.shape if self.depth_m.ndim == 3 else (None, None, None)
        if V is None:
            raise ValueError(f"depth_m must be (V, H, W), got shape {self.depth_m.shape}")
        if (W, H) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"depth_m is {W}x{H} but intrinsics are {self.intrinsics.width}x{self.intrinsics.height}"
            )
        K = len(self.obj_ids)
        expected = {
            "rgb": (self.rgb, (V, H, W, 3)),
            "T_world_cam": (self.T_world_cam, (V, 4, 4)),
            "T_world_obj": (self.T_world_obj, (K, 4, 4)),
            "masks_visib": (self.masks_visib, (V, K, H, W)),
            "masks_full": (self.masks_full, (V, K, H, W)),
        }
        if self.T_world_cam_nominal is not None:
            expected["T_world_cam_nominal"] = (self.T_world_cam_nominal, (V, 4, 4))
        for name, (array, shape) in expected.items():
            if np.shape(array) != shape:
                raise ValueError(f"{name} must have shape {shape}, got {np.shape(array)}")
        if self.rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8, got {self.rgb.dtype}")
        validate_transform(self.T_world_cam, "T_world_cam")
        validate_transform(self.T_world_obj, "T_world_obj")
        if self.T_world_cam_nominal is not None:
            validate_transform(self.T_world_cam_nominal, "T_world_cam_nominal")

    @property
    def num_views(self) -> int:
        return int(self.depth_m.shape[0])

    def visib_fract(self) -> np.ndarray:
        """(V, K) visible share of each object's unoccluded silhouette (0 where not in view)."""
        full = self.masks_full.reshape(*self.masks_full.shape[:2], -1).sum(-1)
        visib = (self.masks_visib & self.masks_full).reshape(*self.masks_visib.shape[:2], -1).sum(-1)
        return np.where(full > 0, visib / np.maximum(full, 1), 0.0)


# -- small JSON / image helpers ----------------------------------------------------------------


def dump_json(path: Path, data: Any) -> None:
    # sort_keys + fixed separators: the same content gives the same bytes on every machine;
    # atomic, as dataset-level files are rewritten while a dataset is completed.
    write_json_atomic(path, data, indent=1, sort_keys=True)


def load_json(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"missing file: {path}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _read_png(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise FileNotFoundError(f"missing or unreadable image: {path}")
    return image


def _check_image_shape(image: np.ndarray, shape: tuple[int, ...], path: Path) -> np.ndarray:
    """``image`` if its array shape is ``shape``; else a ValueError naming ``path``."""
    if image.shape != shape:
        raise ValueError(f"{path}: image has shape {image.shape}, expected {shape} like the scene's first image")
    return image


def mask_bboxes(masks: np.ndarray) -> np.ndarray:
    """BOP boxes [x, y, w, h] (pixels, inclusive extent) of boolean masks; [-1, -1, -1, -1] if empty.

    Args:
        masks: (..., H, W) bool.

    Returns:
        (..., 4) int64.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim < 2:
        raise ValueError(f"masks must have shape (..., H, W), got {masks.shape}")
    rows, cols = masks.any(axis=-1), masks.any(axis=-2)  # (..., H), (..., W)
    H, W = masks.shape[-2:]
    y0 = np.argmax(rows, axis=-1)
    y1 = H - 1 - np.argmax(rows[..., ::-1], axis=-1)
    x0 = np.argmax(cols, axis=-1)
    x1 = W - 1 - np.argmax(cols[..., ::-1], axis=-1)
    boxes = np.stack([x0, y0, x1 - x0 + 1, y1 - y0 + 1], axis=-1).astype(np.int64)
    boxes[~rows.any(axis=-1)] = -1
    return boxes


def pose_to_bop(T: np.ndarray) -> tuple[list[float], list[float]]:
    """BOP's ``(cam_R_m2c, cam_t_m2c)`` of a transform: 9 rotation values row-major and the
    translation in millimetres, rounded (1e-10, 1e-6 mm) so that files are stable.

    Args:
        T: ``(4, 4)`` rigid transform, translation in metres.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T must be a (4, 4) transform, got shape {T.shape}")
    return [round(float(x), 10) for x in T[:3, :3].reshape(-1)], [round(float(x) * 1000.0, 6) for x in T[:3, 3]]


_BOP_ROTATION_ATOL = 1e-3
"""Largest ``|R^T R - I|`` entry accepted from a file: BOP files round R to a few digits."""


def pose_from_bop(R: Sequence[float], t_mm: Sequence[float]) -> np.ndarray:
    """The ``(4, 4)`` transform (metres) of BOP's row-major rotation and millimetre translation.

    The rotation is replaced by the nearest proper rotation (SVD), which undoes the rounding of
    the stored values; one further from a rotation than ``_BOP_ROTATION_ATOL`` is an error.

    Args:
        R: 9 values, row-major (``cam_R_m2c``, ``cam_R_w2c``).
        t_mm: 3 values, millimetres (``cam_t_m2c``, ``cam_t_w2c``).
    """
    R_arr = np.asarray(R, dtype=np.float64)
    t_arr = np.asarray(t_mm, dtype=np.float64)
    if R_arr.size != 9 or t_arr.size != 3:
        raise ValueError(f"a BOP pose needs 9 rotation values and 3 translation values, got {R_arr.size} and {t_arr.size}")
    if not (np.isfinite(R_arr).all() and np.isfinite(t_arr).all()):
        raise ValueError("a BOP pose must be finite, got NaN or inf values")
    R_arr = R_arr.reshape(3, 3)
    error = float(np.abs(R_arr.T @ R_arr - np.eye(3)).max())
    if error > _BOP_ROTATION_ATOL or np.linalg.det(R_arr) <= 0:
        raise ValueError(f"a BOP rotation must be a proper rotation, got |R^T R - I| = {error:.3g}, det {np.linalg.det(R_arr):.3g}")
    u, _, vt = np.linalg.svd(R_arr)
    return make_transform(u @ vt, t_arr.reshape(3) / 1000.0)


# -- scenes ------------------------------------------------------------------------------------


def save_scene(out_dir: Path, scene: SceneRecord) -> None:
    """Write one scene in the BOP layout into ``out_dir`` (created; must not exist or be empty)."""
    tables = write_images(out_dir, scene, range(scene.num_views))
    for name, table in zip(("scene_camera", "scene_gt", "scene_gt_info"), tables):
        dump_json(Path(out_dir) / f"{name}.json", table)


def write_images(
    out_dir: Path, scene: SceneRecord, im_ids: Sequence[int], suffix: str = "", rgb_ext: str = "png"
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """Write the views of ``scene`` as BOP images ``im_ids`` (view ``i`` is image ``im_ids[i]``)
    into ``out_dir`` and return their ``(scene_camera, scene_gt, scene_gt_info)`` entries.

    ``suffix`` names one sensor's folders (``rgb_{sensor}``, ...: ``suffix="_{sensor}"``);
    ``rgb_ext`` is ``png`` or ``jpg`` (as BlenderProc writes ``train_pbr``).
    """
    out_dir = Path(out_dir)
    im_ids = [int(i) for i in im_ids]
    if len(im_ids) != scene.num_views:
        raise ValueError(f"im_ids must give each of the {scene.num_views} views an id, got {len(im_ids)}")
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (out_dir / f"{sub}{suffix}").mkdir(parents=True, exist_ok=True)
    K_list = [round(float(x), 6) for x in scene.intrinsics.K.reshape(-1)]
    scene_camera: dict[str, Any] = {}
    scene_gt: dict[str, Any] = {}
    scene_gt_info: dict[str, Any] = {}
    fract = scene.visib_fract()
    boxes_full, boxes_visib = mask_bboxes(scene.masks_full), mask_bboxes(scene.masks_visib)
    for view, im in enumerate(im_ids):
        T_cam_world = invert_transform(scene.T_world_cam[view])
        R_w2c, t_w2c = pose_to_bop(T_cam_world)
        camera = {"cam_K": K_list, "depth_scale": DEPTH_SCALE_MM, "cam_R_w2c": R_w2c, "cam_t_w2c": t_w2c}
        if scene.T_world_cam_nominal is not None:
            R_nom, t_nom = pose_to_bop(invert_transform(scene.T_world_cam_nominal[view]))
            camera.update(cam_R_w2c_nominal=R_nom, cam_t_w2c_nominal=t_nom)
        scene_camera[str(im)] = camera

        depth = scene.depth_m[view]
        valid = np.isfinite(depth) & (depth > 0)
        depth_units = np.where(valid, np.round(depth * 1000.0 / DEPTH_SCALE_MM), 0)
        if depth_units.max(initial=0) > np.iinfo(np.uint16).max:
            raise ValueError(f"view {view}: depth beyond {np.iinfo(np.uint16).max * DEPTH_SCALE_MM / 1000:.2f} m")
        _write_png(out_dir / f"depth{suffix}" / f"{im:06d}.png", depth_units.astype(np.uint16))
        bgr = cv2.cvtColor(scene.rgb[view], cv2.COLOR_RGB2BGR)
        if rgb_ext == "jpg":
            if not cv2.imwrite(str(out_dir / f"rgb{suffix}" / f"{im:06d}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 95]):
                raise OSError(f"could not write {out_dir / f'rgb{suffix}' / f'{im:06d}.jpg'}")
        else:
            _write_png(out_dir / f"rgb{suffix}" / f"{im:06d}.png", bgr)

        gts, infos = [], []
        for gt, obj_id in enumerate(scene.obj_ids):
            R_m2c, t_m2c = pose_to_bop(T_cam_world @ scene.T_world_obj[gt])
            gts.append({"obj_id": int(obj_id), "cam_R_m2c": R_m2c, "cam_t_m2c": t_m2c})
            full, visib = scene.masks_full[view, gt], scene.masks_visib[view, gt]
            _write_png(out_dir / f"mask{suffix}" / f"{im:06d}_{gt:06d}.png", full.astype(np.uint8) * 255)
            _write_png(out_dir / f"mask_visib{suffix}" / f"{im:06d}_{gt:06d}.png", visib.astype(np.uint8) * 255)
            infos.append(
                {
                    "bbox_obj": [int(x) for x in boxes_full[view, gt]],
                    "bbox_visib": [int(x) for x in boxes_visib[view, gt]],
                    "px_count_all": int(full.sum()),
                    "px_count_valid": int((full & valid).sum()),
                    "px_count_visib": int(visib.sum()),
                    "visib_fract": round(float(fract[view, gt]), 6),
                }
            )
        scene_gt[str(im)] = gts
        scene_gt_info[str(im)] = infos
    return scene_camera, scene_gt, scene_gt_info


def load_image_table(path: Path, value_type: type) -> dict[int, Any]:
    """A BOP per-image JSON table (``{"0": ..., "1": ...}``) with int keys, its shape checked."""
    data = load_json(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: must map image ids to {value_type.__name__}s, got a {type(data).__name__}")
    out = {}
    for key, value in data.items():
        if not (isinstance(key, str) and key.isdigit()):
            raise ValueError(f"{path}: image id {key!r} is not a non-negative integer")
        if not isinstance(value, value_type):
            raise ValueError(f"{path}: image {key} must hold a {value_type.__name__}, got a {type(value).__name__}")
        out[int(key)] = value
    return out


def load_scene_camera(scene_path: Path) -> dict[int, dict[str, Any]]:
    """scene_camera.json with int keys (raw values, mm)."""
    return load_image_table(Path(scene_path) / "scene_camera.json", dict)


def load_scene_gt(scene_path: Path) -> dict[int, list[dict[str, Any]]]:
    """scene_gt.json with int keys (raw values, mm)."""
    return load_image_table(Path(scene_path) / "scene_gt.json", list)


def load_scene_gt_info(scene_path: Path) -> dict[int, list[dict[str, Any]]]:
    """scene_gt_info.json with int keys."""
    return load_image_table(Path(scene_path) / "scene_gt_info.json", list)


def _field(entry: dict[str, Any], key: str, where: str) -> Any:
    if key not in entry:
        raise ValueError(f"{where}: no field {key!r}")
    return entry[key]


def _pose_field(entry: dict[str, Any], r_key: str, t_key: str, where: str) -> np.ndarray:
    """The pose of ``entry[r_key], entry[t_key]`` (:func:`pose_from_bop`), errors naming the field."""
    try:
        return pose_from_bop(_field(entry, r_key, where), _field(entry, t_key, where))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}, {r_key}/{t_key}: {exc}") from None


def _check_dataset_size(scene_path: Path, width: int, height: int) -> None:
    """Images of a scene in a dataset with a ``camera.json`` must have its size."""
    camera_file = scene_path.parent.parent / "camera.json"
    if not camera_file.is_file():
        return
    try:
        data = json.loads(camera_file.read_text())
        size = (int(data["width"]), int(data["height"]))
    except (OSError, ValueError, KeyError, TypeError):
        return  # a camera.json that is not ours: nothing to compare with
    if size != (width, height):
        raise ValueError(
            f"{scene_path / 'rgb'}: images are {width}x{height}, but {camera_file} says {size[0]}x{size[1]}"
        )


def _intrinsics_field(camera: dict[str, Any], width: int, height: int, where: str) -> Intrinsics:
    """``cam_K`` of one image as Intrinsics of a ``width x height`` image; the principal point must
    lie inside the image, else the images do not match the intrinsics (e.g. resized PNGs)."""
    try:
        K = np.asarray(_field(camera, "cam_K", where), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}, cam_K: not 9 numbers ({exc})") from None
    if K.size != 9 or not np.isfinite(K).all():
        raise ValueError(f"{where}, cam_K: must be 9 finite numbers, got {K.size} values {K.ravel()[:9].tolist()}")
    try:
        intrinsics = Intrinsics.from_K(K.reshape(3, 3), width, height)
    except ValueError as exc:
        raise ValueError(f"{where}, cam_K: {exc}") from None
    if not (0 < intrinsics.cx < width and 0 < intrinsics.cy < height):
        raise ValueError(
            f"{where}, cam_K: principal point ({intrinsics.cx:g}, {intrinsics.cy:g}) lies outside the "
            f"{width}x{height} images: the images do not match the intrinsics"
        )
    return intrinsics


def load_scene(
    scene_path: Path,
    scene_id: int | None = None,
    views: Sequence[int] | None = None,
    with_full_masks: bool = True,
) -> SceneRecord:
    """Read one scene written by :func:`save_scene` (or any BOP scene with world camera poses).

    Args:
        scene_path: The scene folder.
        scene_id: Scene number; default: the folder name.
        views: Image ids to read, in this order (the record's view k is image ``views[k]``);
            default: all. Loaders read only the views of their sample.
        with_full_masks: Read ``mask/`` too. When False (training loaders, which never use them),
            ``masks_full`` is a copy of ``masks_visib`` and ``visib_fract()`` is meaningless.

    Raises:
        FileNotFoundError: a file of the scene is missing (its path is in the message).
        ValueError: the scene lacks world camera poses (cam_R_w2c / cam_t_w2c).
    """
    scene_path = Path(scene_path)
    cameras = load_scene_camera(scene_path)
    gts = load_scene_gt(scene_path)
    ims = sorted(cameras) if views is None else [int(v) for v in views]
    missing = [im for im in ims if im not in cameras]
    if missing or not ims:
        raise ValueError(f"{scene_path}: no image(s) {missing or ims} in scene_camera.json (has {sorted(cameras)})")
    first = cameras[ims[0]]
    if "cam_R_w2c" not in first:
        raise ValueError(f"{scene_path}: scene_camera.json has no cam_R_w2c/cam_t_w2c (world camera poses)")
    gt_file = scene_path / "scene_gt.json"
    if ims[0] not in gts:
        raise ValueError(f"{gt_file}: no entry for image {ims[0]}")
    try:
        obj_ids = np.array([int(_field(g, "obj_id", f"{gt_file}, image {ims[0]}")) for g in gts[ims[0]]], dtype=np.int64)
    except TypeError:
        raise ValueError(f"{gt_file}, image {ims[0]}: each entry must be an object with an integer obj_id") from None
    has_nominal = "cam_R_w2c_nominal" in first
    T_world_cam, T_nominal = [], []
    T_world_obj = None
    # The first image gives the size (decoded once); every image then goes straight into its
    # slot of preallocated arrays, so nothing is stacked or copied afterwards.
    for k, im in enumerate(ims):
        cam = cameras[im]
        bgr = _read_png(scene_path / "rgb" / f"{im:06d}.png", cv2.IMREAD_COLOR)
        if k == 0:
            height, width = bgr.shape[:2]
            _check_dataset_size(scene_path, width, height)
            V, K = len(ims), len(obj_ids)
            rgb = np.empty((V, height, width, 3), dtype=np.uint8)
            depth = np.empty((V, height, width), dtype=np.float32)
            masks_visib = np.empty((V, K, height, width), dtype=bool)
            masks_full = np.empty((V, K, height, width), dtype=bool) if with_full_masks else None
        _check_image_shape(bgr, (height, width, 3), scene_path / "rgb" / f"{im:06d}.png")
        cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB, dst=rgb[k])
        where = f"{scene_path / 'scene_camera.json'}, image {im}"
        depth_path = scene_path / "depth" / f"{im:06d}.png"
        depth_raw = _check_image_shape(_read_png(depth_path), (height, width), depth_path)
        if not depth_raw.any():
            raise ValueError(f"{depth_path}: no valid depth (every pixel is 0)")
        scale = _field(cam, "depth_scale", where)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"{where}, depth_scale: must be a finite number > 0, got {scale!r}")
        np.multiply(depth_raw, np.float32(scale / 1000.0), out=depth[k], dtype=np.float32)
        if k == 0:
            intrinsics = _intrinsics_field(cam, width, height, where)
        T_world_cam.append(invert_transform(_pose_field(cam, "cam_R_w2c", "cam_t_w2c", where)))
        if has_nominal:
            T_nominal.append(invert_transform(_pose_field(cam, "cam_R_w2c_nominal", "cam_t_w2c_nominal", where)))
        if k == 0 and len(obj_ids):
            # Object world poses from the first view: T_world_obj = T_world_cam @ T_cam_obj.
            T_world_obj = np.stack(
                [
                    T_world_cam[-1] @ _pose_field(g, "cam_R_m2c", "cam_t_m2c", f"{gt_file}, image {im}, object {j}")
                    for j, g in enumerate(gts[im])
                ]
            )
        for kind, masks in (("mask_visib", masks_visib), ("mask", masks_full)):
            if masks is None:
                continue
            for gt in range(K):
                mask_path = scene_path / kind / f"{im:06d}_{gt:06d}.png"
                mask = _check_image_shape(_read_png(mask_path), (height, width), mask_path)
                np.greater(mask, 0, out=masks[k, gt])
    if scene_id is None:
        scene_id = int(scene_path.name)
    return SceneRecord(
        scene_id=scene_id,
        intrinsics=intrinsics,
        rgb=rgb,
        depth_m=depth,
        T_world_cam=np.stack(T_world_cam),
        T_world_cam_nominal=np.stack(T_nominal) if has_nominal else None,
        obj_ids=obj_ids,
        T_world_obj=T_world_obj if T_world_obj is not None else np.zeros((0, 4, 4)),
        masks_visib=masks_visib,
        masks_full=masks_full if with_full_masks else masks_visib.copy(),
    )


def is_complete_scene(scene_path: Path) -> bool:
    """True when a scene folder holds its three JSON files and every image they announce."""
    scene_path = Path(scene_path)
    try:
        cameras = load_scene_camera(scene_path)
        gts = load_scene_gt(scene_path)
        load_scene_gt_info(scene_path)
    except (FileNotFoundError, ValueError):  # missing, half-written or not a table of images
        return False
    for im in cameras:
        names = [f"rgb/{im:06d}.png", f"depth/{im:06d}.png"]
        names += [f"{kind}/{im:06d}_{gt:06d}.png" for kind in ("mask", "mask_visib") for gt in range(len(gts.get(im, [])))]
        if not all((scene_path / name).is_file() for name in names):
            return False
    return True


# -- dataset-level files -----------------------------------------------------------------------


def save_camera_json(root: Path, intrinsics: Intrinsics) -> None:
    """Dataset-level camera.json (BOP)."""
    dump_json(
        Path(root) / "camera.json",
        {
            "fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx, "cy": intrinsics.cy,
            "width": intrinsics.width, "height": intrinsics.height, "depth_scale": DEPTH_SCALE_MM,
        },
    )


def load_camera_json(root: Path) -> Intrinsics:
    data = load_json(Path(root) / "camera.json")
    return Intrinsics(data["fx"], data["fy"], data["cx"], data["cy"], int(data["width"]), int(data["height"]))


def save_split_json(root: Path) -> dict[str, list[int]]:
    """Write split.json from the complete scenes present under ``root``; return the split."""
    root = Path(root)
    split: dict[str, list[int]] = {}
    for name in ("train", "test"):
        folder = root / name
        ids = sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit()) if folder.is_dir() else []
        split[name] = ids
    dump_json(
        root / "split.json",
        {"rule": f"scene id % {TEST_EVERY} == {TEST_EVERY - 1} -> test, else train (90/10)", **split},
    )
    return split


def load_split_json(root: Path) -> dict[str, list[int]]:
    data = load_json(Path(root) / "split.json")
    return {"train": list(data["train"]), "test": list(data["test"])}
