"""CosyPose-style multi-view fusion of single-view object candidates, with known camera poses.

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

All coordinates are in the reference frame (the first view of the view list), metres.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mv6d.geometry.se3 import make_transform, validate_transform
from mv6d.pose.fit import fit_rigid_transform

__all__ = ["Candidate", "FusedObject", "FusionConfig", "match_candidates", "refine_object_pose", "fuse_object"]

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


def _robust_fit(
    model_kp: np.ndarray, dst: np.ndarray, view_weight: np.ndarray, cfg: FusionConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Huber-IRLS weighted Kabsch of ``model_kp (P, 3)`` onto ``dst (m, P, 3)`` -> ``(R, t)``."""
    m, p = dst.shape[:2]
    src = np.broadcast_to(model_kp, (m, p, 3)).reshape(-1, 3)
    flat = dst.reshape(-1, 3)
    base = np.repeat(view_weight, p)
    weights = base.copy()
    R, t = fit_rigid_transform(src, flat, weights)
    for _ in range(cfg.irls_iterations - 1):
        residual = np.linalg.norm(flat - (src @ R.T + t), axis=1)
        weights = base * np.minimum(1.0, cfg.huber_m / np.maximum(residual, 1e-12))
        R, t = fit_rigid_transform(src, flat, weights)
    return R, t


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
