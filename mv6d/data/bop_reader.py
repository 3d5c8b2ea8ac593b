"""Read frames of a standard BOP scene (e.g. YCB-V) as one multi-view scene.

A BOP scene of a real data set is usually a static arrangement of objects filmed by a moving
camera. Several of its frames, with their camera poses, then form a multi-view sample just like
an MV-YCB scene: :func:`read_bop_scene_as_multiview` returns a ``SceneRecord`` whose views are
the chosen images, and :func:`choose_distinct_views` picks frames whose viewing directions are
well apart.

World frame. BOP's optional ``cam_R_w2c`` / ``cam_t_w2c`` (scene_camera.json) give each camera's
pose in a world frame; where a data set does not provide them, pass ``anchor_obj_id`` to use a
static object's frame as the world (``T_world_cam = inv(T_cam_anchor)``, from its GT pose).

Objects. Their world poses come from the first chosen image that lists them
(``T_world_obj = T_world_cam @ T_cam_obj``) and every other chosen image must agree within a
tolerance; otherwise the objects moved between the frames (or the poses are inconsistent) and a
``ValueError`` names the object and the images. Several instances of one ``obj_id`` are matched
across images by nearest world position.

Masks. ``mask_visib/`` is required. ``mask/`` (full, unoccluded masks) is optional in BOP; where
a scene lacks it, ``masks_full`` of the returned record is a COPY of ``masks_visib`` (a stand-in:
``SceneRecord.visib_fract()`` then reads 1 wherever an object is seen, which is not its visible
fraction; BOP's own ``scene_gt_info.json`` holds the true ``visib_fract``). An object that an image
does not list gets empty masks in that image.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mv6d.data.format import SceneRecord, load_image_table, load_scene_camera, load_scene_gt, pose_from_bop
from mv6d.geometry.camera import Intrinsics
from mv6d.geometry.se3 import compose, invert_transform, rotation_angle_rad

__all__ = ["read_bop_scene_as_multiview", "read_tables", "choose_distinct_views", "viewing_directions"]


def _as_int(value: object, name: str) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None


def _imread(path: Path, flags: int) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise FileNotFoundError(f"missing or unreadable image: {path}")
    return image


def _rgb_path(scene_path: Path, im_id: int, suffix: str = "") -> Path:
    """BOP stores colour as PNG or JPEG depending on the data set."""
    for ext in ("png", "jpg"):
        path = scene_path / f"rgb{suffix}" / f"{im_id:06d}.{ext}"
        if path.is_file():
            return path
    raise FileNotFoundError(f"missing colour image: {scene_path / f'rgb{suffix}' / f'{im_id:06d}.png'} (or .jpg)")


def _depth_to_colour_size(depth: np.ndarray, width: int, height: int, path: Path) -> np.ndarray:
    """A depth image registered to its colour image: resized (nearest) where its resolution
    differs by one scale factor; a ValueError where the aspect ratios differ (no registration
    could map one onto the other without a calibration this layout does not hold)."""
    h, w = depth.shape
    if (w, h) == (width, height):
        return depth
    if abs(w * height - h * width) > max(w, h):  # not one scale factor, to a pixel
        raise ValueError(
            f"{path} is {w}x{h} but its colour image is {width}x{height}: mixed resolutions with "
            "different aspect ratios; BOP depth must be registered to the colour image"
        )
    return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)


def _check_im_ids(im_ids: Sequence[int], available: set[int], scene_path: Path) -> list[int]:
    ids = [_as_int(i, f"im_ids[{n}]") for n, i in enumerate(im_ids)]
    if not ids:
        raise ValueError("im_ids must hold at least one image id, got an empty sequence")
    if len(set(ids)) != len(ids):
        raise ValueError(f"im_ids must be distinct, got {ids}")
    missing = [i for i in ids if i not in available]
    if missing:
        raise ValueError(
            f"im_ids {missing} are not images of {scene_path} (scene_camera.json and scene_gt.json)"
        )
    return ids


def _camera_poses(
    cameras: dict[int, dict[str, Any]],
    gts: dict[int, list[dict[str, Any]]],
    ids: list[int],
    anchor_obj_id: int | None,
    scene_path: Path,
) -> np.ndarray:
    """``(V, 4, 4)`` ``T_world_cam`` of the chosen images (see the module docstring)."""
    poses = []
    for im in ids:
        if anchor_obj_id is None:
            cam = cameras[im]
            if "cam_R_w2c" not in cam or "cam_t_w2c" not in cam:
                raise ValueError(
                    f"{scene_path}: image {im} has no world camera poses (cam_R_w2c / cam_t_w2c in "
                    "scene_camera.json); give a static object's id (--anchor-obj-id ID, anchor_obj_id=ID in the "
                    "API) to define the world by that object"
                )
            poses.append(invert_transform(pose_from_bop(cam["cam_R_w2c"], cam["cam_t_w2c"])))
        else:
            entries = [g for g in gts[im] if g["obj_id"] == anchor_obj_id]
            if len(entries) != 1:
                raise ValueError(
                    f"{scene_path}: anchor_obj_id {anchor_obj_id} must appear exactly once in image {im}'s "
                    f"scene_gt, got {len(entries)} times"
                )
            poses.append(invert_transform(pose_from_bop(entries[0]["cam_R_m2c"], entries[0]["cam_t_m2c"])))
    return np.stack(poses)


def viewing_directions(scene_path: Path | str, anchor_obj_id: int | None = None) -> dict[int, np.ndarray]:
    """Unit viewing direction (optical axis, camera +z) of every image of a BOP scene, in the world frame.

    Args:
        scene_path: the scene folder.
        anchor_obj_id: None to use ``cam_R_w2c``; else the object whose frame is the world.

    Returns:
        ``{im_id: (3,) float64}``.
    """
    scene_path = Path(scene_path)
    cameras, gts = load_scene_camera(scene_path), load_scene_gt(scene_path)
    ids = sorted(set(cameras) & set(gts)) if anchor_obj_id is not None else sorted(cameras)
    T = _camera_poses(cameras, gts, ids, anchor_obj_id, scene_path)
    return {im: T[n, :3, 2] / np.linalg.norm(T[n, :3, 2]) for n, im in enumerate(ids)}


def read_bop_scene_as_multiview(
    scene_path: Path | str,
    im_ids: Sequence[int],
    scene_id: int | None = None,
    anchor_obj_id: int | None = None,
    max_translation_m: float = 0.01,
    max_rotation_deg: float = 5.0,
    sensor: str | None = None,
    tables: tuple[dict[int, dict[str, Any]], dict[int, list[dict[str, Any]]]] | None = None,
) -> SceneRecord:
    """Read chosen images of a BOP scene as the views of one multi-view scene.

    Args:
        scene_path: a BOP scene folder (``scene_camera.json``, ``scene_gt.json``, ``rgb/``,
            ``depth/``, ``mask_visib/`` and optionally ``mask/``).
        im_ids: the images to use, in view order: view ``i`` of the record is image
            ``im_ids[i]`` (the first defines the reference frame of a sample).
        scene_id: the record's scene id; None takes the folder name.
        anchor_obj_id: None to take camera poses from ``cam_R_w2c`` / ``cam_t_w2c``; an object
            id to define the world by that (static) object's frame instead.
        max_translation_m: largest difference of an object's world position between two images,
            metres.
        max_rotation_deg: largest difference of an object's world orientation, degrees.
        sensor: one sensor of a multi-sensor scene (BOP-H3 layout: ``scene_camera_{sensor}.json``,
            ``rgb_{sensor}/``, ...); None for the plain names.
        tables: the scene's ``(scene_camera, scene_gt)`` tables already read (callers that read
            many samples of one chunk keep them); None reads them.

    Returns:
        A ``SceneRecord`` with ``V = len(im_ids)`` views, every object listed by any chosen image
        (in order of first appearance), ``T_world_cam_nominal = None``; see the module docstring
        for ``masks_full``.

    Raises:
        ValueError: bad ``im_ids``; no world camera poses (and no anchor); images with different
            intrinsics or image sizes; an object that moved between the chosen images.
        FileNotFoundError: a file of the scene is missing (its path is in the message).
    """
    scene_path = Path(scene_path)
    for name, value in (("max_translation_m", max_translation_m), ("max_rotation_deg", max_rotation_deg)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    suffix = "" if sensor is None else f"_{sensor}"
    cameras, gts = tables if tables is not None else read_tables(scene_path, sensor)
    ids = _check_im_ids(im_ids, set(cameras) & set(gts), scene_path)
    T_world_cam = _camera_poses(cameras, gts, ids, anchor_obj_id, scene_path)

    K0 = np.asarray(cameras[ids[0]]["cam_K"], dtype=np.float64).reshape(3, 3)
    for im in ids[1:]:
        K = np.asarray(cameras[im]["cam_K"], dtype=np.float64).reshape(3, 3)
        if not np.allclose(K, K0, rtol=0, atol=1e-6):
            raise ValueError(
                f"images {ids[0]} and {im} have different intrinsics cam_K; a multi-view record needs one camera"
            )

    # Objects: world poses from the first image listing them, checked against the others.
    obj_ids: list[int] = []
    T_world_obj: list[np.ndarray] = []
    first_seen: list[int] = []
    gt_index = []  # per view: {object index: gt index in that image}
    for n, im in enumerate(ids):
        found: dict[int, int] = {}
        for g, entry in enumerate(gts[im]):
            obj_id = int(entry["obj_id"])
            T = compose(T_world_cam[n], pose_from_bop(entry["cam_R_m2c"], entry["cam_t_m2c"]))
            known = [k for k, o in enumerate(obj_ids) if o == obj_id and k not in found]
            if not known:
                obj_ids.append(obj_id)
                T_world_obj.append(T)
                first_seen.append(im)
                found[len(obj_ids) - 1] = g
                continue
            k = min(known, key=lambda k: float(np.linalg.norm(T_world_obj[k][:3, 3] - T[:3, 3])))
            dt = float(np.linalg.norm(T_world_obj[k][:3, 3] - T[:3, 3]))
            dr = float(np.degrees(rotation_angle_rad(T_world_obj[k][:3, :3], T[:3, :3])))
            if dt > max_translation_m or dr > max_rotation_deg:
                raise ValueError(
                    f"{scene_path}: obj_id {obj_id} moved between images {first_seen[k]} and {im} "
                    f"({dt * 1000:.1f} mm, {dr:.2f} deg; tolerance {max_translation_m * 1000:.1f} mm, "
                    f"{max_rotation_deg:.2f} deg): the images do not show one static scene"
                )
            found[k] = g
        gt_index.append(found)

    first_rgb = _imread(_rgb_path(scene_path, ids[0], suffix), cv2.IMREAD_COLOR)
    height, width = first_rgb.shape[:2]
    intrinsics = Intrinsics.from_K(K0, width, height)
    has_full = (scene_path / f"mask{suffix}").is_dir()
    V, K = len(ids), len(obj_ids)
    rgb = np.zeros((V, height, width, 3), np.uint8)
    depth = np.zeros((V, height, width), np.float32)
    masks_visib = np.zeros((V, K, height, width), bool)
    masks_full = np.zeros((V, K, height, width), bool)
    for n, im in enumerate(ids):
        colour = first_rgb if n == 0 else _imread(_rgb_path(scene_path, im, suffix), cv2.IMREAD_COLOR)
        depth_path = scene_path / f"depth{suffix}" / f"{im:06d}.png"
        raw_depth = _depth_to_colour_size(_imread(depth_path, cv2.IMREAD_UNCHANGED), *colour.shape[1::-1], depth_path)
        if colour.shape[:2] != (height, width):
            raise ValueError(
                f"{scene_path}: image {im} is {colour.shape[1]}x{colour.shape[0]}, but image {ids[0]} is "
                f"{width}x{height}"
            )
        rgb[n] = cv2.cvtColor(colour, cv2.COLOR_BGR2RGB)
        if "depth_scale" not in cameras[im]:
            raise ValueError(f"{scene_path}: image {im} has no depth_scale in scene_camera{suffix}.json")
        depth[n] = raw_depth.astype(np.float32) * np.float32(float(cameras[im]["depth_scale"]) / 1000.0)
        for k, g in gt_index[n].items():
            name = f"{im:06d}_{g:06d}.png"
            masks_visib[n, k] = _imread(scene_path / f"mask_visib{suffix}" / name, cv2.IMREAD_GRAYSCALE) > 0
            if has_full:
                masks_full[n, k] = _imread(scene_path / f"mask{suffix}" / name, cv2.IMREAD_GRAYSCALE) > 0
    if not has_full:
        masks_full = masks_visib.copy()  # stand-in, see the module docstring

    return SceneRecord(
        scene_id=int(scene_path.name) if scene_id is None else int(scene_id),
        intrinsics=intrinsics,
        rgb=rgb,
        depth_m=depth,
        T_world_cam=T_world_cam,
        T_world_cam_nominal=None,
        obj_ids=np.asarray(obj_ids, dtype=np.int64),
        T_world_obj=np.stack(T_world_obj) if K else np.zeros((0, 4, 4)),
        masks_visib=masks_visib,
        masks_full=masks_full,
    )


def read_tables(
    scene_path: Path, sensor: str | None = None
) -> tuple[dict[int, dict[str, Any]], dict[int, list[dict[str, Any]]]]:
    """``(scene_camera, scene_gt)`` of a BOP scene folder (of one sensor: ``*_{sensor}.json``)."""
    suffix = "" if sensor is None else f"_{sensor}"
    return (
        load_image_table(Path(scene_path) / f"scene_camera{suffix}.json", dict),
        load_image_table(Path(scene_path) / f"scene_gt{suffix}.json", list),
    )


def _min_pairwise(cos: np.ndarray, chosen: list[int]) -> float:
    """Smallest pairwise angle (radians) among ``chosen`` rows of a cosine matrix."""
    sub = cos[np.ix_(chosen, chosen)]
    off = sub[~np.eye(len(chosen), dtype=bool)]
    return float(np.arccos(np.clip(off.max(), -1.0, 1.0))) if off.size else np.pi


def choose_distinct_views(
    scene_path: Path | str,
    num_views: int,
    min_angle_deg: float,
    first_im_id: int | None = None,
    candidates: Sequence[int] | None = None,
    anchor_obj_id: int | None = None,
) -> list[int]:
    """Pick frames of a BOP scene whose viewing directions are far apart.

    Maximises the smallest angle between the viewing directions (optical axes, in the world
    frame) of the chosen frames, heuristically: greedy farthest-point selection starting from
    ``first_im_id`` (or the lowest candidate id), then single swaps (one chosen frame for one
    other) while a swap raises the smallest angle. Deterministic; ties go to lower image ids.

    Args:
        scene_path: the BOP scene folder.
        num_views: number of frames to pick, ``>= 1``.
        min_angle_deg: every pair of chosen frames must be at least this far apart, degrees.
        first_im_id: a frame that must be chosen and listed first (the reference view); None
            lets the search choose every frame.
        candidates: image ids to choose from; None for every image of the scene.
        anchor_obj_id: as in :func:`read_bop_scene_as_multiview`, for scenes without
            ``cam_R_w2c``.

    Returns:
        ``num_views`` image ids: ``first_im_id`` first if given, the others in increasing order.

    Raises:
        ValueError: too few candidates, or the best set found has a pair closer than
            ``min_angle_deg`` (the message gives the best smallest angle found).
    """
    num_views = _as_int(num_views, "num_views")
    if num_views < 1:
        raise ValueError(f"num_views must be >= 1, got {num_views}")
    if not (np.isfinite(min_angle_deg) and 0 <= min_angle_deg <= 180):
        raise ValueError(f"min_angle_deg must be in [0, 180], got {min_angle_deg}")
    directions = viewing_directions(scene_path, anchor_obj_id)
    if candidates is None:
        ids = sorted(directions)
    else:
        ids = sorted({_as_int(c, "candidates entry") for c in candidates})
    unknown = [i for i in ids if i not in directions]
    if unknown:
        raise ValueError(f"candidates {unknown[:5]} are not images of {scene_path}")
    if first_im_id is not None:
        first_im_id = _as_int(first_im_id, "first_im_id")
        if first_im_id not in directions:
            raise ValueError(f"first_im_id {first_im_id} is not an image of {scene_path}")
        ids = sorted(set(ids) | {first_im_id})
    if len(ids) < num_views:
        raise ValueError(f"num_views is {num_views} but only {len(ids)} candidate images exist")
    D = np.stack([directions[i] for i in ids])
    cos = np.clip(D @ D.T, -1.0, 1.0)
    start = ids.index(first_im_id) if first_im_id is not None else 0

    chosen = [start]
    nearest = cos[start].copy()  # cosine to the closest chosen frame, per candidate
    while len(chosen) < num_views:
        nearest[chosen] = np.inf
        pick = int(np.argmin(nearest))  # farthest from every chosen frame; argmin takes the lowest id on ties
        chosen.append(pick)
        nearest = np.maximum(nearest, cos[pick])

    best = _min_pairwise(cos, chosen)
    fixed = {start} if first_im_id is not None else set()
    for _ in range(10 * len(ids)):  # each swap strictly raises the objective; this only bounds the loop
        improved = False
        for pos in range(len(chosen)):
            if chosen[pos] in fixed:
                continue
            rest = chosen[:pos] + chosen[pos + 1 :]
            rest_min = _min_pairwise(cos, rest)
            to_rest = np.arccos(cos[:, rest].max(axis=1)) if rest else np.full(len(ids), np.pi)
            score = np.minimum(to_rest, rest_min)
            score[chosen] = -np.inf
            c = int(np.argmax(score))
            if score[c] > best + 1e-12:
                chosen[pos], best, improved = c, float(score[c]), True
                break
        if not improved:
            break

    if np.degrees(best) < min_angle_deg - 1e-9:
        raise ValueError(
            f"found no {num_views} frames at least {min_angle_deg} deg apart in {scene_path}: the best set "
            f"found, {[ids[c] for c in sorted(chosen)]}, has a smallest angle of {np.degrees(best):.2f} deg"
        )
    picked = [ids[c] for c in chosen]
    if first_im_id is not None:
        return [first_im_id] + sorted(i for i in picked if i != first_im_id)
    return sorted(picked)
