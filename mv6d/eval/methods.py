"""The three methods of the paper's Tables I-III, all on one scene and one view list.

- ``mv6d``: the multi-view network on every listed view, fused with the GIVEN camera poses
  (``RunSettings.cameras``: true or nominal, with ``RunSettings.noise``), in the frame of the
  first listed view; one run of the run chain (``mv6d.pipeline.run_scene``).
- ``pvn3d``: the same network on the reference (first listed) view alone. The paper's PVN3D is a
  separately trained single-view network; here the checkpoint given serves (a MovingCam model
  trained on 1..4 views is a fair single-view model, as the paper's Table III shows).
- ``cosypose``: the single-view run of ``pvn3d`` on EVERY listed view; each view's candidates are
  moved into the reference frame with its given camera pose, matched across views and refined
  jointly (``mv6d.eval.cosypose``), with known camera poses (the paper's "CosyPose, known camera
  poses" column).
- ``cosypose-unknown``: the same single-view runs, but the camera poses are NOT used: each view's
  pose relative to the reference view is estimated from the object candidates themselves
  (``mv6d.eval.cosypose.fuse_unknown_cameras``; the paper's "CosyPose, unknown camera poses"
  column), then fused as ``cosypose``. Its :attr:`MethodEstimate.extra` holds the estimated
  relative camera poses and their errors against the true ones (and the given ones' errors).
- ``mv6d-unknown``: ``mv6d`` fused with the relative camera poses that ``cosypose-unknown``
  estimates from the single-view object candidates, NOT the given ones (views it drops are left
  out): MV6D where the camera poses are unknown or off (WiggleCam with nominal poses). Its
  :attr:`MethodEstimate.extra` is ``cosypose-unknown``'s.

Every estimate is in the reference frame: the TRUE camera frame of the first listed view, where
the ground truth lives (``mv6d.data.dataset``). Single-view samples are built with the same
random streams whoever asks for them (``sample_seed_sequence(seed, 0, scene, (camera,))``), so a
:class:`SingleViewCache` only saves time: it never changes a result.

:data:`METHODS` maps each name to its function ``(MethodInput) -> MethodEstimate``; a new
baseline is one more entry.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from mv6d.data.camera_noise import given_camera_poses
from mv6d.data.format import SceneRecord
from mv6d.data.objects import ModelInfo
from mv6d.eval.cosypose import (
    CameraPoseConfig,
    Candidate,
    FusionConfig,
    Observation,
    RelativePoseEstimate,
    fuse_object,
    fuse_unknown_cameras,
)
from mv6d.geometry.se3 import compose, invert_transform, rotation_angle_rad, transform_points
from mv6d.pose.voting import Trace
from mv6d.pipeline import RunSettings, run_scene

__all__ = [
    "METHODS",
    "MethodEstimate",
    "MethodInput",
    "MethodSettings",
    "SingleViewCache",
    "camera_pose_report",
    "estimate_poses",
    "given_relative_poses",
]

_NOTES = {
    "mv6d": "MV6D: the network on all {n} listed views, fused with the given camera poses",
    "pvn3d": "PVN3D stand-in: the same network on the reference view alone (no separately "
    "trained single-view network)",
    "cosypose": "CosyPose stand-in with known camera poses: the single-view run on each of the "
    "{n} views, candidates matched across views and refined jointly (robust keypoint fit)",
    "cosypose-unknown": "CosyPose stand-in with UNKNOWN camera poses: the single-view run on each of the "
    "{n} views, each view's pose relative to the reference view estimated from the object candidates "
    "(one hypothesis per shared class, scored by the classes it brings within the gate, then a joint "
    "robust keypoint fit; views with fewer than 2 agreeing objects dropped), then matched and "
    "refined as cosypose",
    "mv6d-unknown": "MV6D with UNKNOWN camera poses: the network on the {n} listed views fused with the "
    "relative camera poses cosypose-unknown estimates from the single-view object candidates (not the "
    "given ones; views it drops are left out)",
}


@dataclass
class MethodEstimate:
    """The poses one method estimated for one scene and view list."""

    T_ref_obj: dict[int, np.ndarray | None]
    """obj_id -> ``(4, 4)`` pose in the reference (first listed) camera frame; None = not found.
    Every class of the network has an entry."""
    timings_ms: dict[str, float]
    """Wall-clock milliseconds; ``"total"`` is the whole estimate."""
    notes: str
    """What the method was (e.g. which model served as the single-view baseline)."""
    scores: dict[int, float] = field(default_factory=dict)
    """obj_id -> confidence in 0..1 of each found object (mean segmentation probability of the
    points that voted), for the BOP results file."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Method-specific diagnostics, JSON-serialisable (``cosypose-unknown``: ``"camera_poses"``,
    one entry per listed view, see :func:`camera_pose_report`); empty for the other methods."""


@dataclass(frozen=True)
class MethodSettings:
    """Every setting of a method's estimate: the run chain's and the fusion baselines'."""

    run: RunSettings
    """Sample, camera poses given, inference (``mv6d.pipeline``)."""
    fusion: FusionConfig = FusionConfig()
    """Matching and refinement of ``cosypose`` and ``cosypose-unknown``."""
    camera_estimation: CameraPoseConfig = CameraPoseConfig()
    """Camera pose estimation of ``cosypose-unknown`` (and ``mv6d-unknown``)."""


