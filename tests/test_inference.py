"""Inference pipeline on synthetic predictions: oracle, noisy, degenerate and missing objects.

Independent references: the ground-truth poses the synthetic scenes were built from (ADD computed
here in plain numpy), brute-force numpy versions of the refinement rule, the single-set numpy
twin ``mean_shift_naive`` for the batched (padded) mean shift, and ``mv6d.metrics.pose_errors``
for the scoring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pytest
import torch

from mv6d.data.dataset import LoaderConfig, build_sample, collate_multiview
from mv6d.data.seeds import sample_seed_sequence
from mv6d.data.objects import CLASS_OBJ_IDS, NUM_CLASSES, label_of_obj_id
from mv6d.geometry.se3 import make_transform, rotvec_to_matrix
from mv6d.inference import run_inference
from mv6d.pose.voting import TIMING_KEYS, InferenceConfig, Trace, poses_from_predictions
from mv6d.pose.meanshift import mean_shift_naive
from test_dataset import KEYPOINTS, SHAPES, Box, Sphere, make_record

CFG = InferenceConfig()

# -- synthetic objects and predictions ----------------------------------------------------------


@dataclass(frozen=True)
class Ellipsoid:
    """An ellipsoid centred at its frame's origin, semi-axes ``axes_m`` (largest first)."""

    obj_id: int
    axes_m: tuple[float, float, float]

    def surface(self, rng: np.random.Generator, n: int) -> np.ndarray:
        d = rng.normal(size=(n, 3))
        return d / np.linalg.norm(d, axis=1, keepdims=True) * self.axes_m

    @property
    def radius_m(self) -> float:
        return self.axes_m[0]  # half the diameter


OBJECTS = (Ellipsoid(2, (0.06, 0.04, 0.03)), Ellipsoid(5, (0.05, 0.045, 0.02)), Ellipsoid(9, (0.07, 0.03, 0.025)))
POSES = np.stack(
    [
        make_transform(rotvec_to_matrix([0.3, -1.2, 0.4]), [-0.18, 0.02, 0.70]),
        make_transform(rotvec_to_matrix([2.0, 0.5, -0.3]), [0.02, 0.06, 0.80]),
        make_transform(rotvec_to_matrix([-0.4, 0.2, 2.5]), [0.20, -0.04, 0.75]),
    ]
)
_RNG = np.random.default_rng(0)
MODEL_KEYPOINTS = {o.obj_id: np.vstack([o.surface(_RNG, 8), np.zeros((1, 3))]) for o in OBJECTS}
MODEL_POINTS = {o.obj_id: o.surface(_RNG, 400) for o in OBJECTS}
RADII = {o.obj_id: o.radius_m for o in OBJECTS}
NAMES = {o.obj_id: f"ellipsoid {o.obj_id}" for o in OBJECTS}


class Scene(NamedTuple):
    points: np.ndarray  # (N, 3) reference frame
    instance: np.ndarray  # (N,) index into OBJECTS, -1 on background
    T_ref_obj: np.ndarray  # (K, 4, 4)
    keypoints_ref: np.ndarray  # (K, 9, 3)


def make_scene(
    rng: np.random.Generator, per_object: int = 400, background: int = 300, model_keypoints=MODEL_KEYPOINTS
) -> Scene:
    pts, inst = [], []
    for k, (obj, T) in enumerate(zip(OBJECTS, POSES)):
        p = obj.surface(rng, per_object)
        pts.append(p @ T[:3, :3].T + T[:3, 3])
        inst.append(np.full(per_object, k))
    pts.append(np.c_[rng.uniform(-0.4, 0.4, (background, 2)), np.full(background, 0.9)])
    inst.append(np.full(background, -1))
    kp_ref = np.stack([model_keypoints[o.obj_id] @ T[:3, :3].T + T[:3, 3] for o, T in zip(OBJECTS, POSES)])
    return Scene(np.concatenate(pts), np.concatenate(inst), POSES, kp_ref)


