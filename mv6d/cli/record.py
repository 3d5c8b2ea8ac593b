"""``mv6d record``: record frames of connected RealSense cameras into a recording folder.

Output (``--out DIR``; ``mv6d.live.recording`` describes it)::

    DIR/
      SERIAL_A.db3     colour (rgb8) and depth (z16) of camera SERIAL_A, librealsense's recorder
      SERIAL_B.db3
      rig.json         a copy of --calibration (checked against the cameras' serials and resolution);
                       without --calibration none: a recording of the ChArUco board for
                       ``mv6d calibrate --recording DIR``, which makes the rig.json

Each camera streams from its own ``rs.pipeline`` with ``rs.config.enable_record_to_file``; the
recorder keeps every frame a camera sends between start and stop, so a file holds at least
``--frames`` frames. Play a folder back with ``mv6d.live.recording.RecordingSource``.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path


def _fail(message: str) -> SystemExit:
    return SystemExit(f"mv6d record: {message}")


def record(
    out: Path = Path("recording"),
    serials: tuple[str, ...] = (),
    calibration: Path | None = None,
    frames: int = 30,
    width: int = 640,
    height: int = 480,
    fps: int = 30,
    timeout_s: float = 10.0,
) -> int:
    """Record --frames frames from each connected RealSense camera into --out (one .db3 per camera + rig.json).

    Args:
        out: Folder to write (created; must not hold recordings yet).
        serials: Cameras to record, by serial number; none given: every connected camera.
        calibration: The rig calibration (mv6d calibrate) of these cameras at this resolution;
            copied into the folder as rig.json. None: a recording to calibrate from
            (``mv6d calibrate --recording OUT``, the board in every camera's view).
        frames: Frames to record per camera (>= 1).
        width: Colour and depth width, pixels.
        height: Colour and depth height, pixels.
        fps: Frame rate.
        timeout_s: Give up when a camera sends no frame for this long, seconds.

    Returns:
        0 once every file is written.
    """
    if isinstance(frames, bool) or frames < 1:
        raise _fail(f"--frames must be >= 1, got {frames}")
    if not timeout_s > 0:
        raise _fail(f"--timeout-s must be > 0, got {timeout_s}")
    from mv6d.live.realsense import RealSenseUnavailable, connected_serials, import_pyrealsense2

    try:
        rs = import_pyrealsense2()
    except RealSenseUnavailable as exc:
        raise _fail(str(exc)) from None
    connected = connected_serials(rs)
    if not connected:
        raise _fail("no RealSense camera is connected (pyrealsense2 finds none; check the USB 3 cables, or rs-enumerate-devices)")
    chosen = list(serials) or connected
    absent = [s for s in chosen if s not in connected]
    if absent:
        raise _fail(f"camera(s) {', '.join(absent)} are not connected (connected: {', '.join(connected)})")
    from mv6d.calib.calibration import check_calibration_matches, load_calibration
    from mv6d.live.recording import CALIBRATION_FILE, recording_files

    if calibration is not None:
        try:
            calib = load_calibration(calibration)
            check_calibration_matches(calib, chosen, {s: (width, height) for s in chosen})
        except ValueError as exc:
            raise _fail(f"--calibration {exc}") from None
    if out.exists() and not out.is_dir():
        raise _fail(f"--out {out} is a file, not a folder")
    if out.is_dir() and recording_files(out):
        raise _fail(f"--out {out} holds recordings already; choose a new folder")
    out.mkdir(parents=True, exist_ok=True)

    pipes, paths = {}, {}
    try:
        for serial in chosen:
            cfg = rs.config()
            cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
            cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
            paths[serial] = out / f"{serial}.db3"
            cfg.enable_record_to_file(str(paths[serial]))
            pipe = rs.pipeline()
            try:
                pipe.start(cfg)
            except RuntimeError as exc:
                raise _fail(f"camera {serial} cannot stream colour and depth {width}x{height} at {fps} fps: {exc}") from None
            pipes[serial] = pipe
        counts = {s: 0 for s in chosen}
        last = {s: time.monotonic() for s in chosen}
        while min(counts.values()) < frames:
            got = False
            for serial, pipe in pipes.items():
                if counts[serial] < frames and pipe.poll_for_frames():
                    counts[serial] += 1
                    last[serial] = time.monotonic()
                    got = True
            stalled = [s for s in chosen if counts[s] < frames and time.monotonic() - last[s] > timeout_s]
            if stalled:
                raise _fail(f"camera(s) {', '.join(stalled)} sent no frame for {timeout_s:g} s (frames so far: {counts})")
            if not got:
                time.sleep(0.002)
    finally:
        for pipe in pipes.values():
            try:
                pipe.stop()  # closes its file
            except RuntimeError:
                pass
    if calibration is not None:
        shutil.copyfile(calibration, out / CALIBRATION_FILE)
    for serial in chosen:
        print(f"camera {serial}: {counts[serial]} frames, {width}x{height} at {fps} fps -> {paths[serial]}")
    if calibration is not None:
        print(f"wrote {out} (calibration: {out / CALIBRATION_FILE})")
    else:
        print(f"wrote {out} without a calibration: `mv6d calibrate --recording {out} --out rig.json` makes one from it")
    return 0
