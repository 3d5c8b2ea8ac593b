"""Live frames in the workbench (no browser): a watched folder and simulated moving cameras.

The app runs on a viser server on a free port with the shipped checkpoint and one synthesized
MovingCam scene; frames come from a FolderSource or a SimulatedLiveSource through the feeds of
``workbench.live``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from mv6d.data import format as fmt


@pytest.fixture(scope="module")
def scene(movingcam_scene5):
    return movingcam_scene5


@pytest.fixture()
def server():
    import viser

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def _publish(root: Path, scene_id: int, record: fmt.SceneRecord) -> None:
    """Write a scene the way the generator does: into a hidden folder, then one rename."""
    staging = root / ".tmp" / f"{scene_id:06d}-{os.getpid()}"
    fmt.save_scene(staging, record)
    final = fmt.scene_dir(root, scene_id)
    final.parent.mkdir(parents=True, exist_ok=True)
    os.rename(staging, final)


def _wait_until(predicate, timeout_s: float, step_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


def _frustum_poses(wb) -> np.ndarray:
    """(V, 3) positions of the true-camera frustums as drawn."""
    return np.array([wb.drawing.nodes[f"/cameras/true/view{v}"].position for v in range(wb.scene.num_views)])


def test_a_scene_written_into_the_watched_folder_is_run_once_and_shown(scene, pipeline, models, server, tmp_path):
    from workbench.app import Workbench
    from workbench.live import FolderFeed
    from workbench.sources import FolderSource

    watch = tmp_path / "watch"
    _publish(watch, 3, dataclasses.replace(scene, scene_id=3))
    source = FolderSource(watch, poll_s=0.1, name="watched")
    wb = Workbench(server, pipeline, models, source, 3, views=(0, 1, 2))
    feed = FolderFeed(wb, source, wait_s=0.2)
    try:
        assert wb.wait_ready(60) and wb.wait_idle(30)
        assert wb.last.scene.scene_id == 3 and wb.scene_ids == [3] and feed.arrived == []
        runs = wb.runs

        new = dataclasses.replace(scene, scene_id=8, rgb=scene.rgb[:, :, ::-1].copy())  # other images
        _publish(watch, 8, new)
        assert _wait_until(lambda: wb.last.scene.scene_id == 8, 30)
        assert wb.wait_idle(30)
        time.sleep(0.6)  # a few more polls: no second announcement, no second run
        assert wb.wait_idle(30)
        assert feed.arrived == [8] and wb.runs == runs + 1
        assert wb.scene_ids == [3, 8] and wb.controls.scene_number.value == 8
        assert "scene 8" in wb.controls.frame_info.content and "2 scenes" in wb.controls.frame_info.content
        np.testing.assert_array_equal(wb.drawing.nodes["/cameras/true/view0"].image, new.rgb[0, ::4, ::4])
        assert wb.last.view_list == (0, 1, 2)  # same camera count: the view choice stays
        assert pipeline.scene is wb.last.scene  # the pipeline (and its CNN cache) moved to the new frame

        # "watch: show new frames" off: a new scene joins the ids but the screen stays.
        feed.follow.value = False
        runs = wb.runs
        _publish(watch, 12, dataclasses.replace(scene, scene_id=12))
        assert _wait_until(lambda: 12 in wb.scene_ids and feed.arrived == [8, 12], 30)  # the feed polls on its own
        assert wb.wait_idle(30)
        assert wb.last.scene.scene_id == 8 and wb.runs == runs and feed.arrived == [8, 12]
        assert _wait_until(lambda: "3 scenes" in wb.controls.frame_info.content, 10)  # the count follows
        assert "**Paused**: scene 8 stays on screen; 1 newer not run." in feed.info.content
        wb.go_to(3)  # it can be navigated
        assert wb.wait_idle(30) and wb.last.scene.scene_id == 3
        feed.follow.value = True  # back on: the newest frame at once, without waiting for another
        assert _wait_until(lambda: wb.last is not None and wb.last.scene.scene_id == 12, 30)
        assert "Paused" not in feed.info.content
        # The rates: frames arriving (8 and 12) and results reaching the screen (3, 8, 3).
        assert re.search(r"Frames arrive at \d+\.\d\d/s, results drawn at \d+\.\d\d/s\.", feed.info.content), feed.info.content
    finally:
        wb.close()
    assert not feed._thread.is_alive() and not wb.worker._thread.is_alive()
    start = time.monotonic()
    assert source.wait_new(5.0) is None and time.monotonic() - start < 1.0  # the feed closed the source


def test_simulated_live_cameras_advance_pause_and_stop(scene, pipeline, models, renderer, server):
    from workbench.app import Workbench
    from workbench.live import LiveFeed
    from workbench.sources import SceneSource, SimulatedLiveSource

    made = []

    def make_source(base, dataset):
        made.append((base, dataset))
        return SimulatedLiveSource(base, models, deg_per_step=4.0, renderer=renderer)

    wb = Workbench(server, pipeline, models, SceneSource.from_records({5: scene}, name="one scene"), 5, views=(0, 1, 2))
    feed = LiveFeed(wb, make_source, period_s=0.2)
    try:
        assert wb.wait_ready(60)
        seen = []  # (T_world_cam, frustum positions) of each live frame drawn

        def two_live_frames() -> bool:
            with wb.lock:
                last = wb.last
                if last is not None and last.scene is not scene and not wb.busy:  # run and drawn
                    if not seen or seen[-1][0] is not last.scene:
                        seen.append((last.scene, _frustum_poses(wb)))
            return len(seen) >= 2

        assert _wait_until(two_live_frames, 40)
        (first, drawn_first), (second, drawn_second) = seen[:2]
        assert len(made) == 1 and made[0] == (scene, "one scene")  # started from the scene on screen
        assert not np.allclose(first.T_world_cam, second.T_world_cam)  # the cameras moved
        np.testing.assert_allclose(drawn_first, first.T_world_cam[:, :3, 3], atol=1e-9)
        np.testing.assert_allclose(drawn_second, second.T_world_cam[:, :3, 3], atol=1e-9)
        assert not np.array_equal(first.rgb, second.rgb)  # new images, so the CNN ran again
        np.testing.assert_array_equal(first.T_world_obj, scene.T_world_obj)  # the objects stay
        assert "live step" in wb.controls.frame_info.content and wb.dataset_scene is scene

        # The checkbox pauses: no frame is made or run any more.
        feed.checkbox.value = False
        assert not feed.running and wb.wait_idle(30)
        time.sleep(0.3)  # a frame being made when the box was unchecked is dropped
        assert wb.wait_idle(30)
        frames, runs = feed.frames, wb.runs
        time.sleep(1.5)
        assert feed.frames == frames and wb.runs == runs

        # Navigating pauses it too, and shows the dataset scene again.
        feed.resume()
        assert _wait_until(lambda: feed.frames > frames, 30)
        wb.go_to(5)
        assert not feed.running and not feed.checkbox.value
        assert wb.wait_idle(30)
        assert wb.last.scene is scene
    finally:
        wb.close()
    assert not feed._thread.is_alive() and not wb.worker._thread.is_alive()


def test_a_burst_of_frames_coalesces_to_the_newest(scene, pipeline, models, server):
    from workbench.app import Workbench
    from workbench.sources import SceneSource

    wb = Workbench(server, pipeline, models, SceneSource.from_records({5: scene}), 5, views=(0, 1))
    try:
        assert wb.wait_ready(60) and wb.wait_idle(30)
        runs = wb.runs
        frames = [dataclasses.replace(scene, rgb=scene.rgb.copy()) for _ in range(12)]
        for k, frame in enumerate(frames):
            wb.show_frame(frame, f"frame {k}")
        assert wb.wait_idle(60)
        assert wb.last.scene is frames[-1] and "frame 11" in wb.controls.frame_info.content
        assert wb.runs - runs < len(frames)  # stale frames were dropped, not queued
        assert wb.last.view_list == (0, 1)
        with pytest.raises(ValueError, match="record must be a SceneRecord"):
            wb.show_frame("not a frame", "x")
    finally:
        wb.close()


def test_feed_arguments_are_checked(scene, pipeline, models, server, tmp_path):
    from workbench.app import Workbench
    from workbench.live import FolderFeed, LiveFeed
    from workbench.sources import FolderSource, SceneSource

    wb = Workbench(server, pipeline, models, SceneSource.from_records({5: scene}), 5, views=(0,))
    try:
        with pytest.raises(ValueError, match="period_s must be a finite number > 0"):
            LiveFeed(wb, lambda base, name: None, period_s=0.0)
        source = FolderSource(tmp_path, poll_s=0.1)
        try:
            with pytest.raises(ValueError, match="wait_s must be a finite number > 0"):
                FolderFeed(wb, source, wait_s=float("nan"))
        finally:
            source.close()
    finally:
        wb.close()
