"""Camera rigs of the MV-YCB datasets (FixCam, WiggleCam, MovingCam) and per-scene seeding.

World frame of every synthetic scene: z up, origin at the lowest point of the bowl's inner
surface (see ``physics.BowlConfig``). Cameras are OpenCV cameras (x right, y down, z forward);
a pose is ``T_world_cam`` (maps camera coordinates to world coordinates).

With the MV-YCB intrinsics (fx = fy = 497.8 px, 640 x 480, i.e. 65.5 x 51.5 degree field of
view) the FixCam cameras at 0.70 m from the look-at point and 45 degrees elevation see the
whole bowl (outer rim radius 0.295 m, rim 9 cm above the bottom) between about u = 87..553 and
v = 101..429, with background all around.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Union

import numpy as np

from mv6d.geometry.camera import look_at
from mv6d.geometry.se3 import perturb_transform

__all__ = [
    "FixCamRig",
    "WiggleCamRig",
    "MovingCamRig",
    "SphereRig",
    "OrbitRig",
    "Rig",
    "CameraSet",
    "RIGS",
    "SCENE_FAMILY",
    "STREAMS",
    "look_at",
    "sample_cameras",
    "scene_rng",
]


def _check_point(p: tuple[float, ...], name: str) -> None:
    if len(p) != 3 or not all(math.isfinite(float(x)) for x in p):
        raise ValueError(f"{name} must be 3 finite numbers, got {p!r}")


@dataclass(frozen=True)
class FixCamRig:
    """MV-YCB FixCam: identical cameras on a circle around the bowl, equally spaced in azimuth."""

    num_views: int = 3
    """Number of cameras; the paper uses 3 (120 degree intervals)."""
    distance_m: float = 0.70
    """Distance from each camera centre to ``target_m``, metres."""
    elevation_deg: float = 45.0
    """Angle of the camera centre above the horizontal plane through ``target_m``, degrees."""
    azimuth_offset_deg: float = 0.0
    """Azimuth of the first camera (about world z, from world x towards world y), degrees."""
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.04)
    """World point all cameras look at, metres (4 cm above the bowl bottom: the pile's middle)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.num_views, int) and self.num_views >= 1):
            raise ValueError(f"FixCamRig.num_views must be a positive int, got {self.num_views!r}")
        if not self.distance_m > 0:
            raise ValueError(f"FixCamRig.distance_m must be > 0, got {self.distance_m}")
        if not 0.0 < self.elevation_deg < 90.0:
            raise ValueError(f"FixCamRig.elevation_deg must be in (0, 90), got {self.elevation_deg}")
        _check_point(self.target_m, "FixCamRig.target_m")


@dataclass(frozen=True)
class WiggleCamRig:
    """MV-YCB WiggleCam: the FixCam cameras, each moved by its own random 3D offset per scene.

    Models cameras that are mounted slightly inaccurately: the TRUE pose (which renders the
    images) is the NOMINAL FixCam pose with its centre moved by ``dt ~ N(0, sigma_offset_m^2 I)``
    in the world frame. Following the paper ("add a 3D normally distributed offset") the
    orientation is kept by default (``sigma_rot_rad = 0``).

    The paper does not give the offsets' size. The default, 2 mm per axis, is calibrated on its
    Table II: WiggleCam costs the paper's known-camera CosyPose 1.2 ADD(-S) AUC points, and this
    project's cosypose loses 0.9 at 2 mm and 3.6 at 5 mm (the camera-error sweep of
    docs/results.md, which also shows every method up to 30 mm, the default of earlier versions).
    """

    fixcam: FixCamRig = FixCamRig()
    """The nominal cameras."""
    sigma_offset_m: float = 0.002
    """Standard deviation of each world-axis component of a camera's centre offset, metres."""
    sigma_rot_rad: float = 0.0
    """Standard deviation of each component of a camera-frame rotation vector, radians."""

    def __post_init__(self) -> None:
        if not isinstance(self.fixcam, FixCamRig):
            raise ValueError(f"WiggleCamRig.fixcam must be a FixCamRig, got {type(self.fixcam).__name__}")
        for name in ("sigma_offset_m", "sigma_rot_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"WiggleCamRig.{name} must be a finite number >= 0, got {value}")


@dataclass(frozen=True)
class MovingCamRig:
    """MV-YCB MovingCam: one camera per azimuth quadrant of the upper hemisphere, random per scene.

    Camera i lies in azimuth quadrant i (azimuth uniform in ``[90 i, 90 (i + 1))`` degrees, the
    whole quadrant), at a distance and elevation drawn uniformly from the ranges below, and
    looks at ``target_m`` plus a small normally distributed jitter.
    """

    num_views: int = 4
    """Number of cameras, at most 4 (one per quadrant)."""
    distance_range_m: tuple[float, float] = (0.55, 0.90)
    """Range of the camera's distance to ``target_m``, metres (uniform)."""
    elevation_range_deg: tuple[float, float] = (25.0, 70.0)
    """Range of the camera's elevation above the horizontal plane through ``target_m``, degrees."""
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.04)
    """Nominal look-at point, metres."""
    sigma_target_m: float = 0.02
    """Standard deviation of each component of the look-at jitter, metres."""

    def __post_init__(self) -> None:
        if not (isinstance(self.num_views, int) and 1 <= self.num_views <= 4):
            raise ValueError(f"MovingCamRig.num_views must be an int in 1..4, got {self.num_views!r}")
        lo, hi = self.distance_range_m
        if not 0 < lo <= hi:
            raise ValueError(f"MovingCamRig.distance_range_m must satisfy 0 < lo <= hi, got {self.distance_range_m}")
        lo, hi = self.elevation_range_deg
        if not 0.0 < lo <= hi < 90.0:
            raise ValueError(
                f"MovingCamRig.elevation_range_deg must satisfy 0 < lo <= hi < 90, got {self.elevation_range_deg}"
            )
        _check_point(self.target_m, "MovingCamRig.target_m")
        if not (math.isfinite(self.sigma_target_m) and self.sigma_target_m >= 0):
            raise ValueError(f"MovingCamRig.sigma_target_m must be a finite number >= 0, got {self.sigma_target_m}")


@dataclass(frozen=True)
class SphereRig:
    """Cameras drawn independently on the upper hemisphere around the bowl (as BlenderProc
    samples the 25 cameras of a ``train_pbr`` object arrangement): azimuth uniform in
    ``[0, 360)`` degrees, distance and elevation uniform in their ranges, look-at jittered."""

    num_views: int = 25
    distance_range_m: tuple[float, float] = (0.55, 0.90)
    elevation_range_deg: tuple[float, float] = (25.0, 70.0)
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.04)
    sigma_target_m: float = 0.02

    def __post_init__(self) -> None:
        if not (isinstance(self.num_views, int) and self.num_views >= 1):
            raise ValueError(f"SphereRig.num_views must be a positive int, got {self.num_views!r}")
        lo, hi = self.elevation_range_deg
        if not 0.0 < lo <= hi < 90.0 or not 0 < self.distance_range_m[0] <= self.distance_range_m[1]:
            raise ValueError(f"SphereRig ranges must be increasing, positive and below 90 deg, got {self}")
        _check_point(self.target_m, "SphereRig.target_m")


