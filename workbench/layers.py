"""Pure functions that turn a scene and a :class:`~mv6d.pipeline.SceneRun` into drawables.

Nothing here knows viser: colours are ``uint8`` RGB, points are metres, poses are ``(4, 4)``
``T_a_b`` (``mv6d/conventions.md``). The app places everything in the scene's world frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from mv6d.data.dataset import MultiViewSample
from mv6d.data.format import SceneRecord
from mv6d.data.models import NUM_KEYPOINTS
from mv6d.data.objects import NUM_CLASSES
from mv6d.geometry.camera import backproject_depth
from mv6d.geometry.se3 import matrix_to_quat_wxyz, transform_points
from mv6d.metrics import summarize
from mv6d.pipeline import SceneRun
from mv6d.pose.voting import Trace

__all__ = [
    "COLOUR_MODES",
    "CLASS_COLOURS",
    "class_colours",
    "object_colour",
    "KEYPOINT_COLOURS",
    "pose_to_viser",
    "point_colours",
    "vote_errors",
    "vote_segments",
    "cluster_points",
    "raw_view_cloud",
    "decimate_mesh",
    "wire_faces",
    "metrics_markdown",
]

COLOUR_MODES: tuple[str, ...] = ("RGB", "predicted class", "GT class", "correct / incorrect", "vote error")
"""Colour modes of the fused cloud."""

CLASS_COLOURS: np.ndarray = np.array(
    [
        [150, 150, 150],  # background
        [230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
        [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128],
    ],
    dtype=np.uint8,
)  # fmt: skip
"""``(12, 3)`` colours of the segmentation labels 0 (background) .. 11 (``class_colours``)."""

KEYPOINT_COLOURS: np.ndarray = np.array(
    [
        [228, 26, 28], [55, 126, 184], [77, 175, 74], [152, 78, 163], [255, 127, 0],
        [255, 255, 51], [166, 86, 40], [247, 129, 191], [20, 20, 20],
    ],
    dtype=np.uint8,
)  # fmt: skip
"""``(9, 3)`` colour of keypoints 0..7 and of the centre (last, near black)."""

VOTE_ERROR_MAX_M = 0.05
"""Vote errors at or above this (metres) get the top colour of the ramp."""

_NO_TARGET = np.array([255, 0, 255], dtype=np.uint8)  # points with no true target (wrong class)

assert CLASS_COLOURS.shape == (NUM_CLASSES, 3) and KEYPOINT_COLOURS.shape == (NUM_KEYPOINTS + 1, 3)


def class_colours(num_classes: int) -> np.ndarray:
    """``(num_classes, 3)`` uint8 colour of each label: ``CLASS_COLOURS``, then (for object sets
    of more than 11 objects) hues spread by the golden angle, so neighbouring labels differ."""
    if isinstance(num_classes, bool) or not isinstance(num_classes, (int, np.integer)) or num_classes < 1:
        raise ValueError(f"num_classes must be an int >= 1, got {num_classes!r}")
    extra = max(0, int(num_classes) - len(CLASS_COLOURS))
    hue = (np.arange(extra) * 0.381966 + 0.13) % 1.0
    hsv = np.stack([hue * 179, np.full(extra, 200), np.full(extra, 230)], axis=1).astype(np.uint8)[None]
    more = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0] if extra else np.zeros((0, 3), np.uint8)
    return np.concatenate([CLASS_COLOURS, more])[:num_classes]


def object_colour(trace_classes: Sequence[int], obj_id: int) -> tuple[int, int, int]:
    """The colour of an object's class in a list of classes (``ModelConfig.classes``)."""
    label = list(trace_classes).index(obj_id) + 1
    return tuple(int(c) for c in class_colours(len(trace_classes) + 1)[label])


def pose_to_viser(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz (4,), position (3,) metres)`` of a ``(4, 4)`` pose ``T_parent_child``."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T must have shape (4, 4), got {T.shape}")
    return matrix_to_quat_wxyz(T[:3, :3]), T[:3, 3].copy()


def _ramp(x: np.ndarray) -> np.ndarray:
    """``(N,)`` values in 0..1 -> ``(N, 3)`` uint8 colours from dark blue through green to yellow-red."""
    stops = np.array([[40, 40, 160], [30, 170, 200], [90, 200, 80], [250, 220, 40], [230, 40, 30]], dtype=np.float64)
    pos = np.clip(x, 0.0, 1.0) * (len(stops) - 1)
    lo = np.minimum(np.floor(pos).astype(int), len(stops) - 2)
    frac = (pos - lo)[:, None]
    return np.round(stops[lo] * (1 - frac) + stops[lo + 1] * frac).astype(np.uint8)


