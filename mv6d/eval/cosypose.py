"""CosyPose-style multi-view fusion of single-view object candidates, with known or estimated camera poses.

CosyPose (Labbé et al., ECCV 2020) runs a single-view estimator on every view, matches the object
candidates of one class across views and refines each object's pose jointly against all its
candidates (an object-level bundle adjustment). The MV6D paper's baseline uses PVN3D as the
single-view stage; with RGB-D keypoint votes, the natural object-level objective is 3-D: the
model keypoints of one pose should land on every view's clustered keypoints once those are moved
into the reference frame with the view's GIVEN camera pose. This module holds that fusion, as pure
functions on candidates (no network):

1. :func:`match_candidates`: one instance per class in MV-YCB, but a view can still be wrong, so
   the candidates are grouped by their centres: the largest set whose centres lie pairwise within
   a gate (ties: the larger total support) is the object; the others are discarded.
2. :func:`refine_object_pose`: a joint, robust, weighted Kabsch fit of the model keypoints to all
   kept views' keypoints: iteratively reweighted least squares with Huber weights per keypoint,
   then a view whose RMS keypoint residual against the fit of the other views is far above
   theirs (and above an absolute floor) is dropped as an outlier and the check repeated. An object seen by a single view keeps that
   view's own single-view pose.
3. Unknown camera poses (the paper's "CosyPose, unknown camera poses" column):
   :func:`estimate_relative_camera_pose` recovers each view's pose relative to the reference
   view from the candidates themselves (CosyPose's object-level scene consistency: a hypothesis
   per shared class, scored by how many other classes it brings into agreement, then a joint
   robust fit over the agreeing objects' keypoints); :func:`fuse_unknown_cameras` then fuses as
   in 1-2 with the estimated poses, dropping views with too few agreeing objects. Unlike
   CosyPose, every view is related to the reference view directly (no global scene-level bundle
   adjustment over all view pairs).

All coordinates are in the reference frame (the first view of the view list), metres.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mv6d.geometry.se3 import compose, invert_transform, make_transform, transform_points, validate_transform
from mv6d.pose.fit import fit_rigid_transform

__all__ = [
    "CameraPoseConfig",
    "Candidate",
    "FusedObject",
    "FusionConfig",
    "Observation",
    "RelativePoseEstimate",
    "estimate_relative_camera_pose",
    "fuse_object",
    "fuse_unknown_cameras",
    "match_candidates",
    "refine_object_pose",
]

_MAX_MATCH_CANDIDATES = 12
"""Exact matching enumerates the subsets of the candidates; more than this many is refused."""


@dataclass(frozen=True)
class FusionConfig:
    """Settings of the matching and the object-level refinement."""

    gate_radius_factor: float = 1.0
    """Candidates of one object have centres pairwise within this factor x the object radius."""
    huber_m: float = 0.01
    """Huber threshold of a keypoint residual, metres: larger residuals get weight huber / r."""
    irls_iterations: int = 10
    """Reweighting rounds of each fit."""
    outlier_factor: float = 3.0
    """A view is an outlier when its leave-one-out RMS residual exceeds this factor x the median
    of the other views' leave-one-out residuals ..."""
    outlier_floor_m: float = 0.015
    """... and exceeds this absolute RMS residual, metres (views that agree to a few mm stay)."""

    def __post_init__(self) -> None:
        for name in ("gate_radius_factor", "huber_m", "outlier_factor", "outlier_floor_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"FusionConfig.{name} must be a finite number > 0, got {value!r}")
        if isinstance(self.irls_iterations, bool) or not isinstance(self.irls_iterations, int) or self.irls_iterations < 1:
            raise ValueError(f"FusionConfig.irls_iterations must be an int >= 1, got {self.irls_iterations!r}")


@dataclass(frozen=True)
class Candidate:
    """One view's estimate of one object, moved into the reference frame with the GIVEN poses."""

    view: int
    """Position of the view in the view list."""
    T_ref_obj: np.ndarray
    """``(4, 4)`` the view's single-view pose, in the reference frame."""
    keypoints_ref: np.ndarray
    """``(P, 3)`` the view's clustered keypoints (same order as the model keypoints), metres."""
    support: float
    """Confidence weight > 0 (e.g. the number of points that voted)."""
    score: float = 1.0
    """Score in 0..1 reported with the estimate (e.g. the mean segmentation probability)."""

    def __post_init__(self) -> None:
        validate_transform(self.T_ref_obj, "Candidate.T_ref_obj")
        kp = np.asarray(self.keypoints_ref)
        if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] < 3 or not np.isfinite(kp).all():
            raise ValueError(f"Candidate.keypoints_ref must be finite with shape (P >= 3, 3), got {kp.shape}")
        if not (math.isfinite(self.support) and self.support > 0):
            raise ValueError(f"Candidate.support must be a finite number > 0, got {self.support!r}")


