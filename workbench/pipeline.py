"""The workbench's run of one scene: the project's run chain with the CNN maps cached.

The CNN feature maps of a view list depend on its images alone (not on the camera poses), so
:class:`ScenePipeline` keeps them per view list and a camera-pose change or another inference
setting re-runs only fusion, the point network, the heads, voting and the fit. The maps are
computed for the whole list in one call, exactly as the network computes them inside its
forward pass (per-view maps computed one image at a time differ in the last bits, which moves
some poses by micrometres), so the cache never changes a result. All else is
``mv6d.pipeline.run_scene``: the same camera-pose noise (``CameraPoseNoise``), sample,
inference and scoring as ``mv6d eval``, so the metrics panel shows what ``mv6d eval`` reports
for the same scene, views and settings.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch

from mv6d.data.camera_noise import CAMERA_SOURCES, CameraPoseNoise, CameraSource, base_camera_poses
from mv6d.data.dataset import LoaderConfig, MultiViewSample
from mv6d.data.format import SceneRecord
from mv6d.data.objects import CLASS_OBJ_IDS, ModelInfo
from mv6d.pose.voting import InferenceConfig
from mv6d.pipeline import RunSettings, SceneRun, run_scene

__all__ = ["ScenePipeline"]


class ScenePipeline:
    """Run MV6D on view subsets of one scene, caching the CNN maps of recent view lists."""

    CACHED_VIEW_LISTS = 8
    """View lists whose maps are kept (the least recently used ones are dropped)."""

    def __init__(
        self,
        model: torch.nn.Module,
        info: ModelInfo,
        inference_cfg: InferenceConfig = InferenceConfig(),
        points_per_view: int | None = None,
        camera_poses: CameraSource = "true",
    ) -> None:
        """
        Args:
            model: an ``MV6DNet`` (``image_features`` and ``forward(batch, image_maps=)``).
            info: object tables (``mv6d.data.objects.model_info``).
            inference_cfg: voting and fitting settings.
            points_per_view: points drawn per view; None = the model config's
                ``points_per_view`` (what it was trained with).
            camera_poses: base of the given poses, ``"true"`` or ``"nominal"`` (the scene's
                nominal poses; the true ones where it has none).
        """
        if not isinstance(model, torch.nn.Module) or not hasattr(model, "image_features"):
            raise ValueError(f"model must be an MV6DNet (with image_features), got {type(model).__name__}")
        if not isinstance(info, ModelInfo):
            raise ValueError(f"info must be a ModelInfo, got {type(info).__name__}")
        if not isinstance(inference_cfg, InferenceConfig):
            raise ValueError(f"inference_cfg must be an InferenceConfig, got {type(inference_cfg).__name__}")
        if camera_poses not in CAMERA_SOURCES:
            raise ValueError(f"camera_poses must be 'true' or 'nominal', got {camera_poses!r}")
        if points_per_view is None:
            cfg = getattr(model, "cfg", None)
            points_per_view = int(getattr(cfg, "inference_points", getattr(cfg, "points_per_view", 1024)))
        self.model = model.eval()
        self.info = info
        self.inference_cfg = inference_cfg
        self.camera_poses = camera_poses
        classes = getattr(getattr(model, "cfg", None), "classes", CLASS_OBJ_IDS)
        self.loader_cfg = LoaderConfig(points_per_view=points_per_view, seed=0, class_obj_ids=classes)
        self.scene: SceneRecord | None = None
        self._maps: OrderedDict[tuple[int, ...], torch.Tensor] = OrderedDict()

    def set_scene(self, scene: SceneRecord) -> None:
        """Use ``scene`` from now on; clears the CNN feature cache."""
        if not isinstance(scene, SceneRecord):
            raise ValueError(f"scene must be a SceneRecord, got {type(scene).__name__}")
        self.scene = scene
        self._maps = OrderedDict()

    @property
    def cached_view_lists(self) -> tuple[tuple[int, ...], ...]:
        """View lists whose CNN maps are cached, least recently used first."""
        return tuple(self._maps)

    def base_poses(self) -> np.ndarray:
        """``(C, 4, 4)`` unperturbed poses given to the model (true or nominal) of every camera."""
        return base_camera_poses(self._require_scene(), self.camera_poses)

    def settings(self, noise: CameraPoseNoise = CameraPoseNoise(), inference_cfg: InferenceConfig | None = None) -> RunSettings:
        """The run chain's settings of a run with ``noise`` (and ``inference_cfg``, None: the pipeline's)."""
        cfg = self.inference_cfg if inference_cfg is None else inference_cfg
        return RunSettings(loader=self.loader_cfg, cameras=self.camera_poses, noise=noise, inference=cfg)

    def _require_scene(self) -> SceneRecord:
        if self.scene is None:
            raise ValueError("no scene set: call set_scene(scene) before run()")
        return self.scene

    def run(
        self,
        view_list: Sequence[int],
        noise: CameraPoseNoise = CameraPoseNoise(),
        pose_overrides: Mapping[int, np.ndarray] | None = None,
        inference_cfg: InferenceConfig | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> SceneRun:
        """Estimate and score every pose of the current scene from ``view_list``.

        Args:
            view_list: distinct scene camera indices; the first one is the reference frame.
            noise: noise on the given poses (``mv6d.data.camera_noise``).
            pose_overrides: ``camera -> (4, 4)`` world pose that replaces that camera's
                unperturbed given pose (a camera dragged by hand); the noise applies on top.
            inference_cfg: voting and fitting settings of this run; None: the pipeline's.
            should_stop: asked between the stages; True abandons the run (``RunCancelled``).

        Returns:
            The run chain's :class:`~mv6d.pipeline.SceneRun`.
        """
        scene = self._require_scene()
        if inference_cfg is not None and not isinstance(inference_cfg, InferenceConfig):
            raise ValueError(f"inference_cfg must be an InferenceConfig or None, got {type(inference_cfg).__name__}")
        if not isinstance(noise, CameraPoseNoise):
            raise ValueError(f"noise must be a CameraPoseNoise, got {type(noise).__name__}")
        return run_scene(
            self.model, scene, view_list, self.info, self.settings(noise, inference_cfg),
            pose_overrides=pose_overrides, image_features=self._image_maps, should_stop=should_stop,
        )  # fmt: skip

    def _image_maps(self, views: tuple[int, ...], sample: MultiViewSample) -> torch.Tensor:
        """``(1, V, C, H', W')`` CNN maps of the listed views: cached, or computed in one call."""
        if views in self._maps:
            self._maps.move_to_end(views)
            return self._maps[views]
        device = next(iter(self.model.parameters())).device
        with torch.no_grad():
            maps = self.model.image_features(sample.images[None].to(device))  # (1, V, 3, H, W) in
        self._maps[views] = maps
        while len(self._maps) > self.CACHED_VIEW_LISTS:
            self._maps.popitem(last=False)
        return maps
