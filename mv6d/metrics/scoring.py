"""Which objects of a scene count for a view list, and their pose errors: one rule everywhere.

An object counts when its visible mask has at least one pixel in at least one listed view.
``mv6d eval``, the workbench's metrics panel, the offscreen exports and the evaluation during
training all score that same set, so they report the same numbers for the same scene, views and
settings. Every method is scored on it: a method that cannot see an object (the single-view
baseline on the reference view) fails it, as in the paper's comparison. A missed object gets
infinite distances (a failure at every threshold); so does a non-finite estimate (no pose).

The ground truth lives in the TRUE camera frame of the first listed view (``mv6d.data.dataset``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from mv6d.data.format import SceneRecord
from mv6d.data.objects import ModelInfo
from mv6d.geometry.se3 import compose, invert_transform
from mv6d.metrics.accuracy import ObjectResult
from mv6d.metrics.pose_error import PoseErrors, pose_errors

__all__ = ["MISSED", "OBJECT_RULE", "counted_objects", "ground_truth_poses", "score_poses"]

MISSED = PoseErrors(math.inf, math.inf, math.inf)
"""The errors of a counted object without an estimate."""

OBJECT_RULE = "objects with >= 1 visible pixel in a listed view"
"""The rule in words, as the eval documents record it."""


def counted_objects(scene: SceneRecord, view_list: Sequence[int]) -> list[int]:
    """Indices into ``scene.obj_ids`` of the objects with a visible pixel in a listed view."""
    idx = [int(c) for c in view_list]
    if len(scene.obj_ids) == 0:  # live frames: no ground truth
        return []
    pixels = scene.masks_visib[idx].reshape(len(idx), len(scene.obj_ids), -1).any(axis=-1)  # (V, K)
    return [int(k) for k in np.flatnonzero(pixels.any(axis=0))]


def ground_truth_poses(scene: SceneRecord, view_list: Sequence[int]) -> dict[int, np.ndarray]:
    """``obj_id -> (4, 4)`` float64 true pose in the reference frame of every counted object."""
    T_ref_world = invert_transform(np.asarray(scene.T_world_cam[int(view_list[0])], dtype=np.float64))
    return {int(scene.obj_ids[k]): compose(T_ref_world, scene.T_world_obj[k]) for k in counted_objects(scene, view_list)}


def score_poses(
    scene: SceneRecord,
    view_list: Sequence[int],
    T_ref_obj_est: Mapping[int, np.ndarray | None],
    info: ModelInfo,
) -> list[ObjectResult]:
    """Pose errors of every counted object of ``scene`` for the estimates of one view list.

    Args:
        scene: the scene (its visible masks decide which objects count).
        view_list: scene camera indices, first = reference frame.
        T_ref_obj_est: ``obj_id -> (4, 4)`` estimate in the reference frame, or None (not
            found); a counted object without an entry is not found either. Estimates of
            objects that do not count are ignored.
        info: the object tables (metric points, names, symmetry).

    Returns:
        One :class:`ObjectResult` per counted object, in the scene's object order, with both
        poses attached.
    """
    results = []
    for obj_id, T_gt in ground_truth_poses(scene, view_list).items():
        for what, table in (("points", info.points), ("names", info.names), ("symmetric", info.symmetric)):
            if obj_id not in table:
                raise ValueError(f"the object tables have no {what} for obj_id {obj_id} of scene {scene.scene_id}")
        est = T_ref_obj_est.get(obj_id)
        T_est = None if est is None else np.asarray(est, dtype=np.float64)
        if T_est is not None and T_est.shape != (4, 4):
            raise ValueError(f"T_ref_obj_est[{obj_id}] must have shape (4, 4), got {T_est.shape}")
        if T_est is not None and not np.isfinite(T_est).all():
            T_est = None  # a non-finite pose is no pose
        R_est, t_est = (None, None) if T_est is None else (T_est[:3, :3], T_est[:3, 3])
        errors = pose_errors(R_est, t_est, T_gt[:3, :3], T_gt[:3, 3], info.points[obj_id], bool(info.symmetric[obj_id]))
        results.append(ObjectResult(int(scene.scene_id), obj_id, info.names[obj_id], errors, T_gt, T_est))
    return results
