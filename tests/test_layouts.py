"""Dataset layouts (mv6d/data/layouts.py): fixtures rendered by the generator in each BOP layout
(mv6d generate --layout) go through the readers a user's data would, and agree with the
generator's ground truth; bad layouts fail with one message naming the file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mv6d.data.bop_fixtures import SENSORS, TIMESTAMPS, generate_layout
from mv6d.data.bop_reader import read_tables
from mv6d.data.format import pose_from_bop
from mv6d.data.layouts import PBR_VIEWS, open_dataset
from mv6d.data.models import load_object_models
from mv6d.geometry.se3 import invert_transform
from layout_fixtures import model_subset


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    """One scene of each layout, rendered with the project's models (3 of them, to be quick)."""
    root = tmp_path_factory.mktemp("layouts")
    # master chef can, mustard bottle and power drill (MV-YCB 11, YCB-V 15)
    models = model_subset(root / "models-3", [1, 5, 11])
    out = {}
    for layout in ("bop-pbr", "bop-video", "bop-multisensor"):
        out[layout] = root / layout
        generate_layout(layout, [0], out[layout], models_dir=models, workers=1)
    return out


def _surface_errors_mm(record, models) -> list[float]:
    """Median distance of each object's depth points (per view) to its mesh, at its GT pose."""
    K = record.intrinsics
    errors = []
    for v in range(record.num_views):
        depth = record.depth_m[v]
        for k, obj_id in enumerate(record.obj_ids):
            rows, cols = np.nonzero(record.masks_visib[v, k] & (depth > 0))
            if len(rows) < 50:
                continue
            z = depth[rows, cols]
            cam = np.stack([(cols - K.cx) / K.fx * z, (rows - K.cy) / K.fy * z, z, np.ones_like(z)], 1)
            obj = (cam @ (invert_transform(record.T_world_obj[k]) @ record.T_world_cam[v]).T)[:, :3]
            surface, _ = trimesh.sample.sample_surface(models[int(obj_id)].mesh, 100_000, seed=0)
            errors.append(1000 * float(np.median(cKDTree(surface).query(obj[::4])[0])))
    return errors


@pytest.mark.parametrize("layout", ["bop-pbr", "bop-video", "bop-multisensor"])
def test_each_layout_round_trips(fixtures, layout):
    dataset = open_dataset(fixtures[layout])
    assert dataset.layout == layout and layout[4:] in dataset.describe()
    ids = dataset.scene_ids("all")
    expected_views = {"bop-pbr": PBR_VIEWS, "bop-video": 5, "bop-multisensor": len(SENSORS)}[layout]
    assert ids == ([0] if layout != "bop-multisensor" else list(range(TIMESTAMPS)))
    record = dataset.load(ids[0])
    assert record.num_views == expected_views
    # YCB-V numbering: the drill is 15; the models folder written beside the scenes says so too
    assert sorted(record.obj_ids) == [1, 5, 15] and (fixtures[layout] / "models" / "obj_000015.ply").is_file()
    models = {m.obj_id: m for m in load_object_models(dataset.models_dir)}
    errors = _surface_errors_mm(record, models)
    assert len(errors) >= record.num_views and np.median(errors) < 2.0, errors


@pytest.mark.parametrize("layout", ["bop-pbr", "bop-video"])
def test_every_object_world_pose_agrees_across_views(fixtures, layout):
    folder = next(p for p in (fixtures[layout] / ("train_pbr" if layout == "bop-pbr" else "test")).iterdir())
    cameras, gts = read_tables(folder)
    poses: dict[int, list[np.ndarray]] = {}
    for im, entries in gts.items():
        T_world_cam = invert_transform(pose_from_bop(cameras[im]["cam_R_w2c"], cameras[im]["cam_t_w2c"]))
        for g in entries:
            poses.setdefault(g["obj_id"], []).append(T_world_cam @ pose_from_bop(g["cam_R_m2c"], g["cam_t_m2c"]))
    for obj_id, Ts in poses.items():
        spread = max(np.linalg.norm(T[:3, 3] - Ts[0][:3, 3]) for T in Ts)
        assert spread < 1e-4, (obj_id, spread)  # 0.1 mm: the files' rounding