@dataclass(frozen=True)
class MethodInput:
    """What every method is given."""

    model: torch.nn.Module
    scene: SceneRecord
    views: tuple[int, ...]
    """Scene camera indices, first = reference."""
    info: ModelInfo
    settings: MethodSettings
    cache: SingleViewCache | None


@dataclass(frozen=True)
class _ViewObject:
    """A found object of one single-view run, in that view's own camera frame."""

    T_cam_obj: np.ndarray  # (4, 4)
    keypoints_cam: np.ndarray  # (9, 3) clustered keypoints, centre last
    support: int  # refined points
    score: float


@dataclass(frozen=True)
class _ViewRun:
    objects: dict[int, _ViewObject]
    classes: tuple[int, ...]
    timings_ms: dict[str, float]


class SingleViewCache:
    """Single-view runs of one scene by camera index, shared by ``pvn3d`` and ``cosypose``.

    Use one cache per (scene, model, configs); it refuses another scene id.
    """

    def __init__(self) -> None:
        self.scene_id: int | None = None
        self.runs: dict[int, _ViewRun] = {}

    def get(self, scene_id: int, camera: int) -> _ViewRun | None:
        if self.scene_id is not None and self.scene_id != scene_id:
            raise ValueError(f"SingleViewCache holds scene {self.scene_id}, asked for scene {scene_id}")
        return self.runs.get(camera)

    def put(self, scene_id: int, camera: int, run: _ViewRun) -> None:
        self.get(scene_id, camera)
        self.scene_id = scene_id
        self.runs[camera] = run


def given_relative_poses(scene: SceneRecord, view_list: Sequence[int], settings: RunSettings) -> np.ndarray:
    """``(V, 4, 4)`` camera poses GIVEN to a method, relative to the given pose of the first
    listed view (``[0]`` the identity): ``mv6d.data.camera_noise.given_camera_poses`` with the
    settings' source and noise, so ``mv6d`` and ``cosypose`` are given the same poses."""
    T_given = given_camera_poses(scene, view_list, settings.cameras, settings.noise)
    return compose(invert_transform(T_given[0]), T_given)


def _score(trace: Trace, obj_id: int) -> float:
    """Mean probability of the object's class over the points that voted for it."""
    mask = trace.objects[obj_id].refined_mask
    label = list(trace.objects).index(obj_id) + 1  # the trace lists the network's classes in order
    return float(trace.class_probs[mask, label].mean()) if mask.any() else 0.0


