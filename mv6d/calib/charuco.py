"""Camera poses from views of a ChArUco board (OpenCV's aruco module, OpenCV >= 4.7 API).

Two modes:
- a fixed rig (``calibrate_rig``): each camera is static and takes several captures of a static
  board; per camera the captures are checked against each other (outliers rejected) and pooled
  into one pose. World frame: the board, or one camera's frame.
- a moving camera (``calibrate_moving_camera``): one camera at several positions; each capture
  gives its own pose in the board frame.

Poses follow ``mv6d/conventions.md``: ``T_a_b`` maps frame-b points to frame a, metres, OpenCV
camera frame. The board frame is described in ``mv6d.calib.board``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from mv6d.calib.board import BoardSpec, make_board
from mv6d.calib.calibration import CameraCalibration, RigCalibration
from mv6d.geometry.camera import Intrinsics
from mv6d.geometry.se3 import invert_transform, make_transform, rotation_angle_rad

__all__ = [
    "BoardObservation",
    "CaptureStats",
    "board_pose",
    "mean_rotation",
    "camera_pose_from_captures",
    "calibrate_rig",
    "calibrate_moving_camera",
]

MIN_CORNERS = 6
"""Fewest ChArUco corners accepted for a pose (4 determine it; the rest check it)."""


@dataclass(frozen=True)
class BoardObservation:
    """The board as one capture saw it."""

    T_cam_board: np.ndarray
    """``(4, 4)`` float64 pose of the board in the camera frame, metres."""
    n_corners: int
    reprojection_rms_px: float
    """RMS of detected minus projected corners under ``T_cam_board``, pixels."""
    object_points_m: np.ndarray
    """``(N, 3)`` float64 detected corners in the board frame, metres."""
    image_points_px: np.ndarray
    """``(N, 2)`` float64 detected corners ``(u, v)`` in the image, pixels."""
    intrinsics: Intrinsics
    dist: tuple[float, ...] = ()


@dataclass(frozen=True)
class CaptureStats:
    """How the captures of one static camera were combined."""

    used: tuple[str, ...]
    """Names of the captures pooled into the pose."""
    rejected: tuple[str, ...]
    """One ``"capture: reason"`` line per rejected capture."""
    reprojection_rms_px: float
    """RMS reprojection error of the final pose over all corners of the used captures, pixels."""
    n_corners: int
    """Corners of the used captures, in total."""
    max_deviation_mm: float
    """Largest distance between a used capture's camera centre and the final one, mm."""
    max_deviation_deg: float
    """Largest angle between a used capture's camera rotation and the final one, degrees."""


def _dist_array(dist: Any) -> np.ndarray | None:
    if dist is None:
        return None
    d = np.asarray(dist, dtype=np.float64).ravel()
    if d.size == 0:
        return None
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise ValueError(f"dist must hold 4, 5, 8, 12 or 14 finite OpenCV distortion coefficients, got {d.size}")
    return d