@dataclass(frozen=True)
class FusedObject:
    """The fused estimate of one object."""

    T_ref_obj: np.ndarray
    """``(4, 4)`` fused pose in the reference frame."""
    views_used: tuple[int, ...]
    """View-list positions whose candidates the final pose was fitted to."""
    views_rejected: tuple[int, ...]
    """View-list positions dropped by matching (centre too far) or as refinement outliers."""
    residual_rms_m: dict[int, float]
    """RMS distance, metres, between the final pose's model keypoints and each matched view's
    keypoints (rejected outliers included, so one sees why they were dropped)."""
    score: float
    """Mean score of the used candidates."""


def match_candidates(centres_m: np.ndarray, support: np.ndarray, gate_m: float) -> tuple[int, ...]:
    """The largest set of candidates whose centres lie pairwise within ``gate_m``.

    Args:
        centres_m: ``(n, 3)`` candidate centres in the reference frame, metres, ``1 <= n <= 12``.
        support: ``(n,)`` weights > 0; among sets of equal size the larger total support wins.
        gate_m: greatest centre distance of two candidates of one object, metres, > 0.

    Returns:
        Indices of the matched candidates, ascending.
    """
    c = np.asarray(centres_m, dtype=np.float64)
    w = np.asarray(support, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or not 1 <= c.shape[0] <= _MAX_MATCH_CANDIDATES:
        raise ValueError(f"centres_m must have shape (n, 3) with 1 <= n <= {_MAX_MATCH_CANDIDATES}, got {c.shape}")
    if w.shape != (c.shape[0],) or not (np.isfinite(w).all() and (w > 0).all()):
        raise ValueError(f"support must be finite and > 0 with shape ({c.shape[0]},), got {w.shape}")
    if not (math.isfinite(gate_m) and gate_m > 0):
        raise ValueError(f"gate_m must be a finite number > 0 metres, got {gate_m!r}")
    close = np.linalg.norm(c[:, None] - c[None], axis=-1) <= gate_m
    n = c.shape[0]
    best: tuple[int, ...] = (int(np.argmax(w)),)
    best_key = (1, float(w.max()))
    for size in range(2, n + 1):
        for subset in itertools.combinations(range(n), size):
            if close[np.ix_(subset, subset)].all():
                key = (size, float(w[list(subset)].sum()))
                if key > best_key:
                    best, best_key = subset, key
    return tuple(int(i) for i in best)


def _irls_kabsch(
    src: np.ndarray, dst: np.ndarray, base: np.ndarray, huber_m: float, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Huber-IRLS weighted Kabsch of ``src (n, 3)`` onto ``dst (n, 3)``, base weights ``(n,)``."""
    R, t = fit_rigid_transform(src, dst, base)
    for _ in range(iterations - 1):
        residual = np.linalg.norm(dst - (src @ R.T + t), axis=1)
        R, t = fit_rigid_transform(src, dst, base * np.minimum(1.0, huber_m / np.maximum(residual, 1e-12)))
    return R, t


def _robust_fit(
    model_kp: np.ndarray, dst: np.ndarray, view_weight: np.ndarray, cfg: FusionConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Huber-IRLS weighted Kabsch of ``model_kp (P, 3)`` onto ``dst (m, P, 3)`` -> ``(R, t)``."""
    m, p = dst.shape[:2]
    src = np.broadcast_to(model_kp, (m, p, 3)).reshape(-1, 3)
    return _irls_kabsch(src, dst.reshape(-1, 3), np.repeat(view_weight, p), cfg.huber_m, cfg.irls_iterations)


def _residual_rms(model_kp: np.ndarray, dst: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(m,)`` RMS distance of each view's ``(P, 3)`` keypoints to the posed model keypoints."""
    posed = model_kp @ R.T + t
    return np.sqrt(np.mean(np.sum((dst - posed) ** 2, axis=-1), axis=-1))


def refine_object_pose(
    model_keypoints: np.ndarray, candidates: Sequence[Candidate], cfg: FusionConfig = FusionConfig()
) -> FusedObject:
    """Jointly fit one object's pose to the keypoints of all its (matched) candidates.

    Each view's keypoints are weighted by the square root of its support (more votes, tighter
    clusters; the root keeps one large view from silencing the others), each keypoint by a Huber
    weight. While at least three views remain, each view's leave-one-out residual is computed (the
    RMS distance of its keypoints to the pose fitted to the other views); the view with the largest
    one is dropped when it exceeds both ``cfg.outlier_factor`` x the median of the others' and
    ``cfg.outlier_floor_m``, and the check repeats. With two views neither can be told to be the
    outlier, so both stay (the matching gate still separates far-off ones). A single candidate
    keeps its own pose.

    Args:
        model_keypoints: ``(P, 3)`` model keypoints in the object frame, metres, in the order of
            the candidates' ``keypoints_ref``.
        candidates: the object's candidates (at least one, distinct views).
        cfg: refinement settings.

    Returns:
        The :class:`FusedObject`; ``views_rejected`` lists the outlier views.
    """
    kp = np.asarray(model_keypoints, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] < 3 or not np.isfinite(kp).all():
        raise ValueError(f"model_keypoints must be finite with shape (P >= 3, 3), got {kp.shape}")
    if len(candidates) == 0:
        raise ValueError("candidates must hold at least one Candidate, got none")
    views = [c.view for c in candidates]
    if len(set(views)) != len(views):
        raise ValueError(f"candidates must come from distinct views, got views {views}")
    for c in candidates:
        if np.shape(c.keypoints_ref) != kp.shape:
            raise ValueError(
                f"candidate of view {c.view} has keypoints of shape {np.shape(c.keypoints_ref)}, "
                f"expected the model keypoints' {kp.shape}"
            )
    dst = np.stack([np.asarray(c.keypoints_ref, dtype=np.float64) for c in candidates])
    if len(candidates) == 1:
        c = candidates[0]
        T = np.asarray(c.T_ref_obj, dtype=np.float64)
        rms = _residual_rms(kp, dst, T[:3, :3], T[:3, 3])
        return FusedObject(T, (c.view,), (), {c.view: float(rms[0])}, float(c.score))

    view_weight = np.sqrt(np.array([c.support for c in candidates], dtype=np.float64))
    keep = list(range(len(candidates)))
    while len(keep) >= 3:
        # Leave one out: a view's residual against the fit of the OTHER views, so that an outlier
        # cannot hide by pulling the fit towards itself.
        loo = np.empty(len(keep))
        for j in range(len(keep)):
            others = keep[:j] + keep[j + 1 :]
            R, t = _robust_fit(kp, dst[others], view_weight[others], cfg)
            loo[j] = _residual_rms(kp, dst[keep[j] : keep[j] + 1], R, t)[0]
        worst = int(np.argmax(loo))
        if loo[worst] > max(cfg.outlier_factor * float(np.median(np.delete(loo, worst))), cfg.outlier_floor_m):
            del keep[worst]
            continue
        break
    R, t = _robust_fit(kp, dst[keep], view_weight[keep], cfg)
    all_rms = _residual_rms(kp, dst, R, t)
    used = tuple(candidates[i].view for i in keep)
    rejected = tuple(c.view for i, c in enumerate(candidates) if i not in keep)
    return FusedObject(
        T_ref_obj=make_transform(R, t),
        views_used=used,
        views_rejected=rejected,
        residual_rms_m={c.view: float(all_rms[i]) for i, c in enumerate(candidates)},
        score=float(np.mean([candidates[i].score for i in keep])),
    )


def fuse_object(
    model_keypoints: np.ndarray,
    candidates: Sequence[Candidate],
    radius_m: float,
    cfg: FusionConfig = FusionConfig(),
) -> FusedObject:
    """Match one class's candidates across views (:func:`match_candidates`), then refine.

    Args:
        model_keypoints: ``(P, 3)`` model keypoints in the object frame, metres.
        candidates: every view's candidate of this class (at least one).
        radius_m: the object's radius (half its diameter), metres; sets the matching gate.
        cfg: matching and refinement settings.

    Returns:
        The :class:`FusedObject`; candidates dropped by matching are in ``views_rejected`` too.
    """
    if len(candidates) == 0:
        raise ValueError("candidates must hold at least one Candidate, got none")
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be a finite number > 0 metres, got {radius_m!r}")
    centres = np.stack([np.asarray(c.T_ref_obj, dtype=np.float64)[:3, 3] for c in candidates])
    support = np.array([c.support for c in candidates], dtype=np.float64)
    matched = match_candidates(centres, support, cfg.gate_radius_factor * radius_m)
    fused = refine_object_pose(model_keypoints, [candidates[i] for i in matched], cfg)
    unmatched = tuple(c.view for i, c in enumerate(candidates) if i not in matched)
    return FusedObject(
        T_ref_obj=fused.T_ref_obj,
        views_used=fused.views_used,
        views_rejected=tuple(sorted(fused.views_rejected + unmatched)),
        residual_rms_m=fused.residual_rms_m,
        score=fused.score,
    )


# -- unknown camera poses: relative poses from the object candidates -----------------------------


@dataclass(frozen=True)
class CameraPoseConfig:
    """Settings of the relative camera pose estimation from object candidates (unknown cameras)."""

    inlier_gate_m: float = 0.05
    """A class supports a relative pose when its centre in the other view, moved into the
    reference frame with that pose, lies within this distance of its reference-view centre, metres."""
    huber_m: float = 0.01
    """Huber threshold of a keypoint residual in the joint fit, metres."""
    irls_iterations: int = 10
    """Reweighting rounds of each joint fit."""
    refine_rounds: int = 5
    """Most rounds of (fit to the inliers, gather the inliers again) after the best hypothesis."""
    min_inlier_objects: int = 2
    """A view whose relative pose is supported by fewer objects is dropped (one object pair
    always agrees with the hypothesis it made, so it confirms nothing)."""

    def __post_init__(self) -> None:
        for name in ("inlier_gate_m", "huber_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"CameraPoseConfig.{name} must be a finite number > 0, got {value!r}")
        for name in ("irls_iterations", "refine_rounds", "min_inlier_objects"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"CameraPoseConfig.{name} must be an int >= 1, got {value!r}")


@dataclass(frozen=True)
class Observation:
    """One view's single-view estimate of one object, in that view's OWN camera frame."""

    T_cam_obj: np.ndarray
    """``(4, 4)`` the single-view pose."""
    keypoints_cam: np.ndarray
    """``(P, 3)`` the view's clustered keypoints (model keypoint order), camera frame, metres."""
    support: float
    """Confidence weight > 0 (e.g. the number of points that voted)."""
    score: float = 1.0
    """Score in 0..1 reported with the estimate."""

    def __post_init__(self) -> None:
        validate_transform(self.T_cam_obj, "Observation.T_cam_obj")
        kp = np.asarray(self.keypoints_cam)
        if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] < 3 or not np.isfinite(kp).all():
            raise ValueError(f"Observation.keypoints_cam must be finite with shape (P >= 3, 3), got {kp.shape}")
        if not (math.isfinite(self.support) and self.support > 0):
            raise ValueError(f"Observation.support must be a finite number > 0, got {self.support!r}")


@dataclass(frozen=True)
class RelativePoseEstimate:
    """The pose of one view's camera in the reference camera frame, estimated from objects."""

    T_ref_cam: np.ndarray | None
    """``(4, 4)`` the refined estimate; None: the view is dropped (too few supporting objects)."""
    inliers: tuple[int, ...]
    """Classes the final fit used (when dropped: those that supported the best hypothesis)."""
    shared: tuple[int, ...]
    """Classes observed in both views."""
    T_ref_cam_hypothesis: np.ndarray | None
    """``(4, 4)`` the best single-pair hypothesis before the joint fit; None without a shared class."""
    hypothesis_class: int | None
    """The class whose candidate pair made that hypothesis."""
    residual_rms_m: float | None
    """RMS keypoint residual of the final fit over its inliers, metres; None when dropped."""
    reason: str = ""
    """Why the view was dropped ("" when it was not)."""


def _centre_distances(
    T_ref_cam: np.ndarray, ref: Mapping[int, Observation], cam: Mapping[int, Observation], classes: Sequence[int]
) -> np.ndarray:
    """``(n,)`` distances, metres, between each class's reference-view centre and its other-view
    centre moved into the reference frame with ``T_ref_cam``."""
    ref_c = np.stack([np.asarray(ref[c].T_cam_obj, dtype=np.float64)[:3, 3] for c in classes])
    cam_c = np.stack([np.asarray(cam[c].T_cam_obj, dtype=np.float64)[:3, 3] for c in classes])
    return np.linalg.norm(ref_c - (cam_c @ T_ref_cam[:3, :3].T + T_ref_cam[:3, 3]), axis=1)


def _joint_camera_fit(
    ref: Mapping[int, Observation], cam: Mapping[int, Observation], classes: Sequence[int], cfg: CameraPoseConfig
) -> tuple[np.ndarray, float]:
    """Robust least-squares ``T_ref_cam`` mapping every listed class's keypoints of the other view
    onto the reference view's; each object weighted by the root of its smaller support (the
    weaker of the two estimates limits how much the pair can be trusted). -> (T, RMS residual)."""
    src = np.concatenate([np.asarray(cam[c].keypoints_cam, dtype=np.float64) for c in classes])
    dst = np.concatenate([np.asarray(ref[c].keypoints_cam, dtype=np.float64) for c in classes])
    base = np.concatenate(
        [np.full(len(cam[c].keypoints_cam), math.sqrt(min(ref[c].support, cam[c].support))) for c in classes]
    )
    R, t = _irls_kabsch(src, dst, base, cfg.huber_m, cfg.irls_iterations)
    rms = float(np.sqrt(np.mean(np.sum((dst - (src @ R.T + t)) ** 2, axis=1))))
    return make_transform(R, t), rms


def _check_observations(objects: Mapping[int, Observation], name: str) -> None:
    for c, o in objects.items():
        if not isinstance(o, Observation):
            raise ValueError(f"{name}[{c}] must be an Observation, got {type(o).__name__}")


def estimate_relative_camera_pose(
    ref: Mapping[int, Observation], cam: Mapping[int, Observation], cfg: CameraPoseConfig = CameraPoseConfig()
) -> RelativePoseEstimate:
    """``T_ref_cam`` of one view from the objects it shares with the reference view.

    CosyPose's object-level scene consistency, for one instance per class (MV-YCB): every class
    seen in both views makes one hypothesis ``T_ref_obj @ inv(T_cam_obj)`` from its candidate
    pair; a hypothesis is scored by how many shared classes it brings within
    ``cfg.inlier_gate_m`` (centre distance), ties going to the smaller truncated squared
    distance summed over all shared classes (MSAC). The hypotheses are few (one per shared class),
    so all are tried: a deterministic, exhaustive RANSAC. The best one is then refined by a joint
    Huber-weighted least-squares fit over its inliers' keypoints (``fit_rigid_transform``), the
    inliers gathered again with the refined pose, and the fit repeated until they stop changing
    (at most ``cfg.refine_rounds`` fits). Fewer than ``cfg.min_inlier_objects`` supporting objects
    drop the view.

    Args:
        ref: class id -> the reference view's observation (its own camera = the reference frame).
        cam: class id -> the other view's observation, in that view's camera frame; the keypoints
            of a class must have the shape of the reference view's.
        cfg: gates and fit settings.

    Returns:
        The :class:`RelativePoseEstimate`.
    """
    _check_observations(ref, "ref")
    _check_observations(cam, "cam")
    shared = tuple(sorted(set(ref) & set(cam)))
    for c in shared:
        if np.shape(ref[c].keypoints_cam) != np.shape(cam[c].keypoints_cam):
            raise ValueError(
                f"class {c}: keypoints of shape {np.shape(cam[c].keypoints_cam)} in cam, "
                f"{np.shape(ref[c].keypoints_cam)} in ref; expected the same"
            )
    if not shared:
        return RelativePoseEstimate(None, (), (), None, None, None, "no class seen in both views")
    gate = cfg.inlier_gate_m
    best: tuple[tuple[int, float], int, np.ndarray, tuple[int, ...]] | None = None
    for c in shared:
        T = compose(ref[c].T_cam_obj, invert_transform(cam[c].T_cam_obj))
        d = _centre_distances(T, ref, cam, shared)
        key = (int((d <= gate).sum()), -float(np.minimum(d, gate) @ np.minimum(d, gate)))
        if best is None or key > best[0]:
            best = (key, c, T, tuple(k for k, dk in zip(shared, d) if dk <= gate))
    assert best is not None
    _, hyp_class, T_hyp, inliers = best

    def dropped(why: str, classes: tuple[int, ...]) -> RelativePoseEstimate:
        return RelativePoseEstimate(None, classes, shared, T_hyp, hyp_class, None, why)

    T_fit, rms, fitted_on = None, None, inliers
    for _ in range(cfg.refine_rounds):
        if len(inliers) < cfg.min_inlier_objects:
            break
        try:
            T_fit, rms = _joint_camera_fit(ref, cam, inliers, cfg)
        except ValueError as exc:  # degenerate keypoints: no pose can be fitted to them
            return dropped(f"joint fit failed: {exc}", inliers)
        fitted_on = inliers
        d = _centre_distances(T_fit, ref, cam, shared)
        regathered = tuple(k for k, dk in zip(shared, d) if dk <= gate)
        if regathered == inliers:
            break
        inliers = regathered
    if T_fit is None or len(inliers) < cfg.min_inlier_objects:
        n = len(inliers)
        return dropped(
            f"{n} supporting object{'s' if n != 1 else ''} of {len(shared)} shared, fewer than "
            f"{cfg.min_inlier_objects}",
            inliers,
        )
    return RelativePoseEstimate(T_fit, fitted_on, shared, T_hyp, hyp_class, rms)


def fuse_unknown_cameras(
    views: Sequence[Mapping[int, Observation]],
    model_keypoints: Mapping[int, np.ndarray],
    radius_m: Mapping[int, float],
    fusion_cfg: FusionConfig = FusionConfig(),
    camera_cfg: CameraPoseConfig = CameraPoseConfig(),
) -> tuple[dict[int, FusedObject], list[RelativePoseEstimate]]:
    """CosyPose with unknown camera poses: estimate every view's pose relative to the first view
    from the objects (:func:`estimate_relative_camera_pose`), then fuse each class's candidates
    as with known poses (:func:`fuse_object`), using the estimated poses. A dropped view
    contributes no candidate, so an object whose other views were all dropped keeps its
    reference-view pose, and an object seen only by dropped views is not found.

    Args:
        views: per view, class id -> :class:`Observation` in that view's camera frame; the first
            view is the reference.
        model_keypoints: class id -> ``(P, 3)`` model keypoints (object frame, metres) in the
            order of the observations' keypoints.
        radius_m: class id -> object radius, metres (the matching gate of :func:`fuse_object`).
        fusion_cfg: matching and refinement settings of the object fusion.
        camera_cfg: settings of the camera pose estimation.

    Returns:
        (class id -> :class:`FusedObject` in the reference frame, for every class some kept view
        observed; the :class:`RelativePoseEstimate` of every view, ``[0]`` the identity).
    """
    if len(views) == 0:
        raise ValueError("views must hold at least the reference view, got none")
    for i, objects in enumerate(views):
        _check_observations(objects, f"views[{i}]")
        missing = sorted(c for c in objects if c not in model_keypoints or c not in radius_m)
        if missing:
            raise ValueError(f"views[{i}] has classes {missing} without model_keypoints or radius_m")
    ref = views[0]
    everything = tuple(sorted(ref))
    cameras = [RelativePoseEstimate(np.eye(4), everything, everything, np.eye(4), None, 0.0)]
    cameras += [estimate_relative_camera_pose(ref, objects, camera_cfg) for objects in views[1:]]
    fused: dict[int, FusedObject] = {}
    for c in sorted(set().union(*views)):
        candidates = [
            Candidate(
                view=i,
                T_ref_obj=compose(est.T_ref_cam, objects[c].T_cam_obj),
                keypoints_ref=transform_points(est.T_ref_cam, np.asarray(objects[c].keypoints_cam, dtype=np.float64)),
                support=float(objects[c].support),
                score=float(objects[c].score),
            )
            for i, (objects, est) in enumerate(zip(views, cameras))
            if c in objects and est.T_ref_cam is not None
        ]
        if candidates:
            fused[c] = fuse_object(model_keypoints[c], candidates, float(radius_m[c]), fusion_cfg)
    return fused, cameras
