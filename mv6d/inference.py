"""Inference: the network on one sample, then voting and fitting (``mv6d.pose.voting``).

:func:`run_inference` runs the point-wise network (optionally on cached CNN maps) and turns
its outputs into a :class:`~mv6d.pose.voting.Trace` with ``poses_from_predictions``; the run
chain (``mv6d.pipeline.run_scene``) builds the sample before and scores the objects after.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import torch

from mv6d.data.dataset import MultiViewBatch, MultiViewSample, collate_multiview
from mv6d.pose.voting import InferenceConfig, Trace, check_stop, stage_clock, poses_from_predictions

__all__ = ["InferenceConfig", "run_inference"]  # InferenceConfig: its settings


def _module_device(model: torch.nn.Module) -> torch.device:
    """Device of the model's first parameter or buffer; the CPU for a model with neither."""
    for tensor in (*model.parameters(), *model.buffers()):
        return tensor.device
    return torch.device("cpu")


def run_inference(
    model: torch.nn.Module,
    batch: MultiViewBatch | MultiViewSample,
    model_keypoints: Mapping[int, np.ndarray],
    object_radius_m: Mapping[int, float],
    cfg: InferenceConfig,
    T_world_ref: np.ndarray | None = None,
    image_maps: torch.Tensor | None = None,
    should_stop: Callable[[], bool] | None = None,
    appearance: Mapping | None = None,
) -> Trace:
    """Run the network on one sample and estimate every pose (:func:`poses_from_predictions`).

    The batch is moved to the model's device; the network runs in eval mode without autograd,
    and the model's training flag is restored afterwards.

    Args:
        model: ``model(batch) -> NetOutput`` with ``seg_logits (1, N, C)``, ``centre_offsets
            (1, N, 3)`` and ``keypoint_offsets (1, N, 8, 3)`` (``mv6d.model.network``).
        batch: a ``MultiViewBatch`` of one sample, or a ``MultiViewSample``.
        model_keypoints, object_radius_m, cfg, T_world_ref: as in :func:`poses_from_predictions`.
        image_maps: ``(1, V, C, H', W')`` cached ``model.image_features(batch.images)`` (see
            ``MV6DNet.forward``); None computes them.
        should_stop: asked after the network and between the pose stages; True raises
            ``RunCancelled`` (None: never).
        appearance: ``obj_id -> AppearanceModel`` for the colour check of near-symmetric
            poses (:func:`poses_from_predictions`); None: none. The check reads the batch's
            colour cloud where it carries one (``LoaderConfig.colour_points_per_view``).

    Returns:
        The :class:`Trace`; ``timings_ms["network"]`` is the forward pass, ``"total"`` the
        network plus the pose stages.
    """
    if not isinstance(model, torch.nn.Module):
        raise ValueError(f"model must be a torch.nn.Module, got {type(model).__name__}")
    if isinstance(batch, MultiViewSample):
        batch = collate_multiview([batch])
    elif not isinstance(batch, MultiViewBatch):
        raise ValueError(f"batch must be a MultiViewBatch or MultiViewSample, got {type(batch).__name__}")
    if batch.points.shape[0] != 1:
        raise ValueError(f"batch must hold one sample, got B = {batch.points.shape[0]}")
    device = _module_device(model)
    batch = batch.to(device)
    now = stage_clock(device)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            start = now()
            out = model(batch) if image_maps is None else model(batch, image_maps=image_maps.to(device))
            network_ms = now() - start
    finally:
        model.train(was_training)
    check_stop(should_stop)
    for name in ("seg_logits", "centre_offsets", "keypoint_offsets"):
        value = getattr(out, name, None)
        if not isinstance(value, torch.Tensor) or value.ndim < 1 or value.shape[0] != 1:
            raise ValueError(
                f"model output must have a tensor {name} with batch size 1, got "
                f"{type(value).__name__} {tuple(getattr(value, 'shape', ()))}"
            )
    trace = poses_from_predictions(
        batch.points[0],
        out.seg_logits[0],
        out.centre_offsets[0],
        out.keypoint_offsets[0],
        model_keypoints,
        cfg,
        object_radius_m,
        T_world_ref=T_world_ref,
        view_index=batch.view_index[0],
        object_net=getattr(model, "object_net", None),
        object_refiner=getattr(model, "object_refiner", None),
        point_features=torch.cat([batch.rgb_points[0], batch.normals[0]], dim=-1),
        should_stop=should_stop,
        class_obj_ids=getattr(getattr(model, "cfg", None), "classes", None),
        appearance=appearance,
        colour_cloud=None if batch.colour_points is None else (batch.colour_points[0], batch.colour_rgb[0]),
    )
    trace.timings_ms = {"network": network_ms, **trace.timings_ms}
    trace.timings_ms["total"] += network_ms
    return trace
