"""workbench.pipeline: cached CNN maps, given poses (noise, overrides, nominal), metrics, timings, input checks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mv6d.data.camera_noise import CameraPoseNoise, given_camera_poses
from mv6d.geometry.se3 import invert_transform, transform_points
from mv6d.metrics.scoring import counted_objects
from mv6d.inference import run_inference
from mv6d.pose.voting import InferenceConfig
from workbench.pipeline import ScenePipeline


@pytest.fixture(scope="module")
def scene(models, renderer):
    from mv6d.data.synth.scene import synthesize_scene

    return synthesize_scene("movingcam", 3, models, renderer=renderer).to_record()


@pytest.fixture(scope="module")
def model(shipped_model):
    return shipped_model


def _pipeline(model, info, scene, **kwargs) -> ScenePipeline:
    p = ScenePipeline(model, info, **kwargs)
    p.set_scene(scene)
    return p


def _count_cnn_calls(monkeypatch, model) -> list[int]:
    calls: list[int] = []
    original = type(model).image_features

    def counting(self, images):
        calls.append(images.shape[1])
        return original(self, images)

    monkeypatch.setattr(type(model), "image_features", counting)
    return calls


def test_cached_run_is_bitwise_a_fresh_run(model, info, scene):
    pert = CameraPoseNoise(sigma_t_m=0.015, sigma_rot_rad=math.radians(1.5), seed=3)
    warm = _pipeline(model, info, scene)
    warm.run((0, 1, 2))
    warm.run((2, 0), pert)
    cached = warm.run((1, 2, 0), pert)  # every map from the cache, in another order
    fresh = _pipeline(model, info, scene).run((1, 2, 0), pert)
    np.testing.assert_array_equal(cached.trace.points, fresh.trace.points)
    np.testing.assert_array_equal(cached.trace.class_probs, fresh.trace.class_probs)
    for obj_id, obj in fresh.trace.objects.items():
        other = cached.trace.objects[obj_id]
        assert other.found == obj.found
        if obj.found:
            np.testing.assert_array_equal(other.T_ref_obj, obj.T_ref_obj)
    assert [r.errors for r in cached.results] == [r.errors for r in fresh.results]


def test_cnn_runs_only_for_view_lists_not_seen(monkeypatch, model, info, scene):
    calls = _count_cnn_calls(monkeypatch, model)
    p = _pipeline(model, info, scene)
    r = p.run((0, 1))
    assert calls == [2] and r.timings_ms["cnn"] > 0
    p.run((0, 1), CameraPoseNoise(sigma_t_m=0.02))
    p.run((0, 1), inference_cfg=InferenceConfig(object_refine_steps=1))
    assert calls == [2]  # other camera poses or inference settings: no CNN
    p.run((1, 0))
    p.run((1, 2, 3))
    assert calls == [2, 2, 3] and p.cached_view_lists == ((0, 1), (1, 0), (1, 2, 3))
    p.run((0, 1))
    assert calls == [2, 2, 3] and p.cached_view_lists[-1] == (0, 1)
    for k in range(ScenePipeline.CACHED_VIEW_LISTS):
        p.run((k % 4, (k + 1) % 4, (k + 2) % 4) if k < 4 else ((k + 1) % 4, k % 4))
    assert len(p.cached_view_lists) == ScenePipeline.CACHED_VIEW_LISTS
    p.set_scene(scene)
    assert p.cached_view_lists == ()


def test_cached_maps_are_the_forward_pass_maps_bitwise(model, info, scene):
    """The cache must never change a result: its maps are those of the network's own forward."""
    p = _pipeline(model, info, scene)
    p.run((2, 0, 3))
    cached = p.run((2, 0, 3), CameraPoseNoise(sigma_t_m=0.01, seed=2))
    fresh = run_inference(
        model, cached.sample, info.keypoints, info.radius_m, InferenceConfig(), appearance=info.appearance
    )
    np.testing.assert_array_equal(cached.trace.class_probs, fresh.class_probs)
    for obj_id, obj in fresh.objects.items():
        if obj.found:
            np.testing.assert_array_equal(cached.trace.objects[obj_id].T_ref_obj, obj.T_ref_obj)


def test_pose_overrides_replace_one_given_pose_and_keep_the_cache(monkeypatch, model, info, scene):
    """A camera dragged by hand: its given pose is the override (noise on top); nothing else moves."""
    calls = _count_cnn_calls(monkeypatch, model)
    p = _pipeline(model, info, scene)
    plain = p.run((0, 1, 2))
    T = np.array(scene.T_world_cam[1])
    T[:3, 3] += [0.02, 0.0, 0.0]  # 2 cm sideways
    moved = p.run((0, 1, 2), pose_overrides={1: T})
    assert calls == [3]  # the override needs no CNN
    np.testing.assert_allclose(moved.T_world_cam_given[1], T, atol=1e-12)
    np.testing.assert_array_equal(moved.T_world_cam_given[[0, 2]], plain.T_world_cam_given[[0, 2]])
    # View 1's points moved 2 cm with its camera (in the reference frame, where view 0 is fixed).
    from_view = lambda r, v: r.sample.points[r.sample.view_index == v].numpy()  # noqa: E731
    np.testing.assert_array_equal(from_view(moved, 0), from_view(plain, 0))
    shift = np.linalg.norm(from_view(moved, 1).mean(0) - from_view(plain, 1).mean(0))
    assert abs(shift - 0.02) < 2e-3
    with pytest.raises(ValueError, match="override for camera 9"):
        p.run((0, 1), pose_overrides={9: T})
    with pytest.raises(ValueError, match=r"override of camera 1"):
        p.run((0, 1), pose_overrides={1: np.zeros((4, 4))})


