"""A rig calibration: per camera its intrinsics and pose ``T_world_cam``; JSON save, load, checks.

File layout (metres; ``T_world_cam`` maps camera-frame points to the world frame, OpenCV camera
frame x right, y down, z forward)::

    {
      "board": {"squares_x": 7, "squares_y": 5, "square_m": 0.04, "marker_m": 0.03,
                "dictionary": "DICT_5X5_100", "legacy_pattern": false},
      "world": "board",                  # or the serial of the camera whose frame is the world
      "mode": "rig",                     # "moving": one camera, one entry per position
      "T_world_board": [[...4x4...]],    # where the board was, in the world frame
      "cameras": {
        "SERIAL": {"intrinsics": {"fx": ..., "fy": ..., "cx": ..., "cy": ..., "width": 640, "height": 480},
                   "dist": [k1, k2, p1, p2, k3],    # optional, OpenCV order; absent = none
                   "T_world_cam": [[...4x4...]],
                   "reprojection_rms_px": 0.12, "captures_used": 4, "captures_rejected": 1,
                   "rejected_captures": ["003.png: ..."],                  # optional
                   "max_deviation_mm": 0.3, "max_deviation_deg": 0.02}}, # optional
      "skipped_captures": []            # moving mode: positions without a usable board
    }

Nothing here needs OpenCV.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mv6d.calib.board import BoardSpec
from mv6d.geometry.camera import Intrinsics
from mv6d.geometry.se3 import validate_transform
from mv6d.io import write_json_atomic

__all__ = [
    "CameraCalibration",
    "RigCalibration",
    "calibration_to_dict",
    "calibration_from_dict",
    "save_calibration",
    "load_calibration",
    "check_calibration_matches",
]


@dataclass(frozen=True)
class CameraCalibration:
    """One calibrated camera (or, in moving mode, one position of the camera)."""

    intrinsics: Intrinsics
    T_world_cam: np.ndarray
    """``(4, 4)`` float64 camera pose: maps camera-frame points to the world frame, metres."""
    reprojection_rms_px: float
    """RMS distance between detected corners and the corners projected with the final pose, over
    all corners of the captures used, pixels."""
    captures_used: int
    captures_rejected: int
    rejected: tuple[str, ...] = ()
    """One ``"capture: reason"`` line per rejected capture."""
    max_deviation_mm: float = 0.0
    """Largest distance between a used capture's camera centre and the final one, mm."""
    max_deviation_deg: float = 0.0
    """Largest angle between a used capture's camera rotation and the final one, degrees."""
    dist: tuple[float, ...] = ()
    """OpenCV distortion coefficients the corners were undistorted with; empty: none."""


@dataclass(frozen=True)
class RigCalibration:
    """Poses of the cameras of a rig in one world frame."""

    board: BoardSpec
    world: str
    """``"board"`` (the board frame, see ``mv6d.calib.board``) or the serial of a camera."""
    cameras: dict[str, CameraCalibration]
    """By serial (moving mode: by ``"SERIAL/capture"``), in a stable order."""
    T_world_board: np.ndarray = field(default_factory=lambda: np.eye(4))
    """``(4, 4)`` float64 pose of the board in the world frame (identity for world "board")."""
    mode: str = "rig"
    """``"rig"`` (fixed cameras) or ``"moving"`` (one camera, one entry per position)."""
    skipped: tuple[str, ...] = ()
    """Moving mode: ``"capture: reason"`` for positions without a usable board view."""


def _matrix_list(T: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(T, dtype=np.float64)]


def calibration_to_dict(calib: RigCalibration) -> dict[str, Any]:
    """The JSON-ready dict of ``calib`` (module docstring)."""
    cameras: dict[str, Any] = {}
    for serial, cam in calib.cameras.items():
        k = cam.intrinsics
        entry: dict[str, Any] = {
            "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
        }
        if cam.dist:
            entry["dist"] = [float(x) for x in cam.dist]
        entry.update(
            {
                "T_world_cam": _matrix_list(cam.T_world_cam),
                "reprojection_rms_px": float(cam.reprojection_rms_px),
                "captures_used": int(cam.captures_used),
                "captures_rejected": int(cam.captures_rejected),
                "rejected_captures": list(cam.rejected),
                "max_deviation_mm": float(cam.max_deviation_mm),
                "max_deviation_deg": float(cam.max_deviation_deg),
            }
        )
        cameras[serial] = entry
    return {
        "board": calib.board.to_dict(),
        "world": calib.world,
        "mode": calib.mode,
        "T_world_board": _matrix_list(calib.T_world_board),
        "cameras": cameras,
        "skipped_captures": list(calib.skipped),
    }


