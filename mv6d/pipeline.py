"""The one run chain: scene + view list + given camera poses + model + settings -> scored objects.

``mv6d eval`` (every method), the evaluation during training and the workbench all run a scene
through :func:`run_scene`, so the same scene, views and settings give the same sample, the same
trace and the same per-object errors everywhere:

1. the camera poses GIVEN to the model (``mv6d.data.camera_noise``: true or nominal, with
   :class:`~mv6d.data.camera_noise.CameraPoseNoise`, or given explicitly);
2. the sample (``mv6d.data.dataset.build_sample``), fused with the given poses, with the item's
   random stream (``mv6d.data.seeds``, epoch 0);
3. the network and the pose stages (``mv6d.inference.run_inference``), optionally on cached
   CNN maps of the view list (the workbench's cache);
4. the scoring of the counted objects (``mv6d.metrics.scoring``: at least one visible pixel in a
   listed view).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mv6d.data.camera_noise import CAMERA_SOURCES, CameraPoseNoise, CameraSource, given_camera_poses
from mv6d.data.dataset import LoaderConfig, MultiViewSample, build_sample
from mv6d.data.format import SceneRecord
from mv6d.data.objects import ModelInfo
from mv6d.data.seeds import sample_seed_sequence
from mv6d.inference import run_inference
from mv6d.pose.voting import InferenceConfig, Trace, check_stop
from mv6d.metrics import ObjectResult
from mv6d.metrics.scoring import score_poses

__all__ = ["ImageFeatures", "RunSettings", "SceneRun", "build_scene_sample", "inference_loader", "run_scene"]

ImageFeatures = Callable[[tuple[int, ...], MultiViewSample], torch.Tensor]
"""``(view_list, sample) -> (1, V, C, H', W')`` CNN maps of the sample's images (a cache)."""


@dataclass(frozen=True)
class RunSettings:
    """Everything besides the model and the scene that decides a run's result."""

    loader: LoaderConfig
    """Points per view (the network's, e.g. ``model.cfg.points_per_view``), sampling seed,
    depth cut; no augmentation."""
    cameras: CameraSource = "true"
    """Base of the given camera poses: ``"true"`` or the scene's ``"nominal"`` ones."""
    noise: CameraPoseNoise = CameraPoseNoise()
    """Noise on the given camera poses."""
    inference: InferenceConfig = InferenceConfig()
    """Voting and fitting settings."""

    def __post_init__(self) -> None:
        if not isinstance(self.loader, LoaderConfig):
            raise ValueError(f"RunSettings.loader must be a LoaderConfig, got {type(self.loader).__name__}")
        if self.loader.augment is not None:
            raise ValueError("RunSettings.loader.augment must be None: augmentation is for training only")
        if self.cameras not in CAMERA_SOURCES:
            raise ValueError(f"RunSettings.cameras must be one of {CAMERA_SOURCES}, got {self.cameras!r}")
        if not isinstance(self.noise, CameraPoseNoise):
            raise ValueError(f"RunSettings.noise must be a CameraPoseNoise, got {type(self.noise).__name__}")
        if not isinstance(self.inference, InferenceConfig):
            raise ValueError(f"RunSettings.inference must be an InferenceConfig, got {type(self.inference).__name__}")


@dataclass
class SceneRun:
    """What one :func:`run_scene` produced."""

    scene: SceneRecord
    view_list: tuple[int, ...]
    """Scene camera indices, first = reference frame."""
    settings: RunSettings
    """The settings of the run (``settings.noise``: the camera-pose noise given)."""
    T_world_cam_given: np.ndarray
    """``(V, 4, 4)`` camera poses given to the model, per listed view."""
    sample: MultiViewSample
    """What the model saw (fused with the given poses)."""
    trace: Trace
    """Network outputs through the fit; ``trace.T_world_ref`` is the TRUE pose of the reference
    camera, so ``trace.objects[o].T_world_obj`` compare with ``scene.T_world_obj``."""
    results: list[ObjectResult]
    """One per counted object (``mv6d.metrics.scoring``), in the scene's object order."""
    timings_ms: dict[str, float]
    """Milliseconds: ``sample``, ``cnn`` (cached maps only; 0 when all were cached), the
    inference stages (``mv6d.pose.voting.TIMING_KEYS`` but ``total``), ``metrics`` and ``total``."""


