"""RealSense recordings: written from rendered scenes (no hardware needed), played back as a source.

A recording folder holds one RealSense recording per camera and the rig calibration::

    DIR/
      SERIAL_A.db3     colour (rgb8) and depth (z16) of camera SERIAL_A (rosbag2 / SQLite)
      SERIAL_B.db3
      rig.json         the rig calibration (mv6d.calib; the format ``mv6d calibrate`` writes)

``mv6d record`` writes such a folder from connected cameras; :func:`write_recording` writes one
from ``SceneRecord`` frames (e.g. a rendered MV-YCB scene), through pyrealsense2's
``rs.software_device`` and ``rs.recorder``. pyrealsense2 2.59 records only ``.db3`` files (its
recorder refuses any other name); playback takes ``.db3`` and ROS1 ``.bag`` files of older SDKs
(2.59 opens ``.bag`` with its ROS1 reader). :class:`RecordingSource` plays a folder back as a
:class:`~mv6d.live.realsense.RealSenseSource`.

A written recording: per camera a software device with the camera's serial, a depth sensor
(depth units ``depth_scale_m``, a read-only option the playback reports as
``get_depth_scale()``) and a colour sensor, both streams with the record's intrinsics and
identity extrinsics between them (depth is registered to colour already), frame timestamps
``timestamps_ms`` in the ``global_time`` domain, frame numbers 0, 1, ... The recorder stores the
wall-clock time at which each frame was injected, so the file lasts milliseconds: play it with
``real_time=False`` (the default), which reads frame after frame.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mv6d.data.format import SceneRecord
from mv6d.geometry.camera import Intrinsics
from mv6d.live.realsense import RealSenseSource, _PlaybackCamera, import_pyrealsense2

__all__ = [
    "CALIBRATION_FILE",
    "DEFAULT_DEPTH_SCALE_M",
    "RECORDING_SUFFIXES",
    "RecordingSource",
    "recording_captures",
    "recording_files",
    "rig_calibration_of",
    "write_camera_recording",
    "write_recording",
]

CALIBRATION_FILE = "rig.json"
"""Name of the calibration file in a recording folder."""

RECORDING_SUFFIXES = (".db3", ".bag")
"""Recording files a folder may hold (pyrealsense2 2.59 writes ``.db3``)."""

DEFAULT_DEPTH_SCALE_M = 1e-4
"""Depth unit of written recordings: 0.1 mm, as the dataset's depth PNGs (0..6.55 m)."""


def _rs_intrinsics(rs: Any, intr: Intrinsics) -> Any:
    out = rs.intrinsics()
    out.width, out.height = intr.width, intr.height
    out.fx, out.fy, out.ppx, out.ppy = intr.fx, intr.fy, intr.cx, intr.cy
    out.model = rs.distortion.none
    out.coeffs = [0.0] * 5
    return out