def oracle_predictions(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(labels, seg_logits, centre_offsets, keypoint_offsets)`` from the exact targets."""
    fg = scene.instance >= 0
    labels = np.zeros(len(scene.points), dtype=np.int64)
    labels[fg] = [label_of_obj_id(OBJECTS[k].obj_id) for k in scene.instance[fg]]
    logits = 10.0 * np.eye(NUM_CLASSES)[labels]
    offsets = np.zeros((len(scene.points), 9, 3))
    offsets[fg] = scene.keypoints_ref[scene.instance[fg]] - scene.points[fg, None, :]
    return labels, logits, offsets[:, 8], offsets[:, :8]


def add_m(T_est: np.ndarray, T_gt: np.ndarray, pts: np.ndarray) -> float:
    """Plain-numpy ADD (metres) of two poses on model points ``(M, 3)``."""
    a = pts @ T_est[:3, :3].T + T_est[:3, 3]
    b = pts @ T_gt[:3, :3].T + T_gt[:3, 3]
    return float(np.linalg.norm(a - b, axis=1).mean())


def run(scene_preds, cfg=CFG, **kw) -> Trace:
    _, logits, c_off, k_off = scene_preds
    points = kw.pop("points")
    return poses_from_predictions(points, logits, c_off, k_off, kw.pop("keypoints", MODEL_KEYPOINTS), cfg, RADII, **kw)


# -- oracle and noisy predictions ---------------------------------------------------------------


@pytest.mark.parametrize("use_centre", [True, False])
def test_oracle_predictions_recover_every_pose(use_centre):
    scene = make_scene(np.random.default_rng(1))
    preds = oracle_predictions(scene)
    trace = run(preds, InferenceConfig(use_centre_in_fit=use_centre), points=scene.points)
    assert set(trace.objects) == set(CLASS_OBJ_IDS)
    for k, obj in enumerate(OBJECTS):
        o = trace.objects[obj.obj_id]
        assert o.found and o.reason == ""
        assert add_m(o.T_ref_obj, scene.T_ref_obj[k], MODEL_POINTS[obj.obj_id]) < 1e-4
        np.testing.assert_allclose(o.keypoints, scene.keypoints_ref[k], atol=1e-6)
        np.testing.assert_array_equal(o.point_mask, scene.instance == k)
        np.testing.assert_array_equal(o.refined_mask, scene.instance == k)
        assert o.keypoint_inliers.shape == (9, o.refined_mask.sum()) and o.keypoint_inliers.all()
        assert o.T_world_obj is None
    others = [o for o in CLASS_OBJ_IDS if o not in RADII]
    assert all(not trace.objects[o].found and trace.objects[o].reason == "no points segmented" for o in others)
    np.testing.assert_array_equal(trace.labels, preds[0])
    np.testing.assert_array_equal(trace.refined_labels, preds[0])
    np.testing.assert_allclose(trace.class_probs.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(trace.view_index, np.zeros(len(scene.points)))


def noisy_predictions(scene: Scene, rng: np.random.Generator, sigma_m: float = 0.004):
    """Oracle predictions with Gaussian offset noise, 10% of each object's points given another
    object's class (their votes still go to their own object), and background points given an
    object's class with offsets spread over +-10 cm; returns the predictions and the relabelled
    points' mask."""
    labels, _, c_off, k_off = oracle_predictions(scene)
    c_off = c_off + rng.normal(0, sigma_m, c_off.shape)
    k_off = k_off + rng.normal(0, sigma_m, k_off.shape)
    swapped = np.zeros(len(labels), dtype=bool)
    for k in range(len(OBJECTS)):
        idx = np.flatnonzero(scene.instance == k)
        pick = rng.choice(idx, size=len(idx) // 10, replace=False)
        labels[pick] = label_of_obj_id(OBJECTS[(k + 1) % len(OBJECTS)].obj_id)
        swapped[pick] = True
    bg = np.flatnonzero(scene.instance < 0)
    stray = rng.choice(bg, size=len(bg) // 4, replace=False)
    labels[stray] = [label_of_obj_id(OBJECTS[i].obj_id) for i in rng.integers(0, len(OBJECTS), len(stray))]
    c_off[stray] = rng.uniform(-0.1, 0.1, (len(stray), 3))
    k_off[stray] = rng.uniform(-0.1, 0.1, (len(stray), 8, 3))
    logits = 10.0 * np.eye(NUM_CLASSES)[labels]
    return (labels, logits, c_off, k_off), swapped


def test_noise_and_outliers_keep_poses_within_a_few_mm():
    rng = np.random.default_rng(2)
    scene = make_scene(rng)
    preds, swapped = noisy_predictions(scene, rng)
    trace = run(preds, points=scene.points)
    for k, obj in enumerate(OBJECTS):
        o = trace.objects[obj.obj_id]
        seg = preds[0] == label_of_obj_id(obj.obj_id)
        outliers = seg & (scene.instance != k)
        assert 0.1 < outliers.sum() / seg.sum() < 0.25  # 10-20% outliers (plus rounding)
        assert o.found
        assert add_m(o.T_ref_obj, scene.T_ref_obj[k], MODEL_POINTS[obj.obj_id]) < 1e-3
        assert np.linalg.norm(o.centre - scene.T_ref_obj[k, :3, 3]) < 2e-3
        # Refinement, brute force: segmented points whose centre vote is within 0.8 r of the centre.
        votes = scene.points + preds[2]
        near = np.linalg.norm(votes - o.centre, axis=1) <= CFG.refine_radius_factor * obj.radius_m
        np.testing.assert_array_equal(o.refined_mask, seg & near)
        # It drops every point that votes for another object, and keeps nearly all true ones.
        assert not (o.refined_mask & swapped & seg).any()
        assert (o.refined_mask & (scene.instance == k)).sum() >= 0.98 * ((scene.instance == k) & seg).sum()
        np.testing.assert_array_equal(trace.refined_labels[o.refined_mask], label_of_obj_id(obj.obj_id))
        np.testing.assert_allclose(o.centre_votes, votes[seg])
        np.testing.assert_allclose(o.keypoint_votes, scene.points[o.refined_mask, None] + preds[3][o.refined_mask])
    assert (trace.refined_labels[trace.labels == 0] == 0).all()


def test_batched_mean_shift_matches_the_per_set_reference():
    rng = np.random.default_rng(3)
    scene = make_scene(rng, per_object=200, background=200)
    preds, _ = noisy_predictions(scene, rng, sigma_m=0.01)
    trace = run(preds, points=scene.points)  # float64 input: the mean shift runs in float64
    for obj in OBJECTS:
        o = trace.objects[obj.obj_id]
        ref = mean_shift_naive(o.centre_votes, bandwidth=CFG.bandwidth_m)
        np.testing.assert_allclose(o.centre, ref.mode, atol=1e-7)
        refined_centre_votes = (scene.points + preds[2])[o.refined_mask]
        for j, votes in enumerate([*o.keypoint_votes.transpose(1, 0, 2), refined_centre_votes]):
            ref = mean_shift_naive(votes, bandwidth=CFG.bandwidth_m)
            np.testing.assert_allclose(o.keypoints[j], ref.mode, atol=1e-7)
            np.testing.assert_array_equal(o.keypoint_inliers[j], ref.inliers)


def test_torch_float32_and_numpy_inputs_agree():
    scene = make_scene(np.random.default_rng(4), per_object=150, background=100)
    preds = oracle_predictions(scene)
    a = run(preds, points=scene.points)
    as_t = [torch.from_numpy(x).float() for x in (scene.points, *preds[1:])]
    b = poses_from_predictions(*as_t, MODEL_KEYPOINTS, CFG, RADII)
    assert b.points.dtype == np.float32
    for obj in OBJECTS:
        np.testing.assert_allclose(a.objects[obj.obj_id].T_ref_obj, b.objects[obj.obj_id].T_ref_obj, atol=1e-5)


# -- missing objects ----------------------------------------------------------------------------


def _drop_and_shrink(preds, drop: int, keep_three_of: int):
    """Predictions where no point keeps obj_id ``drop``'s label and only the first 3 points keep
    obj_id ``keep_three_of``'s (the others become background)."""
    labels = preds[0].copy()
    labels[labels == label_of_obj_id(drop)] = 0
    labels[np.flatnonzero(labels == label_of_obj_id(keep_three_of))[3:]] = 0
    return (labels, 10.0 * np.eye(NUM_CLASSES)[labels], preds[2], preds[3])


def test_classes_without_points_or_with_too_few_are_missing():
    scene = make_scene(np.random.default_rng(5))
    preds = _drop_and_shrink(oracle_predictions(scene), drop=OBJECTS[0].obj_id, keep_three_of=OBJECTS[1].obj_id)
    trace = run(preds, points=scene.points)
    empty, few, fine = (trace.objects[o.obj_id] for o in OBJECTS)
    assert not empty.found and empty.reason == "no points segmented"
    assert empty.centre is None and empty.T_ref_obj is None and empty.keypoints is None
    assert not empty.point_mask.any() and empty.centre_votes.shape == (0, 3)
    assert not few.found and few.reason == f"too few inliers (3 < {CFG.min_points})"
    assert few.centre is not None and few.refined_mask.sum() == 3 and few.keypoints is None
    assert few.T_ref_obj is None and few.T_world_obj is None
    assert few.keypoint_votes.shape == (3, 8, 3) and few.keypoint_inliers.shape == (9, 3)
    assert not few.keypoint_inliers.any()
    assert fine.found
    # With min_points lowered the 3 points suffice (their votes are exact).
    lenient = run(preds, InferenceConfig(min_points=3), points=scene.points)
    assert lenient.objects[OBJECTS[1].obj_id].found


def test_degenerate_keypoints_are_reported_not_raised():
    collinear = dict(MODEL_KEYPOINTS)
    collinear[5] = np.c_[np.linspace(-0.04, 0.04, 9), np.zeros((9, 2))]
    scene = make_scene(np.random.default_rng(6), per_object=150, model_keypoints=collinear)
    trace = run(oracle_predictions(scene), points=scene.points, keypoints=collinear)
    o = trace.objects[5]
    assert not o.found and o.reason.startswith("degenerate keypoints: ") and "collinear" in o.reason
    assert o.keypoints is not None and o.T_ref_obj is None and o.T_world_obj is None
    assert trace.objects[2].found and trace.objects[9].found


def test_segmented_class_without_a_model_is_missing():
    scene = make_scene(np.random.default_rng(7), per_object=100)
    preds = oracle_predictions(scene)
    only_two = {o: MODEL_KEYPOINTS[o] for o in (2, 5)}
    trace = poses_from_predictions(scene.points, *preds[1:], only_two, CFG, {o: RADII[o] for o in (2, 5)})
    assert trace.objects[9].reason == "no object model given" and trace.objects[9].point_mask.any()
    assert not trace.objects[9].refined_mask.any() and not (trace.refined_labels == label_of_obj_id(9)).any()
    assert trace.objects[2].found and trace.objects[5].found


# -- frames, timings, metrics -------------------------------------------------------------------


def test_world_poses_and_timings():
    scene = make_scene(np.random.default_rng(8), per_object=100)
    T_world_ref = make_transform(rotvec_to_matrix([0.5, -0.3, 1.1]), [0.3, -0.2, 1.4])
    trace = run(oracle_predictions(scene), points=scene.points, T_world_ref=T_world_ref)
    for obj in OBJECTS:
        o = trace.objects[obj.obj_id]
        np.testing.assert_allclose(o.T_world_obj, T_world_ref @ o.T_ref_obj, atol=1e-12)
    np.testing.assert_array_equal(trace.T_world_ref, T_world_ref)
    assert set(trace.timings_ms) == set(TIMING_KEYS) - {"network"}
    stages = [trace.timings_ms[k] for k in ("segmentation", "centre_voting", "keypoint_voting", "fit")]
    assert all(math.isfinite(t) and t >= 0 for t in stages)
    assert trace.timings_ms["total"] >= sum(stages) - 1e-9


# -- run_inference with a stand-in network on a dataset sample ----------------------------------


class StandInOutput(NamedTuple):
    """Same fields as ``mv6d.model.network.NetOutput``."""

    seg_logits: torch.Tensor
    centre_offsets: torch.Tensor
    keypoint_offsets: torch.Tensor


class OracleNet(torch.nn.Module):
    """Returns the sample's own targets as predictions; records the mode it was called in."""

    def __init__(self) -> None:
        super().__init__()
        self.scale = torch.nn.Parameter(torch.ones(()))
        self.calls: list[tuple[bool, bool]] = []

    def forward(self, batch) -> StandInOutput:
        self.calls.append((self.training, torch.is_grad_enabled()))
        logits = torch.nn.functional.one_hot(batch.labels, NUM_CLASSES).float() * 10.0 * self.scale
        return StandInOutput(logits, batch.centre_offsets * self.scale, batch.keypoint_offsets * self.scale)


def _shape_radius(shape) -> float:
    return shape.radius_m if isinstance(shape, Sphere) else float(np.linalg.norm(shape.half_m))


def _shape_points(shape, rng) -> np.ndarray:
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    if isinstance(shape, Box):  # project rays onto the box surface
        return d / np.max(np.abs(d) / shape.half_m, axis=1, keepdims=True)
    return d * shape.radius_m


@pytest.fixture(scope="module")
def rendered_sample():
    rec = make_record(0)
    views = (1, 0, 2)
    sample = build_sample(rec, views, KEYPOINTS, LoaderConfig(points_per_view=600), sample_seed_sequence(0, 0, 0, views))
    return rec, sample


def test_run_inference_with_a_stand_in_network(rendered_sample):
    rec, sample = rendered_sample
    radii = {s.obj_id: _shape_radius(s) for s in SHAPES}
    net = OracleNet()
    net.train()
    T_world_ref = rec.T_world_cam[sample.view_list[0]]
    trace = run_inference(net, sample, KEYPOINTS, radii, CFG, T_world_ref=T_world_ref)
    assert net.calls == [(False, False)] and net.training  # eval + no_grad inside, mode restored
    assert set(trace.timings_ms) == set(TIMING_KEYS) and trace.timings_ms["network"] >= 0
    assert trace.timings_ms["total"] >= trace.timings_ms["network"]
    np.testing.assert_array_equal(trace.view_index, sample.view_index.numpy())
    np.testing.assert_array_equal(trace.labels, sample.labels.numpy())
    rng = np.random.default_rng(11)
    found = 0
    for k, shape in enumerate(SHAPES):
        o = trace.objects[shape.obj_id]
        count = int((sample.labels == label_of_obj_id(shape.obj_id)).sum())
        assert o.found == (count >= CFG.min_points), (shape.obj_id, count, o.reason)
        if not o.found:
            assert o.reason == ("no points segmented" if count == 0 else f"too few inliers ({count} < 10)")
            continue
        found += 1
        pts = _shape_points(shape, rng)
        assert add_m(o.T_ref_obj, sample.T_ref_obj[k].numpy().astype(np.float64), pts) < 1e-4
        assert add_m(o.T_world_obj, rec.T_world_obj[k], pts) < 1e-4
    assert found >= 3 and not trace.objects[7].found  # obj 7 is hidden inside the box
    # A one-sample batch gives the same trace.
    again = run_inference(net, collate_multiview([sample]), KEYPOINTS, radii, CFG)
    for obj_id, o in trace.objects.items():
        assert o.found == again.objects[obj_id].found
        if o.found:
            np.testing.assert_allclose(o.T_ref_obj, again.objects[obj_id].T_ref_obj, atol=1e-9)


def test_run_inference_rejects_bad_arguments(rendered_sample):
    _, sample = rendered_sample
    radii = {s.obj_id: _shape_radius(s) for s in SHAPES}
    net = OracleNet()
    with pytest.raises(ValueError, match="batch must hold one sample, got B = 2"):
        run_inference(net, collate_multiview([sample, sample]), KEYPOINTS, radii, CFG)
    with pytest.raises(ValueError, match="batch must be a MultiViewBatch or MultiViewSample"):
        run_inference(net, {"points": sample.points}, KEYPOINTS, radii, CFG)
    with pytest.raises(ValueError, match="model must be a torch.nn.Module"):
        run_inference(lambda b: None, sample, KEYPOINTS, radii, CFG)

    class Broken(torch.nn.Module):
        def forward(self, batch):
            return StandInOutput(batch.labels.float(), batch.centre_offsets, batch.keypoint_offsets)

    with pytest.raises(ValueError, match=r"seg_logits must have shape \(1800, N\), got \(1800,\)"):
        run_inference(Broken(), sample, KEYPOINTS, radii, CFG)


# -- argument checks ----------------------------------------------------------------------------


def test_bad_inputs_are_rejected():
    scene = make_scene(np.random.default_rng(12), per_object=20, background=10)
    _, logits, c_off, k_off = oracle_predictions(scene)
    p = scene.points
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\)"):
        poses_from_predictions(p[:, :2], logits, c_off, k_off, MODEL_KEYPOINTS, CFG, RADII)
    with pytest.raises(ValueError, match=r"seg_logits must have shape \(70, N\), got \(60, 12\)"):
        poses_from_predictions(p, logits[:60], c_off, k_off, MODEL_KEYPOINTS, CFG, RADII)
    with pytest.raises(ValueError, match=r"seg_logits has 5 classes, so class_obj_ids must list 4, got \(1, 2, 3\)"):
        poses_from_predictions(p, logits[:, :5], c_off, k_off, MODEL_KEYPOINTS, CFG, RADII, class_obj_ids=(1, 2, 3))
    with pytest.raises(ValueError, match=r"keypoint_offsets must have shape \(70, 8, 3\)"):
        poses_from_predictions(p, logits, c_off, k_off[:, :7], MODEL_KEYPOINTS, CFG, RADII)
    bad = c_off.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="centre_offsets must be finite"):
        poses_from_predictions(p, logits, bad, k_off, MODEL_KEYPOINTS, CFG, RADII)
    with pytest.raises(ValueError, match=r"object_radius_m must have the obj_ids of model_keypoints \[2, 5, 9\]"):
        poses_from_predictions(p, logits, c_off, k_off, MODEL_KEYPOINTS, CFG, {2: 0.1})
    with pytest.raises(ValueError, match=r"object_radius_m\[5\] must be a finite number > 0"):
        poses_from_predictions(p, logits, c_off, k_off, MODEL_KEYPOINTS, CFG, {**RADII, 5: -0.1})
    with pytest.raises(ValueError, match="cfg must be an InferenceConfig"):
        poses_from_predictions(p, logits, c_off, k_off, MODEL_KEYPOINTS, {"bandwidth_m": 0.04}, RADII)
    with pytest.raises(ValueError, match="T_world_ref must have last row"):
        poses_from_predictions(p, logits, c_off, k_off, MODEL_KEYPOINTS, CFG, RADII, T_world_ref=np.ones((4, 4)))
    with pytest.raises(ValueError, match=r"view_index must be an integer array of shape \(70,\)"):
        poses_from_predictions(p, logits, c_off, k_off, MODEL_KEYPOINTS, CFG, RADII, view_index=np.zeros(3, int))
    with pytest.raises(ValueError, match="keypoints of obj_id 2 must be finite with shape"):
        poses_from_predictions(p, logits, c_off, k_off, {**MODEL_KEYPOINTS, 2: np.zeros((8, 3))}, CFG, RADII)
    for kwargs, name in (
        ({"bandwidth_m": 0.0}, "bandwidth_m"),
        ({"refine_radius_factor": math.inf}, "refine_radius_factor"),
        ({"min_points": 0}, "min_points"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"use_centre_in_fit": 1}, "use_centre_in_fit"),
    ):
        with pytest.raises(ValueError, match=f"InferenceConfig.{name} must be"):
            InferenceConfig(**kwargs)
