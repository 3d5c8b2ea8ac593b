"""Multi-view RGB-D frames from Intel RealSense cameras, live or from recordings.

:class:`RealSenseSource` streams colour and depth from one or more cameras, each opened by
serial number, and groups their frames into multi-view frames (``SceneRecord``):

- **Per camera.** Colour (``rgb8``) and depth (``z16``) streams; depth registered to colour with
  ``rs.align(rs.stream.color)``, skipped where the two streams are registered already (same
  intrinsics, identity extrinsics, as in recordings written by ``mv6d.live.recording``: there
  librealsense's align is no identity, it splats each depth pixel over a 2x2 block and leaves
  holes at rounding boundaries). Depth units come from the depth sensor
  (``get_depth_scale()``), intrinsics from the colour stream profile
  (``as_video_stream_profile().get_intrinsics()``; lens distortion is ignored, with a warning
  where the stream reports non-zero coefficients: D415 and D435 colour streams report zeros). Depth 0 (no measurement) stays 0, and fusion
  (``mv6d.geometry.fusion``) drops such pixels.
- **Across cameras** (:class:`FrameGrouper`): the cameras' frames with the nearest timestamps
  are grouped: each camera's frame must lie within ``tolerance_ms`` (default half a frame
  period) of the first camera's. Timestamps are the frames' own where their clock is the host's
  (``global_time``, ``system_time``), else their host arrival time. A frame without partners is
  dropped and counted. A camera whose stream ends (end of its recording), stalls (no frame for
  ``stall_s``, live only) or fails is reported by serial (:meth:`RealSenseSource.status`); the
  others go on and the frames lack its view until it comes back.
- **Output.** Views in the order of ``serials`` (of the calibration, for recordings), poses
  ``T_world_cam`` from the rig calibration (``mv6d.calib``; refused where its serials or
  resolutions do not match the streams), no objects. All views of a ``SceneRecord`` share one
  camera: a view whose intrinsics differ from the first view's is resampled into them with the
  homography ``K_s inv(K_ref)`` (``mv6d.data.layouts.resampled_view``).

It has the methods of the workbench's ``FrameSource`` (``name``, ``frame_ids``, ``load``,
``wait_new``, ``close``): frame ids count the multi-view frames from 0; the last
``cache_size`` frames stay loadable.

Recordings: live cameras run in real time (a slow reader loses frames, counted as dropped);
recordings play as fast as they are read (``real_time=False``), with back-pressure, so that no
frame is lost. Recordings are opened with ``rs.config.enable_device_from_file(path,
repeat_playback=False)``, but read from the playback device's sensors rather than through
``rs.pipeline``: in pyrealsense2 2.59 the pipeline's syncer pairs the depth and colour frames of
a non-real-time playback wrongly (depth ``n`` with colour ``n - 1``, or frame 0 lost), and
``set_real_time(False)`` after ``pipeline.start`` races with the first frames.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mv6d.data.layouts import resampled_view
from mv6d.data.format import SceneRecord
from mv6d.geometry.camera import Intrinsics
from mv6d.live import INSTALL_HINT

__all__ = [
    "CameraInfo",
    "CameraStatus",
    "FrameGrouper",
    "FrameInfo",
    "RealSenseSource",
    "RealSenseUnavailable",
    "connected_serials",
    "import_pyrealsense2",
    "intrinsics_from_rs",
]

log = logging.getLogger(__name__)


class RealSenseUnavailable(ImportError):
    """pyrealsense2 cannot be imported (the message says how to install it)."""


def import_pyrealsense2() -> Any:
    """The ``pyrealsense2`` module; :class:`RealSenseUnavailable` naming the install command if missing."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise RealSenseUnavailable(
            f"pyrealsense2 is not installed ({exc}); install it with {INSTALL_HINT} (wheels for Linux x86-64)"
        ) from None
    return rs


def connected_serials(rs: Any | None = None) -> list[str]:
    """Serial numbers of the RealSense devices connected now (empty without any)."""
    rs = import_pyrealsense2() if rs is None else rs
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


def intrinsics_from_rs(intr: Any, origin: str = "") -> Intrinsics:
    """``Intrinsics`` of an ``rs.intrinsics`` (same pixel convention: centre of pixel (0, 0) at
    (0, 0)); distortion is dropped, with a warning naming ``origin`` where it is not zero."""
    if any(float(c) != 0.0 for c in intr.coeffs):
        log.warning("%s: the colour stream reports distortion %s %s; mv6d ignores it", origin or "camera",
                    intr.model, [round(float(c), 5) for c in intr.coeffs])  # fmt: skip
    return Intrinsics(float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy), int(intr.width), int(intr.height))


# -- one camera's frames ----------------------------------------------------------------------