def vote_errors(trace: Trace, sample: MultiViewSample) -> np.ndarray:
    """Per-point vote error of the trace against the sample's targets, metres.

    A point segmented as its TRUE class gets the mean distance of its votes to the true
    keypoints (``point + target offset``): the 8 keypoint votes and the centre vote where the
    point survived the centre refinement, the centre vote alone otherwise. Points segmented as
    background, or as another class than their own, have no target: NaN.

    Returns:
        ``(N,)`` float64.
    """
    n = trace.points.shape[0]
    if sample.points.shape[0] != n:
        raise ValueError(f"sample has {sample.points.shape[0]} points but the trace has {n}")
    points = trace.points.astype(np.float64)
    true_centre = points + sample.centre_offsets.double().numpy()
    true_kp = points[:, None, :] + sample.keypoint_offsets.double().numpy()  # (N, 8, 3)
    labels_gt = sample.labels.numpy()
    errors = np.full(n, np.nan)
    for c, obj_id in enumerate(trace.objects, start=1):  # the trace lists the classes in order
        obj = trace.objects[obj_id]
        seg = np.flatnonzero(obj.point_mask)
        if seg.size == 0:
            continue
        ok = labels_gt[seg] == c
        centre_err = np.linalg.norm(obj.centre_votes - true_centre[seg], axis=-1)
        errors[seg[ok]] = centre_err[ok]
        refined = np.flatnonzero(obj.refined_mask)
        if refined.size:
            kp_err = np.linalg.norm(obj.keypoint_votes - true_kp[refined], axis=-1)  # (n_ref, 8)
            # centre_votes follow the order of the segmented points; refined is a subset of them.
            centre_ref = np.linalg.norm(obj.centre_votes[np.searchsorted(seg, refined)] - true_centre[refined], axis=-1)
            mean_err = (kp_err.sum(axis=1) + centre_ref) / (NUM_KEYPOINTS + 1)
            ok_ref = labels_gt[refined] == c
            errors[refined[ok_ref]] = mean_err[ok_ref]
    return errors


def point_colours(result: SceneRun, mode: str) -> np.ndarray:
    """``(N, 3)`` uint8 colours of the fused cloud in one of :data:`COLOUR_MODES`."""
    trace, sample = result.trace, result.sample
    if mode == "RGB":
        return np.clip(np.round(sample.rgb_points.numpy() * 255.0), 0, 255).astype(np.uint8)
    colours = class_colours(len(trace.objects) + 1)
    if mode == "predicted class":
        return colours[trace.labels]
    if mode == "GT class":
        return colours[sample.labels.numpy()]
    if mode == "correct / incorrect":
        correct = trace.labels == sample.labels.numpy()
        return np.where(correct[:, None], np.array([40, 190, 70], np.uint8), np.array([220, 30, 30], np.uint8))
    if mode == "vote error":
        err = vote_errors(trace, sample)
        out = np.empty((err.size, 3), dtype=np.uint8)
        finite = np.isfinite(err)
        out[finite] = _ramp(err[finite] / VOTE_ERROR_MAX_M)
        out[~finite] = _NO_TARGET
        background = trace.labels == 0
        out[background] = CLASS_COLOURS[0]
        return out
    raise ValueError(f"mode must be one of {COLOUR_MODES}, got {mode!r}")