@dataclass(frozen=True)
class OrbitRig:
    """One camera filming the bowl while it moves (a BOP video scene such as YCB-V's): frame
    ``i`` of ``num_views`` lies at azimuth ``a0 + sweep_deg * i / num_views`` (``a0`` random per
    scene), its elevation swinging once between the two ends of ``elevation_range_deg``."""

    num_views: int = 60
    distance_m: float = 0.75
    sweep_deg: float = 300.0
    elevation_range_deg: tuple[float, float] = (30.0, 60.0)
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.04)

    def __post_init__(self) -> None:
        if not (isinstance(self.num_views, int) and self.num_views >= 1):
            raise ValueError(f"OrbitRig.num_views must be a positive int, got {self.num_views!r}")
        lo, hi = self.elevation_range_deg
        if not 0.0 < lo <= hi < 90.0 or not self.distance_m > 0:
            raise ValueError(f"OrbitRig needs distance_m > 0 and 0 < elevations < 90, got {self}")
        _check_point(self.target_m, "OrbitRig.target_m")


Rig = Union[FixCamRig, WiggleCamRig, MovingCamRig, SphereRig, OrbitRig]

RIGS: dict[str, Rig] = {
    "fixcam": FixCamRig(),
    "wigglecam": WiggleCamRig(),
    "movingcam": MovingCamRig(),
    "pbr": SphereRig(),
    "video": OrbitRig(),
    "multisensor": FixCamRig(num_views=2, azimuth_offset_deg=30.0),
}
"""The three MV-YCB rigs by dataset name, and the rigs of the BOP layout fixtures
(``mv6d generate --layout``): 25 cameras per arrangement, a 60-frame video, a 2-sensor rig."""