@dataclass
class _Frame:
    """One colour image with the depth registered to it."""

    timestamp_ms: float
    frame_number: int
    host_s: float
    """``time.monotonic()`` when it arrived."""
    rgb: np.ndarray
    """``(H, W, 3)`` uint8."""
    depth_m: np.ndarray
    """``(H, W)`` float32 metres, 0 = no depth."""


def _host_clock_ms(rs: Any, frame: Any) -> float:
    """A timestamp of ``frame`` on the host clock, ms: its own where its domain is the host's,
    else its recorded arrival time, else now."""
    if frame.get_frame_timestamp_domain() in (rs.timestamp_domain.global_time, rs.timestamp_domain.system_time):
        return float(frame.get_timestamp())
    arrival = rs.frame_metadata_value.time_of_arrival
    if frame.supports_frame_metadata(arrival):
        return float(frame.get_frame_metadata(arrival))
    return time.time() * 1000.0


def _rgb_image(rs: Any, frame: Any) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB copy of a colour frame (rgb8, bgr8, rgba8, bgra8 or yuyv)."""
    frame = frame.as_video_frame()
    fmt = frame.get_profile().format()
    data = np.asanyarray(frame.get_data())
    h, w = frame.get_height(), frame.get_width()
    if fmt == rs.format.rgb8:
        return np.array(data.reshape(h, w, 3), dtype=np.uint8)
    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(data.reshape(h, w, 3)[..., ::-1])
    if fmt == rs.format.rgba8:
        return np.ascontiguousarray(data.reshape(h, w, 4)[..., :3])
    if fmt == rs.format.bgra8:
        return np.ascontiguousarray(data.reshape(h, w, 4)[..., 2::-1])
    if fmt == rs.format.yuyv:
        import cv2

        return cv2.cvtColor(np.asarray(data, dtype=np.uint8).reshape(h, w, 2), cv2.COLOR_YUV2RGB_YUYV)
    raise ValueError(f"colour format {fmt} is not supported (rgb8, bgr8, rgba8, bgra8, yuyv)")


def _depth_metres(depth: Any, scale_m: float) -> np.ndarray:
    """``(H, W)`` float32 metres of a z16 depth frame (0 stays 0)."""
    depth = depth.as_video_frame()
    units = np.asanyarray(depth.get_data()).reshape(depth.get_height(), depth.get_width())
    return (units * np.float32(scale_m)).astype(np.float32)


class _Registration:
    """Depth registered to colour: ``rs.align(rs.stream.color)``, unless the streams are registered already."""

    def __init__(self, rs: Any, depth_profile: Any, colour_profile: Any) -> None:
        self._rs = rs
        di = depth_profile.as_video_stream_profile().get_intrinsics()
        ci = colour_profile.as_video_stream_profile().get_intrinsics()
        same = (
            (di.width, di.height, di.fx, di.fy, di.ppx, di.ppy) == (ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)
            and not any(di.coeffs)
            and not any(ci.coeffs)
        )
        try:
            ext = depth_profile.get_extrinsics_to(colour_profile)
            identity = np.allclose(ext.rotation, np.eye(3).ravel(), atol=1e-7) and np.allclose(ext.translation, 0.0, atol=1e-7)
        except RuntimeError:  # none recorded: librealsense itself then assumes the identity
            identity = True
        self.needed = not (same and identity)
        """False where depth and colour are registered already."""
        self._align = rs.align(rs.stream.color) if self.needed else None
        self._pair: tuple[Any, Any] | None = None
        self._composer: Any = None
        self._composed: Any = None

    def _frameset(self, depth: Any, colour: Any) -> Any:
        """A frameset of two frames (rs.align takes framesets only)."""
        if self._composer is None:
            rs = self._rs

            def compose(_frame: Any, source: Any) -> None:
                assert self._pair is not None
                source.frame_ready(source.allocate_composite_frame(list(self._pair)))

            self._composer = rs.processing_block(compose)
            self._composed = rs.frame_queue(1)
            self._composer.start(self._composed)
        self._pair = (depth, colour)
        try:
            self._composer.invoke(depth)
            return self._composed.wait_for_frame(1000).as_frameset()
        finally:
            self._pair = None

    def apply(self, depth: Any, colour: Any, frameset: Any | None = None) -> tuple[Any, Any]:
        """``(depth, colour)`` frames with the depth on the colour camera's pixel grid."""
        if not self.needed:
            return depth, colour
        if frameset is None:
            frameset = self._frameset(depth, colour)
        aligned = self._align.process(frameset)
        return aligned.get_depth_frame(), aligned.get_color_frame()


def _video_profile(profiles: Sequence[Any], stream: Any) -> Any | None:
    return next((p for p in profiles if p.stream_type() == stream and p.is_video_stream_profile()), None)