def _grey(image: Any, intrinsics: Intrinsics) -> np.ndarray:
    """``image`` as ``(H, W)`` uint8 grey; BGR (OpenCV order) and BGRA accepted."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W), (H, W, 3) or (H, W, 4), got {np.asarray(image).shape}")
    if img.shape != intrinsics.shape:
        raise ValueError(
            f"image is {img.shape[1]}x{img.shape[0]} but the intrinsics are for "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    if img.dtype == np.uint16:  # an IR or 16-bit PNG: keep the top of the range
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ValueError(f"image must be uint8 (or uint16), got dtype {img.dtype}")
    return np.ascontiguousarray(img)


def board_pose(
    image: Any,
    intrinsics: Intrinsics,
    spec: BoardSpec,
    dist: Any = None,
    min_corners: int = MIN_CORNERS,
) -> BoardObservation | None:
    """Detect the ChArUco board in one image and compute its pose in the camera frame.

    Args:
        image: ``(H, W)`` grey or ``(H, W, 3)`` BGR uint8 image of the camera ``intrinsics``.
        intrinsics: the camera (pinhole, of this image's size).
        spec: the board.
        dist: OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3...])`` or None (undistorted).
        min_corners: fewest corners accepted (>= 4).

    Returns:
        The observation, or None where the board is not seen well enough: fewer than
        ``min_corners`` corners, all of them on one line (the pose is then ambiguous), or a
        pose behind the camera.
    """
    import cv2

    if min_corners < 4:
        raise ValueError(f"min_corners must be >= 4 (a homography needs 4 points), got {min_corners}")
    grey = _grey(image, intrinsics)
    K = intrinsics.K
    d = _dist_array(dist)
    board = make_board(spec)
    charuco_params = cv2.aruco.CharucoParameters()
    # With the camera model, corners between detected markers are interpolated through an
    # approximate board pose rather than per-marker homographies: fewer misplaced corners.
    charuco_params.cameraMatrix = K
    if d is not None:
        charuco_params.distCoeffs = d
    charuco_params.tryRefineMarkers = True  # recover markers missed at first with the board layout
    detector = cv2.aruco.CharucoDetector(board, charuco_params, cv2.aruco.DetectorParameters())
    corners, ids, _, _ = detector.detectBoard(grey)
    if ids is None or corners is None or len(ids) < min_corners:
        return None
    if board.checkCharucoCornersCollinear(ids):
        return None
    obj, img = board.matchImagePoints(corners, ids)
    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(img, dtype=np.float64).reshape(-1, 2)
    d_cv = np.zeros(5) if d is None else d
    # IPPE is the planar-target solver (closed form, picks the better of the two planar
    # solutions); Levenberg-Marquardt then minimises the reprojection error.
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, d_cv, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, d_cv, rvec, tvec)
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))) or float(tvec[2, 0]) <= 0:
        return None
    projected, _ = cv2.projectPoints(obj, rvec, tvec, K, d_cv)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1))))
    T_cam_board = make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel())
    return BoardObservation(
        T_cam_board=T_cam_board,
        n_corners=len(obj),
        reprojection_rms_px=rms,
        object_points_m=obj,
        image_points_px=img,
        intrinsics=intrinsics,
        dist=() if d is None else tuple(float(x) for x in d),
    )


def mean_rotation(R: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rotations: the rotation nearest (Frobenius) to their arithmetic mean.

    Args:
        R: ``(N, 3, 3)`` rotation matrices, N >= 1.

    Returns:
        ``(3, 3)`` float64 rotation (projection of ``mean(R)`` onto SO(3) by SVD); for rotations
        a few degrees apart it agrees with the geodesic mean to far below their spread.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or len(R) == 0:
        raise ValueError(f"R must have shape (N, 3, 3) with N >= 1, got {R.shape}")
    U, _, Vt = np.linalg.svd(R.mean(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])  # a rotation, never a reflection
    return U @ D @ Vt


def _pooled_rms_and_refine(
    observations: Sequence[BoardObservation], T_board_cam: np.ndarray
) -> tuple[np.ndarray, float, int]:
    """Refine ``T_board_cam`` on the corners of all ``observations`` together (one static camera
    and board: every corner is an observation of the same pose); ``(T_board_cam, rms_px, n)``."""
    import cv2

    obj = np.concatenate([o.object_points_m for o in observations])
    img = np.concatenate([o.image_points_px for o in observations])
    first = observations[0]
    K = first.intrinsics.K
    d_cv = np.array(first.dist) if first.dist else np.zeros(5)
    T_cam_board = invert_transform(T_board_cam)
    rvec = cv2.Rodrigues(T_cam_board[:3, :3])[0]
    tvec = T_cam_board[:3, 3:4].copy()
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, d_cv, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, K, d_cv)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1))))
    T = invert_transform(make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel()))
    return T, rms, len(obj)


def camera_pose_from_captures(
    observations: Sequence[BoardObservation | None],
    names: Sequence[str] | None = None,
    max_deviation_mm: float = 5.0,
    max_deviation_deg: float = 1.0,
    max_rms_px: float = 2.0,
) -> tuple[np.ndarray, CaptureStats]:
    """Combine several captures of a static board by a static camera into one camera pose.

    A capture is rejected when it has no board (None), when its own reprojection RMS exceeds
    ``max_rms_px``, or when its camera pose lies farther than ``max_deviation_mm`` or
    ``max_deviation_deg`` from the robust centre of all captures (per-axis median of the camera
    centres; for the rotation, the capture with the smallest median angle to the others). The
    rest are averaged (mean camera centre, chordal mean rotation) and the average refined on all
    their corners together.

    Args:
        observations: one ``board_pose`` result per capture, all of the same camera.
        names: a name per capture for the report; default ``#0``, ``#1``, ...
        max_deviation_mm: largest accepted distance of a capture's camera centre from the
            median, mm.
        max_deviation_deg: largest accepted angle of a capture's camera rotation from the
            median one, degrees.
        max_rms_px: largest accepted reprojection RMS of one capture, pixels.

    Returns:
        ``(T_board_cam, stats)``: the ``(4, 4)`` float64 camera pose in the board frame and how
        it was obtained.

    Raises:
        ValueError: no capture is usable, or the usable ones disagree so that none is left
            (the message lists each capture's reason).
    """
    if names is None:
        names = [f"#{i}" for i in range(len(observations))]
    if len(names) != len(observations):
        raise ValueError(f"{len(observations)} observations but {len(names)} names")
    if not observations:
        raise ValueError("no captures given")
    for value, label in ((max_deviation_mm, "max_deviation_mm"), (max_deviation_deg, "max_deviation_deg"),
                         (max_rms_px, "max_rms_px")):  # fmt: skip
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{label} must be a finite number > 0, got {value}")
    rejected: list[tuple[int, str]] = []  # (capture index, line), sorted by capture at the end
    candidates: list[int] = []
    for i, obs in enumerate(observations):
        if obs is None:
            rejected.append((i, f"{names[i]}: no board found"))
        elif obs.reprojection_rms_px > max_rms_px:
            rejected.append((i, f"{names[i]}: reprojection RMS {obs.reprojection_rms_px:.2f} px > {max_rms_px:g} px"))
        else:
            candidates.append(i)
    if not candidates:
        raise ValueError(f"no usable capture among {len(observations)}: " + "; ".join(line for _, line in rejected))
    if len({observations[i].intrinsics for i in candidates}) > 1:
        raise ValueError("the captures were taken with different intrinsics: one camera expected")

    T_board_cam = invert_transform(np.stack([observations[i].T_cam_board for i in candidates]))
    centres = T_board_cam[:, :3, 3]
    R = T_board_cam[:, :3, :3]
    centre_ref = np.median(centres, axis=0)
    pairwise = rotation_angle_rad(R[:, None], R[None, :])  # (k, k)
    R_ref = R[int(np.argmin(np.median(pairwise, axis=1)))]
    dev_mm = 1000.0 * np.linalg.norm(centres - centre_ref, axis=1)
    dev_deg = np.degrees(rotation_angle_rad(R_ref, R))
    keep = (dev_mm <= max_deviation_mm) & (dev_deg <= max_deviation_deg)
    for j, i in enumerate(candidates):
        if not keep[j]:
            line = (
                f"{names[i]}: pose {dev_mm[j]:.1f} mm / {dev_deg[j]:.2f} deg from the median of the captures "
                f"(limits {max_deviation_mm:g} mm / {max_deviation_deg:g} deg): board or camera moved?"
            )
            rejected.append((i, line))
    if not keep.any():
        raise ValueError(
            f"the {len(candidates)} captures with a board disagree, none kept: "
            + "; ".join(line for _, line in sorted(rejected))
        )

    used = [i for j, i in enumerate(candidates) if keep[j]]
    T_mean = make_transform(mean_rotation(R[keep]), centres[keep].mean(axis=0))
    T_final, rms, n_corners = _pooled_rms_and_refine([observations[i] for i in used], T_mean)
    final_dev_mm = 1000.0 * np.linalg.norm(centres[keep] - T_final[:3, 3], axis=1)
    final_dev_deg = np.degrees(rotation_angle_rad(T_final[:3, :3], R[keep]))
    stats = CaptureStats(
        used=tuple(names[i] for i in used),
        rejected=tuple(line for _, line in sorted(rejected)),
        reprojection_rms_px=rms,
        n_corners=n_corners,
        max_deviation_mm=float(final_dev_mm.max()),
        max_deviation_deg=float(final_dev_deg.max()),
    )
    return T_final, stats


def _named(images: Sequence[Any] | Mapping[str, Any]) -> tuple[list[str], list[Any]]:
    if isinstance(images, Mapping):
        return [str(k) for k in images], list(images.values())
    images = list(images)
    return [f"#{i}" for i in range(len(images))], images


def calibrate_rig(
    captures: Mapping[str, Sequence[Any] | Mapping[str, Any]],
    intrinsics: Mapping[str, Intrinsics],
    spec: BoardSpec,
    world: str = "board",
    dist: Mapping[str, Any] | None = None,
    max_deviation_mm: float = 5.0,
    max_deviation_deg: float = 1.0,
    max_rms_px: float = 2.0,
) -> RigCalibration:
    """Poses of the fixed cameras of a rig that all see one static ChArUco board.

    Args:
        captures: per camera serial, its captures: a sequence of images, or a mapping from a
            capture name (e.g. the file name) to the image; ``(H, W)`` grey or ``(H, W, 3)`` BGR.
        intrinsics: per serial, the camera's intrinsics (at least every serial of ``captures``).
        spec: the board.
        world: ``"board"`` (world = board frame) or the serial whose camera frame is the world.
        dist: per serial, OpenCV distortion coefficients; missing serials: undistorted.
        max_deviation_mm, max_deviation_deg, max_rms_px: outlier limits
            (``camera_pose_from_captures``).

    Returns:
        The calibration, cameras in the order of ``captures``.

    Raises:
        ValueError: naming the camera serial (and capture) that failed: no intrinsics, an image
            of the wrong size, no usable board view, disagreeing captures; or a bad ``world``.
    """
    if not captures:
        raise ValueError("no cameras given")
    serials = [str(s) for s in captures]
    if "board" in serials:
        raise ValueError("a camera serial cannot be 'board' (the name of the board frame)")
    missing = [s for s in serials if s not in intrinsics]
    if missing:
        raise ValueError(f"no intrinsics for camera(s) {', '.join(missing)}")
    if world != "board" and world not in serials:
        raise ValueError(f"world {world!r} is neither 'board' nor one of the cameras {', '.join(serials)}")
    dist = dist or {}
    poses: dict[str, np.ndarray] = {}
    stats: dict[str, CaptureStats] = {}
    for serial in serials:
        names, images = _named(captures[serial])
        if not images:
            raise ValueError(f"camera {serial}: no captures")
        observations = []
        for name, image in zip(names, images):
            try:
                observations.append(board_pose(image, intrinsics[serial], spec, dist.get(serial)))
            except ValueError as exc:
                raise ValueError(f"camera {serial}, capture {name}: {exc}") from None
        if all(o is None for o in observations):
            raise ValueError(
                f"camera {serial}: no ChArUco board ({spec.describe()}) found in any of its "
                f"{len(images)} capture(s); is the board in view and are the board settings right?"
            )
        try:
            poses[serial], stats[serial] = camera_pose_from_captures(
                observations, names, max_deviation_mm, max_deviation_deg, max_rms_px
            )
        except ValueError as exc:
            raise ValueError(f"camera {serial}: {exc}") from None
    T_world_board = np.eye(4) if world == "board" else invert_transform(poses[world])
    cameras = {}
    for serial in serials:
        d = _dist_array(dist.get(serial))
        cameras[serial] = CameraCalibration(
            intrinsics=intrinsics[serial],
            T_world_cam=T_world_board @ poses[serial],
            reprojection_rms_px=stats[serial].reprojection_rms_px,
            captures_used=len(stats[serial].used),
            captures_rejected=len(stats[serial].rejected),
            rejected=stats[serial].rejected,
            max_deviation_mm=stats[serial].max_deviation_mm,
            max_deviation_deg=stats[serial].max_deviation_deg,
            dist=() if d is None else tuple(float(x) for x in d),
        )
    if world != "board":
        cameras[world] = replace(cameras[world], T_world_cam=np.eye(4))  # exactly, not to rounding
    return RigCalibration(board=spec, world=world, cameras=cameras, T_world_board=T_world_board, mode="rig")


def calibrate_moving_camera(
    captures: Sequence[Any] | Mapping[str, Any],
    intrinsics: Intrinsics,
    spec: BoardSpec,
    serial: str = "cam",
    dist: Any = None,
    max_rms_px: float = 2.0,
) -> RigCalibration:
    """Poses of one camera at several positions around a static board; world = board frame.

    Args:
        captures: the images, one per position (sequence, or mapping from capture name to image).
        intrinsics: the camera.
        spec: the board.
        serial: the camera's serial; entries are named ``"SERIAL/capture"``.
        dist: OpenCV distortion coefficients or None.
        max_rms_px: a position whose reprojection RMS is larger is skipped.

    Returns:
        The calibration in mode ``"moving"``: one entry per position with a usable board view;
        the others are listed in ``skipped``.

    Raises:
        ValueError: no position gives a usable view (each one's reason listed), or an image of
            the wrong size (naming the capture).
    """
    names, images = _named(captures)
    if not images:
        raise ValueError(f"camera {serial}: no captures")
    d = _dist_array(dist)
    cameras: dict[str, CameraCalibration] = {}
    skipped: list[str] = []
    for name, image in zip(names, images):
        try:
            obs = board_pose(image, intrinsics, spec, d)
        except ValueError as exc:
            raise ValueError(f"camera {serial}, capture {name}: {exc}") from None
        if obs is None:
            skipped.append(f"{name}: no board found")
        elif obs.reprojection_rms_px > max_rms_px:
            skipped.append(f"{name}: reprojection RMS {obs.reprojection_rms_px:.2f} px > {max_rms_px:g} px")
        else:
            cameras[f"{serial}/{name}"] = CameraCalibration(
                intrinsics=intrinsics,
                T_world_cam=invert_transform(obs.T_cam_board),
                reprojection_rms_px=obs.reprojection_rms_px,
                captures_used=1,
                captures_rejected=0,
                dist=obs.dist,
            )
    if not cameras:
        raise ValueError(
            f"camera {serial}: no ChArUco board ({spec.describe()}) usable in any of its "
            f"{len(images)} capture(s): " + "; ".join(skipped)
        )
    return RigCalibration(board=spec, world="board", cameras=cameras, T_world_board=np.eye(4), mode="moving",
                          skipped=tuple(skipped))  # fmt: skip
