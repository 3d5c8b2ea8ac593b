"""RealSense sources (mv6d.live): recordings written from ray-cast scenes by pyrealsense2's software
device and recorder, played back through the same code as live cameras.

Scenes: ``make_record`` of test_dataset (80x60, three ring cameras). Depth is stored in units of
0.1 mm (or other units where a test says so), so played-back depth equals the scene's within half
a unit.
"""

from __future__ import annotations

import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from mv6d.live.realsense import FrameGrouper, RealSenseUnavailable, import_pyrealsense2

try:
    import pyrealsense2  # noqa: F401

    HAVE_RS = True
except ImportError:
    HAVE_RS = False

needs_rs = pytest.mark.skipif(not HAVE_RS, reason="pyrealsense2 is not importable (pip install 'mv6d[realsense]', Linux x86-64)")

SERIALS = ("111", "222", "333")


def _shifted_poses(n: int) -> np.ndarray:
    """The test scene's object poses moved along world x by ``n`` cm: frames that differ."""
    from test_dataset import POSES

    poses = POSES.copy()
    poses[:, 0, 3] += 0.01 * n
    return poses


@pytest.fixture(scope="module")
def frames():
    """Three frames of the fixed three-camera rig, the objects moving between them."""
    from test_dataset import make_record

    return [make_record(n, poses=_shifted_poses(n)) for n in range(3)]


def _drain(source, deadline_s: float = 10.0) -> list[int]:
    """Every frame id the source hands out until it has finished."""
    ids, end = [], time.monotonic() + deadline_s
    while not source.finished and time.monotonic() < end:
        frame_id = source.wait_new(0.1)
        if frame_id is not None:
            ids.append(frame_id)
    assert source.finished, source.status_text()
    return ids


def _cloud(record, views=None):
    from mv6d.geometry.fusion import DepthView, fuse_views

    views = range(record.num_views) if views is None else views
    return fuse_views(
        [DepthView(record.depth_m[v], record.intrinsics, record.T_world_cam[v]) for v in views], with_normals=False
    )


# -- without pyrealsense2 ---------------------------------------------------------------------


def test_missing_pyrealsense2_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as if not installed
    with pytest.raises(RealSenseUnavailable, match=r"pip install 'mv6d\[realsense\]'"):
        import_pyrealsense2()


def test_record_without_pyrealsense2_names_the_extra(monkeypatch, tmp_path):
    from mv6d.cli.record import record

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(SystemExit, match=r"^mv6d record: pyrealsense2 is not installed .*pip install 'mv6d\[realsense\]'"):
        record(out=tmp_path / "rec")


def _f(t: float) -> SimpleNamespace:
    return SimpleNamespace(timestamp_ms=t)


def test_grouper_takes_nearest_frames_within_tolerance():
    g = FrameGrouper(["a", "b", "c"], tolerance_ms=16.0)
    for t in (0.0, 33.0, 66.0):
        g.add("a", _f(t))
    for t in (-30.0, 3.0, 40.0, 70.0):  # -30: no partner; each other within 7 ms of a's frames
        g.add("b", _f(t))
    for t in (10.0, 75.0):  # c misses a's frame at 33
        g.add("c", _f(t))
    first = g.next_group()
    assert [first[s].timestamp_ms for s in "abc"] == [0.0, 3.0, 10.0]
    second = g.next_group()  # a@33 has no partner in c (next is 75): dropped, b@40 too old for a@66
    assert [second[s].timestamp_ms for s in "abc"] == [66.0, 70.0, 75.0]
    assert g.dropped == {"a": 1, "b": 2, "c": 0}
    assert g.next_group() is None


def test_grouper_waits_for_a_camera_unless_it_is_gone():
    g = FrameGrouper(["a", "b"], tolerance_ms=10.0)
    g.add("a", _f(0.0))
    assert g.next_group() is None  # b may still send its frame
    group = g.next_group(gone={"b"})
    assert list(group) == ["a"]
    g.add("b", _f(50.0))  # the first camera gone: the next one is the reference
    assert list(g.next_group(gone={"a"})) == ["b"]


# -- recordings ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recording(tmp_path_factory, frames):
    from mv6d.live.recording import write_recording

    folder = tmp_path_factory.mktemp("recording")
    paths = write_recording(folder, frames, SERIALS)
    return folder, paths


@needs_rs
def test_recording_files_and_calibration(recording, frames):
    from mv6d.calib import load_calibration

    folder, paths = recording
    assert sorted(p.name for p in folder.iterdir()) == ["111.db3", "222.db3", "333.db3", "rig.json"]
    calib = load_calibration(folder / "rig.json")
    assert list(calib.cameras) == list(SERIALS)
    for v, serial in enumerate(SERIALS):
        np.testing.assert_array_equal(calib.cameras[serial].T_world_cam, frames[0].T_world_cam[v])