class _Camera:
    """What the source needs of one camera (live or a recording)."""

    live: bool
    serial: str
    origin: str
    """The device, or the recording file, for messages."""
    intrinsics: Intrinsics
    depth_scale_m: float
    fps: float
    depth_registered: bool
    """True where depth needed no ``rs.align`` (the streams are registered already)."""
    unpaired: int = 0
    """Depth or colour frames without a partner of the other stream."""

    def start(self, deliver: Callable[[_Frame], bool], ended: Callable[[], None], failed: Callable[[str], None]) -> None:
        """Start delivering frames (``deliver`` returns False once the source closes); a
        recording calls ``ended`` at its end, ``failed`` where a frame cannot be read."""
        raise NotImplementedError

    def poll(self) -> list[_Frame]:
        return []

    def close(self) -> None:
        raise NotImplementedError


class _LiveCamera(_Camera):
    """A connected camera, through ``rs.pipeline`` (its syncer pairs depth and colour)."""

    live = True

    def __init__(self, rs: Any, serial: str, width: int, height: int, fps: int, depth_size: tuple[int, int] | None) -> None:
        self._rs = rs
        self.serial = serial
        self.origin = f"camera {serial}"
        dw, dh = (width, height) if depth_size is None else depth_size
        cfg = rs.config()
        cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, int(dw), int(dh), rs.format.z16, int(fps))
        cfg.enable_stream(rs.stream.color, int(width), int(height), rs.format.rgb8, int(fps))
        self._pipe = rs.pipeline()
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as exc:
            raise ValueError(
                f"camera {serial} cannot stream colour {width}x{height} and depth {dw}x{dh} at {fps} fps: {exc}"
            ) from None
        self._started = True
        colour = profile.get_stream(rs.stream.color)
        depth = profile.get_stream(rs.stream.depth)
        self.intrinsics = intrinsics_from_rs(colour.as_video_stream_profile().get_intrinsics(), self.origin)
        self.depth_scale_m = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self.fps = float(colour.fps())
        self._registration = _Registration(rs, depth, colour)
        self.depth_registered = not self._registration.needed

    def start(self, deliver: Callable[[_Frame], bool], ended: Callable[[], None], failed: Callable[[str], None]) -> None:
        pass  # streaming since __init__ (its stream profile gave the intrinsics)

    def poll(self) -> list[_Frame]:
        """The framesets that arrived since the last call (RuntimeError once the device is gone)."""
        rs, out = self._rs, []
        while self._started:
            frameset = self._pipe.poll_for_frames()
            if not frameset:
                break
            depth, colour = frameset.get_depth_frame(), frameset.get_color_frame()
            if not depth or not colour:
                self.unpaired += 1
                continue
            depth, colour = self._registration.apply(depth, colour, frameset)
            out.append(
                _Frame(
                    timestamp_ms=_host_clock_ms(rs, colour),
                    frame_number=int(colour.get_frame_number()),
                    host_s=time.monotonic(),
                    rgb=_rgb_image(rs, colour),
                    depth_m=_depth_metres(depth, self.depth_scale_m),
                )
            )
        return out

    def close(self) -> None:
        if self._started:
            self._started = False
            try:
                self._pipe.stop()
            except RuntimeError:
                pass