def _single_view(inp: MethodInput, camera: int) -> _ViewRun:
    cache = inp.cache
    if cache is not None:
        hit = cache.get(inp.scene.scene_id, camera)
        if hit is not None:
            return hit
    trace = run_scene(inp.model, inp.scene, (camera,), inp.info, inp.settings.run).trace
    objects = {
        obj_id: _ViewObject(o.T_ref_obj, o.keypoints, int(o.refined_mask.sum()), _score(trace, obj_id))
        for obj_id, o in trace.objects.items()
        if o.found
    }
    run = _ViewRun(objects, tuple(trace.objects), dict(trace.timings_ms))
    if cache is not None:
        cache.put(inp.scene.scene_id, camera, run)
    return run


def _from_trace(trace: Trace, notes: str) -> MethodEstimate:
    poses = {obj_id: o.T_ref_obj for obj_id, o in trace.objects.items()}
    scores = {obj_id: _score(trace, obj_id) for obj_id, o in trace.objects.items() if o.found}
    return MethodEstimate(poses, dict(trace.timings_ms), notes, scores)


def _mv6d(inp: MethodInput) -> MethodEstimate:
    trace = run_scene(inp.model, inp.scene, inp.views, inp.info, inp.settings.run).trace
    return _from_trace(trace, _NOTES["mv6d"].format(n=len(inp.views)))


def _mv6d_unknown(inp: MethodInput) -> MethodEstimate:
    unknown = _cosypose_unknown(inp)
    given, kept = _estimated_camera_poses(inp.scene, inp.views, unknown.extra["camera_poses"])
    # The estimated poses replace the given ones: fuse with them exactly (no configured noise).
    trace = run_scene(inp.model, inp.scene, kept, inp.info, inp.settings.run, T_world_cam_given=given).trace
    estimate = _from_trace(trace, _NOTES["mv6d-unknown"].format(n=len(inp.views)))
    estimate.timings_ms = {
        "single_view_and_cameras": unknown.timings_ms["total"],
        **{k: v for k, v in trace.timings_ms.items() if k != "total"},
        "total": unknown.timings_ms["total"] + trace.timings_ms["total"],
    }
    estimate.extra = unknown.extra
    return estimate


def _pvn3d(inp: MethodInput) -> MethodEstimate:
    run = _single_view(inp, inp.views[0])
    poses = {obj_id: (run.objects[obj_id].T_cam_obj if obj_id in run.objects else None) for obj_id in run.classes}
    scores = {obj_id: o.score for obj_id, o in run.objects.items()}
    return MethodEstimate(poses, dict(run.timings_ms), _NOTES["pvn3d"].format(n=len(inp.views)), scores)


def _fusion_timings(runs: Sequence[_ViewRun], fuse_start: float) -> dict[str, float]:
    fusion_ms = (time.perf_counter() - fuse_start) * 1e3
    # Cached single-view runs count with their own time: the cost of the method, not of this call.
    single_ms = float(sum(r.timings_ms.get("total", 0.0) for r in runs))
    return {"single_view": single_ms, "fusion": fusion_ms, "total": single_ms + fusion_ms}


def _fit_correspondences(inp: MethodInput) -> int | None:
    """Slice end of the keypoints the fit uses: all 9, or the 8 without the centre."""
    return None if inp.settings.run.inference.use_centre_in_fit else -1


def _cosypose(inp: MethodInput) -> MethodEstimate:
    ref_to_cam = given_relative_poses(inp.scene, inp.views, inp.settings.run)
    runs = [_single_view(inp, c) for c in inp.views]
    fuse_start = time.perf_counter()
    n_kp = _fit_correspondences(inp)
    poses: dict[int, np.ndarray | None] = {}
    scores: dict[int, float] = {}
    for obj_id in runs[0].classes:
        candidates = [
            Candidate(
                view=i,
                T_ref_obj=compose(ref_to_cam[i], run.objects[obj_id].T_cam_obj),
                keypoints_ref=transform_points(ref_to_cam[i], run.objects[obj_id].keypoints_cam)[:n_kp],
                support=float(run.objects[obj_id].support),
                score=run.objects[obj_id].score,
            )
            for i, run in enumerate(runs)
            if obj_id in run.objects
        ]
        if not candidates:
            poses[obj_id] = None
            continue
        fused = fuse_object(
            inp.info.keypoints[obj_id][:n_kp], candidates, inp.info.radius_m[obj_id], inp.settings.fusion
        )
        poses[obj_id] = fused.T_ref_obj
        scores[obj_id] = fused.score
    return MethodEstimate(poses, _fusion_timings(runs, fuse_start), _NOTES["cosypose"].format(n=len(inp.views)), scores)