def test_run_gives_poses_ground_truth_and_metrics(model, info, scene):
    pert = CameraPoseNoise(sigma_t_m=0.012, sigma_rot_rad=math.radians(1.0), seed=1, views=(1,))
    p = _pipeline(model, info, scene)
    result = p.run((0, 1, 2), pert)
    expected = given_camera_poses(scene, (0, 1, 2), "true", pert)
    np.testing.assert_array_equal(result.T_world_cam_given, expected)
    np.testing.assert_array_equal(expected[[0, 2]], scene.T_world_cam[[0, 2]])  # only view 1 is noisy
    assert not np.array_equal(expected[1], scene.T_world_cam[1])
    # The sample was fused with the given poses: T_ref_cam = inv(G0) @ Gi.
    np.testing.assert_allclose(
        result.sample.T_ref_cam[1].double().numpy(), invert_transform(expected[0]) @ expected[1], atol=1e-5
    )
    # Ground truth stays in the TRUE reference frame, whatever the given poses.
    T_ref_world = invert_transform(scene.T_world_cam[0])
    for k, obj_id in enumerate(scene.obj_ids):
        np.testing.assert_allclose(
            result.sample.T_ref_obj[k].double().numpy(), T_ref_world @ scene.T_world_obj[k], atol=1e-5
        )
    # The objects scored: those with a visible pixel in a listed view (the rule of mv6d eval).
    pixels = scene.masks_visib[[0, 1, 2]].any(axis=(2, 3)).any(axis=0)
    assert [r.obj_id for r in result.results] == [int(o) for o, seen in zip(scene.obj_ids, pixels) if seen]
    assert [r.obj_id for r in result.results] == [int(scene.obj_ids[k]) for k in counted_objects(scene, (0, 1, 2))]
    # ADD by hand: mean distance between the model points posed by the estimate and by the GT.
    for r in result.results:
        est = result.trace.objects[r.obj_id].T_ref_obj
        if est is None:
            assert math.isinf(r.errors.add_m)
            continue
        k = [int(o) for o in scene.obj_ids].index(r.obj_id)
        gt = T_ref_world @ scene.T_world_obj[k]
        np.testing.assert_allclose(r.T_ref_obj_gt, gt, atol=1e-12)
        pts = info.points[r.obj_id]
        add = np.linalg.norm(transform_points(est, pts) - transform_points(gt, pts), axis=1).mean()
        assert r.errors.add_m == pytest.approx(add, rel=1e-9)
    np.testing.assert_allclose(result.trace.T_world_ref, scene.T_world_cam[0])
    t = result.timings_ms
    for key in ("sample", "cnn", "network", "segmentation", "centre_voting", "keypoint_voting", "fit", "metrics", "total"):
        assert t[key] >= 0, key
    assert t["total"] >= sum(v for k, v in t.items() if k != "total") * 0.99


def test_nominal_poses_are_the_base(model, info, scene):
    views = tuple(range(scene.num_views))
    nominal = given_camera_poses(scene, views, "true", CameraPoseNoise(0.005, math.radians(0.5), seed=9))
    wiggle = dataclasses.replace(scene, T_world_cam_nominal=nominal)
    result = _pipeline(model, info, wiggle, camera_poses="nominal").run((2, 0))
    np.testing.assert_array_equal(result.T_world_cam_given, nominal[[2, 0]])
    true_run = _pipeline(model, info, wiggle, camera_poses="true").run((2, 0))
    np.testing.assert_array_equal(true_run.T_world_cam_given, scene.T_world_cam[[2, 0]])


def test_bad_inputs_are_named(model, info, scene):
    with pytest.raises(ValueError, match="camera_poses must be 'true' or 'nominal'"):
        ScenePipeline(model, info, camera_poses="believed")
    with pytest.raises(ValueError, match="info must be a ModelInfo"):
        ScenePipeline(model, {})  # type: ignore[arg-type]
    p = ScenePipeline(model, info)
    with pytest.raises(ValueError, match="no scene set"):
        p.run((0,))
    p.set_scene(scene)
    with pytest.raises(ValueError, match=r"distinct camera indices in 0\.\.3, got \(0, 4\)"):
        p.run((0, 4))
    with pytest.raises(ValueError, match="distinct camera indices"):
        p.run((1, 1))
    with pytest.raises(ValueError, match="camera noise views must be camera indices"):
        p.run((0,), CameraPoseNoise(0.001, views=(7,)))
    with pytest.raises(ValueError, match="noise must be a CameraPoseNoise"):
        p.run((0,), 1.0)  # type: ignore[arg-type]


def test_model_outputs_are_independent_of_torch_threads(model, info, scene):
    # The app runs the pipeline in a worker thread: the results must not depend on it.
    import threading

    p = _pipeline(model, info, scene)
    here = p.run((0, 2))
    box = {}
    thread = threading.Thread(target=lambda: box.setdefault("r", p.run((0, 2))))
    thread.start()
    thread.join(60)
    np.testing.assert_array_equal(box["r"].trace.class_probs, here.trace.class_probs)
