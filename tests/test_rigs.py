"""Camera rigs and per-scene seeding (no rendering, fast)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest

from mv6d.data.synth.physics import BowlConfig
from mv6d.data.synth.rigs import (
    RIGS,
    SCENE_FAMILY,
    STREAMS,
    FixCamRig,
    MovingCamRig,
    WiggleCamRig,
    sample_cameras,
    scene_rng,
)
from mv6d.geometry.camera import MVYCB_INTRINSICS


def _check_rigid(T: np.ndarray) -> None:
    R = T[..., :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_array_equal(T[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], T.shape[:-2] + (4,)))


def _axis_miss_m(T_world_cam: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(V,) distance of ``point`` from each camera's optical axis (the ray along camera +z)."""
    eye, z = T_world_cam[:, :3, 3], T_world_cam[:, :3, 2]
    d = point - eye
    along = np.einsum("vi,vi->v", d, z)
    assert np.all(along > 0), "the point must lie in front of the camera"
    return np.linalg.norm(d - along[:, None] * z, axis=1)


def _project(T_world_cam: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of world points in one camera, written out from the pinhole model."""
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    p = (p_world - t) @ R  # R^T (p - t)
    K = MVYCB_INTRINSICS
    assert np.all(p[:, 2] > 0)
    return np.stack([K.fx * p[:, 0] / p[:, 2] + K.cx, K.fy * p[:, 1] / p[:, 2] + K.cy], axis=1)


def _azimuth_elevation_distance(T_world_cam: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, ...]:
    d = T_world_cam[:, :3, 3] - target
    dist = np.linalg.norm(d, axis=1)
    return np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi), np.arcsin(d[:, 2] / dist), dist


def test_fixcam_ring_of_three_looking_at_target():
    rig = RIGS["fixcam"]
    rng = np.random.default_rng(0)
    cams = sample_cameras(rig, rng)
    T = cams.T_world_cam_true
    assert T.shape == (3, 4, 4)
    _check_rigid(T)
    np.testing.assert_array_equal(cams.T_world_cam_nominal, T)
    target = np.asarray(rig.target_m)
    az, el, dist = _azimuth_elevation_distance(T, target)
    np.testing.assert_allclose(np.sort(np.diff(np.sort(az))), [2 * np.pi / 3] * 2, atol=1e-12)
    np.testing.assert_allclose(el, math.radians(rig.elevation_deg), atol=1e-12)
    np.testing.assert_allclose(dist, rig.distance_m, atol=1e-12)
    np.testing.assert_allclose(_axis_miss_m(T, target), 0.0, atol=1e-12)
    # World up appears up in the image: camera y (image down) points against world z.
    assert np.all(T[:, 2, 1] < 0)
    # FixCam draws nothing: the generator is untouched.
    assert rng.random() == np.random.default_rng(0).random()


def test_fixcam_sees_the_whole_bowl_with_a_margin():
    bowl = BowlConfig()
    a = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rim = np.stack([bowl.outer_radius_m * np.cos(a), bowl.outer_radius_m * np.sin(a), np.full_like(a, bowl.depth_m)], 1)
    bottom = np.array([[0.0, 0.0, 0.0]])
    for T in sample_cameras(RIGS["fixcam"], np.random.default_rng(0)).T_world_cam_true:
        uv = _project(T, np.concatenate([rim, bottom]))
        assert uv[:, 0].min() > 40 and uv[:, 0].max() < 600, uv[:, 0]
        assert uv[:, 1].min() > 40 and uv[:, 1].max() < 440, uv[:, 1]
        # ...and fills most of it: the rim spans more than 2/3 of the width.
        assert np.ptp(uv[:-1, 0]) > 2 / 3 * MVYCB_INTRINSICS.width


def test_wigglecam_offsets_are_normal_with_the_documented_sigma():
    rig = RIGS["wigglecam"]
    nominal = sample_cameras(rig.fixcam, np.random.default_rng(0)).T_world_cam_true
    offsets, rotations = [], []
    for scene_id in range(400):
        cams = sample_cameras(rig, scene_rng("wigglecam", scene_id, "cameras"))
        np.testing.assert_array_equal(cams.T_world_cam_nominal, nominal)
        _check_rigid(cams.T_world_cam_true)
        offsets.append(cams.T_world_cam_true[:, :3, 3] - nominal[:, :3, 3])
        rotations.append(cams.T_world_cam_true[:, :3, :3])
    offsets = np.concatenate(offsets)  # (1200, 3): each camera and axis independently
    np.testing.assert_allclose(offsets.std(axis=0), rig.sigma_offset_m, rtol=0.1)
    np.testing.assert_allclose(offsets.mean(axis=0), 0.0, atol=4 * rig.sigma_offset_m / math.sqrt(len(offsets)))
    assert abs(np.corrcoef(offsets.T)[0, 1]) < 0.1
    # The default keeps the orientation (the paper adds an offset only).
    np.testing.assert_allclose(np.stack(rotations), np.broadcast_to(nominal[:, :3, :3], (400, 3, 3, 3)), atol=1e-12)


def test_wigglecam_rotation_noise_when_asked_for():
    rig = WiggleCamRig(sigma_offset_m=0.0, sigma_rot_rad=0.02)
    cams = sample_cameras(rig, np.random.default_rng(1))
    np.testing.assert_allclose(cams.T_world_cam_true[:, :3, 3], cams.T_world_cam_nominal[:, :3, 3], atol=1e-15)
    R_delta = np.swapaxes(cams.T_world_cam_nominal[:, :3, :3], 1, 2) @ cams.T_world_cam_true[:, :3, :3]
    angles = np.arccos(np.clip((np.trace(R_delta, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.all(angles > 1e-4) and np.all(angles < 0.2)


def test_movingcam_one_camera_per_quadrant_within_ranges():
    rig = RIGS["movingcam"]
    target = np.asarray(rig.target_m)
    all_dist, all_el = [], []
    for scene_id in range(200):
        T = sample_cameras(rig, scene_rng("movingcam", scene_id, "cameras")).T_world_cam_true
        assert T.shape == (4, 4, 4)
        _check_rigid(T)
        az, el, dist = _azimuth_elevation_distance(T, target)
        np.testing.assert_array_equal(np.floor(az / (np.pi / 2)), np.arange(4))
        all_dist.append(dist)
        all_el.append(np.degrees(el))
        # Looks at the target up to the jitter (5 sigma of a 3D normal, generous).
        assert np.all(_axis_miss_m(T, target) < 5 * rig.sigma_target_m * math.sqrt(3))
    dist, el = np.concatenate(all_dist), np.concatenate(all_el)
    lo, hi = rig.distance_range_m
    assert lo <= dist.min() and dist.max() <= hi + 1e-12
    assert dist.min() < lo + 0.05 * (hi - lo) and dist.max() > hi - 0.05 * (hi - lo)  # the range is used
    lo, hi = rig.elevation_range_deg
    assert lo - 1e-9 <= el.min() and el.max() <= hi + 1e-9
    assert el.min() < lo + 0.05 * (hi - lo) and el.max() > hi - 0.05 * (hi - lo)


def test_scene_rng_streams_and_families():
    def draw(rig, scene_id, stream):
        return scene_rng(rig, scene_id, stream).random(4)

    np.testing.assert_array_equal(draw("fixcam", 3, "physics"), draw("fixcam", 3, "physics"))
    # WiggleCam reuses the FixCam scenes (objects, environment) but has its own cameras.
    for stream in ("physics", "environment"):
        np.testing.assert_array_equal(draw("wigglecam", 3, stream), draw("fixcam", 3, stream))
    assert not np.array_equal(draw("wigglecam", 3, "cameras"), draw("fixcam", 3, "cameras"))
    assert SCENE_FAMILY["wigglecam"] == "fixcam"
    # Everything else is different.
    seen = {tuple(draw(rig, i, s)) for rig in ("fixcam", "movingcam") for i in (0, 1, 2) for s in STREAMS}
    assert len(seen) == 2 * 3 * len(STREAMS)


def test_scene_rng_does_not_depend_on_python_hash_seed():
    code = (
        "from mv6d.data.synth.rigs import scene_rng; "
        "print(repr(scene_rng('movingcam', 12, 'cameras').random(3).tolist()))"
    )
    outputs = set()
    for seed in ("1", "2"):
        run = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED=seed), check=True
        )
        outputs.add(run.stdout.strip().splitlines()[-1])
    assert outputs == {repr(scene_rng("movingcam", 12, "cameras").random(3).tolist())}


def test_rig_configs_serialise_to_json():
    for name, rig in RIGS.items():
        data = json.loads(json.dumps(asdict(rig)))
        assert data, name
    assert json.loads(json.dumps(asdict(RIGS["wigglecam"])))["fixcam"]["distance_m"] == RIGS["fixcam"].distance_m


def test_errors():
    with pytest.raises(ValueError, match="rig_name must be one of"):
        scene_rng("nocam", 0)
    with pytest.raises(ValueError, match="scene_id must be an int >= 0"):
        scene_rng("fixcam", -1)
    with pytest.raises(ValueError, match="scene_id must be an int >= 0"):
        scene_rng("fixcam", 1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="stream must be one of"):
        scene_rng("fixcam", 0, "lights")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="elevation_deg must be in"):
        FixCamRig(elevation_deg=90.0)
    with pytest.raises(ValueError, match="distance_m must be > 0"):
        FixCamRig(distance_m=0.0)
    with pytest.raises(ValueError, match="target_m must be 3 finite numbers"):
        FixCamRig(target_m=(0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sigma_offset_m must be a finite number >= 0"):
        WiggleCamRig(sigma_offset_m=-0.01)
    with pytest.raises(ValueError, match="num_views must be an int in 1..4"):
        MovingCamRig(num_views=5)
    with pytest.raises(ValueError, match="distance_range_m"):
        MovingCamRig(distance_range_m=(0.9, 0.5))
    with pytest.raises(ValueError, match="rig must be a FixCamRig"):
        sample_cameras("fixcam", np.random.default_rng(0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        sample_cameras(RIGS["fixcam"], 0)  # type: ignore[arg-type]