def vote_segments(
    trace: Trace, obj_ids: Sequence[int], max_points: int = 40, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Line segments from points to their votes, for the refined points of the given objects.

    Each object contributes at most ``max_points`` points (a fixed random subset), each with 9
    segments: the 8 keypoint votes and the centre vote, coloured by :data:`KEYPOINT_COLOURS`.

    Returns:
        ``segments (M, 2, 3)`` float32 start/end in the reference frame, metres, and ``colours
        (M, 2, 3)`` uint8; ``M = 0`` when no object has refined points.
    """
    if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1:
        raise ValueError(f"max_points must be an int >= 1, got {max_points!r}")
    segments, colours = [], []
    for obj_id in obj_ids:
        if obj_id not in trace.objects:
            raise ValueError(f"obj_ids holds {obj_id}, which is not a class of the trace")
        obj = trace.objects[obj_id]
        refined = np.flatnonzero(obj.refined_mask)
        if refined.size == 0:
            continue
        seg = np.flatnonzero(obj.point_mask)
        rng = np.random.default_rng([seed, int(obj_id)])
        pick = np.sort(rng.choice(refined.size, size=min(max_points, refined.size), replace=False))
        pts = trace.points[refined[pick]].astype(np.float64)  # (P, 3)
        centre = obj.centre_votes[np.searchsorted(seg, refined[pick])]  # (P, 3)
        ends = np.concatenate([obj.keypoint_votes[pick], centre[:, None, :]], axis=1)  # (P, 9, 3)
        starts = np.broadcast_to(pts[:, None, :], ends.shape)
        segments.append(np.stack([starts, ends], axis=2).reshape(-1, 2, 3))
        colours.append(np.broadcast_to(KEYPOINT_COLOURS[None, :, None, :], (len(pick), NUM_KEYPOINTS + 1, 2, 3)).reshape(-1, 2, 3))
    if not segments:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segments).astype(np.float32), np.concatenate(colours).astype(np.uint8)


def cluster_points(
    trace: Trace, sample: MultiViewSample, model_keypoints: dict[int, np.ndarray], obj_ids: Sequence[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Clustered (mean-shift) keypoints of the given objects and their true keypoints.

    Returns:
        ``pred (P, 3)`` and ``pred_colours (P, 3)`` for every clustered keypoint (9 per object
        with clustered keypoints; the mean-shift centre alone where only that exists), and
        ``gt (G, 3)`` with ``gt_colours (G, 3)``: the model keypoints posed by the ground truth,
        for the given objects present in the sample. Reference frame, metres; colours uint8.
    """
    pred, pred_c, gt, gt_c = [], [], [], []
    gt_poses = sample.ground_truth_poses(visible_only=False)
    for obj_id in obj_ids:
        obj = trace.objects[obj_id]
        if obj.keypoints is not None:
            pred.append(obj.keypoints)
            pred_c.append(KEYPOINT_COLOURS)
        elif obj.centre is not None:
            pred.append(obj.centre[None])
            pred_c.append(KEYPOINT_COLOURS[-1:])
        if obj_id in gt_poses and obj_id in model_keypoints:
            gt.append(transform_points(gt_poses[obj_id], np.asarray(model_keypoints[obj_id], np.float64)))
            gt_c.append(KEYPOINT_COLOURS)

    def cat(xs: list[np.ndarray], dtype: type) -> np.ndarray:
        return np.concatenate(xs).astype(dtype) if xs else np.zeros((0, 3), dtype)

    return cat(pred, np.float32), cat(pred_c, np.uint8), cat(gt, np.float32), cat(gt_c, np.uint8)


def raw_view_cloud(scene: SceneRecord, view: int, max_points: int = 15000) -> tuple[np.ndarray, np.ndarray]:
    """One view's depth back-projected with its TRUE pose, evenly subsampled.

    Returns:
        ``points (M, 3)`` float32 in the world frame, metres, and ``colours (M, 3)`` uint8 (the
        view's RGB), ``M <= max_points``.
    """
    if not 0 <= view < scene.num_views:
        raise ValueError(f"view must be in 0..{scene.num_views - 1}, got {view}")
    points_cam, uv = backproject_depth(scene.depth_m[view], scene.intrinsics)
    step = max(1, math.ceil(len(points_cam) / max_points))
    points_cam, uv = points_cam[::step], uv[::step]
    points_world = transform_points(scene.T_world_cam[view], points_cam.astype(np.float64))
    colours = scene.rgb[view][uv[:, 1], uv[:, 0]]
    return points_world.astype(np.float32), colours.astype(np.uint8)


def decimate_mesh(vertices: np.ndarray, faces: np.ndarray, cell_m: float = 0.006) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a mesh for display by vertex clustering on a grid of ``cell_m`` metres.

    Vertices in one grid cell merge into their mean; faces that collapse (two corners in one
    cell) or repeat are dropped.

    Args:
        vertices: ``(V, 3)`` metres.
        faces: ``(F, 3)`` vertex indices.
        cell_m: grid cell size, metres (> 0).

    Returns:
        ``(V', 3)`` float32 vertices and ``(F', 3)`` uint32 faces.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {faces.dtype} {faces.shape}")
    if not (cell_m > 0 and math.isfinite(cell_m)):
        raise ValueError(f"cell_m must be a finite number > 0, got {cell_m!r}")
    cells = np.floor((vertices - vertices.min(axis=0)) / cell_m).astype(np.int64)
    _, cluster, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    merged = np.zeros((counts.size, 3))
    np.add.at(merged, cluster, vertices)
    merged /= counts[:, None]
    new_faces = cluster[faces]
    keep = (new_faces[:, 0] != new_faces[:, 1]) & (new_faces[:, 1] != new_faces[:, 2]) & (new_faces[:, 0] != new_faces[:, 2])
    new_faces = new_faces[keep]
    # Drop duplicates regardless of winding start: sort a copy for the key, keep the original order.
    _, first = np.unique(np.sort(new_faces, axis=1), axis=0, return_index=True)
    return merged.astype(np.float32), new_faces[np.sort(first)].astype(np.uint32)


def wire_faces(faces: np.ndarray) -> np.ndarray:
    """Faces of a mesh whose edges are all the mesh's edges, about 60 % of them: what a wireframe
    needs to show every edge.

    A wireframe draws the three edges of each face, so an edge between two faces is drawn twice;
    software WebGL spends most of a frame on those lines. Faces are kept greedily, in order: first
    those whose three edges are all new, then two, then one.

    Args:
        faces: ``(F, 3)`` vertex indices.

    Returns:
        ``(F', 3)`` rows of ``faces`` in their order, ``F' <= F``, with the same set of edges.
    """
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {faces.dtype} {faces.shape}")
    edges = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)  # (F, 3, 2)
    edges = np.sort(edges, axis=2)
    _, edge_id = np.unique(edges.reshape(-1, 2), axis=0, return_inverse=True)
    edge_id = edge_id.reshape(-1, 3).tolist()
    covered: set[int] = set()
    keep = np.zeros(len(faces), dtype=bool)
    for need in (3, 2, 1):
        for f, ids in enumerate(edge_id):
            if not keep[f] and sum(e not in covered for e in ids) >= need:
                keep[f] = True
                covered.update(ids)
    return faces[keep]


