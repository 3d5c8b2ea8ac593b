"""One synthetic MV-YCB scene: drop the objects, randomise the environment, render every view.

``synthesize_scene(rig, scene_id, models)`` is a pure function of its arguments: each part draws
from its own stream of ``rigs.scene_rng`` so the same (rig, scene_id) gives identical arrays on
every run, and WiggleCam scene N shows the FixCam scene N (same objects, environment) seen
from perturbed cameras.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from mv6d.data.format import SceneRecord, mask_bboxes
from mv6d.data.synth.environment import EnvironmentConfig, sample_environment
from mv6d.data.synth.physics import PhysicsConfig, drop_objects
from mv6d.data.synth.render import SceneRenderer, add_depth_noise
from mv6d.data.synth.rigs import RIGS, sample_cameras, scene_rng
from mv6d.geometry.camera import Intrinsics
from mv6d.geometry.se3 import invert_transform

__all__ = ["SceneSample", "synthesize_scene"]


@dataclass(frozen=True)
class SceneSample:
    """A rendered multi-view scene: V views of K objects, H x W images, metres."""

    rig_name: str
    """Rig the views come from ("fixcam", "wigglecam", "movingcam")."""
    scene_id: int
    """Scene number within the rig's dataset."""
    intrinsics: Intrinsics
    """Camera intrinsics shared by all views."""
    obj_ids: np.ndarray
    """(K,) int64 BOP object ids, in the order of ``models``."""
    T_world_obj: np.ndarray
    """(K, 4, 4) object poses."""
    T_world_cam_true: np.ndarray
    """(V, 4, 4) camera poses that rendered the images (OpenCV cameras)."""
    T_world_cam_nominal: np.ndarray
    """(V, 4, 4) camera poses a user believes in (WiggleCam: the unperturbed FixCam poses)."""
    rgb: np.ndarray
    """(V, H, W, 3) uint8 images."""
    depth_m: np.ndarray
    """(V, H, W) float32 z-depth, metres; 0 where there is only background."""
    masks_visib: np.ndarray
    """(V, K, H, W) bool visible masks (disjoint over K)."""
    masks_full: np.ndarray
    """(V, K, H, W) bool unoccluded masks (object rendered alone)."""
    visib_fract: np.ndarray
    """(V, K) float64 visible pixels / unoccluded pixels; 0 where the object is out of view."""
    bbox_obj: np.ndarray
    """(V, K, 4) int64 BOP box [x, y, w, h] of ``masks_full``; -1s where empty."""
    bbox_visib: np.ndarray
    """(V, K, 4) int64 BOP box of ``masks_visib``; -1s where empty."""
    timings_s: dict[str, float] = field(default_factory=dict, compare=False)
    """Wall-clock seconds of the stages ("physics", "environment", "render"); not part of the data."""

    @property
    def num_views(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def num_objects(self) -> int:
        return int(len(self.obj_ids))

    def T_cam_obj(self) -> np.ndarray:
        """(V, K, 4, 4) object poses in each (true) camera frame."""
        return invert_transform(self.T_world_cam_true)[:, None] @ self.T_world_obj[None]

    def to_record(self) -> SceneRecord:
        """The scene as ``mv6d.data.format.SceneRecord`` (what the dataset writer stores)."""
        return SceneRecord(
            scene_id=self.scene_id,
            intrinsics=self.intrinsics,
            rgb=self.rgb,
            depth_m=self.depth_m,
            T_world_cam=self.T_world_cam_true,
            T_world_cam_nominal=self.T_world_cam_nominal,
            obj_ids=self.obj_ids,
            T_world_obj=self.T_world_obj,
            masks_visib=self.masks_visib,
            masks_full=self.masks_full,
        )


def synthesize_scene(
    rig_name: str,
    scene_id: int,
    models: Sequence[Any],
    renderer: SceneRenderer | None = None,
    depth_noise_m: float = 0.0,
    physics: PhysicsConfig | None = None,
    environment: EnvironmentConfig | None = None,
) -> SceneSample:
    """Make scene ``scene_id`` of rig ``rig_name``.

    Args:
        rig_name: one of ``rigs.RIGS``.
        scene_id: scene number, >= 0.
        models: K object models (``obj_id``, ``name``, ``mesh`` in metres centred at the bbox
            centre); all of them are dropped into the bowl.
        renderer: a renderer to reuse across scenes (recommended: creating one is slow); None
            makes a temporary one with the MV-YCB intrinsics.
        depth_noise_m: standard deviation of Gaussian noise added to valid depth pixels, metres
            (0: exact depth).
        physics: simulation parameters (default ``PhysicsConfig()``); the bowl is rendered as simulated.
        environment: randomisation ranges (default ``EnvironmentConfig()``).

    Returns:
        A ``SceneSample``.

    Raises:
        SceneGenerationError: the objects could not be made to rest in the bowl.
    """
    if rig_name not in RIGS:
        raise ValueError(f"rig_name must be one of {sorted(RIGS)}, got {rig_name!r}")
    if not (np.isfinite(depth_noise_m) and depth_noise_m >= 0):
        raise ValueError(f"depth_noise_m must be a finite number >= 0, got {depth_noise_m}")
    if len(models) == 0:
        raise ValueError("models must hold at least one object model, got an empty sequence")
    physics = physics or PhysicsConfig()
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    drop = drop_objects(
        models, scene_rng(rig_name, scene_id, "physics"), physics, scene_name=f"{rig_name} scene {scene_id}"
    )
    t1 = time.perf_counter()
    env = sample_environment(scene_rng(rig_name, scene_id, "environment"), environment)
    cams = sample_cameras(RIGS[rig_name], scene_rng(rig_name, scene_id, "cameras"))
    t2 = time.perf_counter()
    own_renderer = renderer is None
    renderer = renderer or SceneRenderer()
    try:
        views = renderer.render(models, drop.T_world_obj, cams.T_world_cam_true, env, physics.bowl)
    finally:
        if own_renderer:
            renderer.close()
    t3 = time.perf_counter()
    timings.update(physics=t1 - t0, environment=t2 - t1, render=t3 - t2)

    depth = views.depth_m
    if depth_noise_m > 0:
        depth = add_depth_noise(depth, depth_noise_m, scene_rng(rig_name, scene_id, "depth_noise"))
    full_px = views.masks_full.sum(axis=(-2, -1))
    visib_px = views.masks_visib.sum(axis=(-2, -1))
    return SceneSample(
        rig_name=rig_name,
        scene_id=int(scene_id),
        intrinsics=renderer.intrinsics,
        obj_ids=np.array([int(m.obj_id) for m in models], dtype=np.int64),
        T_world_obj=drop.T_world_obj,
        T_world_cam_true=cams.T_world_cam_true,
        T_world_cam_nominal=cams.T_world_cam_nominal,
        rgb=views.rgb,
        depth_m=depth,
        masks_visib=views.masks_visib,
        masks_full=views.masks_full,
        visib_fract=np.where(full_px > 0, visib_px / np.maximum(full_px, 1), 0.0),
        bbox_obj=mask_bboxes(views.masks_full),
        bbox_visib=mask_bboxes(views.masks_visib),
        timings_s=timings,
    )
