"""The workbench without a browser: worker coalescing, state and actions, layer functions, and the app's reactions."""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time

import numpy as np
import pytest
import trimesh

from mv6d.data.camera_noise import CameraPoseNoise
from mv6d.data.objects import CLASS_OBJ_IDS, label_of_obj_id
from mv6d.geometry.se3 import quat_wxyz_to_matrix
from mv6d.pose.voting import InferenceConfig
from workbench import actions
from workbench.layers import (
    CLASS_COLOURS,
    COLOUR_MODES,
    KEYPOINT_COLOURS,
    decimate_mesh,
    metrics_markdown,
    point_colours,
    pose_to_viser,
    raw_view_cloud,
    vote_errors,
    vote_segments,
    wire_faces,
)
from workbench.sources import SceneSource
from workbench.state import ALL_OBJECTS, NOISE_ALL, NOISE_NOT_REF, WorkbenchState
from workbench.worker import LatestWorker

# -- worker ---------------------------------------------------------------------------------------


def test_worker_runs_only_the_latest_request():
    seen, busy = [], []
    gate = threading.Event()

    def handler(x: int) -> None:
        if x == 0:
            gate.wait(5)
        seen.append(x)

    worker = LatestWorker(handler, on_busy=busy.append)
    worker.submit(0)
    time.sleep(0.05)  # 0 is running and blocked
    for x in range(1, 20):
        worker.submit(x)
    gate.set()
    assert worker.wait_idle(5)
    assert seen == [0, 19]
    assert busy == [True, False]
    assert worker.submitted == 20 and worker.completed == 2
    worker.close()


def test_worker_survives_a_failing_request():
    errors, seen = [], []

    def handler(x: int) -> None:
        if x < 0:
            raise RuntimeError("boom")
        seen.append(x)

    worker = LatestWorker(handler, on_error=errors.append)
    worker.submit(-1)
    assert worker.wait_idle(5)
    worker.submit(3)
    assert worker.wait_idle(5)
    assert seen == [3] and [str(e) for e in errors] == ["boom"]
    worker.close()
    with pytest.raises(RuntimeError, match="closed"):
        worker.submit(1)


def test_worker_keeps_the_latest_request_of_each_slot_in_turn():
    seen = []
    gate = threading.Event()

    def handler(x: str) -> None:
        if x == "block":
            gate.wait(5)
        seen.append(x)

    worker = LatestWorker(handler)
    worker.submit("block", slot="run")
    time.sleep(0.05)  # running and blocked
    worker.submit("run 1", slot="run")
    worker.submit("sweep", slot="sweep")
    worker.submit("run 2", slot="run")  # replaces run 1, which keeps its turn before the sweep
    gate.set()
    assert worker.wait_idle(5)
    assert seen == ["block", "run 2", "sweep"]
    worker.close()


# -- state and actions ---------------------------------------------------------------------------

CATALOG = {"a": [3, 5, 9], "b": [5, 7]}


def test_navigation_actions_validate_and_keep_the_settings():
    state = actions.initial_state(CATALOG, "a", 5, views=(0, 2), refine_steps=2)
    state = actions.set_noise(state, sigma_t_m=0.01)
    state = actions.drag_camera(state, 1, np.eye(4))
    moved = actions.go_to(state, CATALOG, 9, views=(2, 1), object_name="mustard")
    assert (moved.dataset, moved.scene_id, moved.views, moved.selected_object) == ("a", 9, (2, 1), "mustard")
    assert moved.refine_steps == 2 and moved.noise == state.noise  # settings stay
    assert moved.manual_poses == () and state.manual_poses  # dragged poses belong to their scene
    assert actions.go_to(state, CATALOG, 9).views == (0, 2)  # None keeps the choice
    assert actions.step_scene(state, CATALOG, 2).scene_id == 3  # wraps around
    assert actions.select_dataset(state, CATALOG, "b").scene_id == 5  # same id where it exists
    assert actions.select_dataset(actions.go_to(state, CATALOG, 3), CATALOG, "b").scene_id == 5  # else the first
    with pytest.raises(ValueError, match=r"scene 4 is not available \(3 scenes in 3..9 of a\)"):
        actions.go_to(state, CATALOG, 4)
    with pytest.raises(ValueError, match="dataset must be one of"):
        actions.go_to(state, CATALOG, 5, dataset="c")
    with pytest.raises(ValueError, match="views must list one or more distinct camera indices"):
        actions.go_to(state, CATALOG, 5, views=(1, 1))
    with pytest.raises(ValueError, match="scene_id 4 is not among"):
        actions.initial_state(CATALOG, "a", 4)