def _cosypose_unknown(inp: MethodInput) -> MethodEstimate:
    ref_to_cam = given_relative_poses(inp.scene, inp.views, inp.settings.run)  # reported, never used
    runs = [_single_view(inp, c) for c in inp.views]
    fuse_start = time.perf_counter()
    poses, scores, extra = _fuse_with_estimated_cameras(inp, runs, ref_to_cam)
    notes = _NOTES["cosypose-unknown"].format(n=len(inp.views))
    return MethodEstimate(poses, _fusion_timings(runs, fuse_start), notes, scores, extra)


METHODS: dict[str, Callable[[MethodInput], MethodEstimate]] = {
    "mv6d": _mv6d,
    "pvn3d": _pvn3d,
    "cosypose": _cosypose,
    "cosypose-unknown": _cosypose_unknown,
    "mv6d-unknown": _mv6d_unknown,
}
"""Method name -> its estimate of one scene and view list (the module docstring)."""


def estimate_poses(
    method: str,
    model: torch.nn.Module,
    scene: SceneRecord,
    view_list: Sequence[int],
    info: ModelInfo,
    settings: MethodSettings,
    cache: SingleViewCache | None = None,
) -> MethodEstimate:
    """Estimate every object's pose in one scene with one method (see the module docstring).

    Args:
        method: a name of :data:`METHODS`.
        model: the network; it serves every method.
        scene: the scene, with at least the listed views.
        view_list: camera indices of ``scene``; the first defines the reference frame.
        info: object tables (``mv6d.data.objects.model_info``).
        settings: the run chain's settings and the fusion baselines'.
        cache: single-view runs of this scene to reuse (``pvn3d``, ``cosypose``,
            ``cosypose-unknown``, ``mv6d-unknown``); None for none.

    Returns:
        The :class:`MethodEstimate`, poses in the reference frame.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {tuple(METHODS)}, got {method!r}")
    if not isinstance(settings, MethodSettings):
        raise ValueError(f"settings must be MethodSettings, got {type(settings).__name__}")
    views = tuple(int(c) for c in view_list)
    given_camera_poses(scene, views, settings.run.cameras, settings.run.noise)  # checks the view list
    return METHODS[method](MethodInput(model, scene, views, info, settings, cache))


def _fuse_with_estimated_cameras(
    inp: MethodInput, runs: Sequence[_ViewRun], ref_to_cam: np.ndarray
) -> tuple[dict[int, np.ndarray | None], dict[int, float], dict[str, Any]]:
    """``cosypose-unknown`` on the single-view runs: (poses, scores, extra)."""
    scene, views, info, n_kp = inp.scene, inp.views, inp.info, _fit_correspondences(inp)
    observations = [
        {
            obj_id: Observation(o.T_cam_obj, o.keypoints_cam[:n_kp], float(o.support), o.score)
            for obj_id, o in run.objects.items()
        }
        for run in runs
    ]
    classes = sorted(set().union(*(run.objects for run in runs)))
    fused, cameras = fuse_unknown_cameras(
        observations,
        {c: info.keypoints[c][:n_kp] for c in classes},
        {c: info.radius_m[c] for c in classes},
        inp.settings.fusion,
        inp.settings.camera_estimation,
    )
    poses = {obj_id: (fused[obj_id].T_ref_obj if obj_id in fused else None) for obj_id in runs[0].classes}
    scores = {obj_id: fused[obj_id].score for obj_id in runs[0].classes if obj_id in fused}
    # The TRUE relative poses serve only the error report, never the estimate.
    T_true = compose(invert_transform(scene.T_world_cam[views[0]]), scene.T_world_cam[list(views)])
    return poses, scores, {"camera_poses": camera_pose_report(views, cameras, T_true, ref_to_cam)}


def _estimated_camera_poses(
    scene: SceneRecord, views: tuple[int, ...], camera_poses: Sequence[dict[str, Any]]
) -> tuple[np.ndarray, tuple[int, ...]]:
    """The ``(V', 4, 4)`` given poses of the views with an estimate (the reference camera at the
    world origin, every estimated view at its ``T_ref_cam_est``) and those views (the reference
    first). The true poses are not read: fusion needs only the relative poses."""
    given = [np.eye(4)]
    kept = [views[0]]
    for entry in camera_poses:
        if entry["estimated"]:
            given.append(np.asarray(entry["T_ref_cam_est"], dtype=np.float64))
            kept.append(int(entry["camera"]))
    return np.stack(given), tuple(kept)


def _pose_errors(T_est: np.ndarray | None, T_true: np.ndarray) -> tuple[float | None, float | None]:
    """(translation error metres, rotation error degrees) of ``T_est`` against ``T_true``."""
    if T_est is None:
        return None, None
    t_err = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return t_err, math.degrees(float(rotation_angle_rad(T_est[:3, :3], T_true[:3, :3])))


def camera_pose_report(
    view_list: Sequence[int],
    estimates: Sequence[RelativePoseEstimate],
    T_ref_cam_true: np.ndarray,
    T_ref_cam_given: np.ndarray,
) -> list[dict[str, Any]]:
    """JSON entries of the estimated relative camera poses of ``cosypose-unknown``, one per
    non-reference view, with their errors against the true poses.

    Args:
        view_list: camera indices, first = reference.
        estimates: one :class:`RelativePoseEstimate` per listed view (``[0]`` the reference's).
        T_ref_cam_true: ``(V, 4, 4)`` the true poses of the listed cameras in the reference frame.
        T_ref_cam_given: ``(V, 4, 4)`` the poses the known-camera methods are given (true or
            nominal, :func:`given_relative_poses`), whose errors are reported for comparison.

    Returns:
        Per view ``{"camera", "estimated", "T_ref_cam_est", "T_ref_cam_true", "t_err_m",
        "rot_err_deg", "hypothesis_t_err_m", "hypothesis_rot_err_deg", "given_t_err_m",
        "given_rot_err_deg", "inliers", "shared", "hypothesis_class", "residual_rms_m", "reason"}``;
        the errors of a dropped view are None (translations in metres, rotations in degrees).
    """
    v = len(view_list)
    true = np.asarray(T_ref_cam_true, dtype=np.float64)
    given = np.asarray(T_ref_cam_given, dtype=np.float64)
    if len(estimates) != v or true.shape != (v, 4, 4) or given.shape != (v, 4, 4):
        raise ValueError(
            f"estimates, T_ref_cam_true and T_ref_cam_given must hold one entry per listed view ({v}), "
            f"got {len(estimates)}, {true.shape} and {given.shape}"
        )
    out = []
    for i in range(1, v):
        est = estimates[i]
        t_err, r_err = _pose_errors(est.T_ref_cam, true[i])
        h_t, h_r = _pose_errors(est.T_ref_cam_hypothesis, true[i])
        g_t, g_r = _pose_errors(given[i], true[i])
        out.append(
            {
                "camera": int(view_list[i]),
                "estimated": est.T_ref_cam is not None,
                "T_ref_cam_est": None if est.T_ref_cam is None else est.T_ref_cam.tolist(),
                "T_ref_cam_true": true[i].tolist(),
                "t_err_m": t_err,
                "rot_err_deg": r_err,
                "hypothesis_t_err_m": h_t,
                "hypothesis_rot_err_deg": h_r,
                "given_t_err_m": g_t,
                "given_rot_err_deg": g_r,
                "inliers": [int(c) for c in est.inliers],
                "shared": [int(c) for c in est.shared],
                "hypothesis_class": None if est.hypothesis_class is None else int(est.hypothesis_class),
                "residual_rms_m": est.residual_rms_m,
                "reason": est.reason,
            }
        )
    return out
