"""Workbench frame sources on a tiny generated dataset: scene sources, watched folder, simulated live cameras."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mv6d.data import format as fmt
from mv6d.data import generate as gen
from mv6d.geometry.camera import backproject_depth
from mv6d.geometry.se3 import invert_transform, perturb_transform, rotation_angle_rad, transform_points
from workbench.sources import FolderSource, FrameSource, SceneError, SceneSource, SimulatedLiveSource, dataset_environment

pytestmark = pytest.mark.slow  # generates and renders a scene (~20 s on the 2 shared cores)

SCENE_ID = 9  # a FixCam test scene: 3 views, 11 objects


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fixcam")
    report = gen.generate_dataset("fixcam", [SCENE_ID], root, workers=1, progress=False)
    assert report.written == [SCENE_ID] and not report.failed
    return root


@pytest.fixture(scope="module")
def scene(dataset) -> fmt.SceneRecord:
    return fmt.load_scene(fmt.scene_dir(dataset, SCENE_ID))


def _assert_same_scene(a: fmt.SceneRecord, b: fmt.SceneRecord) -> None:
    assert a.scene_id == b.scene_id
    for name in ("rgb", "depth_m", "T_world_cam", "obj_ids", "T_world_obj", "masks_visib", "masks_full"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _copy_scene(src: Path, dst: Path) -> None:
    """Copy a scene the way the generator publishes one: into a hidden folder, then one rename."""
    staging = dst.parent.parent / ".tmp" / f"{dst.name}-{os.getpid()}"
    shutil.copytree(src, staging)
    dst.parent.mkdir(parents=True, exist_ok=True)
    os.rename(staging, dst)


# -- dataset -----------------------------------------------------------------------------------


def test_scene_source_of_a_dataset(dataset, scene, tmp_path):
    source = SceneSource(dataset)
    assert isinstance(source, FrameSource)
    assert source.frame_ids() == [SCENE_ID] and source.name == f"dataset {dataset.name}"
    assert source.rig == "fixcam" and source.root == dataset and not source.generate_missing  # dataset_info.json
    _assert_same_scene(source.load(SCENE_ID), scene)
    start = time.monotonic()
    assert source.wait_new(0.1) is None
    assert time.monotonic() - start >= 0.09
    assert SceneSource(dataset, split="train").frame_ids() == []
    assert SceneSource(dataset, split="test", name="tiny").frame_ids() == [SCENE_ID]
    source.close()
    start = time.monotonic()
    assert source.wait_new(5.0) is None and time.monotonic() - start < 1.0  # closed: no wait

    # An incomplete scene (a mask missing) is not a frame.
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    broken = fmt.scene_dir(copy, 19)
    shutil.copytree(fmt.scene_dir(dataset, SCENE_ID), broken)
    (broken / "mask" / "000001_000003.png").unlink()
    assert SceneSource(copy).frame_ids() == [SCENE_ID]
    with pytest.raises(SceneError, match="scene 19 is not a complete scene"):
        SceneSource(copy).load(19)
    with pytest.raises(ValueError, match="root must be an existing directory"):
        SceneSource(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="split must be None, 'train' or 'test'"):
        SceneSource(dataset, split="val")
    with pytest.raises(ValueError, match="timeout_s must be a finite number >= 0"):
        SceneSource(dataset).wait_new(-1.0)


def test_scene_source_of_a_cache_generates_a_missing_scene_once(dataset, scene, tmp_path):
    cache = SceneSource.cache(tmp_path / "cache", "fixcam", 20)
    assert cache.frame_ids() == list(range(20)) and cache.name == "fixcam" and cache.generate_missing
    assert not (tmp_path / "cache").exists()  # nothing is made before a scene is asked for
    assert not cache.has_scene(SCENE_ID)
    results = []
    threads = [threading.Thread(target=lambda: results.append(cache.load(SCENE_ID))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert cache.generated == [SCENE_ID] and cache.has_scene(SCENE_ID)  # two threads, one generation
    for record in results:
        _assert_same_scene(record, scene)  # what the generator writes into a dataset
    with pytest.raises(SceneError, match="scene 20 is not a complete scene of fixcam"):
        cache.load(20)
    with pytest.raises(ValueError, match="rig must be one of"):
        SceneSource.cache(tmp_path, "nocam", 5)


def test_scene_source_of_records(scene):
    source = SceneSource.from_records({7: scene, 3: scene}, name="memory")
    assert source.frame_ids() == [3, 7] and source.root is None and source.has_scene(7) and not source.has_scene(5)
    assert source.load(7) is scene
    with pytest.raises(SceneError, match="scene 5 is not a complete scene of memory"):
        source.load(5)
    with pytest.raises(ValueError, match="records must hold at least one scene"):
        SceneSource.from_records({})
    with pytest.raises(ValueError, match=r"records\[1\] must be a SceneRecord"):
        SceneSource.from_records({1: "scene"})


# -- watched folder ----------------------------------------------------------------------------


def test_folder_source_announces_each_new_scene_once(dataset, scene, tmp_path):
    src = fmt.scene_dir(dataset, SCENE_ID)
    watch = tmp_path / "watch"
    shutil.copytree(src, watch / "train" / "000008")  # present before the start
    source = FolderSource(watch, poll_s=0.05)
    try:
        assert source.frame_ids() == [8]
        assert source.wait_new(0.2) is None  # existing scenes are not announced

        # Ignored: a complete scene still in the generator's hidden staging folder, a half-written
        # scene (JSON files but no images), and a complete-looking scene with a corrupt image.
        shutil.copytree(src, watch / ".tmp" / "000011-4242")
        half = watch / "train" / "000012"
        half.mkdir(parents=True)
        for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
            shutil.copy(src / name, half / name)
        corrupt = watch / "train" / "000013"
        shutil.copytree(src, corrupt)
        (corrupt / "rgb" / "000002.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
        assert source.wait_new(0.5) is None
        assert len(source.errors) == 1 and source.errors[0].path == corrupt
        assert "000002.png" in source.errors[0].message

        # Two scenes arrive one after the other: each is announced once, in arrival order.
        _copy_scene(src, watch / "test" / "000021")
        assert source.wait_new(5.0) == 21
        _copy_scene(src, watch / "test" / "000019")
        assert source.wait_new(5.0) == 19
        assert source.wait_new(0.3) is None
        assert source.frame_ids() == [8, 19, 21]
        loaded = source.load(19)
        _assert_same_scene(dataclasses.replace(loaded, scene_id=SCENE_ID), scene)
        assert loaded.scene_id == 19
        assert len(source.errors) == 1  # the corrupt scene is reported once, not at every poll

        # Repairing the corrupt scene makes it arrive.
        shutil.copy(src / "rgb" / "000002.png", corrupt / "rgb" / "000002.png")
        assert source.wait_new(5.0) == 13
        with pytest.raises(ValueError, match="scene 12 has not arrived"):
            source.load(12)
    finally:
        source.close()
    assert not source._thread.is_alive()
    start = time.monotonic()
    assert source.wait_new(5.0) is None and time.monotonic() - start < 1.0


def test_folder_source_threads_and_existing_scenes(dataset, tmp_path):
    src = fmt.scene_dir(dataset, SCENE_ID)
    watch = tmp_path / "flat"
    shutil.copytree(src, watch / "000003")  # a flat folder of scenes works too
    with FolderSource(watch, poll_s=0.05, include_existing=True) as source:
        assert source.wait_new(1.0) == 3
        got: list[int | None] = []
        lock = threading.Lock()

        def consumer() -> None:
            value = source.wait_new(5.0)
            with lock:
                got.append(value)

        threads = [threading.Thread(target=consumer) for _ in range(3)]
        for t in threads:
            t.start()
        for scene_id in (30, 31):
            staging = tmp_path / f"staging{scene_id}"
            shutil.copytree(src, staging)
            os.rename(staging, watch / f"{scene_id:06d}")
        deadline = time.monotonic() + 10.0
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
    for t in threads:  # close() released the waiter that got nothing
        t.join(5.0)
    # Two arrivals, three waiting threads: each id handed out once, the third gets None.
    assert sorted(x for x in got if x is not None) == [30, 31] and got.count(None) == 1
    with pytest.raises(ValueError, match="poll_s must be a finite number > 0"):
        FolderSource(watch, poll_s=0)


# -- simulated live cameras --------------------------------------------------------------------


def _bounce(steps: int, step_deg: float, amplitude_deg: float) -> list[float]:
    """Reference for the swing: walk by step_deg, reflecting at +-amplitude_deg."""
    pos, direction, out = 0.0, 1.0, [0.0]
    for _ in range(steps):
        pos += direction * step_deg
        if pos > amplitude_deg:
            pos, direction = 2 * amplitude_deg - pos, -1.0
        elif pos < -amplitude_deg:
            pos, direction = -2 * amplitude_deg - pos, 1.0
        out.append(pos)
    return out


def test_simulated_cameras_swing_smoothly(scene, models):
    source = SimulatedLiveSource(scene, models, deg_per_step=2.0, max_swing_deg=9.0)
    pivot = scene.T_world_obj[:, :3, 3].mean(axis=0)
    start = scene.T_world_cam
    steps = 30
    expected = _bounce(steps, 2.0, 9.0)
    poses = [source.camera_poses(n)[0] for n in range(steps + 1)]
    np.testing.assert_allclose(poses[0], start, atol=1e-12)
    for v in range(scene.num_views):
        sign = 1.0 if v % 2 == 0 else -1.0
        c0 = start[v, :3, 3] - pivot
        radius = np.hypot(c0[0], c0[1])
        azimuth0 = math.atan2(c0[1], c0[0])
        for n in range(steps + 1):
            c = poses[n][v, :3, 3] - pivot
            # The centre stays on its horizontal circle about the pivot's vertical axis...
            assert np.hypot(c[0], c[1]) == pytest.approx(radius, abs=1e-9)
            assert c[2] == pytest.approx(c0[2], abs=1e-9)
            # ...at the bouncing azimuth offset, and the camera turns with it (keeps looking in).
            offset = math.degrees(math.remainder(math.atan2(c[1], c[0]) - azimuth0, 2 * math.pi))
            assert offset == pytest.approx(sign * expected[n], abs=1e-9)
            turn = math.degrees(float(rotation_angle_rad(poses[n][v, :3, :3], start[v, :3, :3])))
            assert turn == pytest.approx(abs(expected[n]), abs=1e-6)
            if n:
                step = math.degrees(float(rotation_angle_rad(poses[n][v, :3, :3], poses[n - 1][v, :3, :3])))
                assert step == pytest.approx(abs(expected[n] - expected[n - 1]), abs=1e-6)
                assert step <= 2.0 + 1e-9
                moved = np.linalg.norm(poses[n][v, :3, 3] - poses[n - 1][v, :3, 3])
                assert moved == pytest.approx(2 * radius * math.sin(math.radians(step) / 2), abs=1e-9)
    # A full orbit when unbounded; nominal poses keep their offset from the true ones.
    orbit = SimulatedLiveSource(scene, models, deg_per_step=90.0, max_swing_deg=None)
    np.testing.assert_allclose(orbit.camera_poses(4)[0], start, atol=1e-9)
    nominal = perturb_transform(start, 0.03, 0.01, np.random.default_rng(0))
    wiggle = SimulatedLiveSource(dataclasses.replace(scene, T_world_cam_nominal=nominal), models)
    true_7, nominal_7 = wiggle.camera_poses(7)
    np.testing.assert_allclose(invert_transform(true_7) @ nominal_7, invert_transform(start) @ nominal, atol=1e-9)
    np.testing.assert_allclose(source.camera_poses(3)[1], source.camera_poses(3)[0])  # FixCam: nominal = true
    no_nominal = SimulatedLiveSource(dataclasses.replace(scene, T_world_cam_nominal=None), models)
    assert no_nominal.camera_poses(3)[1] is None


def test_simulated_live_frames(dataset, models):
    scene = fmt.load_scene(fmt.scene_dir(dataset, SCENE_ID), views=[0, 1])  # two views: half the render time
    source = SimulatedLiveSource(scene, models, deg_per_step=3.0, cache_size=1)
    assert isinstance(source, FrameSource) and source.frame_ids() == [0]
    assert source.wait_new(0.0) == 1
    f1 = source.load(1)
    # Any thread may ask for the next frame (the OpenGL context is released after each render).
    result: list[int | None] = []
    worker = threading.Thread(target=lambda: result.append(source.wait_new(0.0)))
    worker.start()
    worker.join(60.0)
    assert result == [2] and source.frame_ids() == [0, 1, 2]
    f2 = source.load(2)

    np.testing.assert_array_equal(f2.obj_ids, scene.obj_ids)
    np.testing.assert_array_equal(f2.T_world_obj, scene.T_world_obj)
    np.testing.assert_allclose(f1.T_world_cam, source.camera_poses(1)[0])
    np.testing.assert_allclose(f2.T_world_cam, source.camera_poses(2)[0])
    angle = np.degrees(rotation_angle_rad(f2.T_world_cam[:, :3, :3], f1.T_world_cam[:, :3, :3]))
    np.testing.assert_allclose(angle, 3.0, atol=1e-6)
    assert np.abs(f1.rgb.astype(int) - f2.rgb.astype(int)).mean() > 1.0  # the images move
    assert (f1.masks_visib != f2.masks_visib).sum() > 1000

    # Depth at each object's visible pixels lies on the model surface under the NEW true poses.
    checked = 0
    for k, obj_id in enumerate(f2.obj_ids):
        model = next(m for m in models if m.obj_id == obj_id)
        surface = cKDTree(trimesh.sample.sample_surface(model.mesh, 30_000, seed=k)[0])
        for v in range(f2.num_views):
            if f2.masks_visib[v, k].sum() < 300:
                continue
            points_cam, _ = backproject_depth(np.where(f2.masks_visib[v, k], f2.depth_m[v], 0.0), f2.intrinsics)
            points_obj = transform_points(invert_transform(f2.T_world_obj[k]) @ f2.T_world_cam[v], points_cam)
            dist, _ = surface.query(points_obj)
            assert np.median(dist) < 2e-3, (model.name, v, np.median(dist))
            checked += 1
    assert checked >= 8

    again = source.load(1)  # evicted (cache_size=1): rendered again, identically
    assert again is not f1
    _assert_same_scene(again, f1)
    with pytest.raises(ValueError, match=r"frame_id must be an int in 0..2"):
        source.load(3)
    source.close()
    assert source.wait_new(0.0) is None


def test_simulated_frame_zero_reproduces_the_dataset(dataset, models):
    # With the generator's environment and antialiasing, the start poses give the stored images.
    from mv6d.data.generate import dataset_models_dir
    from mv6d.data.models import load_object_models

    scene = fmt.load_scene(fmt.scene_dir(dataset, SCENE_ID), views=[2])
    render_models = load_object_models(dataset_models_dir(dataset))  # the textures it was rendered with
    source = SimulatedLiveSource(scene, render_models, environment=dataset_environment("fixcam", SCENE_ID), msaa=True)
    f0 = source.load(0)
    np.testing.assert_array_equal(f0.masks_visib, scene.masks_visib)
    np.testing.assert_array_equal(f0.masks_full, scene.masks_full)
    valid = scene.depth_m > 0
    np.testing.assert_array_equal(f0.depth_m > 0, valid)
    assert np.abs(f0.depth_m[valid] - scene.depth_m[valid]).max() < 1e-4  # PNGs store 0.1 mm steps
    assert np.abs(f0.rgb.astype(int) - scene.rgb.astype(int)).mean() < 0.5
    source.close()


def test_simulated_source_validates(scene, models):
    with pytest.raises(ValueError, match="deg_per_step must be a finite number > 0"):
        SimulatedLiveSource(scene, models, deg_per_step=0.0)
    with pytest.raises(ValueError, match="max_swing_deg must be None or a finite number > 0"):
        SimulatedLiveSource(scene, models, max_swing_deg=-1.0)
    with pytest.raises(ValueError, match=r"models lack obj_id\(s\) \[11\]"):
        SimulatedLiveSource(scene, models[:10])
    with pytest.raises(ValueError, match="scene must be a SceneRecord"):
        SimulatedLiveSource("scene", models)
    with pytest.raises(ValueError, match="pivot_world must be 3 finite numbers"):
        SimulatedLiveSource(scene, models, pivot_world=[0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="step must be an int >= 0"):
        SimulatedLiveSource(scene, models).camera_poses(-1)


def test_the_launchers_live_cameras_render_with_the_datasets_textures(dataset, models, monkeypatch):
    """``launch.py --live`` re-renders a scene of a real-texture dataset with those textures,
    not with the project's procedural models (``models``): frame 0 looks like the stored images
    (within the antialiasing, which the live source leaves off)."""
    from workbench.launcher import _live_source_maker

    scene = fmt.load_scene(fmt.scene_dir(dataset, SCENE_ID), views=[2])
    sources = {"fixcam": SceneSource(dataset, name="fixcam")}
    live = _live_source_maker(sources, models)(scene, "fixcam")
    try:
        f0 = live.load(0)
        np.testing.assert_array_equal(f0.masks_visib, scene.masks_visib)
        assert np.abs(f0.rgb.astype(int) - scene.rgb.astype(int)).mean() < 3.0
    finally:
        live.close()
    # the launcher hands over the first dataset's models it loaded for scoring: not read again
    looks = gen.dataset_looks(dataset)

    def no_reload(*args, **kwargs):
        raise AssertionError("the dataset's models were loaded again")

    with monkeypatch.context() as patched:
        patched.setattr("mv6d.data.models.load_object_models", no_reload)
        reused = _live_source_maker(sources, models, looks)(scene, "fixcam")
    try:
        assert {id(m) for m in reused._models} <= {id(m) for m in looks}
    finally:
        reused.close()
    wrong = SimulatedLiveSource(scene, models, environment=dataset_environment("fixcam", SCENE_ID))
    try:  # the procedural colours differ: what the check above tells apart
        assert np.abs(wrong.load(0).rgb.astype(int) - scene.rgb.astype(int)).mean() > 5.0
    finally:
        wrong.close()