@needs_rs
def test_playback_equals_the_scene(recording, frames):
    from mv6d.live.recording import RecordingSource
    from workbench.sources import FrameSource

    folder, _ = recording
    with RecordingSource(folder) as source:
        assert isinstance(source, FrameSource)
        assert source.serials == SERIALS
        ids = _drain(source)
        assert ids == [0, 1, 2] and source.frame_ids() == [0, 1, 2]
        for frame_id, scene in zip(ids, frames):
            record, info = source.load(frame_id), source.frame_info(frame_id)
            assert info.serials == SERIALS
            np.testing.assert_allclose(info.timestamps_ms, 1000.0 * frame_id / 30, atol=1e-3)
            assert record.intrinsics == scene.intrinsics  # 75, 39.5, 29.5: exact in float32
            np.testing.assert_array_equal(record.T_world_cam, scene.T_world_cam)
            np.testing.assert_array_equal(record.rgb, scene.rgb)
            assert record.depth_m.dtype == np.float32
            np.testing.assert_array_equal(record.depth_m == 0, scene.depth_m == 0)  # holes stay holes
            assert np.abs(record.depth_m - scene.depth_m).max() <= 0.5e-4 + 1e-6
            assert len(record.obj_ids) == 0 and record.masks_visib.shape == (3, 0, 60, 80)
            # the fused clouds: the same pixels (holes left out), points within depth quantisation
            got, want = _cloud(record), _cloud(scene)
            assert len(want) == int((scene.depth_m > 0).sum()) < scene.depth_m.size
            np.testing.assert_array_equal(got.pixel_uv, want.pixel_uv)
            np.testing.assert_array_equal(got.view_index, want.view_index)
            assert np.abs(got.points - want.points).max() < 1e-4
        status = source.status()
        assert [s.serial for s in status] == list(SERIALS)
        assert all(s.state == "ended" and s.frames_received == 3 and s.frames_used == 3 for s in status)
        assert all(s.frames_dropped == 0 and not s.connected for s in status)
        with pytest.raises(ValueError, match="has not been made"):
            source.load(7)
    assert source.wait_new(0.0) is None  # closed


@needs_rs
def test_intrinsics_and_depth_units_come_from_the_streams(tmp_path, frames):
    """Each camera its own depth units and intrinsics: read from the files, other views
    resampled into the first camera's intrinsics."""
    from test_dataset import POSES, SHAPES, render

    from mv6d.calib import CameraCalibration, RigCalibration
    from mv6d.geometry.camera import Intrinsics
    from mv6d.data.layouts import resampled_view
    from mv6d.live.recording import RecordingSource, rig_calibration_of, write_camera_recording, write_recording

    scene = frames[0]
    other = Intrinsics(68.0, 69.0, 41.25, 28.75, 80, 60)  # camera 333: another lens
    rgb, depth, _, _ = render(SHAPES, POSES, scene.T_world_cam[2:3], other)
    write_recording(tmp_path, [scene], SERIALS, depth_scale_m=2.5e-4)  # 0.25 mm units
    write_camera_recording(tmp_path / "333.db3", "333", rgb, depth, other, depth_scale_m=1e-3)
    base = rig_calibration_of(scene, SERIALS)
    cameras = dict(base.cameras)
    cameras["333"] = CameraCalibration(other, scene.T_world_cam[2], 0.0, 1, 0)
    with RecordingSource(tmp_path, calibration=RigCalibration(base.board, "board", cameras)) as source:
        info = {c.serial: c for c in source.cameras}
        assert [info[s].depth_scale_m for s in SERIALS] == pytest.approx([2.5e-4, 2.5e-4, 1e-3], rel=1e-6)
        assert info["111"].intrinsics == scene.intrinsics and info["333"].intrinsics == other
        assert all(c.depth_registered for c in source.cameras)  # no rs.align needed
        assert _drain(source) == [0]
        record = source.load(0)
    assert record.intrinsics == scene.intrinsics
    assert np.abs(record.depth_m[:2] - scene.depth_m[:2]).max() <= 1.25e-4 + 1e-6
    # view 2 seen through camera 111's intrinsics: the homography of mv6d.data.layouts
    stored = np.round(depth / float(np.float32(1e-3))).astype(np.float32) * np.float32(1e-3)  # 1 mm units
    own = scene.__class__(
        scene_id=0, intrinsics=other, rgb=rgb, depth_m=stored,
        T_world_cam=scene.T_world_cam[2:3], T_world_cam_nominal=None, obj_ids=np.zeros(0, int),
        T_world_obj=np.zeros((0, 4, 4)), masks_visib=np.zeros((1, 0, 60, 80), bool),
        masks_full=np.zeros((1, 0, 60, 80), bool),
    )  # fmt: skip
    want = resampled_view(own, scene.intrinsics)
    np.testing.assert_allclose(record.depth_m[2], want.depth_m[0], atol=1e-6)
    np.testing.assert_array_equal(record.rgb[2], want.rgb[0])
    # and it shows the scene: most pixels agree with the scene's own view 2 within a few mm
    both = (record.depth_m[2] > 0) & (scene.depth_m[2] > 0)
    assert np.median(np.abs(record.depth_m[2] - scene.depth_m[2])[both]) < 2e-3


