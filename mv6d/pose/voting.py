"""Point-wise predictions -> segmentation, voted keypoints and 6D poses, with a full trace.

The pipeline of PVN3D / MV6D on the fused point cloud of one scene, in the reference frame ``ref``
(the first view of the view list), one instance per class:

1. Segmentation: softmax of the logits; each point takes its most likely class (0 = background,
   class ``c`` = obj_id ``class_obj_ids[c - 1]``, the network's class list).
2. Centre voting: the centre votes ``point + centre_offset`` of every segmented class are
   clustered by Gaussian mean shift, all classes in one batched call; the densest mode is the
   object centre. The segmentation is then refined: a class keeps only its points whose centre
   vote lies within ``refine_radius_factor`` x the object radius of that centre.
3. Keypoint voting: for every object with at least ``min_points`` refined points, the 8 keypoint
   vote sets ``point + keypoint_offset_j`` and the centre votes of the refined points (9 sets per
   object, all objects in one batched call) are clustered; their modes are the keypoints. With an
   object keypoint network (``MV6DNet.object_net``, ``mv6d.model.object_keypoints``), the 9
   keypoints come from it instead (no clustering: it regresses one set per object from the
   object's refined points, recentred on the voted centre; every point carries it as its votes).
4. Fit: the least-squares rigid transform (Kabsch) from the model keypoints (object frame) to the
   clustered ones gives ``T_ref_obj``; with ``T_world_ref`` also ``T_world_obj = T_world_ref @
   T_ref_obj``.

An object that cannot be estimated (no points, too few refined points, degenerate keypoints, no
model) is reported missing with a reason; no pose is ever made up. Everything the workbench draws
is kept in a :class:`Trace`, so nothing needs recomputing there.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from mv6d.data.models import NUM_KEYPOINTS
from mv6d.data.objects import class_obj_ids as check_class_list
from mv6d.data.objects import keypoints_by_obj_id
from mv6d.geometry.se3 import compose, make_transform, validate_transform
from mv6d.pose.appearance import AppearanceModel
from mv6d.model.object_keypoints import ObjectKeypointNet, RunCancelled, check_stop, object_net_keypoints
from mv6d.pose.fit import fit_rigid_transform
from mv6d.pose.meanshift import mean_shift

__all__ = [
    "InferenceConfig", "ObjectTrace", "RunCancelled", "TIMING_KEYS", "Trace", "check_stop", "poses_from_predictions",
    "stage_clock",
]  # fmt: skip

TIMING_KEYS: tuple[str, ...] = (
    "network", "segmentation", "centre_voting", "keypoint_voting", "fit", "total",
)  # fmt: skip
"""Keys of :attr:`Trace.timings_ms`; ``"network"`` only where a network was run."""

NO_POINTS = "no points segmented"
NO_MODEL = "no object model given"


@dataclass(frozen=True)
class InferenceConfig:
    """Settings of the voting and fitting stages."""

    bandwidth_m: float = 0.04
    """Gaussian mean-shift kernel bandwidth, metres (0.04 after FFB6D's fix); also the inlier
    radius of a cluster."""
    refine_radius_factor: float = 0.8
    """Keep points whose centre vote is within this factor x object radius of the cluster centre."""
    min_points: int = 10
    """An object with fewer refined points than this is reported missing."""
    max_iter: int = 300
    """Most mean-shift iterations."""
    use_centre_in_fit: bool = True
    """Fit with the 8 keypoints and the centre (9 correspondences); False: the 8 keypoints only."""
    object_net_min_points: int = 2
    """With an object keypoint network, this replaces ``min_points``: it regresses keypoints from
    any number of points, and a rough pose from a few beats reporting the object missing. On 20
    MovingCam test scenes with 3 views, a minimum of 10 / 4 / 2 points found 210 / 217 / 218 of 219
    objects, ADD-S AUC 88.9 / 91.3 / 91.7, ADD(-S) AUC 74.3 / 75.4 / 75.6."""
    object_net_passes: int = 3
    """With an object keypoint network: passes over each object, each recentring the crop on the
    centre the previous pass predicted (the first is centred on the voted centre). On 20 MovingCam
    test scenes with 3 views, 1 / 2 / 3 passes gave ADD(-S) AUC 73.7 / 74.3 / 74.7 and a median
    translation error of 7.1 / 6.3 / 6.4 mm. 3 passes with 6 ``object_refine_steps`` were chosen
    on 60 fresh FixCam scenes in no table (docs/experiments.md, "Inference settings and how they
    were chosen")."""
    object_net_draws: int = 1
    """With an object keypoint network: crops drawn from each object's refined points per pass,
    their keypoints averaged. The first draw is evenly spaced in point order, the others are
    random subsets from a fixed seed (deterministic); more draws see more of a large object's
    points than one crop of ``num_points``."""
    object_refine_steps: int = 6
    """With an object refiner network (``MV6DNet.object_refiner``): refinement steps after the
    object network's passes, each in the frame of the pose fitted to the previous keypoints;
    0 turns the refiner off. On 20 fresh MovingCam test scenes (ids 1009..1199, in no table) with
    3 views, 0 / 1 / 2 / 3 / 4 / 6 steps gave ADD(-S) AUC 72.0 / 77.9 / 79.2 / 79.7 / 80.0 / 80.3
    and a median rotation error of 18.1 / 6.0 / 3.3 / 3.0 / 2.7 / 2.6 degrees. On 60 fresh FixCam
    scenes (ids 2009..2599, in no table; docs/experiments.md, "Inference settings and how they were
    chosen"), 6 steps with 3 ``object_net_passes`` gave +0.3 ADD(-S) AUC over 4 steps with 2
    passes for the shipped checkpoint and +1.0 for a two-hour one, for 17 ms more at 3 views."""
    colour_twins: bool = True
    """With an object refiner and the objects' colours (``ModelInfo.appearance``): try every
    near-symmetric twin of each refined pose (a can turned about its axis, a box turned half a
    turn; ``mv6d.pose.appearance``) and keep the one whose colours agree best with the observed
    points. On 60 fresh FixCam scenes with the real YCB textures (ids 2009..2599, in no table) it
    raised the shipped checkpoint's ADD(-S) AUC from 78.8 to 84.7, and to 85.5 with the colour
    cloud and the finalists below (docs/experiments.md, "Telling near-symmetric poses apart by
    colour")."""
    twin_margin: float = 0.1
    """A twin replaces the estimate only where its colour agreement (a mean correlation, -1..1)
    is higher by more than this. On those scenes 0.05 / 0.1 / 0.15 gave ADD(-S) AUC 84.4 / 84.7 /
    84.6 (with the near-symmetry tolerance 0.07), and 0 / 0.05 / 0.1 / 0.2 gave 80.9 / 81.8 /
    82.3 / 81.6 with 0.03 (an earlier variant)."""
    twin_refine_steps: int = 2
    """Refiner steps on every twin before it is scored (0 / 2 / 3 gave 79.9 / 82.3 / 81.9 there,
    tolerance 0.03, an earlier variant)."""
    twin_finalists: int = 5
    """The best twins of each object (by their first score) refined ``twin_finalist_steps``
    times more and scored again before one is chosen. On those scenes, with the colour cloud, 2 /
    3 / 5 finalists refined 4 steps more gave ADD(-S) AUC 85.3 / 85.3 / 85.5, against 84.9
    choosing on the first score."""
    twin_finalist_steps: int = 4
    """Refiner steps on each finalist before its second score (3 finalists: 4 / 6 steps gave
    85.3 / 85.4)."""
    colour_points_per_view: int = 20000
    """Points per view of the denser colour cloud the check reads (``LoaderConfig.
    colour_points_per_view``, set by the run chain): each of its points belongs to the object
    whose network point is nearest (within 1 cm). 0 reads the network's points alone, which
    gives a small object only a few dozen; 20,000 / 40,000 / 80,000 gave ADD(-S) AUC 85.8 (85.0
    with another draw) / 85.3 / 85.5 on those scenes, against 84.7 with 0."""

    def __post_init__(self) -> None:
        for name in ("bandwidth_m", "refine_radius_factor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and value > 0
            ):
                raise ValueError(f"InferenceConfig.{name} must be a finite number > 0, got {value!r}")
        counts = (
            "min_points", "max_iter", "object_net_min_points", "object_net_passes", "object_net_draws", "twin_finalists",
        )
        zero_ok = ("object_refine_steps", "twin_refine_steps", "twin_finalist_steps", "colour_points_per_view")
        for name, least in (*((n, 1) for n in counts), *((n, 0) for n in zero_ok)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise ValueError(f"InferenceConfig.{name} must be an int >= {least}, got {value!r}")
        for name in ("use_centre_in_fit", "colour_twins"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"InferenceConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if isinstance(self.twin_margin, bool) or not isinstance(self.twin_margin, (int, float)) or not (
            math.isfinite(self.twin_margin) and self.twin_margin >= 0
        ):
            raise ValueError(f"InferenceConfig.twin_margin must be a finite number >= 0, got {self.twin_margin!r}")


@dataclass
class ObjectTrace:
    """The estimate of one class (one instance per class per scene), with its intermediate steps.

    ``n`` is the number of points segmented as this class, ``n_refined`` the number kept by the
    centre-radius refinement; reference-frame quantities are in metres.
    """

    obj_id: int
    """BOP object id."""
    found: bool
    """True when a pose was fitted; then ``T_ref_obj`` (and ``keypoints``) are set."""
    reason: str
    """Why the object is missing ("" when found): ``"no points segmented"``, ``"too few inliers
    (3 < 10)"``, ``"degenerate keypoints: ..."`` or ``"no object model given"``."""
    point_mask: np.ndarray
    """``(N,)`` bool: points segmented as this class."""
    centre_votes: np.ndarray
    """``(n, 3)`` centre votes ``point + centre_offset`` of those points, in point order."""
    centre: np.ndarray | None
    """``(3,)`` mean-shift centre of ``centre_votes``; None without points or model."""
    refined_mask: np.ndarray
    """``(N,)`` bool: the segmented points whose centre vote lies within
    ``refine_radius_factor x radius`` of ``centre``."""
    keypoint_votes: np.ndarray
    """``(n_refined, 8, 3)`` keypoint votes ``point + keypoint_offset_j`` of the refined points."""
    keypoints: np.ndarray | None
    """``(9, 3)`` clustered 8 keypoints, then the clustered centre (centre votes of the refined
    points); None where not clustered (fewer than ``min_points`` refined points)."""
    keypoint_inliers: np.ndarray
    """``(9, n_refined)`` bool: votes within the bandwidth of each clustered keypoint (all False
    where not clustered)."""
    T_ref_obj: np.ndarray | None
    """``(4, 4)`` fitted pose in the reference frame; None when missing."""
    T_world_obj: np.ndarray | None
    """``(4, 4)`` ``T_world_ref @ T_ref_obj``; None when missing or without ``T_world_ref``."""


@dataclass
class Trace:
    """Everything one inference produced, for the metrics and the workbench (numpy, metres)."""

    points: np.ndarray
    """``(N, 3)`` input points in the reference frame."""
    view_index: np.ndarray
    """``(N,)`` int64 index of the view that saw each point (into the view list)."""
    class_probs: np.ndarray
    """``(N, C)`` float32 softmax of the segmentation logits, ``C`` = classes + 1."""
    labels: np.ndarray
    """``(N,)`` int64 argmax class of each point (0 = background)."""
    refined_labels: np.ndarray
    """``(N,)`` int64: ``labels`` where the point is in its class's ``refined_mask``, else 0."""
    objects: dict[int, ObjectTrace]
    """By obj_id, one entry for every class of the network (missing ones ``found=False``)."""
    T_world_ref: np.ndarray | None
    """``(4, 4)`` pose of the reference frame in the world, when given."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    """Wall-clock milliseconds per stage (``TIMING_KEYS``), synchronised on CUDA."""


# -- input checks -------------------------------------------------------------------------------


def _as_tensor(x: torch.Tensor | np.ndarray, name: str, shape: tuple[int | None, ...]) -> torch.Tensor:
    """``x`` as a floating torch tensor of ``shape`` (None = any size); ValueError otherwise."""
    if isinstance(x, np.ndarray):
        if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise ValueError(f"{name} must be a real numeric array, got dtype {x.dtype}")
        x = torch.from_numpy(np.ascontiguousarray(x))
    elif not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor or np.ndarray, got {type(x).__name__}")
    if x.ndim != len(shape) or any(s is not None and d != s for d, s in zip(x.shape, shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    x = x.detach()  # predictions may come from a graph; inference never backpropagates
    if not x.is_floating_point():
        x = x.to(torch.float64)
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} must be finite, got NaN or inf")
    return x


def _check_models(
    model_keypoints: Mapping[int, np.ndarray], object_radius_m: Mapping[int, float]
) -> tuple[dict[int, np.ndarray], dict[int, float]]:
    """Validated keypoints ``{obj_id: (9, 3)}`` and radii ``{obj_id: metres}`` with equal keys."""
    if not isinstance(model_keypoints, Mapping) or not isinstance(object_radius_m, Mapping):
        raise ValueError(
            "model_keypoints and object_radius_m must be mappings by obj_id, got "
            f"{type(model_keypoints).__name__} and {type(object_radius_m).__name__}"
        )
    keypoints = keypoints_by_obj_id(model_keypoints)
    radius_ids = {int(k) for k in object_radius_m}
    if radius_ids != set(keypoints):
        raise ValueError(
            "object_radius_m must have the obj_ids of model_keypoints "
            f"{sorted(keypoints)}, got {sorted(radius_ids)}"
        )
    radii: dict[int, float] = {}
    for obj_id, r in object_radius_m.items():
        if isinstance(r, bool) or not isinstance(r, (int, float, np.floating, np.integer)) or not (
            math.isfinite(r) and r > 0
        ):
            raise ValueError(f"object_radius_m[{obj_id}] must be a finite number > 0 metres, got {r!r}")
        radii[int(obj_id)] = float(r)
    return keypoints, radii


# -- helpers ------------------------------------------------------------------------------------


def stage_clock(device: torch.device) -> Callable[[], float]:
    """A clock in milliseconds that first waits for queued CUDA work, so stages time honestly."""

    def now() -> float:
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() * 1e3

    return now


def _pack(sets: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad vote sets ``(n_i, 3)`` into ``(G, max n_i, 3)`` with a ``(G, max n_i)`` validity mask.

    Set ``i`` fills the first ``n_i`` slots, so its votes keep their order and index.
    """
    ref = sets[0]
    width = max(1, max(s.shape[0] for s in sets))
    votes = torch.zeros((len(sets), width, 3), dtype=ref.dtype, device=ref.device)
    mask = torch.zeros((len(sets), width), dtype=torch.bool, device=ref.device)
    for i, s in enumerate(sets):
        votes[i, : s.shape[0]] = s
        mask[i, : s.shape[0]] = True
    return votes, mask


def _empty_object(obj_id: int, point_mask: np.ndarray, centre_votes: np.ndarray, reason: str) -> ObjectTrace:
    n = point_mask.shape[0]
    return ObjectTrace(
        obj_id=obj_id,
        found=False,
        reason=reason,
        point_mask=point_mask,
        centre_votes=centre_votes,
        centre=None,
        refined_mask=np.zeros(n, dtype=bool),
        keypoint_votes=np.zeros((0, NUM_KEYPOINTS, 3)),
        keypoints=None,
        keypoint_inliers=np.zeros((NUM_KEYPOINTS + 1, 0), dtype=bool),
        T_ref_obj=None,
        T_world_obj=None,
    )


# -- the pipeline -------------------------------------------------------------------------------


@torch.no_grad()
def poses_from_predictions(
    points: torch.Tensor | np.ndarray,
    seg_logits: torch.Tensor | np.ndarray,
    centre_offsets: torch.Tensor | np.ndarray,
    keypoint_offsets: torch.Tensor | np.ndarray,
    model_keypoints: Mapping[int, np.ndarray],
    cfg: InferenceConfig,
    object_radius_m: Mapping[int, float],
    T_world_ref: np.ndarray | None = None,
    view_index: torch.Tensor | np.ndarray | None = None,
    object_net: ObjectKeypointNet | None = None,
    point_features: torch.Tensor | None = None,
    object_refiner: ObjectKeypointNet | None = None,
    should_stop: Callable[[], bool] | None = None,
    class_obj_ids: Sequence[int] | None = None,
    appearance: Mapping[int, AppearanceModel] | None = None,
    colour_cloud: tuple[torch.Tensor | np.ndarray, torch.Tensor | np.ndarray] | None = None,
) -> Trace:
    """Segment, vote, cluster and fit the pose of every class from point-wise predictions.

    The mean shift runs on the device of ``points`` (torch input) or on the CPU (numpy input),
    in float64 if ``points`` is float64, else float32.

    Args:
        points: ``(N, 3)`` points in the reference frame, metres.
        seg_logits: ``(N, C)`` segmentation logits; class 0 is background, class ``c`` is obj_id
            ``class_obj_ids[c - 1]``.
        centre_offsets: ``(N, 3)`` predicted ``centre - point``, metres.
        keypoint_offsets: ``(N, 8, 3)`` predicted ``keypoint_j - point``, metres.
        model_keypoints: ``obj_id -> (9, 3)`` model keypoints in the object frame, metres, centre
            last (``keypoints_by_obj_id``). Classes without an entry are reported missing
            (``"no object model given"``).
        cfg: voting and fitting settings.
        object_radius_m: ``obj_id -> radius`` (half the model diameter), metres, > 0; the same
            obj_ids as ``model_keypoints``.
        T_world_ref: ``(4, 4)`` pose of the reference frame in the world; None skips the world
            poses.
        view_index: ``(N,)`` integer view of each point, kept in the trace; None means every point
            comes from view 0 (a single view).
        object_net: an object keypoint network whose votes replace ``keypoint_offsets`` and the
            centre votes in step 3 (in eval mode; run on the device of ``points``); None: the
            point-wise votes.
        point_features: ``(N, 6)`` RGB (0..1) and normal of every point, the object network's
            input; required with ``object_net``.
        object_refiner: with ``object_net``, a network that refines its keypoints
            ``cfg.object_refine_steps`` times (``mv6d.model.object_keypoints.refine_keypoints``);
            None: no refinement.
        should_stop: called between the stages (and refiner steps); True abandons the run with
            :class:`RunCancelled` (e.g. a newer request or a time budget). None: never; it
            changes no result.
        class_obj_ids: the network's classes, ``C - 1`` ascending obj_ids
            (``ModelConfig.class_obj_ids``); None: class ``c`` is obj_id ``c`` (the MV-YCB list
            1..11 for ``C = 12``).
        appearance: ``obj_id -> AppearanceModel`` (``ModelInfo.appearance``): with an
            ``object_refiner`` and ``cfg.colour_twins``, the objects whose near-symmetric twins
            are told apart by colour; None or empty: none.
        colour_cloud: ``(M, 3)`` points (frame of ``points``) and ``(M, 3)`` RGB 0..1 of a
            denser cloud of the same views (``MultiViewSample.colour_points`` / ``colour_rgb``)
            that the colour check reads; None: it reads ``points`` and their colours.

    Returns:
        The :class:`Trace`; its ``timings_ms`` has every key of ``TIMING_KEYS`` but ``"network"``.
    """
    if not isinstance(cfg, InferenceConfig):
        raise ValueError(f"cfg must be an InferenceConfig, got {type(cfg).__name__}")
    pts = _as_tensor(points, "points", (None, 3))
    n = pts.shape[0]
    logits = _as_tensor(seg_logits, "seg_logits", (n, None))
    num_classes = logits.shape[1]
    classes = tuple(range(1, num_classes)) if class_obj_ids is None else check_class_list(class_obj_ids)
    if len(classes) != num_classes - 1:
        raise ValueError(f"seg_logits has {num_classes} classes, so class_obj_ids must list {num_classes - 1}, got {classes}")
    c_off = _as_tensor(centre_offsets, "centre_offsets", (n, 3))
    k_off = _as_tensor(keypoint_offsets, "keypoint_offsets", (n, NUM_KEYPOINTS, 3))
    device = pts.device
    for name, t in (("seg_logits", logits), ("centre_offsets", c_off), ("keypoint_offsets", k_off)):
        if t.device != device:
            raise ValueError(f"{name} is on {t.device} but points are on {device}")
    keypoints_obj, radii = _check_models(model_keypoints, object_radius_m)
    if object_net is not None:
        if not isinstance(object_net, ObjectKeypointNet):
            raise ValueError(f"object_net must be an ObjectKeypointNet or None, got {type(object_net).__name__}")
        feats = _as_tensor(point_features, "point_features", (n, 6)) if point_features is not None else None
        if feats is None:
            raise ValueError("point_features (N, 6) are required with object_net")
    if object_refiner is not None and (object_net is None or not isinstance(object_refiner, ObjectKeypointNet)):
        raise ValueError(
            f"object_refiner must be an ObjectKeypointNet beside an object_net, got {type(object_refiner).__name__}"
            + ("" if object_net is not None else " without an object_net")
        )
    cloud = None
    if colour_cloud is not None:
        cloud = tuple(np.asarray(a.cpu() if isinstance(a, torch.Tensor) else a, dtype=np.float64) for a in colour_cloud)
        if len(cloud) != 2 or any(a.ndim != 2 or a.shape[1] != 3 for a in cloud) or len(cloud[0]) != len(cloud[1]):
            raise ValueError(f"colour_cloud must be (M, 3) points and (M, 3) colours, got {[a.shape for a in cloud]}")
    T_wr = None if T_world_ref is None else validate_transform(T_world_ref, "T_world_ref")
    if T_wr is not None and T_wr.shape != (4, 4):
        raise ValueError(f"T_world_ref must have shape (4, 4), got {T_wr.shape}")
    if view_index is None:
        views = np.zeros(n, dtype=np.int64)
    else:
        views = np.asarray(view_index.cpu() if isinstance(view_index, torch.Tensor) else view_index)
        if views.shape != (n,) or not np.issubdtype(views.dtype, np.integer):
            raise ValueError(f"view_index must be an integer array of shape ({n},), got {views.dtype} {views.shape}")
        views = views.astype(np.int64)

    now = stage_clock(device)
    timings: dict[str, float] = {}
    start = now()

    # 1. Segmentation.
    probs = torch.softmax(logits.to(torch.float32), dim=-1)
    labels = probs.argmax(dim=-1)
    labels_np = labels.cpu().numpy().astype(np.int64)
    t_seg = now()
    timings["segmentation"] = t_seg - start

    # 2. Centre voting, every segmented class with a model in one mean-shift call.
    dtype = torch.float64 if pts.dtype == torch.float64 else torch.float32
    pts_v = pts.to(dtype)
    centre_votes = pts_v + c_off.to(dtype)
    objects: dict[int, ObjectTrace] = {}
    voted: list[int] = []  # obj_ids clustered, in class order
    masks: dict[int, np.ndarray] = {}
    indices: dict[int, torch.Tensor] = {}
    for c, obj_id in enumerate(classes, start=1):
        mask = masks[obj_id] = labels_np == c
        idx = indices[obj_id] = torch.from_numpy(np.flatnonzero(mask)).to(device)
        if not mask.any() or obj_id not in keypoints_obj:
            votes_np = centre_votes[idx].cpu().numpy().astype(np.float64)
            objects[obj_id] = _empty_object(obj_id, mask, votes_np, NO_MODEL if mask.any() else NO_POINTS)
        else:
            voted.append(obj_id)
    refined_idx: dict[int, torch.Tensor] = {}
    centres: dict[int, np.ndarray] = {}
    if voted:
        sets = [centre_votes[indices[o]] for o in voted]
        votes, vmask = _pack(sets)
        result = mean_shift(votes, vmask, bandwidth=cfg.bandwidth_m, max_iter=cfg.max_iter)
        for i, obj_id in enumerate(voted):
            centre = result.modes[i]
            dist = (sets[i] - centre).norm(dim=-1)
            refined_idx[obj_id] = indices[obj_id][dist <= cfg.refine_radius_factor * radii[obj_id]]
            centres[obj_id] = centre.cpu().numpy().astype(np.float64)
    t_centre = now()
    timings["centre_voting"] = t_centre - t_seg
    check_stop(should_stop)

    # 3. Keypoint voting: 8 keypoint sets + the refined centre votes per object, one call.
    min_points = cfg.min_points if object_net is None else cfg.object_net_min_points
    clustered = [o for o in voted if refined_idx[o].numel() >= min_points]
    kp_modes: dict[int, np.ndarray] = {}
    kp_inliers: dict[int, np.ndarray] = {}
    if object_net is None:
        kp_votes = pts_v[:, None, :] + k_off.to(dtype)  # (N, 8, 3)
        refined_kp_votes = {o: kp_votes[refined_idx[o]] for o in voted}
        if clustered:
            sets = []
            for obj_id in clustered:
                sets.extend(refined_kp_votes[obj_id][:, j] for j in range(NUM_KEYPOINTS))
                sets.append(centre_votes[refined_idx[obj_id]])
            votes, vmask = _pack(sets)
            result = mean_shift(votes, vmask, bandwidth=cfg.bandwidth_m, max_iter=cfg.max_iter)
            modes = result.modes.cpu().numpy().astype(np.float64).reshape(len(clustered), NUM_KEYPOINTS + 1, 3)
            inliers = result.inliers.cpu().numpy().reshape(len(clustered), NUM_KEYPOINTS + 1, -1)
            for i, obj_id in enumerate(clustered):
                kp_modes[obj_id] = modes[i]
                kp_inliers[obj_id] = inliers[i, :, : refined_idx[obj_id].numel()]
    else:
        # One set of keypoints per object: nothing to cluster. Every refined point carries it
        # as its votes (all inliers), so the trace keeps the point-wise layout.
        regressed = object_net_keypoints(
            object_net, pts_v, feats.to(dtype), refined_idx, centres, clustered, cfg.object_net_passes,
            cfg.object_net_draws, object_refiner, keypoints_obj, cfg.object_refine_steps, should_stop,
            appearance=appearance if cfg.colour_twins else None, twin_margin=cfg.twin_margin,
            twin_refine_steps=cfg.twin_refine_steps, twin_finalists=cfg.twin_finalists,
            twin_finalist_steps=cfg.twin_finalist_steps, colour_cloud=cloud,
            classes=classes,
        )
        refined_kp_votes = {}
        for obj_id in voted:
            n_ref = refined_idx[obj_id].numel()
            if obj_id in regressed:
                refined_kp_votes[obj_id] = regressed[obj_id][:NUM_KEYPOINTS].expand(n_ref, -1, -1)
                kp_modes[obj_id] = regressed[obj_id].cpu().numpy().astype(np.float64)
                kp_inliers[obj_id] = np.ones((NUM_KEYPOINTS + 1, n_ref), dtype=bool)
            else:
                refined_kp_votes[obj_id] = pts_v.new_zeros((n_ref, NUM_KEYPOINTS, 3))
    t_kp = now()
    timings["keypoint_voting"] = t_kp - t_centre
    check_stop(should_stop)

    # 4. Fit and assemble the per-object traces.
    used = slice(None) if cfg.use_centre_in_fit else slice(0, NUM_KEYPOINTS)
    for obj_id in voted:
        r = refined_idx[obj_id]
        n_ref = r.numel()
        refined_mask = np.zeros(n, dtype=bool)
        refined_mask[r.cpu().numpy()] = True
        reason, T_ref_obj, T_world_obj = "", None, None
        if obj_id not in kp_modes:
            reason = f"too few inliers ({n_ref} < {min_points})"
        else:
            try:
                R, t = fit_rigid_transform(keypoints_obj[obj_id][used], kp_modes[obj_id][used])
            except ValueError as exc:
                reason = f"degenerate keypoints: {exc}"
            else:
                T_ref_obj = make_transform(R, t)
                T_world_obj = None if T_wr is None else compose(T_wr, T_ref_obj)
        objects[obj_id] = ObjectTrace(
            obj_id=obj_id,
            found=T_ref_obj is not None,
            reason=reason,
            point_mask=masks[obj_id],
            centre_votes=centre_votes[indices[obj_id]].cpu().numpy().astype(np.float64),
            centre=centres[obj_id],
            refined_mask=refined_mask,
            keypoint_votes=refined_kp_votes[obj_id].cpu().numpy().astype(np.float64),
            keypoints=kp_modes.get(obj_id),
            keypoint_inliers=kp_inliers.get(obj_id, np.zeros((NUM_KEYPOINTS + 1, n_ref), dtype=bool)),
            T_ref_obj=T_ref_obj,
            T_world_obj=T_world_obj,
        )
    refined_labels = np.zeros(n, dtype=np.int64)
    for c, obj_id in enumerate(classes, start=1):
        refined_labels[objects[obj_id].refined_mask] = c
    trace = Trace(
        points=pts.cpu().numpy().copy(),  # never a view of the caller's array
        view_index=views,
        class_probs=probs.cpu().numpy(),
        labels=labels_np,
        refined_labels=refined_labels,
        objects={o: objects[o] for o in classes},
        T_world_ref=T_wr,
        timings_ms=timings,
    )
    end = now()
    timings["fit"] = end - t_kp
    timings["total"] = end - start
    return trace