def test_view_and_noise_actions():
    state = WorkbenchState("a", 5, views=(2, 0))
    assert actions.set_view(state, 1, True).views == (0, 1, 2)  # camera order, first = reference
    assert actions.set_view(state, 2, False).views == (0,)
    assert actions.set_view(state, 2, True) is state  # no change: the same state
    with pytest.raises(ValueError, match="MV6D needs one view or more"):
        actions.set_view(actions.set_view(state, 2, False), 0, False)
    noisy = actions.set_noise_on(actions.set_noise(state, 0.03, math.radians(2.0), 4), NOISE_NOT_REF)
    assert noisy.given_noise() == CameraPoseNoise(0.03, math.radians(2.0), 4, (0,))  # all but the reference 2
    assert actions.set_noise_on(noisy, 1).given_noise().views == (1,)
    assert actions.set_noise_on(noisy, NOISE_ALL).given_noise().views is None
    # What a slider in mm hands back is the state's value up to rounding: no change.
    assert actions.set_noise(noisy, sigma_t_m=30.000000000000004 / 1000) == noisy
    assert actions.reset_noise(actions.drag_camera(noisy, 1, np.eye(4))) == dataclasses.replace(state, noise=CameraPoseNoise())
    with pytest.raises(ValueError, match="translation sigma must be a finite number >= 0"):
        actions.set_noise(state, sigma_t_m=-0.01)
    with pytest.raises(ValueError, match="refiner steps must be in 0..8"):
        actions.set_refine_steps(state, 9)
    with pytest.raises(ValueError, match="dragged pose of camera 1"):
        actions.drag_camera(state, 1, np.ones((4, 4)))
    # Display options do not change what runs.
    shown = actions.set_layer(actions.set_gt_style(actions.set_colour_mode(noisy, "GT class"), "translucent"), "/votes", False)
    assert shown.run_inputs() == noisy.run_inputs() and shown != noisy
    assert actions.set_refine_steps(noisy, 0).run_inputs() != noisy.run_inputs()
    # The colour check: a run setting, passed on to the pipeline's InferenceConfig.
    base = InferenceConfig()
    assert noisy.inference_cfg(base) == base
    off = actions.set_colour_twins(noisy, False)
    assert off.run_inputs() != noisy.run_inputs() and off.inference_cfg(base).colour_twins is False
    assert actions.set_colour_twins(off, True).inference_cfg(base).colour_twins is True
    assert actions.set_refine_steps(off, 3).inference_cfg(base) == InferenceConfig(object_refine_steps=3, colour_twins=False)
    with pytest.raises(ValueError, match="colour check must be on or off"):
        actions.set_colour_twins(state, "yes")


def test_conform_fits_the_state_to_the_loaded_scene():
    state = dataclasses.replace(
        WorkbenchState("a", 5, views=(3, 1), views_of=4, noise_on=3, drag_view=3, selected_object="mustard"),
        manual_poses=((1, tuple(np.eye(4).reshape(-1))), (3, tuple(np.eye(4).reshape(-1)))),
    )
    same = actions.conform(state, 4, ["mustard", "banana"])
    assert same == state  # it fits already
    fewer = actions.conform(state, 3, ["banana"])  # another camera count: all views
    assert fewer.views == (0, 1, 2) and fewer.views_of == 3 and fewer.noise_on == NOISE_ALL
    assert fewer.drag_view is None and [c for c, _ in fewer.manual_poses] == [1]
    assert fewer.selected_object == ALL_OBJECTS
    chosen = actions.go_to(state, {"a": [5]}, 5, views=(3, 1))  # views chosen for the next scene
    assert actions.conform(chosen, 3, []).views == (1,)  # kept where the scene has them
    assert actions.conform(actions.go_to(state, {"a": [5]}, 5, views=(3,)), 3, []).views == (0, 1, 2)