@needs_rs
def test_a_camera_that_ends_early_is_reported_and_the_others_go_on(tmp_path):
    from test_dataset import make_record

    from mv6d.live.recording import RecordingSource, write_camera_recording, write_recording

    scenes = [make_record(n, poses=_shifted_poses(n)) for n in range(4)]
    write_recording(tmp_path, scenes, SERIALS)
    short = scenes[:2]  # camera 222 stops after two frames
    write_camera_recording(
        tmp_path / "222.db3", "222", np.stack([s.rgb[1] for s in short]), np.stack([s.depth_m[1] for s in short]),
        short[0].intrinsics,
    )  # fmt: skip
    with RecordingSource(tmp_path) as source:
        assert _drain(source) == [0, 1, 2, 3]
        assert [source.frame_info(i).serials for i in range(4)] == [SERIALS] * 2 + [("111", "333")] * 2
        late = source.load(3)
        assert late.num_views == 2
        np.testing.assert_array_equal(late.T_world_cam, scenes[3].T_world_cam[[0, 2]])
        assert np.abs(late.depth_m - scenes[3].depth_m[[0, 2]]).max() <= 0.5e-4 + 1e-6
        status = {s.serial: s for s in source.status()}
        assert status["222"].state == "ended" and status["222"].frames_received == 2
        assert "ended after 2 frames" in status["222"].message
        assert status["111"].frames_used == status["333"].frames_used == 4
        assert any("222" in line for line in source.events)


@needs_rs
def test_a_calibration_that_does_not_match_is_refused(recording, frames, tmp_path):
    from mv6d.calib import CameraCalibration, RigCalibration, save_calibration
    from mv6d.geometry.camera import Intrinsics
    from mv6d.live.recording import RecordingSource, rig_calibration_of

    folder, _ = recording
    wrong_serials = rig_calibration_of(frames[0], ("111", "222", "999"))
    with pytest.raises(ValueError, match=r"camera\(s\) 333 are not in the calibration.*999 are not connected"):
        RecordingSource(folder, calibration=wrong_serials)
    base = rig_calibration_of(frames[0], SERIALS)
    cameras = dict(base.cameras)
    cameras["222"] = CameraCalibration(Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480), frames[0].T_world_cam[1], 0.0, 1, 0)
    path = save_calibration(tmp_path / "rig640.json", RigCalibration(base.board, "board", cameras))
    with pytest.raises(ValueError, match=r"rig640.json: .*camera 222 streams 80x60 but was calibrated at 640x480"):
        RecordingSource(folder, calibration=path)
    with pytest.raises(ValueError, match="does not exist"):
        RecordingSource(folder, calibration=tmp_path / "none.json")


@needs_rs
def test_record_without_cameras_fails_with_one_line(tmp_path, recording):
    from mv6d.cli.record import record
    from mv6d.live.realsense import connected_serials

    if connected_serials():
        pytest.skip("a RealSense camera is connected")
    with pytest.raises(SystemExit, match=r"^mv6d record: no RealSense camera is connected") as exc:
        record(out=tmp_path / "rec", calibration=recording[0] / "rig.json")
    assert "\n" not in str(exc.value.code)
    assert not (tmp_path / "rec").exists()


