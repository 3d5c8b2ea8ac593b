"""Extrinsic calibration of RGB-D camera rigs from a ChArUco board (``mv6d calibrate``).

- ``mv6d.calib.board``: the board (``BoardSpec``), its OpenCV object and a printable image.
- ``mv6d.calib.charuco``: board poses per image, per static camera (outliers rejected), per rig,
  and per position of a moving camera.
- ``mv6d.calib.calibration``: the result (``RigCalibration``), its JSON file and the check that
  a calibration fits the connected cameras.
"""

from mv6d.calib.board import BoardSpec, board_image
from mv6d.calib.calibration import (
    CameraCalibration,
    RigCalibration,
    check_calibration_matches,
    load_calibration,
    save_calibration,
)
from mv6d.calib.charuco import (
    BoardObservation,
    CaptureStats,
    board_pose,
    calibrate_moving_camera,
    calibrate_rig,
    camera_pose_from_captures,
)

__all__ = [
    "BoardSpec",
    "board_image",
    "CameraCalibration",
    "RigCalibration",
    "check_calibration_matches",
    "load_calibration",
    "save_calibration",
    "BoardObservation",
    "CaptureStats",
    "board_pose",
    "calibrate_moving_camera",
    "calibrate_rig",
    "camera_pose_from_captures",
]