# -- pure layer functions ---------------------------------------------------------------------------


def test_decimate_mesh_keeps_the_surface():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)  # 20480 faces
    vertices, faces = decimate_mesh(sphere.vertices, sphere.faces, cell_m=0.01)
    assert 100 < len(faces) < len(sphere.faces) / 4
    radii = np.linalg.norm(vertices, axis=1)
    assert np.all(np.abs(radii - 0.1) < 0.01 * np.sqrt(3))  # a merged vertex stays in its cell
    assert faces.max() < len(vertices) and faces.dtype == np.uint32
    assert len(np.unique(np.sort(faces, axis=1), axis=0)) == len(faces)  # no duplicate face
    with pytest.raises(ValueError, match="cell_m must be a finite number > 0"):
        decimate_mesh(sphere.vertices, sphere.faces, cell_m=0.0)
    with pytest.raises(ValueError, match=r"faces must be an integer array of shape \(F, 3\)"):
        decimate_mesh(sphere.vertices, sphere.faces.astype(float))


def test_wire_faces_keep_every_edge_with_fewer_faces():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)  # closed: every edge in 2 faces
    faces = np.asarray(sphere.faces)
    kept = wire_faces(faces)

    def edges(f: np.ndarray) -> set[tuple[int, int]]:
        return {tuple(sorted(e)) for tri in f.tolist() for e in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))}

    assert edges(kept) == edges(faces)  # the same wireframe
    assert len(edges(faces)) / 3 <= len(kept) <= 0.7 * len(faces)  # an edge drawn about once, not twice
    rows = {tuple(f) for f in faces.tolist()}
    assert all(tuple(f) in rows for f in kept.tolist())  # faces of the mesh, not new ones
    with pytest.raises(ValueError, match=r"faces must be an integer array of shape \(F, 3\)"):
        wire_faces(faces.astype(float))