def save_calibration(path: Path | str, calib: RigCalibration) -> Path:
    """Write ``calib`` as JSON (module docstring), atomically; returns ``path``."""
    return write_json_atomic(path, calibration_to_dict(calib))


def _get(data: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in data:
        raise ValueError(f"{where}.{key} is missing")
    return data[key]


def _number(value: Any, where: str, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{where} must be >= {minimum:g}, got {value!r}")
    return float(value)


def _count(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{where} must be an integer >= 0, got {value!r}")
    return value


def _strings(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
        raise ValueError(f"{where} must be a list of strings, got {value!r}")
    return tuple(value)


def _transform(value: Any, where: str) -> np.ndarray:
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be a 4x4 list of numbers, got {value!r}") from None
    if T.shape != (4, 4):
        raise ValueError(f"{where} must be a 4x4 list of numbers, got shape {T.shape}")
    return validate_transform(T, name=where, atol=1e-4)


def intrinsics_from_dict(data: Any, where: str) -> Intrinsics:
    """``Intrinsics`` from ``{"fx", "fy", "cx", "cy", "width", "height"}``; ValueError naming ``where``."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be an object with fx, fy, cx, cy, width, height, got {type(data).__name__}")
    values = {key: _get(data, key, where) for key in ("fx", "fy", "cx", "cy", "width", "height")}
    for key in ("width", "height"):
        if isinstance(values[key], float) and values[key].is_integer():
            values[key] = int(values[key])  # 640.0 from a hand-written file
    try:
        return Intrinsics(**values)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def dist_from_value(value: Any, where: str) -> tuple[float, ...]:
    """OpenCV distortion coefficients (4, 5, 8, 12 or 14 numbers) as a tuple; ``[]`` or None: none."""
    if value is None:
        return ()
    if not isinstance(value, list) or len(value) not in (0, 4, 5, 8, 12, 14):
        raise ValueError(f"{where} must be a list of 4, 5, 8, 12 or 14 numbers (OpenCV order), got {value!r}")
    return tuple(_number(x, f"{where}[{i}]") for i, x in enumerate(value))


def calibration_from_dict(data: Any, where: str = "calibration") -> RigCalibration:
    """Inverse of ``calibration_to_dict``, checking every field; ValueError names ``where`` and the field."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a JSON object, got {type(data).__name__}")
    board = BoardSpec.from_dict(_get(data, "board", where), where=f"{where}.board")
    world = _get(data, "world", where)
    if not isinstance(world, str) or not world:
        raise ValueError(f"{where}.world must be 'board' or a camera serial, got {world!r}")
    mode = data.get("mode", "rig")
    if mode not in ("rig", "moving"):
        raise ValueError(f"{where}.mode must be 'rig' or 'moving', got {mode!r}")
    raw_cameras = _get(data, "cameras", where)
    if not isinstance(raw_cameras, dict) or not raw_cameras:
        raise ValueError(f"{where}.cameras must be a non-empty object keyed by camera serial, got {raw_cameras!r}")
    cameras: dict[str, CameraCalibration] = {}
    for serial, entry in raw_cameras.items():
        at = f"{where}.cameras.{serial}"
        if not isinstance(entry, dict):
            raise ValueError(f"{at} must be an object, got {type(entry).__name__}")
        cameras[serial] = CameraCalibration(
            intrinsics=intrinsics_from_dict(_get(entry, "intrinsics", at), f"{at}.intrinsics"),
            T_world_cam=_transform(_get(entry, "T_world_cam", at), f"{at}.T_world_cam"),
            reprojection_rms_px=_number(_get(entry, "reprojection_rms_px", at), f"{at}.reprojection_rms_px", 0.0),
            captures_used=_count(_get(entry, "captures_used", at), f"{at}.captures_used"),
            captures_rejected=_count(_get(entry, "captures_rejected", at), f"{at}.captures_rejected"),
            rejected=_strings(entry.get("rejected_captures", []), f"{at}.rejected_captures"),
            max_deviation_mm=_number(entry.get("max_deviation_mm", 0.0), f"{at}.max_deviation_mm", 0.0),
            max_deviation_deg=_number(entry.get("max_deviation_deg", 0.0), f"{at}.max_deviation_deg", 0.0),
            dist=dist_from_value(entry.get("dist"), f"{at}.dist"),
        )
        if cameras[serial].captures_used < 1:
            raise ValueError(f"{at}.captures_used must be >= 1, got 0")
    if world != "board" and world not in cameras:
        raise ValueError(f"{where}.world is {world!r}: neither 'board' nor one of the cameras {', '.join(cameras)}")
    if "T_world_board" in data:
        T_world_board = _transform(data["T_world_board"], f"{where}.T_world_board")
    elif world == "board":
        T_world_board = np.eye(4)
    else:
        raise ValueError(f"{where}.T_world_board is missing (needed when world is a camera, here {world!r})")
    skipped = _strings(data.get("skipped_captures", []), f"{where}.skipped_captures")
    return RigCalibration(board, world, cameras, T_world_board, mode, skipped)


def load_calibration(path: Path | str) -> RigCalibration:
    """Read a calibration file written by ``save_calibration``.

    Raises:
        ValueError: the file is missing, not JSON, or a field is missing or invalid; the message
            names the file and the field (e.g. ``rig.json: cameras.123.T_world_cam ...``).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"calibration file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"calibration file {path} cannot be read: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"calibration file {path} is not valid JSON: {exc}") from None
    try:
        return calibration_from_dict(data, where="calibration")
    except ValueError as exc:
        raise ValueError(f"{path}: {str(exc).removeprefix('calibration.')}") from None


def check_calibration_matches(
    calib: RigCalibration,
    serials: Sequence[str],
    resolutions: Mapping[str, tuple[int, int]] | Sequence[tuple[int, int]],
) -> None:
    """Refuse a calibration that does not describe the connected cameras.

    Args:
        calib: the loaded calibration.
        serials: the serials of the cameras that will stream.
        resolutions: their stream resolutions ``(width, height)``, by serial or in the order of
            ``serials``.

    Raises:
        ValueError: naming the serials missing from the calibration, the calibrated serials not
            connected, and each camera whose resolution differs from its calibrated one.
    """
    serials = [str(s) for s in serials]
    if calib.mode != "rig":
        raise ValueError(f"the calibration is of a moving camera ({calib.mode} mode), not of a fixed rig")
    if isinstance(resolutions, Mapping):
        missing_res = [s for s in serials if s not in resolutions]
        if missing_res:
            raise ValueError(f"no resolution given for camera(s) {', '.join(missing_res)}")
        res = {s: tuple(resolutions[s]) for s in serials}
    else:
        resolutions = list(resolutions)
        if len(resolutions) != len(serials):
            raise ValueError(f"{len(serials)} serials but {len(resolutions)} resolutions")
        res = {s: tuple(r) for s, r in zip(serials, resolutions)}
    problems = []
    not_calibrated = [s for s in serials if s not in calib.cameras]
    if not_calibrated:
        problems.append(f"camera(s) {', '.join(not_calibrated)} are not in the calibration")
    not_connected = [s for s in calib.cameras if s not in serials]
    if not_connected:
        problems.append(f"calibrated camera(s) {', '.join(not_connected)} are not connected")
    for s in serials:
        if s in calib.cameras:
            k = calib.cameras[s].intrinsics
            if tuple(int(x) for x in res[s]) != (k.width, k.height):
                w, h = res[s]
                problems.append(f"camera {s} streams {w}x{h} but was calibrated at {k.width}x{k.height}")
    if problems:
        raise ValueError(
            f"the calibration (cameras {', '.join(calib.cameras)}) does not match the rig: " + "; ".join(problems)
        )