def test_pbr_chunks_group_25_images_per_arrangement(fixtures):
    folder = fixtures["bop-pbr"] / "train_pbr" / "000000"
    assert len(list((folder / "rgb").glob("*.jpg"))) == PBR_VIEWS  # JPEG, as BlenderProc writes
    split_folder = open_dataset(fixtures["bop-pbr"] / "train_pbr")  # a split folder as --data
    assert split_folder.scene_ids("train") == [0] and split_folder.models_dir == fixtures["bop-pbr"] / "models"


def test_multisensor_views_are_resampled_into_the_first_camera(fixtures):
    dataset = open_dataset(fixtures["bop-multisensor"])
    record = dataset.load(0)
    assert record.intrinsics == SENSORS["cam1"]
    assert record.depth_m.shape == (2, 480, 640)
    # the 1280x720 view (narrower vertically) resampled: it still sees most of what cam1 sees
    seen = (record.depth_m > 0).mean(axis=(1, 2))
    assert seen[1] > 0.6 * seen[0], seen
    assert (record.depth_m[1, :40] == 0).all()  # above cam2's field of view: nothing
    one = dataset.load(0, views=[1])
    np.testing.assert_array_equal(one.depth_m[0], record.depth_m[1])


def test_missing_world_poses_need_an_anchor(tmp_path, fixtures):
    video = tmp_path / "video"
    shutil.copytree(fixtures["bop-video"], video)
    scene = video / "test" / "000000"
    cameras = json.loads((scene / "scene_camera.json").read_text())
    for camera in cameras.values():
        del camera["cam_R_w2c"], camera["cam_t_w2c"]
    (scene / "scene_camera.json").write_text(json.dumps(cameras))
    with pytest.raises(ValueError, match="no world camera poses.*--anchor-obj-id ID, anchor_obj_id=ID"):
        open_dataset(video).load(0)
    anchored = open_dataset(video, anchor_obj_id=15).load(0)  # the drill, static, defines the world
    assert anchored.num_views == 5
    # The command lines take it as --anchor-obj-id: show-scene, and the workbench's source.
    from mv6d.cli.show_scene import show_scene
    from workbench.launcher import open_source

    with pytest.raises(SystemExit, match="--anchor-obj-id"):
        show_scene(video, scene=0, out=tmp_path / "sheet.png")
    assert show_scene(video, scene=0, out=tmp_path / "sheet.png", anchor_obj_id=15) == 0
    assert (tmp_path / "sheet.png").stat().st_size > 0
    source = open_source(video, "movingcam", 0, anchor_obj_id=15)
    assert source.load(0).num_views == 5


def test_mixed_aspect_ratios_are_refused_naming_the_file(tmp_path, fixtures):
    ms = tmp_path / "ms"
    shutil.copytree(fixtures["bop-multisensor"], ms)
    depth = ms / "test" / "000000" / "depth_cam2" / "000000.png"
    cv2.imwrite(str(depth), np.zeros((480, 640), np.uint16) + 7000)  # 4:3 depth for a 16:9 colour image
    with pytest.raises(ValueError, match=r"depth_cam2/000000.png is 640x480 but its colour image is 1280x720"):
        open_dataset(ms).load(0)
    # one scale factor is a registered depth image at another resolution: resized
    cv2.imwrite(str(depth), np.zeros((360, 640), np.uint16) + 7000)
    assert open_dataset(ms).load(0).num_views == 2


def test_bad_roots_say_what_was_looked_for(tmp_path, fixtures):
    with pytest.raises(ValueError, match="does not exist"):
        open_dataset(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="is not a dataset root: no split.json .* and found no BOP scenes"):
        open_dataset(tmp_path / "empty")
    with pytest.raises(ValueError, match="--layout must be one of"):
        open_dataset(fixtures["bop-video"], layout="bop-lidar")
    ms = tmp_path / "ms"
    shutil.copytree(fixtures["bop-multisensor"], ms)
    table = ms / "test" / "000000" / "scene_camera_cam2.json"
    cameras = json.loads(table.read_text())
    cameras["7"] = cameras["0"]
    table.write_text(json.dumps(cameras))
    with pytest.raises(ValueError, match=r"scene_camera_cam2.json: images \[7\] have no counterpart"):
        open_dataset(ms)


def test_a_failed_fixture_leaves_nothing_behind(tmp_path):
    with pytest.raises(ValueError, match="--layout must be one of"):
        generate_layout("bop-lidar", [0], tmp_path / "out")
    assert not (tmp_path / "out").exists()