SCENE_FAMILY: dict[str, str] = {
    "fixcam": "fixcam", "wigglecam": "fixcam", "movingcam": "movingcam",
    "pbr": "pbr", "video": "video", "multisensor": "multisensor",
}  # fmt: skip
"""Which rig's object layouts and environments a rig uses: WiggleCam reuses the FixCam scenes
(the paper: "we use the same scenes and cameras as in MV-YCB FixCam"), the others have their own."""

# Fixed seeds (never Python's salted hash()) so scene N is the same on every machine.
_RIG_SEEDS: dict[str, int] = {
    "fixcam": 0x4D56_0001, "wigglecam": 0x4D56_0002, "movingcam": 0x4D56_0003,
    "pbr": 0x4D56_0004, "video": 0x4D56_0005, "multisensor": 0x4D56_0006,
}  # fmt: skip

STREAMS: tuple[str, ...] = ("physics", "environment", "cameras", "depth_noise")
"""Independent random streams of one scene. "physics" and "environment" follow ``SCENE_FAMILY``;
"cameras" and "depth_noise" belong to the rig itself."""

Stream = Literal["physics", "environment", "cameras", "depth_noise"]


@dataclass(frozen=True)
class CameraSet:
    """Camera poses of one scene."""

    T_world_cam_true: np.ndarray
    """(V, 4, 4) poses the images are rendered with."""
    T_world_cam_nominal: np.ndarray
    """(V, 4, 4) poses a user of the rig believes in (WiggleCam: the FixCam poses; else the true ones)."""


def scene_rng(rig_name: str, scene_id: int, stream: Stream = "cameras") -> np.random.Generator:
    """Random generator of one stream of scene ``scene_id`` of rig ``rig_name``.

    The generator depends only on ``(rig, scene_id, stream)`` through ``np.random.SeedSequence``
    (a documented, platform-independent hash), so a scene is identical on every machine and
    independent of which other scenes were made before. Streams are separate so that, e.g., the
    WiggleCam scene N has the FixCam scene N's objects and environment ("physics" and
    "environment" follow ``SCENE_FAMILY``) but its own camera offsets.

    Args:
        rig_name: one of ``RIGS``.
        scene_id: scene number, >= 0.
        stream: one of ``STREAMS``.
    """
    if rig_name not in RIGS:
        raise ValueError(f"rig_name must be one of {sorted(RIGS)}, got {rig_name!r}")
    if isinstance(scene_id, bool) or not isinstance(scene_id, (int, np.integer)) or scene_id < 0:
        raise ValueError(f"scene_id must be an int >= 0, got {scene_id!r}")
    if stream not in STREAMS:
        raise ValueError(f"stream must be one of {STREAMS}, got {stream!r}")
    owner = SCENE_FAMILY[rig_name] if stream in ("physics", "environment") else rig_name
    seq = np.random.SeedSequence([_RIG_SEEDS[owner], int(scene_id), STREAMS.index(stream)])
    return np.random.Generator(np.random.PCG64(seq))


