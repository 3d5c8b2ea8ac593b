"""``mv6d calibrate``: camera poses of a fixed RGB-D rig (or of a moving camera) from a ChArUco board.

Input layout (``--images DIR``; the live RealSense capture will write the same)::

    DIR/
      SERIAL_A/          one folder per camera, named by its serial
        000.png          colour (BGR or grey) captures of the static board, any names;
        001.png          sorted by name. Files whose name starts with "depth" are ignored
        ...              (an RGB-D capture may keep its depth PNGs beside the colour ones)
      SERIAL_B/
        ...

``--intrinsics FILE.json``: the intrinsics of the colour stream of each camera, by serial::

    {"SERIAL_A": {"fx": 615.2, "fy": 615.4, "cx": 320.1, "cy": 240.3, "width": 640, "height": 480,
                  "dist": [k1, k2, p1, p2, k3]},   # dist optional (OpenCV order); absent = none
     "SERIAL_B": {...}}

Fixed rig (``--mode rig``): every camera and the board stay still during the captures; several
captures per camera let outliers (a bumped board, a bad detection) be found and rejected. The
world frame is the board's (``--world board``) or a camera's (``--world SERIAL``). Place the board
so that each camera sees it whole and 20-50 degrees off its normal: a camera facing the board
squarely determines its tilt, and so its pose, less well.
Moving camera (``--mode moving``): DIR holds ONE serial folder; each PNG is a position of that
camera and gets its own pose in the board frame, named ``SERIAL/FILE_STEM``.

``--recording DIR`` takes the captures and the colour intrinsics from a recording of the cameras
(``mv6d record`` with the board in view; one file per camera, no ``rig.json`` needed): every
``--every``-th colour frame of each camera, at most ``--max-captures``. ``--export-captures OUT``
also writes them in the ``--images`` layout, with their intrinsics as ``OUT/intrinsics.json``, to
look at, prune, and calibrate again from.

``--print-board board.png`` writes the printable board (print at 100 %, then measure a square
and pass it as ``--board-square-m``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal


def _fail(message: str) -> SystemExit:
    return SystemExit(f"mv6d calibrate: {message}")


def _load_intrinsics(path: Path) -> tuple[dict[str, Any], dict[str, tuple[float, ...]]]:
    """Per serial ``Intrinsics`` and distortion coefficients from an intrinsics file."""
    from mv6d.calib.calibration import dist_from_value, intrinsics_from_dict

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise _fail(f"--intrinsics {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(f"--intrinsics {path} cannot be read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise _fail(f"--intrinsics {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict) or not data:
        raise _fail(f"--intrinsics {path} must be a JSON object keyed by camera serial, got {type(data).__name__}")
    intrinsics, dist = {}, {}
    try:
        for serial, entry in data.items():
            intrinsics[serial] = intrinsics_from_dict(entry, f"{serial}")
            dist[serial] = dist_from_value(entry.get("dist"), f"{serial}.dist")
    except ValueError as exc:
        raise _fail(f"--intrinsics {path}: {exc}") from None
    return intrinsics, dist


def _load_images(images: Path) -> dict[str, dict[str, Any]]:
    """Per serial folder of ``images``, its captures by file name, read with OpenCV."""
    import cv2

    if not images.is_dir():
        raise _fail(f"--images {images} is not a folder")
    folders = sorted(p for p in images.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise _fail(f"--images {images} holds no camera folders (expected one folder per serial with PNGs)")
    captures: dict[str, dict[str, Any]] = {}
    for folder in folders:
        files = sorted(p for p in folder.glob("*.png") if not p.name.lower().startswith("depth"))
        if not files:
            raise _fail(f"camera {folder.name}: no PNG captures in {folder}")
        captures[folder.name] = {}
        for file in files:
            image = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise _fail(f"camera {folder.name}: cannot read {file} as an image")
            captures[folder.name][file.name] = image
    return captures


def _print_board(path: Path, spec: Any, dpi: float) -> None:
    import io

    import PIL.Image

    from mv6d.calib.board import board_image
    from mv6d.io import write_bytes_atomic

    if path.suffix.lower() != ".png":
        raise _fail(f"--print-board {path} must be a .png file")
    if not (dpi > 0):
        raise _fail(f"--dpi must be > 0, got {dpi}")
    px_per_m = dpi / 0.0254
    try:
        image = board_image(spec, px_per_m, margin_m=spec.square_m / 2)
    except ValueError as exc:
        raise _fail(f"--print-board: {exc}") from None
    buffer = io.BytesIO()
    # Pillow writes the dpi into the PNG (pHYs), so that printing "at 100 %" gives the true size.
    PIL.Image.fromarray(image).save(buffer, format="PNG", dpi=(dpi, dpi))
    write_bytes_atomic(path, buffer.getvalue())
    width_m, height_m = spec.size_m
    print(
        f"wrote {path}: {spec.describe()}, board {width_m * 1000:.0f} x {height_m * 1000:.0f} mm, "
        f"{image.shape[1]}x{image.shape[0]} px at {dpi:g} dpi; print at 100 % and measure a square"
    )


def _describe_pose(T: Any) -> str:
    import numpy as np

    from mv6d.geometry.se3 import matrix_to_rotvec

    rotvec_deg = np.degrees(matrix_to_rotvec(T[:3, :3]))
    t = T[:3, 3]
    return (
        f"position {t[0]:+.4f} {t[1]:+.4f} {t[2]:+.4f} m, rotation vector "
        f"{rotvec_deg[0]:+.2f} {rotvec_deg[1]:+.2f} {rotvec_deg[2]:+.2f} deg"
    )


def _recording_captures(
    recording: Path, every: int, max_captures: int, export: Path | None
) -> tuple[dict[str, Any], dict[str, tuple[float, ...]], dict[str, dict[str, Any]]]:
    """Intrinsics, (no) distortion and captures of each camera of a recording folder; with
    ``export``, the captures written as PNG folders and ``intrinsics.json`` there."""
    import cv2

    from mv6d.io import write_json_atomic
    from mv6d.live.realsense import RealSenseUnavailable
    from mv6d.live.recording import recording_captures

    if not recording.is_dir():
        raise _fail(f"--recording {recording} is not a folder")
    try:
        found = recording_captures(recording, every=every, max_captures=max_captures)
    except (RealSenseUnavailable, ValueError) as exc:
        raise _fail(f"--recording {recording}: {exc}") from None
    intr = {serial: k for serial, (k, _) in found.items()}
    captures = {
        serial: {f"{i:03d}.png": cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) for i, rgb in enumerate(frames)}
        for serial, (_, frames) in found.items()
    }
    for serial, caps in captures.items():
        print(f"camera {serial}: {len(caps)} captures from {recording} (one frame in {every})")
    if export is not None:
        for serial, caps in captures.items():
            (export / serial).mkdir(parents=True, exist_ok=True)
            for name, image in caps.items():
                if not cv2.imwrite(str(export / serial / name), image):
                    raise _fail(f"--export-captures: cannot write {export / serial / name}")
        write_json_atomic(
            export / "intrinsics.json",
            {s: {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height} for s, k in intr.items()},
        )
        print(f"wrote the captures to {export} (--images {export} --intrinsics {export / 'intrinsics.json'})")
    return intr, {serial: () for serial in intr}, captures


def calibrate(
    images: Path | None = None,
    intrinsics: Path | None = None,
    recording: Path | None = None,
    every: int = 10,
    max_captures: int = 30,
    export_captures: Path | None = None,
    out: Path = Path("rig.json"),
    mode: Literal["rig", "moving"] = "rig",
    world: str = "board",
    board_squares: tuple[int, int] = (7, 5),
    board_square_m: float = 0.04,
    board_marker_m: float = 0.03,
    board_dictionary: str = "DICT_5X5_100",
    board_legacy_pattern: bool = False,
    max_deviation_mm: float = 5.0,
    max_deviation_deg: float = 1.0,
    max_rms_px: float = 2.0,
    print_board: Path | None = None,
    dpi: float = 300.0,
) -> int:
    """Compute camera poses from PNG captures of a ChArUco board and write them to --out (JSON).

    Args:
        images: Folder with one sub-folder of PNG captures per camera serial (layout: the module
            docstring of mv6d/cli/calibrate.py).
        intrinsics: JSON file of the colour intrinsics per serial: {SERIAL: {fx, fy, cx, cy,
            width, height[, dist]}}.
        recording: Instead of --images and --intrinsics: a recording folder of the cameras
            (``mv6d record``) with the board in view; captures and intrinsics come from it.
        every: --recording: keep one colour frame in this many.
        max_captures: --recording: most captures per camera.
        export_captures: --recording: also write the captures (--images layout) and
            intrinsics.json to this folder.
        out: Calibration file to write (mv6d/calib/calibration.py describes it).
        mode: rig (fixed cameras, several captures each) or moving (one camera, one pose per PNG).
        world: rig mode: "board" or the serial of the camera whose frame is the world frame.
        board_squares: Squares of the board along x and y (columns, rows of the print).
        board_square_m: Side of a square, metres, as measured on the print.
        board_marker_m: Side of a marker, metres.
        board_dictionary: ArUco dictionary of the markers (cv2.aruco name).
        board_legacy_pattern: Board printed by OpenCV < 4.6 or calib.io with an even row count.
        max_deviation_mm: Rig mode: a capture whose camera centre lies farther from the median
            of the camera's captures is rejected.
        max_deviation_deg: Rig mode: same, for the camera rotation.
        max_rms_px: A capture with a larger reprojection RMS is rejected.
        print_board: Write the printable board to this PNG (then calibrate only if --images is
            given too).
        dpi: Resolution of --print-board.

    Returns:
        0 once the file is written.
    """
    from mv6d.calib.board import BoardSpec

    try:
        spec = BoardSpec(board_squares[0], board_squares[1], board_square_m, board_marker_m, board_dictionary,
                         board_legacy_pattern)  # fmt: skip
    except ValueError as exc:
        raise _fail(f"--board-*: {exc}") from None
    calibrating = images is not None or intrinsics is not None or recording is not None or print_board is None
    if recording is not None and (images is not None or intrinsics is not None):
        raise _fail("--recording brings its own captures and intrinsics: not with --images or --intrinsics")
    if calibrating and recording is None and (images is None or intrinsics is None):
        raise _fail("--images and --intrinsics are both needed to calibrate (or --recording)")
    if export_captures is not None and recording is None:
        raise _fail("--export-captures writes the captures of a --recording")
    if print_board is not None:
        _print_board(print_board, spec, dpi)
        if not calibrating:
            return 0
    if out.exists() and out.is_dir():
        raise _fail(f"--out {out} is a folder, not a file")
    if out.suffix.lower() != ".json":
        raise _fail(f"--out {out} must be a .json file")

    from mv6d.calib.calibration import save_calibration
    from mv6d.calib.charuco import calibrate_moving_camera, calibrate_rig

    if recording is not None:  # every camera's intrinsics come with its captures
        intr, dist, captures = _recording_captures(recording, every, max_captures, export_captures)
    else:
        intr, dist = _load_intrinsics(intrinsics)
        captures = _load_images(images)
        missing = [s for s in captures if s not in intr]
        if missing:
            raise _fail(
                f"no intrinsics in {intrinsics} for camera(s) {', '.join(missing)} of --images {images} "
                f"(it has {', '.join(intr)})"
            )
    try:
        if mode == "moving":
            if len(captures) != 1:
                given = f"--recording {recording}" if recording is not None else f"--images {images}"
                raise ValueError(f"--mode moving takes ONE camera, {given} has {len(captures)}")
            if world != "board":
                raise ValueError("--mode moving always uses the board frame as world (--world board)")
            (serial, caps), = captures.items()
            calib = calibrate_moving_camera(
                {Path(name).stem: image for name, image in caps.items()}, intr[serial], spec, serial,
                dist.get(serial), max_rms_px,
            )  # fmt: skip
        else:
            calib = calibrate_rig(
                captures, {s: intr[s] for s in captures}, spec, world, {s: dist[s] for s in captures},
                max_deviation_mm, max_deviation_deg, max_rms_px,
            )  # fmt: skip
    except ValueError as exc:
        raise _fail(str(exc)) from None

    print(f"board: {spec.describe()}; world frame: {calib.world}")
    for name, cam in calib.cameras.items():
        k = cam.intrinsics
        if calib.mode == "rig":
            print(
                f"camera {name} ({k.width}x{k.height}): {cam.captures_used} captures used, "
                f"{cam.captures_rejected} rejected; reprojection RMS {cam.reprojection_rms_px:.3f} px; "
                f"spread of the used captures {cam.max_deviation_mm:.2f} mm / {cam.max_deviation_deg:.3f} deg"
            )
        else:
            print(f"position {name}: reprojection RMS {cam.reprojection_rms_px:.3f} px")
        for line in cam.rejected:
            print(f"  rejected {line}")
        print(f"  T_world_cam: {_describe_pose(cam.T_world_cam)}")
    for line in calib.skipped:
        print(f"skipped {line}")
    try:
        save_calibration(out, calib)
    except PermissionError as exc:
        raise _fail(f"cannot write --out {out}: {exc.strerror}") from None
    print(f"wrote {out}")
    return 0