def write_camera_recording(
    path: Path | str,
    serial: str,
    rgb: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    fps: int = 30,
    depth_scale_m: float = DEFAULT_DEPTH_SCALE_M,
    timestamps_ms: Sequence[float] | np.ndarray | None = None,
    depth_intrinsics: Intrinsics | None = None,
) -> Path:
    """Write one camera's frames as a RealSense recording (module docstring); returns ``path``.

    Args:
        path: the ``.db3`` file to write (replaced if it exists; its folder is created).
        serial: the camera's serial number, stored as its device info.
        rgb: ``(N, H, W, 3)`` uint8 colour frames.
        depth_m: ``(N, H, W)`` depth registered to the colour frames, metres; 0 or not finite:
            none. With ``depth_intrinsics``: the depth camera's own images, of its size.
        intrinsics: the (colour) camera (``(H, W)`` must match the frames).
        depth_intrinsics: a depth camera with other intrinsics at the same place (identity
            extrinsics), whose depth a reader must register to colour (``rs.align``), as a real
            camera's; None: depth registered to colour already (the colour intrinsics).
        fps: stream rate stored in the stream profiles.
        depth_scale_m: metres per depth unit (the depth sensor's depth units).
        timestamps_ms: ``(N,)`` increasing frame timestamps, ms; None: ``1000 n / fps``.

    Raises:
        ValueError: bad shapes, a depth beyond ``65535 * depth_scale_m``, or a path not ``.db3``.
    """
    rs = import_pyrealsense2()
    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"pyrealsense2 records .db3 files only, got {path}")
    rgb = np.asarray(rgb)
    depth = np.asarray(depth_m, dtype=np.float64)
    H, W = intrinsics.height, intrinsics.width
    if rgb.ndim != 4 or rgb.shape[1:] != (H, W, 3) or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 of shape (N, {H}, {W}, 3), got {rgb.dtype} {rgb.shape}")
    N = rgb.shape[0]
    depth_intr = intrinsics if depth_intrinsics is None else depth_intrinsics
    DH, DW = depth_intr.height, depth_intr.width
    if depth.shape != (N, DH, DW):
        raise ValueError(f"depth_m must have shape ({N}, {DH}, {DW}), got {depth.shape}")
    if N == 0:
        raise ValueError("a recording needs at least one frame")
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer)) or fps <= 0:
        raise ValueError(f"fps must be an int > 0, got {fps!r}")
    scale = float(np.float32(depth_scale_m))  # librealsense keeps depth units as float32
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"depth_scale_m must be a finite number > 0, got {depth_scale_m!r}")
    stamps = np.arange(N) * 1000.0 / fps if timestamps_ms is None else np.asarray(timestamps_ms, dtype=np.float64)
    if stamps.shape != (N,) or not np.all(np.isfinite(stamps)) or np.any(np.diff(stamps) <= 0):
        raise ValueError(f"timestamps_ms must be {N} increasing finite numbers, got {stamps.tolist()}")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
    units = np.where(valid, np.round(np.where(valid, depth, 0.0) / scale), 0.0)
    if units.max(initial=0) > np.iinfo(np.uint16).max:
        frame = int(np.argmax(units.reshape(N, -1).max(axis=1)))
        raise ValueError(
            f"frame {frame}: depth {depth[frame][valid[frame]].max():.3f} m is beyond "
            f"{np.iinfo(np.uint16).max * scale:.3f} m, the range of depth units of {scale:g} m"
        )
    units = units.astype(np.uint16)

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    device = rs.software_device()
    device.register_info(rs.camera_info.serial_number, str(serial))
    device.register_info(rs.camera_info.name, "mv6d software camera")
    depth_sensor = device.add_sensor("Stereo Module")
    colour_sensor = device.add_sensor("RGB Camera")
    profiles = []
    for sensor, stream, fmt, bpp, uid, intr in (
        (depth_sensor, rs.stream.depth, rs.format.z16, 2, 0, depth_intr),
        (colour_sensor, rs.stream.color, rs.format.rgb8, 3, 1, intrinsics),
    ):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = stream, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = intr.width, intr.height, int(fps), bpp, fmt
        vs.intrinsics = _rs_intrinsics(rs, intr)
        profiles.append(sensor.add_video_stream(vs))
    depth_profile, colour_profile = profiles
    identity = rs.extrinsics()
    identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    identity.translation = [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(colour_profile, identity)
    depth_sensor.add_read_only_option(rs.option.depth_units, scale)

    recorder = rs.recorder(str(path), device)
    try:
        for sensor, profile in ((depth_sensor, depth_profile), (colour_sensor, colour_profile)):
            sensor.open(profile)
            sensor.start(lambda frame: None)
        for n in range(N):
            for sensor, profile, pixels, bpp in (
                (depth_sensor, depth_profile, units[n], 2),
                (colour_sensor, colour_profile, np.ascontiguousarray(rgb[n]), 3),
            ):
                frame = rs.software_video_frame()
                frame.pixels = pixels
                frame.bpp, frame.stride = bpp, pixels.shape[1] * bpp
                frame.timestamp = float(stamps[n])
                frame.domain = rs.timestamp_domain.global_time
                frame.frame_number = n
                frame.profile = profile.as_video_stream_profile()
                if sensor is depth_sensor:
                    frame.depth_units = scale
                sensor.on_video_frame(frame)
    finally:
        for sensor in (depth_sensor, colour_sensor):
            for step in (sensor.stop, sensor.close):
                try:
                    step()
                except RuntimeError:
                    pass
        del recorder  # the last reference: closes the file
    return path


def rig_calibration_of(record: SceneRecord, serials: Sequence[str]) -> Any:
    """A ``RigCalibration`` of a record's cameras: serial ``serials[v]`` is view ``v``, its pose
    the record's ``T_world_cam[v]`` (world ``"board"`` stands for the scene's world frame)."""
    from mv6d.calib.board import BoardSpec
    from mv6d.calib.calibration import CameraCalibration, RigCalibration

    if len(serials) != record.num_views:
        raise ValueError(f"serials must name the {record.num_views} views, got {len(serials)}")
    cameras = {
        str(s): CameraCalibration(record.intrinsics, np.array(record.T_world_cam[v], dtype=np.float64), 0.0, 1, 0)
        for v, s in enumerate(serials)
    }
    return RigCalibration(BoardSpec(), "board", cameras)


def write_recording(
    folder: Path | str,
    records: SceneRecord | Sequence[SceneRecord],
    serials: Sequence[str] | None = None,
    calibration: Any | None = None,
    fps: int = 30,
    depth_scale_m: float = DEFAULT_DEPTH_SCALE_M,
    timestamps_ms: Sequence[float] | np.ndarray | None = None,
) -> dict[str, Path]:
    """Write frames of a fixed rig as a recording folder (module docstring).

    Args:
        folder: the folder (created; files of the same names are replaced).
        records: one ``SceneRecord`` per frame (or one record: a one-frame recording), all with
            the same views, intrinsics and camera poses.
        serials: the serial of each view; None: ``mv6d-0``, ``mv6d-1``, ...
        calibration: the ``RigCalibration`` to store as ``rig.json``; None: the records' poses
            (``rig_calibration_of``).
        fps: stream rate.
        depth_scale_m: metres per depth unit.
        timestamps_ms: ``(N,)`` frame timestamps shared by all cameras, or ``(V, N)`` per camera,
            ms; None: ``1000 n / fps``.

    Returns:
        The recording file of each serial.
    """
    from mv6d.calib.calibration import check_calibration_matches, save_calibration

    records = [records] if isinstance(records, SceneRecord) else list(records)
    if not records:
        raise ValueError("records must hold at least one frame")
    first = records[0]
    V = first.num_views
    serials = [f"mv6d-{v}" for v in range(V)] if serials is None else [str(s) for s in serials]
    if len(serials) != V or len(set(serials)) != V:
        raise ValueError(f"serials must be {V} distinct names, one per view, got {serials}")
    for n, record in enumerate(records[1:], start=1):
        if record.num_views != V or record.intrinsics != first.intrinsics:
            raise ValueError(f"records[{n}] has other views or intrinsics than records[0]")
        if not np.allclose(record.T_world_cam, first.T_world_cam, atol=1e-9):
            raise ValueError(f"records[{n}] has other camera poses than records[0]: a recording is of a fixed rig")
    stamps = None if timestamps_ms is None else np.asarray(timestamps_ms, dtype=np.float64)
    if stamps is not None and stamps.ndim == 1:
        stamps = np.broadcast_to(stamps, (V, len(stamps)))
    if stamps is not None and stamps.shape != (V, len(records)):
        raise ValueError(f"timestamps_ms must have shape ({len(records)},) or ({V}, {len(records)}), got {stamps.shape}")
    calib = rig_calibration_of(first, serials) if calibration is None else calibration
    size = (first.intrinsics.width, first.intrinsics.height)
    check_calibration_matches(calib, serials, {s: size for s in serials})

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for v, serial in enumerate(serials):
        paths[serial] = write_camera_recording(
            folder / f"{serial}.db3",
            serial,
            np.stack([r.rgb[v] for r in records]),
            np.stack([r.depth_m[v] for r in records]),
            first.intrinsics,
            fps=fps,
            depth_scale_m=depth_scale_m,
            timestamps_ms=None if stamps is None else stamps[v],
        )
    save_calibration(folder / CALIBRATION_FILE, calib)
    return paths


def recording_files(folder: Path | str) -> list[Path]:
    """The recording files in ``folder`` (``RECORDING_SUFFIXES``), sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"recording folder {folder} is not a directory")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in RECORDING_SUFFIXES)


def recording_captures(
    folder: Path | str, every: int = 10, max_captures: int = 30, timeout_s: float = 120.0
) -> dict[str, tuple[Intrinsics, list[np.ndarray]]]:
    """Colour frames of each camera of a recording folder, for ``mv6d calibrate``.

    Every camera's file is read frame after frame (no rig calibration needed, unlike
    :class:`RecordingSource`); its frames 0, ``every``, ``2 every``, ... are kept, at most
    ``max_captures`` of them.

    Args:
        folder: a recording folder (one file per camera; ``rig.json`` is not read).
        every: keep one frame in this many (>= 1).
        max_captures: most frames kept per camera (>= 1).
        timeout_s: most seconds to read one camera's file.

    Returns:
        ``serial -> (colour intrinsics from the stream profile, [(H, W, 3) uint8 RGB frames])``.

    Raises:
        RealSenseUnavailable: pyrealsense2 is not installed.
        ValueError: no recording files, bad arguments, two files of one camera, a file that
            does not play, or one whose reading does not end within ``timeout_s``.
    """
    for name, value in (("every", every), ("max_captures", max_captures)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    folder = Path(folder)
    files = recording_files(folder)
    if not files:
        raise ValueError(f"recording folder {folder} holds no recording ({', '.join(RECORDING_SUFFIXES)} files)")
    rs = import_pyrealsense2()
    out: dict[str, tuple[Intrinsics, list[np.ndarray]]] = {}
    for path in files:
        camera = _PlaybackCamera(rs, path, real_time=False)
        try:
            if camera.serial in out:
                raise ValueError(f"recording folder {folder}: two files of camera {camera.serial} (one is {path.name})")
            kept: list[np.ndarray] = []
            seen = [0]
            done = threading.Event()
            problem: list[str] = []

            def deliver(frame, kept=kept, seen=seen, done=done) -> bool:  # noqa: ANN001
                if seen[0] % every == 0 and len(kept) < max_captures:
                    kept.append(frame.rgb)
                seen[0] += 1
                if len(kept) >= max_captures:
                    done.set()
                return not done.is_set()

            camera.start(deliver, done.set, lambda message, done=done: (problem.append(message), done.set()))
            if not done.wait(timeout_s):
                raise ValueError(f"{path}: reading it did not end within {timeout_s:.0f} s")
            if problem:
                raise ValueError(f"{path}: {problem[0]}")
            if not kept:
                raise ValueError(f"{path}: no colour frame with depth in the recording")
            out[camera.serial] = (camera.intrinsics, kept)
        finally:
            camera.close()
    return out


class RecordingSource(RealSenseSource):
    """A recording folder played back as a :class:`~mv6d.live.realsense.RealSenseSource`.

    Views follow the calibration's camera order. Every camera's file is read frame after frame
    (``real_time=False``) and no frame is lost; a camera whose file ends is reported
    ``"ended"`` and the frames go on without its view.
    """

    def __init__(
        self,
        folder: Path | str,
        calibration: Any | None = None,
        real_time: bool = False,
        tolerance_ms: float | None = None,
        cache_size: int = 8,
        max_pending: int = 2,
        name: str | None = None,
    ) -> None:
        """Open the recordings in ``folder``.

        Args:
            folder: a recording folder (module docstring).
            calibration: a ``RigCalibration`` or the path of its file; None: ``folder/rig.json``.
            real_time: play at the recorded pace (frames may then be dropped) instead of frame
                after frame.
            tolerance_ms, cache_size, max_pending: as for ``RealSenseSource``.
            name: shown by the workbench; default "recording FOLDER".

        Raises:
            RealSenseUnavailable: pyrealsense2 is not installed.
            ValueError: no recording files, a file that does not play, two files of one camera,
                or a calibration that does not match the recordings' serials or resolutions.
        """
        folder = Path(folder)
        files = recording_files(folder)
        if not files:
            raise ValueError(f"recording folder {folder} holds no recording ({', '.join(RECORDING_SUFFIXES)} files)")
        if calibration is None:
            calibration = folder / CALIBRATION_FILE
        rs = import_pyrealsense2()
        self.folder = folder
        cameras: list[Any] = []
        try:
            for path in files:
                cameras.append(_PlaybackCamera(rs, path, real_time=real_time))
            self._setup(cameras, calibration, None, tolerance_ms, 1.0, cache_size, max_pending,
                        name or f"recording {folder}")  # fmt: skip
        except BaseException:
            for camera in cameras:
                camera.close()
            raise