def _orbit_pose(target: np.ndarray, distance_m: float, azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """(4, 4) T_world_cam of a camera on a sphere around ``target`` (3,), looking at it, world z up."""
    direction = np.array(
        [
            math.cos(elevation_rad) * math.cos(azimuth_rad),
            math.cos(elevation_rad) * math.sin(azimuth_rad),
            math.sin(elevation_rad),
        ]
    )
    return look_at(target + distance_m * direction, target, (0.0, 0.0, 1.0))


def _fixcam_poses(rig: FixCamRig) -> np.ndarray:
    target = np.asarray(rig.target_m, dtype=np.float64)
    azimuths = np.deg2rad(rig.azimuth_offset_deg + 360.0 * np.arange(rig.num_views) / rig.num_views)
    el = math.radians(rig.elevation_deg)
    return np.stack([_orbit_pose(target, rig.distance_m, float(az), el) for az in azimuths])


def sample_cameras(rig: Rig, rng: np.random.Generator) -> CameraSet:
    """Camera poses of one scene of ``rig``.

    Args:
        rig: a rig configuration (e.g. ``RIGS["wigglecam"]``).
        rng: the scene's "cameras" stream (``scene_rng(name, scene_id, "cameras")``); FixCam
            draws nothing from it.

    Returns:
        A ``CameraSet`` with V = ``rig.num_views`` (``rig.fixcam.num_views`` for WiggleCam).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(rig, FixCamRig):
        poses = _fixcam_poses(rig)
        return CameraSet(poses, poses.copy())
    if isinstance(rig, WiggleCamRig):
        nominal = _fixcam_poses(rig.fixcam)
        true = perturb_transform(nominal, rig.sigma_offset_m, rig.sigma_rot_rad, rng)
        return CameraSet(true, nominal)
    if isinstance(rig, MovingCamRig):
        target = np.asarray(rig.target_m, dtype=np.float64)
        poses = []
        for quadrant in range(rig.num_views):
            azimuth = math.radians(90.0 * (quadrant + rng.uniform()))
            elevation = math.radians(rng.uniform(*rig.elevation_range_deg))
            distance = rng.uniform(*rig.distance_range_m)
            eye = _orbit_pose(target, distance, azimuth, elevation)[:3, 3]
            jittered = target + rng.normal(0.0, rig.sigma_target_m, size=3)
            poses.append(look_at(eye, jittered, (0.0, 0.0, 1.0)))
        true = np.stack(poses)
        return CameraSet(true, true.copy())
    if isinstance(rig, SphereRig):
        target = np.asarray(rig.target_m, dtype=np.float64)
        poses = []
        for _ in range(rig.num_views):
            azimuth = rng.uniform(0.0, 2 * math.pi)
            elevation = math.radians(rng.uniform(*rig.elevation_range_deg))
            eye = _orbit_pose(target, rng.uniform(*rig.distance_range_m), azimuth, elevation)[:3, 3]
            poses.append(look_at(eye, target + rng.normal(0.0, rig.sigma_target_m, size=3), (0.0, 0.0, 1.0)))
        true = np.stack(poses)
        return CameraSet(true, true.copy())
    if isinstance(rig, OrbitRig):
        target = np.asarray(rig.target_m, dtype=np.float64)
        start = rng.uniform(0.0, 2 * math.pi)
        lo, hi = rig.elevation_range_deg
        phase = np.arange(rig.num_views) / rig.num_views
        poses = [
            _orbit_pose(target, rig.distance_m, start + math.radians(rig.sweep_deg) * f,
                        math.radians(lo + (hi - lo) * 0.5 * (1 - math.cos(2 * math.pi * f))))
            for f in phase
        ]  # fmt: skip
        true = np.stack(poses)
        return CameraSet(true, true.copy())
    raise ValueError(
        f"rig must be a FixCamRig, WiggleCamRig, MovingCamRig, SphereRig or OrbitRig, got {type(rig).__name__}"
    )
