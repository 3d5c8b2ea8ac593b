"""synthesize_scene: determinism, the FixCam/WiggleCam relation, annotations, record conversion."""

from __future__ import annotations

import numpy as np
import pytest

from mv6d.data.format import SceneRecord
from mv6d.data.format import mask_bboxes
from mv6d.data.synth.scene import SceneSample, synthesize_scene
from mv6d.geometry.camera import MVYCB_INTRINSICS

_ARRAYS = ("obj_ids", "T_world_obj", "T_world_cam_true", "T_world_cam_nominal", "rgb", "depth_m",
           "masks_visib", "masks_full", "visib_fract", "bbox_obj", "bbox_visib")




@pytest.fixture(scope="module")
def fix7(models, renderer):
    return synthesize_scene("fixcam", 7, models, renderer=renderer)


def test_scene_7_twice_is_identical(models, renderer, fix7):
    again = synthesize_scene("fixcam", 7, models, renderer=renderer)
    for name in _ARRAYS:
        a, b = getattr(fix7, name), getattr(again, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    print("fixcam scene 7 timings:", {k: round(v, 2) for k, v in fix7.timings_s.items()})


def test_wigglecam_sees_the_fixcam_scene_from_perturbed_cameras(models, renderer, fix7):
    wig = synthesize_scene("wigglecam", 7, models, renderer=renderer)
    np.testing.assert_array_equal(wig.T_world_obj, fix7.T_world_obj)
    np.testing.assert_array_equal(wig.T_world_cam_nominal, fix7.T_world_cam_true)
    shift = np.linalg.norm(wig.T_world_cam_true[:, :3, 3] - fix7.T_world_cam_true[:, :3, 3], axis=1)
    assert np.all(shift > 1e-4) and np.all(shift < 0.2)
    assert not np.array_equal(wig.rgb, fix7.rgb)
    # MovingCam renders four views (two objects keep this short; its layouts are its own, see test_rigs).
    other = synthesize_scene("movingcam", 7, models[:2], renderer=renderer)
    assert other.num_views == 4 and other.rig_name == "movingcam" and other.masks_visib.shape[:2] == (4, 2)


def test_annotations_agree_with_the_masks(models, fix7):
    s = fix7
    V, Kn, (H, W) = 3, len(models), MVYCB_INTRINSICS.shape
    assert isinstance(s, SceneSample) and s.num_views == V and s.num_objects == Kn
    np.testing.assert_array_equal(s.obj_ids, [m.obj_id for m in models])
    assert s.rgb.shape == (V, H, W, 3) and s.masks_visib.shape == (V, Kn, H, W)
    assert s.intrinsics == MVYCB_INTRINSICS and s.scene_id == 7 and s.rig_name == "fixcam"
    for v in range(V):
        for k in range(Kn):
            full, visib = s.masks_full[v, k], s.masks_visib[v, k]
            expected = visib.sum() / full.sum() if full.sum() else 0.0
            assert s.visib_fract[v, k] == pytest.approx(expected)
            for box, mask in ((s.bbox_obj[v, k], full), (s.bbox_visib[v, k], visib)):
                ys, xs = np.nonzero(mask)
                if len(xs) == 0:
                    np.testing.assert_array_equal(box, [-1, -1, -1, -1])
                else:
                    np.testing.assert_array_equal(box, [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1])
    assert np.all((0 <= s.visib_fract) & (s.visib_fract <= 1))
    assert s.visib_fract.mean() < 0.9  # a cluttered scene
    # Object poses in camera frames compose the world poses.
    T = s.T_cam_obj()
    np.testing.assert_allclose(s.T_world_cam_true[1] @ T[1, 4], s.T_world_obj[4], atol=1e-12)


def test_to_record(fix7):
    record = fix7.to_record()
    assert isinstance(record, SceneRecord)
    np.testing.assert_allclose(record.visib_fract(), fix7.visib_fract)
    np.testing.assert_array_equal(record.T_world_cam, fix7.T_world_cam_true)
    np.testing.assert_array_equal(record.T_world_cam_nominal, fix7.T_world_cam_nominal)


def test_depth_noise_changes_only_valid_depth(models, renderer):
    clean = synthesize_scene("fixcam", 7, models[:2], renderer=renderer)
    noisy = synthesize_scene("fixcam", 7, models[:2], renderer=renderer, depth_noise_m=0.003)
    valid = clean.depth_m > 0
    np.testing.assert_array_equal(noisy.depth_m[~valid], 0.0)
    diff = (noisy.depth_m - clean.depth_m)[valid]
    assert diff.std() == pytest.approx(0.003, rel=0.05)
    np.testing.assert_array_equal(noisy.rgb, clean.rgb)
    np.testing.assert_array_equal(noisy.masks_visib, clean.masks_visib)


def test_mask_bboxes_brute_force():
    rng = np.random.default_rng(0)
    masks = rng.random((4, 3, 20, 30)) > 0.995
    masks[0, 0] = False
    boxes = mask_bboxes(masks)
    assert boxes.shape == (4, 3, 4)
    for idx in np.ndindex(4, 3):
        ys, xs = np.nonzero(masks[idx])
        want = [-1] * 4 if len(xs) == 0 else [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
        np.testing.assert_array_equal(boxes[idx], want)
    with pytest.raises(ValueError, match=r"masks must have shape \(..., H, W\)"):
        mask_bboxes(np.zeros(5, bool))


def test_errors(models):
    with pytest.raises(ValueError, match="rig_name must be one of"):
        synthesize_scene("orbitcam", 0, models)
    with pytest.raises(ValueError, match="depth_noise_m must be a finite number >= 0"):
        synthesize_scene("fixcam", 0, models, depth_noise_m=-0.001)
    with pytest.raises(ValueError, match="models must hold at least one"):
        synthesize_scene("fixcam", 0, [])
    with pytest.raises(ValueError, match="scene_id must be an int >= 0"):
        synthesize_scene("fixcam", -3, models)
