"""The dataset generator on real renders: determinism, resumability, kill safety, geometry."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mv6d.data import format as fmt
from mv6d.data import generate as gen
from mv6d.geometry.camera import backproject_depth
from mv6d.geometry.se3 import transform_points

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fixcam_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fixcam")
    report = gen.generate_dataset("fixcam", [7], root, workers=1, progress=False)
    assert report.written == [7] and not report.failed
    return root


@pytest.fixture(scope="module")
def wigglecam_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("wigglecam")
    report = gen.generate_dataset("wigglecam", [7], root, workers=1, progress=False)
    assert report.written == [7] and not report.failed
    return root


def _files(scene_path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(scene_path)): p.read_bytes() for p in sorted(scene_path.rglob("*")) if p.is_file()}


def test_parse_scene_range():
    assert gen.parse_scene_range("0:3") == [0, 1, 2]
    assert gen.parse_scene_range("5,1:3") == [1, 2, 5]
    for bad in ("3:3", "a:b", "-1", "1:"):
        with pytest.raises(ValueError, match="scene"):
            gen.parse_scene_range(bad)


def test_dataset_files_and_rerun_skips(fixcam_root):
    assert (fixcam_root / "camera.json").is_file()
    # The default texture set, the real YCB scans: recorded by name, not copied (a BOP models
    # folder would be copied into models/).
    from mv6d.data.models import REAL_TEXTURES_DIR

    assert json.loads((fixcam_root / "dataset_info.json").read_text())["models"] == "assets/ycb_google16k"
    assert gen.dataset_models_dir(fixcam_root) == REAL_TEXTURES_DIR and not (fixcam_root / "models").exists()
    assert fmt.load_split_json(fixcam_root) == {"train": [7], "test": []}
    assert fmt.is_complete_scene(fmt.scene_dir(fixcam_root, 7))
    assert not (fixcam_root / ".tmp").exists()
    before = _files(fmt.scene_dir(fixcam_root, 7))
    report = gen.generate_dataset("fixcam", [7], fixcam_root, workers=1, progress=False)
    assert report.skipped == [7] and report.written == []
    assert _files(fmt.scene_dir(fixcam_root, 7)) == before


def test_completing_a_dataset_of_another_rig_is_refused(fixcam_root):
    before = (fixcam_root / "dataset_info.json").read_text()
    with pytest.raises(ValueError, match="holds scenes of another rig .*choose another --out"):
        gen.generate_dataset("wigglecam", [8], fixcam_root, workers=1, progress=False)
    assert (fixcam_root / "dataset_info.json").read_text() == before
    assert not fmt.scene_dir(fixcam_root, 8).exists()


def test_scene_is_byte_identical_across_runs_and_worker_pools(fixcam_root, tmp_path):
    # A second run in a pool of worker processes must give the very same files.
    report = gen.generate_dataset("fixcam", [7], tmp_path, workers=2, progress=False)
    assert report.written == [7]
    first, second = _files(fmt.scene_dir(fixcam_root, 7)), _files(fmt.scene_dir(tmp_path, 7))
    assert first.keys() == second.keys()
    different = [name for name in first if first[name] != second[name]]
    assert not different


def _object_points_world(scene: fmt.SceneRecord, view: int, k: int, poses: np.ndarray) -> np.ndarray:
    depth = np.where(scene.masks_visib[view, k], scene.depth_m[view], 0.0)
    points_cam, _ = backproject_depth(depth, scene.intrinsics)
    return transform_points(poses[view], points_cam)


def _median_cross_view_distance(scene: fmt.SceneRecord, poses: np.ndarray, min_px: int = 400) -> dict[int, float]:
    """Per object seen well in two views: median distance from view-b points to view-a points."""
    out = {}
    for k, obj_id in enumerate(scene.obj_ids):
        seen = [v for v in range(scene.num_views) if scene.masks_visib[v, k].sum() >= min_px]
        dists = []
        for a in seen:
            for b in seen:
                if a < b:
                    tree = cKDTree(_object_points_world(scene, a, k, poses))
                    dists.append(np.median(tree.query(_object_points_world(scene, b, k, poses))[0]))
        if dists:
            out[int(obj_id)] = float(np.median(dists))
    return out


def test_true_poses_align_objects_across_views(fixcam_root):
    scene = fmt.load_scene(fmt.scene_dir(fixcam_root, 7))
    medians = _median_cross_view_distance(scene, scene.T_world_cam)
    assert len(medians) >= 5, medians
    # Two views see different sides of an object, so only the overlap matches: the median over a
    # view's points is small where geometry is shared, and the pixel footprint is ~1.3 mm.
    assert np.median(list(medians.values())) < 3e-3, medians


def test_wigglecam_renders_with_the_offset_poses_and_stores_the_nominal_ones(wigglecam_root):
    from mv6d.data.synth.rigs import RIGS, sample_cameras, scene_rng

    scene = fmt.load_scene(fmt.scene_dir(wigglecam_root, 7))
    expected = sample_cameras(RIGS["wigglecam"], scene_rng("wigglecam", 7))
    np.testing.assert_allclose(scene.T_world_cam, expected.T_world_cam_true, atol=1e-6)
    np.testing.assert_allclose(scene.T_world_cam_nominal, expected.T_world_cam_nominal, atol=1e-6)
    # only the centres move (the rig keeps the orientation), each camera by its own offset
    np.testing.assert_allclose(scene.T_world_cam[:, :3, :3], scene.T_world_cam_nominal[:, :3, :3], atol=1e-6)
    offsets = scene.T_world_cam[:, :3, 3] - scene.T_world_cam_nominal[:, :3, 3]
    assert (np.linalg.norm(offsets, axis=1) > 1e-4).all() and len({tuple(np.round(o, 6)) for o in offsets}) == 3
    # the images are rendered from the true (offset) poses: they align the views' object points
    assert np.median(list(_median_cross_view_distance(scene, scene.T_world_cam).values())) < 3e-3


def test_failing_scene_is_reported_and_run_goes_on(tmp_path, monkeypatch):
    import mv6d.data.synth.scene as scene_module

    real = scene_module.synthesize_scene

    def flaky(rig_name, scene_id, *args, **kwargs):
        if scene_id == 1:
            raise RuntimeError("objects kept falling out of the bowl")
        return real(rig_name, scene_id, *args, **kwargs)

    monkeypatch.setattr(scene_module, "synthesize_scene", flaky)
    report = gen.generate_dataset("fixcam", [0, 1], tmp_path, workers=1, progress=False)
    assert report.written == [0]
    assert "falling out of the bowl" in report.failed[1]
    assert not fmt.scene_dir(tmp_path, 1).exists()
    assert not (tmp_path / ".tmp").exists()


def test_kill_then_rerun_leaves_only_complete_scenes(tmp_path):
    root = tmp_path / "ds"
    cmd = [sys.executable, "-m", "mv6d", "generate", "--rig", "fixcam", "--scenes", "0:3", "--out", str(root), "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        # Kill while the second scene is being made: the first one is in place, .tmp holds the next.
        while time.monotonic() < deadline and not (root / "train" / "000000").is_dir():
            time.sleep(0.2)
        assert (root / "train" / "000000").is_dir(), "the generator wrote no scene in time"
        time.sleep(1.0)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    for scene_path in (root / "train").iterdir():
        assert fmt.is_complete_scene(scene_path), f"half scene left by the kill: {scene_path}"

    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "mean visible fraction per object" in out.stdout or "already complete" in out.stdout
    for scene_id in range(3):
        scene = fmt.load_scene(fmt.scene_dir(root, scene_id))
        assert scene.num_views == 3 and len(scene.obj_ids) == 11
    assert not (root / ".tmp").exists()


def test_real_textures_render_the_objects_in_the_scans_colours(fixcam_root, tmp_path, models, renderer):
    # The texture sets are one geometry: rendered at the same poses, the depth and masks agree and
    # only the objects' colours change.
    from mv6d.data.models import DEFAULT_TEXTURES, REAL_TEXTURES_DIR, load_object_models

    scene = fmt.load_scene(fmt.scene_dir(fixcam_root, 7), scene_id=7)
    real = {m.obj_id: m for m in load_object_models(REAL_TEXTURES_DIR)}
    procedural = {m.obj_id: m for m in models}
    ids = [int(o) for o in scene.obj_ids]
    a = renderer.render([procedural[o] for o in ids], scene.T_world_obj, scene.T_world_cam, environment=None)
    b = renderer.render([real[o] for o in ids], scene.T_world_obj, scene.T_world_cam, environment=None)
    np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-4)
    on = a.depth_m > 0
    assert (a.masks_visib == b.masks_visib).mean() > 0.999
    objects = a.masks_visib.any(axis=1)  # (V, H, W): pixels of any object
    diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).sum(axis=-1)
    assert (diff[objects] > 60).mean() > 0.3  # the objects changed colour ...
    assert (diff[on & ~objects] > 10).mean() < 0.01  # ... the bowl did not
    # A dataset of the other set names it; the scene holds the same objects (drawn before the
    # physics; the poses differ: the scans' vertices differ from the BOP meshes' in the last
    # float32 bits, and the drop is chaotic).
    other = "real" if DEFAULT_TEXTURES == "procedural" else "procedural"
    report = gen.generate_dataset("fixcam", [7], tmp_path, workers=1, progress=False, textures=other)
    assert report.written == [7] and not report.failed
    info = json.loads((tmp_path / "dataset_info.json").read_text())
    assert info["models"] == {"real": "assets/ycb_google16k", "procedural": "assets/models"}[other]
    assert list(fmt.load_scene(fmt.scene_dir(tmp_path, 7), scene_id=7).obj_ids) == ids


def test_texture_sets_are_not_mixed_and_bad_names_are_refused(fixcam_root, tmp_path):
    from mv6d.data.models import DEFAULT_TEXTURES

    other = "real" if DEFAULT_TEXTURES == "procedural" else "procedural"
    before = (fixcam_root / "dataset_info.json").read_text()
    with pytest.raises(ValueError, match=r"holds scenes of another models folder \(texture set\)"):
        gen.generate_dataset("fixcam", [8], fixcam_root, workers=1, progress=False, textures=other)
    assert (fixcam_root / "dataset_info.json").read_text() == before and not fmt.scene_dir(fixcam_root, 8).exists()
    with pytest.raises(ValueError, match="unknown texture set 'shiny'"):
        gen.render_models_dir(textures="shiny")
    with pytest.raises(ValueError, match="not both"):
        gen.render_models_dir(tmp_path, textures="real")


def test_any_bop_object_set_is_rendered_with_its_own_ids(tmp_path, capsys):
    """An unnamed BOP models folder of more than 11 objects with ids of its own."""
    import json
    import shutil

    from mv6d.cli.generate import generate
    from mv6d.data.layouts import open_dataset

    source = Path(__file__).resolve().parents[1] / "assets" / "models"
    info = json.loads((source / "models_info.json").read_text())
    models = tmp_path / "models"
    models.mkdir()
    table = {}
    for i, key in enumerate(sorted(info, key=int) + ["1"]):  # 12 objects: the 11 and a second can
        entry = {k: v for k, v in info[key].items() if k != "name"}
        table[str(100 + i)] = entry
        shutil.copyfile(source / f"obj_{int(key):06d}.ply", models / f"obj_{100 + i:06d}.ply")
    (models / "models_info.json").write_text(json.dumps(table))
    assert generate(rig="fixcam", scenes="0", out=tmp_path / "data", workers=1, models=models) == 0
    printed = capsys.readouterr().out
    assert "111 obj_000111" in printed  # each object by its own id and BOP name
    record = open_dataset(tmp_path / "data").load(0)
    assert sorted(record.obj_ids.tolist()) == list(range(100, 112))
    assert (tmp_path / "data" / "models" / "obj_000111.ply").is_file()