class _PlaybackCamera(_Camera):
    """One camera's recording file, read from its playback device's sensors (module docstring)."""

    live = False

    def __init__(self, rs: Any, path: Path | str, real_time: bool = False) -> None:
        self._rs = rs
        path = Path(path)
        self.path = path
        self.origin = f"recording {path}"
        if not path.is_file():
            raise ValueError(f"recording {path} does not exist")
        cfg = rs.config()
        cfg.enable_device_from_file(str(path), repeat_playback=False)
        self._pipe = rs.pipeline()  # only to resolve the file's device; never started
        try:
            profile = cfg.resolve(rs.pipeline_wrapper(self._pipe))
        except RuntimeError as exc:
            raise ValueError(f"{path}: not a recording pyrealsense2 {getattr(rs, '__version__', '')} can play: {exc}") from None
        self._cfg, self._profile = cfg, profile
        device = profile.get_device()
        self._playback = device.as_playback()
        self._playback.set_real_time(bool(real_time))  # before any sensor starts: no frame is lost
        if device.supports(rs.camera_info.serial_number):
            self.serial = str(device.get_info(rs.camera_info.serial_number))
        else:
            self.serial = path.stem
        self._opened: list[tuple[Any, list[Any]]] = []  # (sensor, its profiles to open)
        depth = colour = None
        for sensor in device.query_sensors():
            profiles = sensor.get_stream_profiles()
            chosen = []
            for stream in (rs.stream.depth, rs.stream.color):
                p = _video_profile(profiles, stream)
                if p is not None and (depth if stream == rs.stream.depth else colour) is None:
                    chosen.append(p)
                    if stream == rs.stream.depth:
                        depth = p
                    else:
                        colour = p
            if chosen:
                self._opened.append((sensor, chosen))
        missing = [name for name, p in (("depth", depth), ("colour", colour)) if p is None]
        if missing:
            raise ValueError(f"{path}: the recording has no {' and no '.join(missing)} stream")
        try:
            self.depth_scale_m = float(device.first_depth_sensor().get_depth_scale())
        except RuntimeError as exc:
            raise ValueError(f"{path}: the recording holds no depth units: {exc}") from None
        self.intrinsics = intrinsics_from_rs(colour.as_video_stream_profile().get_intrinsics(), self.origin)
        self.fps = float(colour.fps()) or 30.0
        self._depth_uid = depth.unique_id()
        self._registration = _Registration(rs, depth, colour)
        self.depth_registered = not self._registration.needed
        self._pair_tolerance_ms = 0.5 * 1000.0 / self.fps
        self._lock = threading.Lock()
        self._depths: deque[Any] = deque()
        self._colours: deque[Any] = deque()
        self._deliver: Callable[[_Frame], bool] | None = None
        self._failed: Callable[[str], None] | None = None
        self._started = False
        self._closed = False

    def start(self, deliver: Callable[[_Frame], bool], ended: Callable[[], None], failed: Callable[[str], None]) -> None:
        rs = self._rs
        self._deliver = deliver
        self._failed = failed
        resumed = threading.Event()

        def on_status(status: Any) -> None:
            if status == rs.playback_status.stopped and resumed.is_set():
                ended()

        self._playback.set_status_changed_callback(on_status)
        self._playback.pause()  # no frame before every sensor listens
        for sensor, profiles in self._opened:
            sensor.open(profiles)
            sensor.start(self._on_frame)
        self._started = True
        resumed.set()
        self._playback.resume()

    def _on_frame(self, frame: Any) -> None:
        """A librealsense callback: pair depth and colour by timestamp; never raises."""
        try:
            if self._closed:
                return
            frame.keep()
            # One callback at a time (the playback calls them one after another, but from one
            # thread per sensor): frames are delivered in order, the registration never shared.
            with self._lock:
                is_depth = frame.get_profile().unique_id() == self._depth_uid
                (self._depths if is_depth else self._colours).append(frame)
                while self._depths and self._colours:
                    d, c = self._depths[0], self._colours[0]
                    dt = d.get_timestamp() - c.get_timestamp()
                    if abs(dt) > self._pair_tolerance_ms:
                        (self._depths if dt < 0 else self._colours).popleft()
                        self.unpaired += 1
                        continue
                    self._depths.popleft()
                    self._colours.popleft()
                    if self._deliver is None or not self._deliver(self._frame(d, c)):
                        return  # the source is closing
        except Exception as exc:  # an exception must not reach librealsense's thread
            log.debug("%s: a frame could not be read", self.origin, exc_info=True)
            if self._failed is not None:
                self._failed(f"a frame could not be read: {type(exc).__name__}: {exc}")

    def _frame(self, depth: Any, colour: Any) -> _Frame:
        rs = self._rs
        depth, colour = self._registration.apply(depth, colour)
        return _Frame(
            timestamp_ms=_host_clock_ms(rs, colour),
            frame_number=int(colour.get_frame_number()),
            host_s=time.monotonic(),
            rgb=_rgb_image(rs, colour),
            depth_m=_depth_metres(depth, self.depth_scale_m),
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._started:
            for sensor, _ in self._opened:
                for step in (sensor.stop, sensor.close):
                    try:
                        step()
                    except RuntimeError:
                        pass
        with self._lock:
            self._depths.clear()
            self._colours.clear()


# -- grouping frames across cameras ----------------------------------------------------------


class FrameGrouper:
    """Groups the frames of several cameras by nearest timestamps (no pyrealsense2 needed).

    Each camera's pending frames are queued in arrival order (timestamps ascending).
    :meth:`next_group` takes the first camera that can still deliver as the reference; its
    oldest pending frame at ``t`` is grouped with, from every other such camera, its first
    pending frame within ``[t - tolerance_ms, t + tolerance_ms]``. Older frames of the others
    can never be grouped any more and are dropped; where a camera's oldest frame is already
    later than ``t + tolerance_ms``, the reference frame is dropped instead. A camera that has
    nothing pending is waited for, unless it is ``gone`` (ended, stalled, failed): then the
    group is made without it.
    """

    def __init__(self, serials: Sequence[str], tolerance_ms: float) -> None:
        tol = float(tolerance_ms)
        if not (math.isfinite(tol) and tol >= 0):
            raise ValueError(f"tolerance_ms must be a finite number >= 0, got {tolerance_ms!r}")
        if not serials or len(set(serials)) != len(serials):
            raise ValueError(f"serials must be distinct and at least one, got {list(serials)}")
        self.serials = tuple(str(s) for s in serials)
        self.tolerance_ms = tol
        self.pending: dict[str, deque[Any]] = {s: deque() for s in self.serials}
        self.dropped: dict[str, int] = {s: 0 for s in self.serials}
        """Frames dropped because they had no partners, by serial."""

    def add(self, serial: str, frame: Any) -> None:
        """Queue ``frame`` (anything with ``timestamp_ms``) of camera ``serial``."""
        self.pending[serial].append(frame)

    def drop_oldest(self, serial: str) -> None:
        if self.pending[serial]:
            self.pending[serial].popleft()
            self.dropped[serial] += 1

    def next_group(self, gone: Sequence[str] | set[str] = ()) -> dict[str, Any] | None:
        """The next group ``{serial: frame}`` (cameras in serial order), or None until more frames arrive."""
        gone = set(gone)
        tol = self.tolerance_ms
        while True:
            active = [s for s in self.serials if self.pending[s] or s not in gone]
            if not active or not self.pending[active[0]]:
                return None
            ref = active[0]
            t = self.pending[ref][0].timestamp_ms
            chosen = {ref: self.pending[ref][0]}
            waiting = missing = False
            for s in active[1:]:
                queue = self.pending[s]
                while queue and queue[0].timestamp_ms < t - tol:
                    queue.popleft()
                    self.dropped[s] += 1
                if not queue:
                    waiting |= s not in gone
                elif queue[0].timestamp_ms <= t + tol:
                    chosen[s] = queue[0]
                else:
                    missing = True
            if missing:
                self.pending[ref].popleft()
                self.dropped[ref] += 1
                continue
            if waiting:
                return None
            for s in chosen:
                self.pending[s].popleft()
            return chosen


# -- the source -------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraStatus:
    """How one camera of a :class:`RealSenseSource` is doing."""

    serial: str
    state: str
    """``"starting"`` (no frame yet), ``"streaming"``, ``"stalled"`` (no frame for ``stall_s``),
    ``"ended"`` (its recording ended) or ``"failed"`` (an error; see ``message``)."""
    connected: bool
    """True while it streams (states starting and streaming)."""
    frames_received: int
    """Colour frames with registered depth it delivered."""
    frames_used: int
    """Of these, the ones in multi-view frames."""
    frames_dropped: int
    """Frames lost: gaps in its frame numbers, depth or colour frames without a partner, frames
    without partners of the other cameras, and (live) frames the source could not keep up with."""
    frame_age_s: float | None
    """Seconds since its latest frame arrived (None before the first)."""
    last_timestamp_ms: float | None
    """Timestamp of its latest frame (host clock, ms), or None."""
    message: str = ""
    """Why it is not streaming, where it is not."""

    def describe(self) -> str:
        """One line, e.g. ``123456 streaming: 120 frames, 2 dropped, latest 0.03 s ago``."""
        age = "" if self.frame_age_s is None else f", latest {self.frame_age_s:.2f} s ago"
        text = f"{self.serial} {self.state}: {self.frames_received} frames, {self.frames_dropped} dropped{age}"
        return text + (f" ({self.message})" if self.message else "")


@dataclass(frozen=True)
class CameraInfo:
    """What one camera's streams report."""

    serial: str
    origin: str
    """``"camera SERIAL"`` or ``"recording PATH"``."""
    intrinsics: Intrinsics
    """Of its colour stream (``get_intrinsics()`` of the colour stream profile)."""
    depth_scale_m: float
    """Metres per depth unit (``get_depth_scale()`` of its depth sensor)."""
    fps: float
    depth_registered: bool
    """True where depth and colour were registered already (no ``rs.align`` needed)."""


@dataclass(frozen=True)
class FrameInfo:
    """Where a multi-view frame's views came from."""

    serials: tuple[str, ...]
    """The camera of each view, in view order (a camera that had ended or stalled is absent)."""
    timestamps_ms: tuple[float, ...]
    """Each view's timestamp, host clock, ms."""


class _CameraState:
    def __init__(self, camera: _Camera) -> None:
        self.camera = camera
        self.state = "starting"
        self.message = ""
        self.received = 0
        self.used = 0
        self.gaps = 0
        self.last_number: int | None = None
        self.last_host_s: float | None = None
        self.last_timestamp_ms: float | None = None
        self.ended = False
        self.failed = False



class RealSenseSource:
    """Multi-view frames from RealSense cameras (module docstring); a workbench ``FrameSource``.

    Thread-safe. A background thread reads the cameras and makes the frames; ``close`` stops it
    and the cameras.
    """

    name: str

    def __init__(
        self,
        serials: Sequence[str],
        calibration: Any,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        depth_size: tuple[int, int] | None = None,
        tolerance_ms: float | None = None,
        stall_s: float = 1.0,
        cache_size: int = 8,
        max_pending: int = 2,
        name: str | None = None,
    ) -> None:
        """Open the connected cameras ``serials`` and start streaming.

        Args:
            serials: the cameras, by serial number; the first one's frame is the reference view.
            calibration: a ``RigCalibration`` or the path of its JSON file (``mv6d calibrate``).
            width, height: colour resolution, pixels (the calibrated one).
            fps: frame rate of both streams.
            depth_size: depth resolution ``(width, height)``; None: the colour one.
            tolerance_ms: largest timestamp difference to the reference camera's frame within a
                group, ms; None: half a frame period.
            stall_s: a camera without a frame for this long is reported stalled, seconds.
            cache_size: how many of the latest frames stay loadable.
            max_pending: frames made but not yet returned by ``wait_new`` (older ones are skipped).
            name: shown by the workbench; default "RealSense SERIAL, ...".

        Raises:
            RealSenseUnavailable: pyrealsense2 is not installed.
            ValueError: a camera is not connected or cannot stream the mode, or the calibration
                does not match the cameras.
        """
        rs = import_pyrealsense2()
        serials = [str(s) for s in serials]
        if not serials:
            raise ValueError("serials must name at least one camera")
        connected = connected_serials(rs)
        absent = [s for s in serials if s not in connected]
        if absent:
            raise ValueError(
                f"RealSense camera(s) {', '.join(absent)} are not connected "
                f"(connected: {', '.join(connected) if connected else 'none'})"
            )
        cameras: list[_Camera] = []
        try:
            for serial in serials:
                cameras.append(_LiveCamera(rs, serial, width, height, fps, depth_size))
            self._setup(cameras, calibration, serials, tolerance_ms, stall_s, cache_size, max_pending,
                        name or "RealSense " + ", ".join(serials))  # fmt: skip
        except BaseException:
            for camera in cameras:
                camera.close()
            raise

    # -- set-up ----------------------------------------------------------------------------

    def _setup(
        self,
        cameras: list[_Camera],
        calibration: Any,
        order: Sequence[str] | None,
        tolerance_ms: float | None,
        stall_s: float,
        cache_size: int,
        max_pending: int,
        name: str,
    ) -> None:
        from mv6d.calib.calibration import RigCalibration, check_calibration_matches, load_calibration

        calib = calibration if isinstance(calibration, RigCalibration) else load_calibration(calibration)
        by_serial: dict[str, _Camera] = {}
        for camera in cameras:
            if camera.serial in by_serial:
                raise ValueError(f"camera {camera.serial} appears twice ({by_serial[camera.serial].origin}, {camera.origin})")
            by_serial[camera.serial] = camera
        resolutions = {s: (c.intrinsics.width, c.intrinsics.height) for s, c in by_serial.items()}
        try:
            check_calibration_matches(calib, list(by_serial), resolutions)
        except ValueError as exc:
            where = "" if isinstance(calibration, RigCalibration) else f"{calibration}: "
            raise ValueError(f"{where}{exc}") from None
        if order is None:  # recordings: the calibration's camera order
            order = [s for s in calib.cameras if s in by_serial]
        for value, what in ((cache_size, "cache_size"), (max_pending, "max_pending")):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{what} must be an int >= 1, got {value!r}")
        stall = float(stall_s)
        if not (math.isfinite(stall) and stall > 0):
            raise ValueError(f"stall_s must be a finite number > 0 seconds, got {stall_s!r}")
        fps = min(c.fps for c in cameras)
        self.name = name
        self.serials: tuple[str, ...] = tuple(order)
        """The cameras, in view order."""
        self.calibration = calib
        self.tolerance_ms = 0.5 * 1000.0 / fps if tolerance_ms is None else float(tolerance_ms)
        self.stall_s = stall
        self._cameras = [by_serial[s] for s in self.serials]
        self._states = {s: _CameraState(by_serial[s]) for s in self.serials}
        self._T_world_cam = {s: np.asarray(calib.cameras[s].T_world_cam, dtype=np.float64) for s in self.serials}
        self._grouper = FrameGrouper(self.serials, self.tolerance_ms)
        self._camera_capacity = 4
        self._live = any(c.live for c in cameras)
        self._cache_size = cache_size
        self._max_pending = max_pending
        self._cond = threading.Condition()
        self._closed = False
        self._records: OrderedDict[int, tuple[SceneRecord, FrameInfo]] = OrderedDict()
        self._queue: deque[int] = deque()
        self._made = 0
        self._building = 0
        self._started_s = time.monotonic()
        self.events: list[str] = []
        """What happened to the cameras while streaming (stalled, streams again, ended, failed), oldest first."""
        for camera in self._cameras:
            camera.start(
                lambda frame, s=camera.serial: self._deliver(s, frame),
                lambda s=camera.serial: self._ended(s),
                lambda message, s=camera.serial: self._failed(s, message),
            )
        self._thread = threading.Thread(target=self._run, name=f"RealSenseSource({name})", daemon=True)
        self._thread.start()

    # -- camera events (any thread) --------------------------------------------------------

    def _deliver(self, serial: str, frame: _Frame) -> bool:
        """Queue a camera's frame; a recording waits for room. False once closed."""
        with self._cond:
            st = self._states[serial]
            pending = self._grouper.pending[serial]
            if not st.camera.live:
                while len(pending) >= self._camera_capacity and not self._closed:
                    self._cond.wait(0.05)
            if self._closed:
                return False
            if st.camera.live and len(pending) >= max(self._camera_capacity, int(st.camera.fps * self.stall_s) + 2):
                self._grouper.drop_oldest(serial)
            if st.last_number is not None and frame.frame_number > st.last_number + 1:
                st.gaps += frame.frame_number - st.last_number - 1
            st.last_number = frame.frame_number
            st.received += 1
            st.last_host_s = frame.host_s
            st.last_timestamp_ms = frame.timestamp_ms
            if st.state in ("starting", "stalled"):
                if st.state == "stalled":
                    self._note(f"camera {serial} streams again", logging.INFO)
                st.state, st.message = "streaming", ""
            self._grouper.add(serial, frame)
            self._cond.notify_all()
            return True

    def _ended(self, serial: str) -> None:
        with self._cond:
            st = self._states[serial]
            if not st.ended:
                st.ended = True
                if not self._closed:
                    st.state, st.message = "ended", f"its {st.camera.origin} ended after {st.received} frames"
                    self._note(f"camera {serial}: {st.message}", logging.INFO)
            self._cond.notify_all()

    def _failed(self, serial: str, message: str) -> None:
        with self._cond:
            st = self._states[serial]
            if not st.failed and not self._closed:
                st.failed, st.state, st.message = True, "failed", message
                self._note(f"camera {serial} failed: {message}")
            self._cond.notify_all()

    def _note(self, message: str, level: int = logging.WARNING) -> None:
        """Record an event (caller holds the lock)."""
        log.log(level, "%s: %s", self.name, message)
        self.events.append(message)

    # -- the worker ------------------------------------------------------------------------

    def _update_states(self, now: float) -> set[str]:
        """Stall detection; the serials that deliver nothing for now (caller holds the lock)."""
        gone = set()
        for serial, st in self._states.items():
            if st.camera.live and not st.failed:
                since = st.last_host_s if st.last_host_s is not None else self._started_s
                grace = self.stall_s if st.last_host_s is not None else max(self.stall_s, 5.0)
                if now - since > grace and st.state != "stalled":
                    st.state = "stalled"
                    st.message = f"no frame for {now - since:.1f} s"
                    self._note(f"camera {serial} stalled: {st.message}")
            if st.ended or st.failed or st.state == "stalled":
                gone.add(serial)
        return gone

    def _run(self) -> None:
        while True:
            try:
                if self._step():
                    return
            except Exception as exc:  # keep streaming: report and go on
                log.exception("%s: making a frame failed", self.name)
                with self._cond:
                    self._building = 0  # the frames being made are lost
                    self.events.append(f"making a frame failed: {type(exc).__name__}: {exc}")
                    if self._closed:
                        return
                    self._cond.wait(0.1)

    def _step(self) -> bool:
        """One round of the worker; True once closed."""
        for camera in self._cameras:
            st = self._states[camera.serial]
            if not camera.live or st.failed:
                continue
            try:
                frames = camera.poll()
            except Exception as exc:  # a device unplugged, a frame that does not convert
                self._failed(camera.serial, f"{type(exc).__name__}: {exc}")
                continue
            for frame in frames:
                self._deliver(camera.serial, frame)
        groups = []
        with self._cond:
            if self._closed:
                return True
            gone = self._update_states(time.monotonic())
            while self._live or len(self._queue) + len(groups) < self._max_pending:
                group = self._grouper.next_group(gone)
                if group is None:
                    break
                groups.append((self._made, group))
                self._made += 1
            if groups:
                self._building = len(groups)  # taken from the grouper, not yet in the queue
                self._cond.notify_all()  # room in the cameras' queues
            else:
                self._cond.wait(0.005 if self._live else 0.1)
                return False
        made = [(frame_id, group, self._build(frame_id, group)) for frame_id, group in groups]
        with self._cond:
            for frame_id, group, entry in made:
                for serial in group:
                    self._states[serial].used += 1
                self._records[frame_id] = entry
                while len(self._records) > self._cache_size:
                    self._records.popitem(last=False)
                self._queue.append(frame_id)
                while len(self._queue) > self._max_pending:  # live only: skip the oldest
                    self._queue.popleft()
            self._building = 0
            self._cond.notify_all()
        return False

    def _build(self, frame_id: int, group: Mapping[str, _Frame]) -> tuple[SceneRecord, FrameInfo]:
        serials = [s for s in self.serials if s in group]
        reference = self._states[serials[0]].camera.intrinsics
        views = []
        for serial in serials:
            frame, intr = group[serial], self._states[serial].camera.intrinsics
            view = SceneRecord(
                scene_id=frame_id,
                intrinsics=intr,
                rgb=frame.rgb[None],
                depth_m=frame.depth_m[None],
                T_world_cam=self._T_world_cam[serial][None],
                T_world_cam_nominal=None,
                obj_ids=np.zeros(0, np.int64),
                T_world_obj=np.zeros((0, 4, 4)),
                masks_visib=np.zeros((1, 0, intr.height, intr.width), bool),
                masks_full=np.zeros((1, 0, intr.height, intr.width), bool),
            )
            views.append(view if intr == reference else resampled_view(view, reference))
        V, H, W = len(views), reference.height, reference.width
        record = SceneRecord(
            scene_id=frame_id,
            intrinsics=reference,
            rgb=np.concatenate([v.rgb for v in views]),
            depth_m=np.concatenate([v.depth_m for v in views]).astype(np.float32, copy=False),
            T_world_cam=np.concatenate([v.T_world_cam for v in views]),
            T_world_cam_nominal=None,
            obj_ids=np.zeros(0, np.int64),
            T_world_obj=np.zeros((0, 4, 4)),
            masks_visib=np.zeros((V, 0, H, W), bool),
            masks_full=np.zeros((V, 0, H, W), bool),
        )
        return record, FrameInfo(tuple(serials), tuple(float(group[s].timestamp_ms) for s in serials))

    # -- FrameSource -----------------------------------------------------------------------

    def frame_ids(self) -> list[int]:
        """Ids of the frames that can be loaded now (the latest ``cache_size``), ascending."""
        with self._cond:
            return sorted(self._records)

    def load(self, frame_id: int) -> SceneRecord:
        """The multi-view frame ``frame_id`` (ValueError for one not made yet or no longer kept)."""
        return self._entry(frame_id)[0]

    def frame_info(self, frame_id: int) -> FrameInfo:
        """The cameras and timestamps of frame ``frame_id``'s views."""
        return self._entry(frame_id)[1]

    def _entry(self, frame_id: int) -> tuple[SceneRecord, FrameInfo]:
        with self._cond:
            entry = self._records.get(int(frame_id)) if isinstance(frame_id, (int, np.integer)) else None
            made = self._made
        if entry is None:
            if isinstance(frame_id, (int, np.integer)) and 0 <= frame_id < made:
                raise ValueError(f"frame {frame_id} is no longer kept (the source keeps the latest {self._cache_size})")
            raise ValueError(f"frame {frame_id!r} has not been made (frames so far: {made})")
        return entry

    def wait_new(self, timeout_s: float) -> int | None:
        """The next frame made (oldest first; live: the latest ``max_pending``); None on timeout
        or once closed. Once every camera has ended, it waits ``timeout_s`` and returns None."""
        value = float(timeout_s)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"timeout_s must be a finite number >= 0 seconds, got {timeout_s!r}")
        deadline = time.monotonic() + value
        with self._cond:
            while not self._queue and not self._closed:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            if self._closed:
                return None
            frame_id = self._queue.popleft()
            self._cond.notify_all()  # room for the worker (recordings)
            return frame_id

    @property
    def finished(self) -> bool:
        """True once no frame will come any more: every camera ended or failed, all frames handed out."""
        with self._cond:
            done = all(st.ended or st.failed for st in self._states.values())
            return done and not self._building and not self._queue and not any(self._grouper.pending.values())

    @property
    def cameras(self) -> tuple[CameraInfo, ...]:
        """What each camera's streams report, in view order."""
        return tuple(
            CameraInfo(c.serial, c.origin, c.intrinsics, c.depth_scale_m, c.fps, c.depth_registered)
            for c in self._cameras
        )

    def status(self) -> list[CameraStatus]:
        """Each camera's status, in view order."""
        now = time.monotonic()
        with self._cond:
            return [
                CameraStatus(
                    serial=serial,
                    state=st.state,
                    connected=st.state in ("starting", "streaming"),
                    frames_received=st.received,
                    frames_used=st.used,
                    frames_dropped=st.gaps + st.camera.unpaired + self._grouper.dropped[serial],
                    frame_age_s=None if st.last_host_s is None else now - st.last_host_s,
                    last_timestamp_ms=st.last_timestamp_ms,
                    message=st.message,
                )
                for serial, st in self._states.items()
            ]

    def status_text(self) -> str:
        """All cameras' status, one line each."""
        return "\n".join(s.describe() for s in self.status())

    def close(self) -> None:
        """Stop the worker and the cameras (idempotent); ``wait_new`` returns None afterwards."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        for camera in self._cameras:
            try:
                camera.close()
            except Exception:  # close every camera whatever one of them does
                log.exception("%s: closing %s failed", self.name, camera.origin)

    def __enter__(self) -> RealSenseSource:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