def build_scene_sample(
    scene: SceneRecord,
    view_list: Sequence[int],
    info: ModelInfo,
    settings: RunSettings,
    T_world_cam_given: np.ndarray | None = None,
    pose_overrides: Mapping[int, np.ndarray] | None = None,
) -> tuple[MultiViewSample, np.ndarray]:
    """The sample of one view list and the ``(V, 4, 4)`` poses it was fused with.

    Args:
        scene: the scene.
        view_list: distinct scene camera indices, first = reference.
        info: the object tables (keypoints).
        settings: loader, camera source and noise.
        T_world_cam_given: ``(V, 4, 4)`` given poses to use as they are (e.g. estimated ones);
            None: ``given_camera_poses(scene, view_list, settings.cameras, settings.noise,
            pose_overrides)``.
        pose_overrides: ``camera -> (4, 4)`` world pose replacing that camera's base pose before
            the noise (ignored when ``T_world_cam_given`` is given).
    """
    views = tuple(int(c) for c in view_list)
    if T_world_cam_given is None:
        given = given_camera_poses(scene, views, settings.cameras, settings.noise, pose_overrides)
    else:
        given = np.asarray(T_world_cam_given, dtype=np.float64)
    seeds = sample_seed_sequence(settings.loader.seed, 0, scene.scene_id, views)
    loader = inference_loader(settings.loader, settings.inference, bool(info.appearance))
    return build_sample(scene, views, info.keypoints, loader, seeds, given), given


def inference_loader(loader: LoaderConfig, inference: InferenceConfig, colours_known: bool) -> LoaderConfig:
    """``loader`` with the colour cloud the colour check reads
    (``InferenceConfig.colour_points_per_view``) where the check runs: it is on and the objects'
    colours are known."""
    budget = inference.colour_points_per_view if inference.colour_twins and colours_known else 0
    return dataclasses.replace(loader, colour_points_per_view=budget)


def run_scene(
    model: torch.nn.Module,
    scene: SceneRecord,
    view_list: Sequence[int],
    info: ModelInfo,
    settings: RunSettings,
    *,
    T_world_cam_given: np.ndarray | None = None,
    pose_overrides: Mapping[int, np.ndarray] | None = None,
    image_features: ImageFeatures | None = None,
    autocast: contextlib.AbstractContextManager | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> SceneRun:
    """Estimate and score every pose of ``scene`` from ``view_list``.

    Args:
        model: the network (``run_inference``; an ``MV6DNet`` when ``image_features`` is given).
        scene: the scene, with at least the listed views (and their visible masks).
        view_list: distinct scene camera indices; the first one is the reference frame.
        info: the object tables.
        settings: see :class:`RunSettings`.
        T_world_cam_given, pose_overrides: see :func:`build_scene_sample`.
        image_features: cached CNN maps of the sample's views; None runs the whole network.
        autocast: a context (e.g. ``torch.autocast``) to run the inference in; None for none.
        should_stop: asked between the stages; True abandons the run with
            ``mv6d.pose.voting.RunCancelled`` (a newer request, a time budget). None: never.

    Returns:
        The :class:`SceneRun`.
    """
    if not isinstance(settings, RunSettings):
        raise ValueError(f"settings must be RunSettings, got {type(settings).__name__}")
    if not isinstance(info, ModelInfo):
        raise ValueError(f"info must be a ModelInfo, got {type(info).__name__}")
    start = time.perf_counter()
    sample, given = build_scene_sample(scene, view_list, info, settings, T_world_cam_given, pose_overrides)
    views = sample.view_list
    t_sample = time.perf_counter()
    check_stop(should_stop)
    maps = None if image_features is None else image_features(views, sample)
    t_cnn = time.perf_counter()
    T_world_ref = np.array(scene.T_world_cam[views[0]], dtype=np.float64)
    with autocast or contextlib.nullcontext():
        trace = run_inference(
            model, sample, info.keypoints, info.radius_m, settings.inference, T_world_ref=T_world_ref, image_maps=maps,
            should_stop=should_stop, appearance=info.appearance,
        )
    t_metrics = time.perf_counter()
    results = score_poses(scene, views, {o: t.T_ref_obj for o, t in trace.objects.items()}, info)
    end = time.perf_counter()
    timings = {
        "sample": (t_sample - start) * 1e3,
        "cnn": (t_cnn - t_sample) * 1e3,
        **{k: v for k, v in trace.timings_ms.items() if k != "total"},
        "metrics": (end - t_metrics) * 1e3,
        "total": (end - start) * 1e3,
    }
    return SceneRun(scene, views, settings, given, sample, trace, results, timings)