def test_pose_to_viser_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    T = np.eye(4)
    T[:3, :3] = quat_wxyz_to_matrix(q)
    T[:3, 3] = [0.1, -0.2, 0.3]
    wxyz, pos = pose_to_viser(T)
    np.testing.assert_allclose(quat_wxyz_to_matrix(wxyz), T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(pos, T[:3, 3])
    with pytest.raises(ValueError, match=r"T must have shape \(4, 4\)"):
        pose_to_viser(np.eye(3))


# -- with a real scene and the shipped model ----------------------------------------------------------


@pytest.fixture(scope="module")
def scene(movingcam_scene5):
    return movingcam_scene5


@pytest.fixture(scope="module")
def result(pipeline, scene):
    pipeline.set_scene(scene)
    return pipeline.run((0, 1, 2))


def test_point_colours_follow_the_labels(result):
    n = len(result.trace.points)
    for mode in COLOUR_MODES:
        colours = point_colours(result, mode)
        assert colours.shape == (n, 3) and colours.dtype == np.uint8, mode
    np.testing.assert_array_equal(point_colours(result, "predicted class"), CLASS_COLOURS[result.trace.labels])
    np.testing.assert_array_equal(point_colours(result, "GT class"), CLASS_COLOURS[result.sample.labels.numpy()])
    correct = result.trace.labels == result.sample.labels.numpy()
    green = (point_colours(result, "correct / incorrect") == [40, 190, 70]).all(axis=1)
    np.testing.assert_array_equal(green, correct)
    with pytest.raises(ValueError, match="mode must be one of"):
        point_colours(result, "depth")


def test_vote_errors_against_brute_force(result):
    trace, sample = result.trace, result.sample
    errors = vote_errors(trace, sample)
    labels_gt = sample.labels.numpy()
    kp_target = trace.points[:, None, :] + sample.keypoint_offsets.numpy()
    centre_target = trace.points + sample.centre_offsets.numpy()
    checked = 0
    for obj_id in CLASS_OBJ_IDS:
        obj = trace.objects[obj_id]
        c = label_of_obj_id(obj_id)
        seg = np.flatnonzero(obj.point_mask)
        refined = set(np.flatnonzero(obj.refined_mask).tolist())
        for j, i in enumerate(seg):  # point by point, the slow way
            if labels_gt[i] != c:
                assert np.isnan(errors[i])
                continue
            if i in refined:
                r = sorted(refined).index(i)
                votes = np.vstack([obj.keypoint_votes[r], obj.centre_votes[j]])
                targets = np.vstack([kp_target[i], centre_target[i]])
                expected = np.linalg.norm(votes - targets, axis=1).mean()
            else:
                expected = np.linalg.norm(obj.centre_votes[j] - centre_target[i])
            assert errors[i] == pytest.approx(expected, abs=1e-5)
            checked += 1
    assert checked > 100
    assert np.isnan(errors[trace.labels == 0]).all()


def test_vote_segments_start_at_points_and_end_at_votes(result):
    trace = result.trace
    found = [o for o in CLASS_OBJ_IDS if trace.objects[o].refined_mask.any()]
    segments, colours = vote_segments(trace, found[:1], max_points=25)
    obj = trace.objects[found[0]]
    n = min(25, int(obj.refined_mask.sum()))
    assert segments.shape == (n * 9, 2, 3) and colours.shape == (n * 9, 2, 3)
    starts = segments[:, 0].astype(np.float64)
    dist = np.linalg.norm(starts[:, None, :] - trace.points[obj.refined_mask][None], axis=-1).min(axis=1)
    assert dist.max() < 1e-6  # every start is a refined point
    ends = segments[:, 1].reshape(n, 9, 3).astype(np.float64)
    all_votes = obj.keypoint_votes.reshape(-1, 3)
    assert np.linalg.norm(ends[:, :8].reshape(-1, 1, 3) - all_votes[None], axis=-1).min(axis=1).max() < 1e-6
    np.testing.assert_array_equal(colours[:9, 0], KEYPOINT_COLOURS)
    empty, _ = vote_segments(trace, [], max_points=5)
    assert empty.shape == (0, 2, 3)
    with pytest.raises(ValueError, match="max_points must be an int >= 1"):
        vote_segments(trace, found, max_points=0)


def test_raw_cloud_lies_on_the_objects(scene):
    points, colours = raw_view_cloud(scene, 1, max_points=5000)
    assert len(points) <= 5000 and colours.shape == points.shape
    # Back to the camera and through the intrinsics: the points must land on their own depth.
    from mv6d.geometry.se3 import invert_transform, transform_points

    cam = transform_points(invert_transform(scene.T_world_cam[1]), points.astype(np.float64))
    K = scene.intrinsics
    u = np.round(K.fx * cam[:, 0] / cam[:, 2] + K.cx).astype(int)
    v = np.round(K.fy * cam[:, 1] / cam[:, 2] + K.cy).astype(int)
    np.testing.assert_allclose(scene.depth_m[1][v, u], cam[:, 2], atol=1e-4)
    with pytest.raises(ValueError, match="view must be in 0..3"):
        raw_view_cloud(scene, 4)


def test_metrics_markdown_lists_every_object(result):
    text = metrics_markdown(result)
    for r in result.results:
        assert r.name in text
        if np.isfinite(r.errors.add_m):
            assert f"{r.errors.add_m * 1000:.1f}" in text
    assert "Summary" in text and "Timings (ms)" in text and "Perturbation: none" in text


def test_metrics_markdown_names_the_objects_a_live_frame_found(result, models):
    """A frame without ground truth (a camera's) lists what was found, by name and obj_id."""
    sc = result.scene
    no_gt = dataclasses.replace(
        sc, obj_ids=sc.obj_ids[:0], T_world_obj=sc.T_world_obj[:0], masks_visib=sc.masks_visib[:, :0], masks_full=sc.masks_full[:, :0]
    )
    live = dataclasses.replace(result, results=[], scene=no_gt)
    found = sorted(o for o, t in result.trace.objects.items() if t.found)
    assert found, "the shipped network finds objects in the test scene"
    names = {m.obj_id: m.name for m in models}
    text = metrics_markdown(live, names=names)
    assert f"(no ground truth): {len(found)} objects found: " + ", ".join(f"{names[o]} ({o})" for o in found) in text
    assert f"obj_id {found[0]}" in metrics_markdown(live)  # without names: the ids


# -- the app on a real viser server (no browser) ------------------------------------------------------


class _FlakySource(SceneSource):
    """Scenes in memory, one of which (7) fails to load like a corrupt folder."""

    def load(self, frame_id: int):
        if frame_id == 7:
            raise OSError("scene 7 is corrupt")
        return super().load(frame_id)


@pytest.fixture(scope="module")
def server_app(scene, pipeline, models):
    import viser

    from workbench.app import Workbench

    scenes = {5: scene, 6: dataclasses.replace(scene, scene_id=6, rgb=scene.rgb[:, :, ::-1].copy()), 7: scene}
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wb = Workbench(server, pipeline, models, _FlakySource.from_records(scenes), 5, views=(0, 1, 2))
    assert wb.wait_ready(60)
    yield wb
    wb.close()
    server.stop()


@pytest.fixture()
def app(server_app):
    """The module's app, back on scene 5 with views 0, 1, 2 and no perturbation."""
    wb = server_app
    wb.reset_perturbation()
    wb.go_to(5, views=(0, 1, 2))
    assert wb.wait_idle(30)
    return wb


def test_view_toggle_reruns_and_updates_metrics(app):
    boxes = app.controls.view_boxes
    assert app.last.view_list == (0, 1, 2) and [b.value for b in boxes] == [True, True, True, False]
    before, runs = app.controls.metrics.content, app.runs
    boxes[1].value = False  # as a browser click would
    assert app.wait_idle(30)
    assert app.last.view_list == (0, 2) and app.runs == runs + 1 and app.state.views == (0, 2)
    assert app.controls.metrics.content != before and "views [0, 2]" in app.controls.metrics.content
    # The last view cannot be unchecked: it is checked again, no run happens for it.
    boxes[0].value = False
    assert app.wait_idle(30)
    runs = app.runs
    boxes[2].value = False
    assert app.wait_idle(30)
    assert app.runs == runs and app.last.view_list == (2,) and boxes[2].value


def test_slider_moves_coalesce_and_move_the_given_frustum(app):
    runs = app.runs
    for value in np.linspace(1.0, 30.0, 15):
        app.controls.sigma_t.value = float(value)
    assert app.wait_idle(60)
    assert app.runs - runs < 15  # stale values were dropped
    assert app.last.settings.noise == CameraPoseNoise(0.03, 0.0, 0, None)
    assert "Perturbation: 30 mm" in app.controls.metrics.content
    given = app.drawing.nodes["/cameras/given/view1"]
    assert given.visible
    assert np.linalg.norm(np.asarray(given.position) - app.scene.T_world_cam[1][:3, 3]) > 1e-3
    app.reset_perturbation()
    assert app.wait_idle(30)
    assert not app.last.settings.noise.active and not app.drawing.nodes["/cameras/given/view1"].visible
    assert app.controls.sigma_t.value == 0.0  # the control shows the state


def test_refiner_slider_reruns_with_its_steps(app):
    from mv6d.pose.voting import InferenceConfig

    default = InferenceConfig().object_refine_steps
    slider = app.controls.refine_steps
    assert not slider.disabled  # the shipped checkpoint carries an object refiner
    assert slider.value == default and app.last.settings.inference.object_refine_steps == default
    refined = {o: t.keypoints for o, t in app.last.trace.objects.items() if t.found}
    runs = app.runs
    slider.value = 0
    assert app.wait_idle(60)
    assert app.runs == runs + 1 and app.last.settings.inference.object_refine_steps == 0
    coarse = {o: t.keypoints for o, t in app.last.trace.objects.items() if t.found}
    assert set(coarse) == set(refined)
    assert all(not np.allclose(coarse[o], refined[o]) for o in refined)  # every found object was refined
    slider.value = default
    assert app.wait_idle(60)
    for o, kp in refined.items():  # deterministic: the same keypoints again
        np.testing.assert_allclose(app.last.trace.objects[o].keypoints, kp)


def test_display_controls_redraw_without_rerunning(app):
    runs = app.runs
    controls, nodes = app.controls, app.drawing.nodes
    fused = nodes["/clouds/fused/points"]
    for mode in COLOUR_MODES:
        controls.colour_mode.value = mode
        assert app.wait_idle(30)
        np.testing.assert_array_equal(fused.colors, point_colours(app.last, mode))
    controls.gt_style.value = "translucent"
    assert app.wait_idle(30)
    gt_mesh = next(nodes[k] for k in nodes if k.startswith("/meshes/gt/"))
    assert not gt_mesh.wireframe and gt_mesh.opacity == pytest.approx(0.35)
    one = controls.object_select.options[1]
    controls.object_select.value = one
    controls.layer_boxes["/votes"].value = False
    assert app.wait_idle(30)
    assert not nodes["/votes"].visible and app.state.selected_object == one
    obj_id = next(o for o, m in app.models.items() if m.name == one)
    expected, _ = vote_segments(app.last.trace, [obj_id], max_points=80)
    assert len(nodes["/votes/lines"].points) == len(expected)  # the votes of that object only
    assert app.runs == runs and not app.busy
    for path in ("/votes",):
        controls.layer_boxes[path].value = True
    controls.gt_style.value = "wireframe"
    controls.object_select.value = ALL_OBJECTS
    assert app.wait_idle(30) and nodes["/votes"].visible


def test_scene_navigation_and_a_failing_scene(app, caplog):
    frustum = app.drawing.nodes["/cameras/true/view0"]
    app.step_scene(+1)
    assert app.wait_idle(30)
    assert app.last.scene.scene_id == 6 and app.controls.scene_number.value == 6
    np.testing.assert_array_equal(frustum.image, app.scene.rgb[0, ::4, ::4])
    with caplog.at_level(logging.ERROR):
        app.go_to(7)
        assert app.wait_idle(30)
    assert "scene 7 is corrupt" in caplog.text
    assert app.last.scene.scene_id == 6  # still usable, still showing the last good scene
    assert app.state.scene_id == 6 and app.controls.scene_number.value == 6  # and the state went back to it
    name = app.models[int(app.scene.obj_ids[0])].name
    app.go_to(5, views=(2, 0), object_name=name)
    assert app.wait_idle(30)
    assert app.last.scene.scene_id == 5 and app.last.view_list == (2, 0)
    assert app.controls.object_select.value == name
    with pytest.raises(ValueError, match="scene 99 is not available"):
        app.go_to(99)


def test_callback_exceptions_become_log_lines(app, caplog):
    with caplog.at_level(logging.ERROR):
        app.safe(lambda: 1 / 0)()
    assert "ZeroDivisionError" in caplog.text


# -- the dataset / rig selector ---------------------------------------------------------------------


def test_rig_selector_switches_dataset_and_generates_on_demand(scene, pipeline, models, tmp_path):
    import viser

    from workbench.app import Workbench

    fixcam = SceneSource.cache(tmp_path / "mv-ycb-fixcam", "fixcam", 1000)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wb = Workbench(server, pipeline, models, [SceneSource.from_records({5: scene}, name="movingcam"), fixcam], 5,
                   views=(0, 1, 2, 3))  # fmt: skip
    controls = wb.controls
    try:
        assert wb.wait_ready(60) and wb.wait_idle(30)
        assert tuple(controls.dataset_select.options) == ("movingcam", "fixcam") and len(controls.view_boxes) == 4
        runs = wb.runs
        controls.dataset_select.value = "fixcam"  # as a browser would
        assert wb.wait_idle(180)  # generates FixCam scene 5 (once), then runs on it
        assert fixcam.generated == [5] and fixcam.has_scene(5)
        assert wb.dataset == "fixcam" and wb.runs == runs + 1
        assert wb.last.scene.scene_id == 5 and wb.last.scene.num_views == 3
        assert wb.last.view_list == (0, 1, 2) and len(controls.view_boxes) == 3  # other camera count: all views
        np.testing.assert_array_equal(wb.drawing.nodes["/cameras/true/view0"].image, wb.last.scene.rgb[0, ::4, ::4])
        assert not np.allclose(wb.last.scene.T_world_cam[0], scene.T_world_cam[0])
        assert "fixcam" in controls.frame_info.content and wb.scene_ids == list(range(1000))
        assert wb.dataset_of_root(tmp_path / "mv-ycb-fixcam") == "fixcam"
        wb.set_dataset("movingcam")  # back: the same scene id of the first dataset
        assert wb.wait_idle(30)
        assert wb.last.scene is scene and controls.dataset_select.value == "movingcam" and len(controls.view_boxes) == 4
        assert fixcam.generated == [5]
        with pytest.raises(ValueError, match="dataset must be one of"):
            wb.set_dataset("nocam")
        with pytest.raises(ValueError, match="scene 6 is not available"):
            wb.go_to(6)
    finally:
        wb.close()
        server.stop()
    twice = [SceneSource.from_records({5: scene}, name="a"), SceneSource.from_records({5: scene}, name="a")]
    with pytest.raises(ValueError, match="sources must have distinct names"):
        Workbench(server, pipeline, models, twice, 5)


def test_gizmo_drags_one_given_pose(app):
    from scipy.spatial.transform import Rotation
    from viser._scene_handles import TransformControlsEvent

    from mv6d.geometry.se3 import make_transform

    runs, before = app.runs, app.controls.metrics.content
    adds_before = {r.obj_id: r.errors.add_or_adds_m for r in app.last.results}
    app.controls.drag_select.value = "view 1"
    assert app.wait_idle(30)
    gizmo = app.gizmo
    assert gizmo.visible and app.runs == runs  # choosing a camera moves nothing yet
    np.testing.assert_allclose(gizmo.position, app.scene.T_world_cam[1][:3, 3], atol=1e-9)
    # Drag: 40 mm sideways and 3 degrees about the world z axis, as a browser drag would report it.
    T_true = app.scene.T_world_cam[1]
    T_new = make_transform(Rotation.from_euler("z", 3.0, degrees=True).as_matrix() @ T_true[:3, :3], T_true[:3, 3] + [0.04, 0.0, 0.0])
    gizmo.wxyz, gizmo.position = pose_to_viser(T_new)
    for callback in gizmo._impl_aux.update_cb:
        callback(TransformControlsEvent(None, None, gizmo, "update"))
    assert app.wait_idle(30) and app.runs == runs + 1
    i = app.last.view_list.index(1)
    np.testing.assert_allclose(app.last.T_world_cam_given[i], T_new, atol=1e-9)
    for k, v in enumerate(app.last.view_list):
        if v != 1:
            np.testing.assert_array_equal(app.last.T_world_cam_given[k], app.scene.T_world_cam[v])
    given = app.drawing.nodes["/cameras/given/view1"]
    assert given.visible
    np.testing.assert_allclose(given.position, T_new[:3, 3], atol=1e-5)
    metrics = app.controls.metrics.content
    assert "Dragged by hand" in metrics and "view 1: 40.0 mm, 3.00 deg" in metrics
    adds_after = {r.obj_id: r.errors.add_or_adds_m for r in app.last.results}
    assert adds_after != adds_before and metrics != before
    assert app.last.scene is app.scene and app.pipeline.scene is app.scene  # the scene was only lent
    # Reset puts the camera back and hides nothing but the noise.
    app.reset_perturbation()
    assert app.wait_idle(30)
    np.testing.assert_array_equal(app.last.T_world_cam_given[i], app.scene.T_world_cam[1])
    np.testing.assert_allclose(gizmo.position, app.scene.T_world_cam[1][:3, 3], atol=1e-9)
    assert "Dragged by hand" not in app.controls.metrics.content and not app.drawing.nodes["/cameras/given/view1"].visible
    app.controls.drag_select.value = "(none)"
    assert app.wait_idle(30)
    assert not gizmo.visible