def _mm(x: float) -> str:
    return "miss" if not math.isfinite(x) else f"{x * 1000:.1f}"


def metrics_markdown(result: SceneRun, threshold_m: float = 0.02, names: Mapping[int, str] | None = None) -> str:
    """The metrics panel: per-object ADD, ADD-S, ADD(-S) in mm, pass/fail, summary, timings.

    ``names`` (obj_id -> name) names the objects a live frame (no ground truth) found."""
    lines = [
        f"**Scene {result.scene.scene_id}**, views {list(result.view_list)} "
        f"(reference: view {result.view_list[0]})",
    ]
    noise = result.settings.noise
    if noise.active:
        where = "all chosen views" if noise.views is None else f"views {list(noise.views)}"
        lines.append(
            f"Perturbation: {noise.sigma_t_m * 1000:g} mm, {math.degrees(noise.sigma_rot_rad):g} deg, "
            f"seed {noise.seed}, {where}"
        )
    else:
        lines.append("Perturbation: none")
    lines += ["", "| object | ADD mm | ADD-S mm | ADD(-S) mm | < 2 cm |", "|:--|--:|--:|--:|:-:|"]
    for r in result.results:
        e = r.errors
        passed = "pass" if e.add_or_adds_m < threshold_m else "fail"
        lines.append(f"| {r.name} | {_mm(e.add_m)} | {_mm(e.adds_m)} | {_mm(e.add_or_adds_m)} | {passed} |")
    if result.results:
        report = summarize(result.results, threshold_m=threshold_m)
        found = sum(math.isfinite(r.errors.add_m) for r in result.results)
        row = report.all
        lines += [
            "",
            f"**Summary** ({found}/{len(result.results)} found): ADD-S AUC {row.adds_auc:.1f}, "
            f"ADD(-S) AUC {row.add_or_adds_auc:.1f}, ADD-S < 2 cm {row.adds_below_pct:.1f} %, "
            f"ADD(-S) < 2 cm {row.add_or_adds_below_pct:.1f} %",
        ]
    elif len(result.scene.obj_ids) == 0:  # a live frame: nothing to score, say what was found
        found = sorted(o for o, t in result.trace.objects.items() if t.found)
        named = [f"{names[o]} ({o})" if names and o in names else f"obj_id {o}" for o in found]
        lines += ["", f"**Live frame** (no ground truth): {len(found)} objects found"
                  + (": " + ", ".join(named) if found else "")]  # fmt: skip
    else:
        lines += ["", "No ground-truth object is visible in these views."]
    t = result.timings_ms
    stages = ", ".join(f"{k} {v:.0f}" for k, v in t.items() if k != "total")
    lines += ["", f"Timings (ms): {stages}; **total {t.get('total', float('nan')):.0f}**"]
    return "\n".join(lines)