@needs_rs
def test_depth_not_registered_to_colour_is_aligned(tmp_path, frames):
    """A camera whose depth stream has its own intrinsics (as a real D400's): rs.align registers it."""
    from test_dataset import POSES, SHAPES, render

    from mv6d.calib import RigCalibration
    from mv6d.geometry.camera import Intrinsics
    from mv6d.live.recording import RecordingSource, rig_calibration_of, write_camera_recording

    scene = frames[0]
    wide = Intrinsics(60.0, 60.0, 40.0, 30.0, 80, 60)  # the depth camera sees more than the colour one
    _, depth_wide, _, _ = render(SHAPES, POSES, scene.T_world_cam[:1], wide)
    write_camera_recording(tmp_path / "111.db3", "111", scene.rgb[:1], depth_wide, scene.intrinsics, depth_intrinsics=wide)
    base = rig_calibration_of(scene, SERIALS)
    calib = RigCalibration(base.board, "board", {"111": base.cameras["111"]})
    with RecordingSource(tmp_path, calibration=calib) as source:
        (camera,) = source.cameras
        assert not camera.depth_registered and camera.intrinsics == scene.intrinsics
        assert _drain(source) == [0]
        record = source.load(0)
    got, want = record.depth_m[0], scene.depth_m[0]
    assert got.shape == want.shape
    both = (got > 0) & (want > 0)
    assert both.sum() > 0.9 * (want > 0).sum()  # librealsense's splatting leaves a few holes
    # at 80x60 one depth pixel spans ~1 cm of the sloped floor: splatting errs by a few mm; the
    # unregistered depth (the wide camera's pixels taken as the colour camera's) by ~2 cm
    error_mm = 1000 * np.median(np.abs(got - want)[both])
    unaligned = (depth_wide[0] > 0) & (want > 0)
    unaligned_mm = 1000 * np.median(np.abs(depth_wide[0] - want)[unaligned])
    assert error_mm < 6.0 and unaligned_mm > 3 * error_mm, (error_mm, unaligned_mm)


@needs_rs
def test_mv6d_record_is_a_sub_command(monkeypatch, capsys, tmp_path):
    from mv6d.cli import main
    from mv6d.live.realsense import connected_serials

    if connected_serials():
        pytest.skip("a RealSense camera is connected")
    monkeypatch.setattr("sys.argv", ["mv6d", "record", "--out", str(tmp_path / "rec"), "--frames", "3"])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "mv6d record: no RealSense camera is connected (pyrealsense2 finds none; check the USB 3 cables, or rs-enumerate-devices)"
    ]


class _ScriptedCamera:
    """A live camera whose frames the test hands in (no pyrealsense2)."""

    live = True
    depth_scale_m, fps, depth_registered, unpaired = 1e-3, 30.0, True, 0

    def __init__(self, serial, intrinsics):
        import threading

        self.serial, self.origin, self.intrinsics = serial, f"camera {serial}", intrinsics
        self._frames, self._lock = [], threading.Lock()

    def push(self, n: int) -> None:
        from mv6d.live.realsense import _Frame

        h, w = self.intrinsics.height, self.intrinsics.width
        frame = _Frame(1000.0 * n / 30, n, time.monotonic(), np.full((h, w, 3), n, np.uint8), np.full((h, w), 0.5, np.float32))
        with self._lock:
            self._frames.append(frame)

    def start(self, deliver, ended, failed):
        pass

    def poll(self):
        with self._lock:
            frames, self._frames = self._frames, []
        return frames

    def close(self):
        pass


def test_a_stalled_live_camera_is_reported_and_the_others_go_on():
    from mv6d.calib import BoardSpec, CameraCalibration, RigCalibration
    from mv6d.geometry.camera import Intrinsics
    from mv6d.live.realsense import RealSenseSource

    intr = Intrinsics(10.0, 10.0, 3.5, 2.5, 8, 6)
    a, b = _ScriptedCamera("A", intr), _ScriptedCamera("B", intr)
    calib = RigCalibration(BoardSpec(), "board", {s: CameraCalibration(intr, np.eye(4), 0.0, 1, 0) for s in "AB"})
    source = RealSenseSource.__new__(RealSenseSource)  # the live source on scripted cameras
    source._setup([a, b], calib, ["A", "B"], None, 0.3, 200, 200, "scripted")
    count = iter(range(10**6))

    def stream_until(cameras, views, timeout_s=5.0):
        """Push a frame to ``cameras`` every 20 ms until a frame with ``views`` comes out."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            n = next(count)
            for camera in cameras:
                camera.push(n)
            frame_id = source.wait_new(0.02)
            while frame_id is not None:
                if source.frame_info(frame_id).serials == views:
                    return
                frame_id = source.wait_new(0.0)
        raise AssertionError(f"no frame of {views}; {source.status_text()}")

    try:
        stream_until([a, b], ("A", "B"))
        stream_until([a], ("A",))  # B sends nothing: after stall_s (0.3 s) A goes on alone
        status = {s.serial: s for s in source.status()}
        assert status["B"].state == "stalled" and not status["B"].connected and "no frame for" in status["B"].message
        assert status["A"].state == "streaming" and status["A"].connected
        assert status["A"].frame_age_s < status["B"].frame_age_s
        stream_until([a, b], ("A", "B"))
        assert source.status()[1].state == "streaming"
        assert len(source.events) == 2, source.events
        assert "camera B stalled" in source.events[0] and "camera B streams again" in source.events[1]
    finally:
        source.close()
